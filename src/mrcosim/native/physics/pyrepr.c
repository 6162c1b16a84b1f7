/* pyrepr.c: Python's repr() of a float and a str (pyrepr.h). */
#include "pyrepr.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

const char *pyrepr_double(double value, char buffer[PYREPR_DOUBLE_SIZE]) {
    if (isnan(value)) return strcpy(buffer, "nan");
    if (isinf(value)) return strcpy(buffer, value > 0 ? "inf" : "-inf");
    /* shortest precision that reads back exactly (CPython's repr is the shortest round trip) */
    char sci[40];
    int digits = 1;
    for (; digits <= 17; digits++) {
        snprintf(sci, sizeof sci, "%.*e", digits - 1, value);
        if (strtod(sci, NULL) == value) break;
    }
    /* sci = [-]d[.ddd]e[+-]XX: split into sign, digit string, decimal exponent */
    const char *p = sci;
    int negative = *p == '-';
    if (negative) p++;
    char mantissa[24];
    size_t n = 0;
    for (; *p && *p != 'e'; p++)
        if (*p != '.') mantissa[n++] = *p;
    while (n > 1 && mantissa[n - 1] == '0') n--;   /* "%.*e" may pad with zeros */
    mantissa[n] = '\0';
    int exponent = atoi(p + 1);
    char *out = buffer;
    if (negative) *out++ = '-';
    if (exponent >= -4 && exponent < 16) {
        if (exponent >= 0) {
            for (int i = 0; i <= exponent; i++) *out++ = (size_t)i < n ? mantissa[i] : '0';
            *out++ = '.';
            if ((size_t)exponent + 1 < n) {
                for (size_t i = (size_t)exponent + 1; i < n; i++) *out++ = mantissa[i];
            } else {
                *out++ = '0';
            }
        } else {
            *out++ = '0';
            *out++ = '.';
            for (int i = 0; i < -exponent - 1; i++) *out++ = '0';
            for (size_t i = 0; i < n; i++) *out++ = mantissa[i];
        }
        *out = '\0';
    } else {
        *out++ = mantissa[0];
        if (n > 1) {
            *out++ = '.';
            for (size_t i = 1; i < n; i++) *out++ = mantissa[i];
        }
        snprintf(out, (size_t)(PYREPR_DOUBLE_SIZE - (out - buffer)), "e%c%02d", exponent < 0 ? '-' : '+',
                 exponent < 0 ? -exponent : exponent);
    }
    return buffer;
}

const char *pyrepr_string(const char *text, char *buffer, size_t size) {
    if (size < 8) {
        if (size) buffer[0] = '\0';
        return buffer;
    }
    int has_single = strchr(text, '\'') != NULL, has_double = strchr(text, '"') != NULL;
    char quote = has_single && !has_double ? '"' : '\'';
    size_t k = 0, limit = size - 5;   /* room for "...", the closing quote and the terminator */
    buffer[k++] = quote;
    for (const unsigned char *p = (const unsigned char *)text; *p; p++) {
        char piece[5];
        if (*p == '\\' || *p == (unsigned char)quote) {
            piece[0] = '\\', piece[1] = (char)*p, piece[2] = '\0';
        } else if (*p == '\n') {
            strcpy(piece, "\\n");
        } else if (*p == '\r') {
            strcpy(piece, "\\r");
        } else if (*p == '\t') {
            strcpy(piece, "\\t");
        } else if (*p < 0x20 || *p == 0x7f) {
            snprintf(piece, sizeof piece, "\\x%02x", *p);
        } else {
            piece[0] = (char)*p, piece[1] = '\0';
        }
        size_t m = strlen(piece);
        if (k + m > limit) {
            memcpy(buffer + k, "...", 3);
            k += 3;
            break;
        }
        memcpy(buffer + k, piece, m);
        k += m;
    }
    buffer[k++] = quote;
    buffer[k] = '\0';
    return buffer;
}
