/* See support.h. */
#include "support.h"

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

char *mrc_format(char *message, size_t size, const char *format, ...)
{
    va_list args;
    if (message == NULL || size == 0)
        return message;
    va_start(args, format);
    vsnprintf(message, size, format, args);
    va_end(args);
    return message;
}

/* Shortest decimal digits that read back as value (%.{p}e for growing p,
 * which is how Python's repr is specified: the shortest round-trip string).
 * digits receives the significant digits without trailing zeros; returns the
 * decimal exponent of the first digit. The locale's decimal point is never
 * interpreted, only skipped, and strtod reads in the same locale. */
static int shortest_digits(double value, char *digits, size_t size)
{
    char text[64];
    int precision, exponent = 0;
    size_t n = 0;
    const char *c;
    for (precision = 0; precision < 17; precision++) {
        snprintf(text, sizeof text, "%.*e", precision, value);
        if (strtod(text, NULL) == value)
            break;
    }
    if (precision == 17)
        snprintf(text, sizeof text, "%.*e", 16, value);
    for (c = text; *c != '\0' && *c != 'e'; c++)
        if (*c >= '0' && *c <= '9' && n + 1 < size)
            digits[n++] = *c;
    if (*c == 'e')
        exponent = (int)strtol(c + 1, NULL, 10);
    while (n > 1 && digits[n - 1] == '0')
        n--;
    digits[n] = '\0';
    return exponent;
}

void mrc_repr_double(char *buf, size_t size, double value)
{
    char digits[32], out[64];
    size_t n, k = 0, i;
    int decpt;
    if (size == 0)
        return;
    if (isnan(value)) {
        snprintf(buf, size, "nan");
        return;
    }
    if (isinf(value)) {
        snprintf(buf, size, value < 0 ? "-inf" : "inf");
        return;
    }
    if (signbit(value))
        out[k++] = '-';
    decpt = shortest_digits(fabs(value), digits, sizeof digits) + 1;
    n = strlen(digits);
    if (decpt <= -4 || decpt > 16) {
        out[k++] = digits[0];
        if (n > 1) {
            out[k++] = '.';
            for (i = 1; i < n; i++)
                out[k++] = digits[i];
        }
        snprintf(out + k, sizeof out - k, "e%c%02d", decpt - 1 < 0 ? '-' : '+', abs(decpt - 1));
    } else {
        if (decpt <= 0) {
            out[k++] = '0';
            out[k++] = '.';
            for (i = 0; i < (size_t)(-decpt); i++)
                out[k++] = '0';
            for (i = 0; i < n; i++)
                out[k++] = digits[i];
        } else if ((size_t)decpt >= n) {
            for (i = 0; i < n; i++)
                out[k++] = digits[i];
            for (i = n; i < (size_t)decpt; i++)
                out[k++] = '0';
            out[k++] = '.';
            out[k++] = '0';
        } else {
            for (i = 0; i < n; i++) {
                if (i == (size_t)decpt)
                    out[k++] = '.';
                out[k++] = digits[i];
            }
        }
        out[k] = '\0';
    }
    snprintf(buf, size, "%s", out);
}

void mrc_repr_string(char *buf, size_t size, const char *text)
{
    const unsigned char *c;
    char quote = '\'';
    size_t k = 0;
    if (size == 0)
        return;
    if (strchr(text, '\'') != NULL && strchr(text, '"') == NULL)
        quote = '"';
#define PUT(ch) do { if (k + 1 < size) buf[k++] = (char)(ch); } while (0)
    PUT(quote);
    for (c = (const unsigned char *)text; *c != '\0'; c++) {
        if (*c == '\\' || *c == (unsigned char)quote) {
            PUT('\\');
            PUT(*c);
        } else if (*c == '\n') {
            PUT('\\');
            PUT('n');
        } else if (*c == '\r') {
            PUT('\\');
            PUT('r');
        } else if (*c == '\t') {
            PUT('\\');
            PUT('t');
        } else if (*c < 0x20 || *c == 0x7f) {
            static const char hex[] = "0123456789abcdef";
            PUT('\\');
            PUT('x');
            PUT(hex[*c >> 4]);
            PUT(hex[*c & 0xf]);
        } else {
            PUT(*c);
        }
    }
    PUT(quote);
#undef PUT
    buf[k] = '\0';
}
