/* pyrepr.h: Python's repr() of a float and of a str, so native messages read as the Python flavour's.
 *
 * Standard library only; shared by every model's physics and by the FMI layer.
 */
#ifndef MRCOSIM_PYREPR_H
#define MRCOSIM_PYREPR_H

#include <stddef.h>

#define PYREPR_DOUBLE_SIZE 32   /* enough for repr() of any double, e.g. "-2.2250738585072014e-308" */

/* repr(value) as CPython 3 writes it: shortest digits that read back to value, fixed notation for
 * decimal exponents -4..15 ("0.0001", "1000000000000000.0"), otherwise "1e+16", "1.5e-05"; "nan",
 * "inf", "-inf", "-0.0". Returns buffer. */
const char *pyrepr_double(double value, char buffer[PYREPR_DOUBLE_SIZE]);

/* repr(text) for a UTF-8 string: single quotes unless the text has a ' and no ", backslash escapes
 * for \\, the quote, \n, \r, \t and other control bytes (\xNN); other characters as they are.
 * Truncated to size bytes (ending in "...") if longer. Returns buffer. */
const char *pyrepr_string(const char *text, char *buffer, size_t size);

#endif
