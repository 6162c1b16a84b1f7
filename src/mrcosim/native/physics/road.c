/* See road.h; the equations and their sources are in road.py's docstring. */
#if !defined(_WIN32) && !defined(_POSIX_C_SOURCE)
#define _POSIX_C_SOURCE 200809L   /* open, fstat, fdopen: a CSV file is opened without blocking */
#endif
#include "road.h"

#include <ctype.h>
#include <errno.h>
#include <locale.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#if !defined(_WIN32)
#include <fcntl.h>
#include <unistd.h>
#endif

#define N0 0.1
#define N00 0.011
#define PI 3.141592653589793
#define GRID_CHUNK 4096             /* road.py _extend: points added beyond the one needed */
#define CSV_FIELD_LIMIT 131072      /* csv.field_size_limit() default, in characters */

static const char *const PROFILE_NAMES[] = {"iso8608", "iso8608_sines", "bump", "sine", "csv"};
#define PROFILE_COUNT 5
#define NODE_SNAP (8.0 * 2.220446049250313e-16)   /* road.py NODE_SNAP: 8 ulps, relative */
#define CLOCK_RESOLUTION 1e9                      /* road.py CLOCK_RESOLUTION: ticks per second */

/* ------------------------------------------------------------------ helpers */

static void *allocate(const MrcAllocator *a, size_t count, size_t size)
{
    if (count == 0)
        count = 1;
    if (size != 0 && count > (size_t)-1 / size)
        return NULL;
    return a->allocate(a->context, count, size);
}

static void release(const MrcAllocator *a, void *pointer)
{
    if (pointer != NULL)
        a->release(a->context, pointer);
}

static int fail(char *message, size_t size, const char *text)
{
    mrc_format(message, size, "%s", text);
    return -1;
}

static int out_of_memory(char *message, size_t size, const char *what)
{
    mrc_format(message, size, "road: out of memory for %s", what);
    return -1;
}

/* ------------------------------------------------------------------ fsum */

/* CPython math_fsum (Shewchuk's msum with exact partials, then a correctly
 * rounded total): finite doubles have at most one partial per binary exponent. */
#define FSUM_PARTIALS 2112

typedef struct {
    double partials[FSUM_PARTIALS];
    size_t n;
    double special_sum, inf_sum;
    int overflow;
} Fsum;

static void fsum_init(Fsum *f)
{
    f->n = 0;
    f->special_sum = 0.0;
    f->inf_sum = 0.0;
    f->overflow = 0;
}

static void fsum_add(Fsum *f, double x)
{
    double xsave = x, y, t, hi, yr, lo;
    size_t i = 0, j;
    double *p = f->partials;
    for (j = 0; j < f->n; j++) {
        y = p[j];
        if (fabs(x) < fabs(y)) {
            t = x;
            x = y;
            y = t;
        }
        hi = x + y;
        yr = hi - x;
        lo = y - yr;
        if (lo != 0.0)
            p[i++] = lo;
        x = hi;
    }
    f->n = i;
    if (x != 0.0) {
        if (!isfinite(x)) {
            if (isfinite(xsave)) {
                f->overflow = 1;
            } else {
                if (isinf(xsave))
                    f->inf_sum += xsave;
                f->special_sum += xsave;
            }
            f->n = 0;
        } else if (f->n < FSUM_PARTIALS) {
            p[f->n++] = x;
        } else {
            f->overflow = 1;   /* more partials than binary exponents: cannot happen, never ignored */
        }
    }
}

/* 0 with *sum set, or -1: intermediate overflow or -inf + inf (CPython raises there). */
static int fsum_result(Fsum *f, double *sum)
{
    double *p = f->partials;
    size_t n = f->n;
    double hi = 0.0, x, y, yr, lo = 0.0;
    if (f->overflow)
        return -1;
    if (f->special_sum != 0.0) {
        if (isnan(f->inf_sum))
            return -1;
        *sum = f->special_sum;
        return 0;
    }
    if (n > 0) {
        hi = p[--n];
        while (n > 0) {
            x = hi;
            y = p[--n];
            hi = x + y;
            yr = hi - x;
            lo = y - yr;
            if (lo != 0.0)
                break;
        }
        if (n > 0 && ((lo < 0.0 && p[n - 1] < 0.0) || (lo > 0.0 && p[n - 1] > 0.0))) {
            y = lo * 2.0;
            x = hi + y;
            yr = x - hi;
            if (y == yr)
                hi = x;
        }
    }
    *sum = hi;
    return 0;
}

int mrc_fsum(const double *values, size_t n, double *sum)
{
    Fsum f;
    size_t i;
    fsum_init(&f);
    for (i = 0; i < n; i++)
        fsum_add(&f, values[i]);
    return fsum_result(&f, sum);
}

/* ------------------------------------------------------------------ parameters */

void mrc_road_default_parameters(MrcRoadParameters *p)
{
    p->profile = "iso8608";
    p->roughness_class = "C";
    p->speed = 50.0 / 3.6;
    p->start_distance = 0.0;
    p->seed = 1;
    p->iso_spatial_step = 0.02;
    p->iso_cutoff = N00;
    p->sines_count = 200;
    p->sines_n_min = 0.011;
    p->sines_n_max = 2.83;
    p->bump_height = 0.05;
    p->bump_length = 1.0;
    p->bump_position = 10.0;
    p->sine_amplitude = 0.01;
    p->sine_wavelength = 10.0;
    p->csv_file = "";
}

enum { ANY = 0, POSITIVE = 1, NONNEGATIVE = 2 };

/* road.py _number for a Real parameter (always a number in an FMU). */
static int check_number(const char *key, const char *unit, double value, int rule,
                        char *message, size_t size)
{
    char repr[64];
    mrc_repr_double(repr, sizeof repr, value);
    if (!isfinite(value)) {
        mrc_format(message, size, "road parameter '%s' must be finite, got %s", key, repr);
        return -1;
    }
    if (rule == POSITIVE && !(value > 0.0)) {
        mrc_format(message, size, "road parameter '%s' must be > 0 (%s), got %s", key, unit, repr);
        return -1;
    }
    if (rule == NONNEGATIVE && value < 0.0) {
        mrc_format(message, size, "road parameter '%s' must be >= 0 (%s), got %s", key, unit, repr);
        return -1;
    }
    return 0;
}

static int is_python_space(unsigned char c)
{
    /* str.strip() over ASCII: the whitespace characters and the separators 0x1c..0x1f */
    return c == ' ' || (c >= 0x09 && c <= 0x0d) || (c >= 0x1c && c <= 0x1f);
}

/* road.py _roughness: ROUGHNESS_CLASSES[value.strip().upper()], Gd(n0) = 16e-6*4^k. */
static int check_roughness(const char *value, double *gd_n0, char *message, size_t size)
{
    const unsigned char *b = (const unsigned char *)(value != NULL ? value : "");
    size_t n = strlen((const char *)b);
    char repr[MRC_MESSAGE_SIZE / 2];
    while (n > 0 && is_python_space(b[n - 1]))
        n--;
    while (n > 0 && is_python_space(*b)) {
        b++;
        n--;
    }
    if (n == 1 && toupper(*b) >= 'A' && toupper(*b) <= 'H' && *b < 0x80) {
        *gd_n0 = 16e-6 * pow(4.0, (double)(toupper(*b) - 'A'));
        return 0;
    }
    mrc_repr_string(repr, sizeof repr, value != NULL ? value : "");
    mrc_format(message, size, "road parameter 'roughness_class' must be one of A, B, C, D, E, F, G, H, "
               "got %s", repr);
    return -1;
}

/* ------------------------------------------------------------------ iso8608 grid */

/* road.py _extend(j): make grid points 0..j exist. j is the exact integer
 * index, passed as a double because it may exceed every integer type. */
static int grid_extend(MrcRoad *road, double j, char *message, size_t size)
{
    size_t target, k;
    double h;
    if (j >= (double)ROAD_MAX_POINTS) {
        char distance[64], step[64];
        mrc_repr_double(distance, sizeof distance, j * road->spatial_step);
        mrc_repr_double(step, sizeof step, road->spatial_step);
        mrc_format(message, size, "road distance s = %s m needs more than %ld grid points of "
                   "iso.spatial_step = %s m", distance, (long)ROAD_MAX_POINTS, step);
        return -1;
    }
    target = (size_t)j + 1 + GRID_CHUNK;
    if (target > (size_t)ROAD_MAX_POINTS)
        target = (size_t)ROAD_MAX_POINTS;
    if (target > road->grid_capacity) {
        size_t capacity = road->grid_capacity * 2;
        double *grid;
        if (capacity < target)
            capacity = target;
        if (capacity > (size_t)ROAD_MAX_POINTS)
            capacity = (size_t)ROAD_MAX_POINTS;
        grid = (double *)allocate(&road->allocator, capacity, sizeof(double));
        if (grid == NULL)
            return out_of_memory(message, size, "the iso8608 grid");
        memcpy(grid, road->grid, road->grid_length * sizeof(double));
        release(&road->allocator, road->grid);
        road->grid = grid;
        road->grid_capacity = capacity;
    }
    h = road->grid[road->grid_length - 1];
    for (k = road->grid_length; k < target; k++) {
        h = road->phi * h + road->sigma * mrc_random_gauss(&road->rng, 0.0, 1.0);
        road->grid[k] = h;
    }
    road->grid_length = target;
    return 0;
}

/* road.py snap_node: x as the nearest integer when within NODE_SNAP of it (x >= 0, finite) */
static double snap_node(double x)
{
    double n = floor(x + 0.5);
    return fabs(x - n) <= NODE_SNAP * x ? n : x;
}

double mrc_road_host_time(double t)
{
    if (!(fabs(t) < 4503599627370496.0 / CLOCK_RESOLUTION))   /* road.py _CLOCK_LIMIT: 2**52 ns */
        return t;
    return floor(t * CLOCK_RESOLUTION + 0.5) / CLOCK_RESOLUTION;
}

/* road.py _segment: j = int(snap_node(s/ds)), frac = x - j, grid extended to j + 1. */
static int grid_segment(MrcRoad *road, double s, size_t *j, double *frac, char *message, size_t size)
{
    double x = s / road->spatial_step, jf;
    if (isinf(x))
        return fail(message, size, "cannot convert float infinity to integer");
    x = snap_node(x);
    if (!(x >= 0.0))   /* s > 0 and ds > 0 make x >= 0; kept so no state makes the index below undefined */
        return fail(message, size, "road state: inconsistent grid step");
    jf = trunc(x);
    if (jf + 1.0 >= (double)road->grid_length) {
        if (grid_extend(road, jf + 1.0, message, size) != 0)
            return -1;
    }
    *j = (size_t)jf;
    *frac = x - jf;
    return 0;
}

int mrc_road_grid_heights(MrcRoad *road, size_t count, double *out, char *message, size_t size)
{
    if (road->profile != MRC_ROAD_ISO8608)
        return fail(message, size, "grid_heights: not an iso8608 road");
    if (count > road->grid_length && grid_extend(road, (double)count - 1.0, message, size) != 0)
        return -1;
    memcpy(out, road->grid, count * sizeof(double));
    return 0;
}

/* ------------------------------------------------------------------ CSV */

typedef struct {
    const unsigned char *text;
    size_t length;
    const char *name;        /* the csv.file parameter, for messages */
    const MrcAllocator *allocator;
    /* the record being assembled: fields as (start, length) into buffer */
    unsigned char *buffer;   /* at least length + 1 bytes */
    size_t buffer_used;
    size_t *field_start, *field_length;
    size_t field_count, field_capacity;
    size_t field_chars;      /* code points of the field being read (field size limit) */
} CsvReader;

static void csv_message(char *message, size_t size, const char *name, const char *detail)
{
    mrc_format(message, size, "csv.file '%s': %s", name, detail);
}

/* name opened for reading if it is a regular file (else NULL; *not_regular tells why). Opened without
 * blocking and then asked what it is, as road.py's _read_regular does: a FIFO would block the open
 * until a writer comes, and checking the path first would leave a window for it to be swapped. */
static FILE *open_regular(const char *name, int *not_regular)
{
#if defined(_WIN32)
    struct _stat64 st;
    FILE *file = fopen(name, "rb");
    if (file != NULL && (_fstat64(_fileno(file), &st) != 0 || (st.st_mode & _S_IFMT) != _S_IFREG)) {
        fclose(file);
        *not_regular = 1;
        return NULL;
    }
    return file;
#else
    struct stat st;
    FILE *file;
    int fd = open(name, O_RDONLY | O_NONBLOCK | O_NOCTTY);
    if (fd < 0)
        return NULL;
    if (fstat(fd, &st) != 0 || !S_ISREG(st.st_mode)) {
        close(fd);
        *not_regular = 1;
        return NULL;
    }
    file = fdopen(fd, "rb");
    if (file == NULL)
        close(fd);
    return file;
#endif
}

/* Reads the whole file into memory: at most CSV_MAX_BYTES, every line at most
 * CSV_MAX_LINE bytes (terminator excluded), strict UTF-8 (Python's decoder). */
static int csv_read_file(const char *name, const MrcAllocator *allocator, unsigned char **text,
                         size_t *length, char *message, size_t size)
{
    FILE *file;
    unsigned char *data;
    size_t used = 0, got, line = 1, line_bytes = 0, i, capacity;
    char detail[MRC_MESSAGE_SIZE / 2];
    int not_regular = 0;
    errno = 0;
    file = open_regular(name, &not_regular);
    if (file == NULL) {
        int code = errno;
        mrc_format(detail, sizeof detail, "cannot read: %s", not_regular ? "not a regular file" : strerror(code));
        csv_message(message, size, name, detail);
        return -1;
    }
    /* grown by doubling up to one byte more than allowed, which tells a file that is too large */
    capacity = 65536;
    data = (unsigned char *)allocate(allocator, capacity, 1);
    if (data == NULL) {
        fclose(file);
        return out_of_memory(message, size, "the CSV file");
    }
    for (;;) {
        got = fread(data + used, 1, capacity - used, file);
        used += got;
        if (used < capacity || used > (size_t)CSV_MAX_BYTES)
            break;
        {
            size_t larger = 2 * capacity > (size_t)CSV_MAX_BYTES + 1 ? (size_t)CSV_MAX_BYTES + 1 : 2 * capacity;
            unsigned char *grown = (unsigned char *)allocate(allocator, larger, 1);
            if (grown == NULL) {
                fclose(file);
                release(allocator, data);
                return out_of_memory(message, size, "the CSV file");
            }
            memcpy(grown, data, used);
            release(allocator, data);
            data = grown;
            capacity = larger;
        }
    }
    if (ferror(file)) {
        int code = errno;
        fclose(file);
        release(allocator, data);
        mrc_format(detail, sizeof detail, "cannot read: %s", strerror(code));
        csv_message(message, size, name, detail);
        return -1;
    }
    fclose(file);
    if (used > (size_t)CSV_MAX_BYTES) {
        release(allocator, data);
        mrc_format(detail, sizeof detail, "cannot read: larger than CSV_MAX_BYTES = %ld bytes",
                   (long)CSV_MAX_BYTES);
        csv_message(message, size, name, detail);
        return -1;
    }
    /* line lengths and UTF-8 validity (no overlong forms, no surrogates, <= U+10FFFF) */
    for (i = 0; i < used;) {
        unsigned char c = data[i];
        size_t extra = 0, k;
        unsigned long cp;
        if (c == '\n' || c == '\r') {
            if (c == '\r' && i + 1 < used && data[i + 1] == '\n')
                i++;
            i++;
            line++;
            line_bytes = 0;
            continue;
        }
        if (c < 0x80) {
            cp = c;
        } else if (c >= 0xc2 && c <= 0xdf) {
            extra = 1;
            cp = c & 0x1fU;
        } else if (c >= 0xe0 && c <= 0xef) {
            extra = 2;
            cp = c & 0x0fU;
        } else if (c >= 0xf0 && c <= 0xf4) {
            extra = 3;
            cp = c & 0x07U;
        } else {
            cp = 0x110000UL;
        }
        for (k = 1; k <= extra && cp < 0x110000UL; k++) {
            if (i + k >= used || (data[i + k] & 0xc0) != 0x80)
                cp = 0x110000UL;
            else
                cp = (cp << 6) | (data[i + k] & 0x3fU);
        }
        if (cp >= 0x110000UL || (extra == 2 && (cp < 0x800 || (cp >= 0xd800 && cp <= 0xdfff))) ||
            (extra == 3 && cp < 0x10000)) {
            release(allocator, data);
            mrc_format(detail, sizeof detail, "cannot read: line %lu is not valid UTF-8",
                       (unsigned long)line);
            csv_message(message, size, name, detail);
            return -1;
        }
        line_bytes += extra + 1;
        if (line_bytes > (size_t)CSV_MAX_LINE) {
            release(allocator, data);
            mrc_format(detail, sizeof detail, "cannot read: line %lu is longer than CSV_MAX_LINE = %ld bytes",
                       (unsigned long)line, (long)CSV_MAX_LINE);
            csv_message(message, size, name, detail);
            return -1;
        }
        i += extra + 1;
    }
    *text = data;
    *length = used;
    return 0;
}

/* Python's csv.reader (excel dialect: ',' '"' doublequote, not strict) over
 * the lines a file opened with newline="" yields (ends: \n, \r\n, \r). One
 * record per call: 1 with the record in the reader, 0 at the end, -1 on the
 * field size limit or no memory. */
enum { START_RECORD, START_FIELD, IN_FIELD, IN_QUOTED_FIELD, QUOTE_IN_QUOTED_FIELD, EAT_CRNL };

static int csv_save_field(CsvReader *r, size_t start)
{
    if (r->field_count == r->field_capacity) {
        size_t capacity = r->field_capacity ? 2 * r->field_capacity : 16;
        size_t *starts = (size_t *)allocate(r->allocator, capacity, sizeof(size_t));
        size_t *lengths = (size_t *)allocate(r->allocator, capacity, sizeof(size_t));
        if (starts == NULL || lengths == NULL) {
            release(r->allocator, starts);
            release(r->allocator, lengths);
            return -1;
        }
        if (r->field_count) {
            memcpy(starts, r->field_start, r->field_count * sizeof(size_t));
            memcpy(lengths, r->field_length, r->field_count * sizeof(size_t));
        }
        release(r->allocator, r->field_start);
        release(r->allocator, r->field_length);
        r->field_start = starts;
        r->field_length = lengths;
        r->field_capacity = capacity;
    }
    r->field_start[r->field_count] = start;
    r->field_length[r->field_count] = r->buffer_used - start;
    r->field_count++;
    r->field_chars = 0;
    return 0;
}

static int csv_add_char(CsvReader *r, unsigned char c)
{
    if ((c & 0xc0) != 0x80 && ++r->field_chars > CSV_FIELD_LIMIT)
        return -2;
    r->buffer[r->buffer_used++] = c;
    return 0;
}

/* position: where in text the next line starts; returns as documented above. */
static int csv_next_record(CsvReader *r, size_t *position)
{
    int state = START_RECORD, rc = 0;
    size_t start = 0, pos = *position;
    r->field_count = 0;
    r->buffer_used = 0;
    r->field_chars = 0;
    for (;;) {
        size_t end = pos, i;
        int eol;
        if (pos >= r->length) {
            /* end of input inside a record: the partial record (CPython: field_len or quoted) */
            if (state == IN_QUOTED_FIELD || r->buffer_used > start) {
                if (csv_save_field(r, start) != 0)
                    return -1;
                *position = pos;
                return 1;
            }
            *position = pos;
            return r->field_count > 0 ? 1 : 0;
        }
        while (end < r->length && r->text[end] != '\n' && r->text[end] != '\r')
            end++;
        if (end < r->length) {
            if (r->text[end] == '\r' && end + 1 < r->length && r->text[end + 1] == '\n')
                end++;
            end++;
        }
        for (i = pos; i <= end; i++) {
            int c = i < end ? r->text[i] : -1;   /* -1: the EOL after each line */
            eol = c == -1;
            switch (state) {
            case START_RECORD:
                if (eol)
                    break;
                if (c == '\n' || c == '\r') {
                    state = EAT_CRNL;
                    break;
                }
                state = START_FIELD;
                /* fall through */
            case START_FIELD:
                if (c == '\n' || c == '\r' || eol) {
                    if (csv_save_field(r, start) != 0)
                        return -1;
                    start = r->buffer_used;
                    state = eol ? START_RECORD : EAT_CRNL;
                } else if (c == '"') {
                    state = IN_QUOTED_FIELD;
                } else if (c == ',') {
                    if (csv_save_field(r, start) != 0)
                        return -1;
                    start = r->buffer_used;
                } else {
                    if ((rc = csv_add_char(r, (unsigned char)c)) != 0)
                        return rc == -2 ? -2 : -1;
                    state = IN_FIELD;
                }
                break;
            case IN_FIELD:
                if (c == '\n' || c == '\r' || eol) {
                    if (csv_save_field(r, start) != 0)
                        return -1;
                    start = r->buffer_used;
                    state = eol ? START_RECORD : EAT_CRNL;
                } else if (c == ',') {
                    if (csv_save_field(r, start) != 0)
                        return -1;
                    start = r->buffer_used;
                    state = START_FIELD;
                } else if ((rc = csv_add_char(r, (unsigned char)c)) != 0) {
                    return rc == -2 ? -2 : -1;
                }
                break;
            case IN_QUOTED_FIELD:
                if (eol)
                    ;
                else if (c == '"')
                    state = QUOTE_IN_QUOTED_FIELD;
                else if ((rc = csv_add_char(r, (unsigned char)c)) != 0)
                    return rc == -2 ? -2 : -1;
                break;
            case QUOTE_IN_QUOTED_FIELD:
                if (c == '"') {
                    if ((rc = csv_add_char(r, (unsigned char)c)) != 0)
                        return rc == -2 ? -2 : -1;
                    state = IN_QUOTED_FIELD;
                } else if (c == ',') {
                    if (csv_save_field(r, start) != 0)
                        return -1;
                    start = r->buffer_used;
                    state = START_FIELD;
                } else if (c == '\n' || c == '\r' || eol) {
                    if (csv_save_field(r, start) != 0)
                        return -1;
                    start = r->buffer_used;
                    state = eol ? START_RECORD : EAT_CRNL;
                } else {
                    if ((rc = csv_add_char(r, (unsigned char)c)) != 0)
                        return rc == -2 ? -2 : -1;
                    state = IN_FIELD;
                }
                break;
            case EAT_CRNL:
                /* only line ends and the EOL can follow here: lines end at \r or \n */
                if (eol)
                    state = START_RECORD;
                break;
            default:
                break;
            }
        }
        pos = end;
        if (state == START_RECORD) {
            *position = pos;
            return 1;
        }
    }
}

/* str.strip() bounds of a field: ASCII whitespace, 0x1c..0x1f and the
 * Unicode spaces (U+0085, U+00A0, U+1680, U+2000..U+200A, U+2028, U+2029,
 * U+202F, U+205F, U+3000) in their UTF-8 forms. */
static size_t space_at(const unsigned char *b, size_t n)
{
    if (n >= 1 && is_python_space(b[0]))
        return 1;
    if (n >= 2 && b[0] == 0xc2 && (b[1] == 0x85 || b[1] == 0xa0))
        return 2;
    if (n >= 3 && b[0] == 0xe1 && b[1] == 0x9a && b[2] == 0x80)
        return 3;
    if (n >= 3 && b[0] == 0xe2 && b[1] == 0x80 &&
        ((b[2] >= 0x80 && b[2] <= 0x8a) || b[2] == 0xa8 || b[2] == 0xa9 || b[2] == 0xaf))
        return 3;
    if (n >= 3 && b[0] == 0xe2 && b[1] == 0x81 && b[2] == 0x9f)
        return 3;
    if (n >= 3 && b[0] == 0xe3 && b[1] == 0x80 && b[2] == 0x80)
        return 3;
    return 0;
}

static size_t space_before(const unsigned char *b, size_t n)
{
    size_t k;
    for (k = 1; k <= 3 && k <= n; k++)
        if (space_at(b + n - k, k) == k)
            return k;
    return 0;
}

static void strip(const unsigned char **b, size_t *n)
{
    size_t k;
    while (*n > 0 && (k = space_at(*b, *n)) != 0) {
        *b += k;
        *n -= k;
    }
    while (*n > 0 && (k = space_before(*b, *n)) != 0)
        *n -= k;
}

static int ascii_lower_equals(const unsigned char *b, size_t n, const char *word)
{
    size_t i;
    if (n != strlen(word))
        return 0;
    for (i = 0; i < n; i++)
        if (b[i] >= 0x80 || tolower(b[i]) != word[i])
            return 0;
    return 1;
}

/* Python float() of a stripped ASCII cell: [sign] (digits [. [digits]] | . digits)
 * [e [sign] digits], single underscores between digits, or inf, infinity, nan
 * (any case). Read by strtod in the C locale's spelling of the decimal point.
 * (Python also accepts non-ASCII decimal digits; they are refused here.) */
static int parse_python_float(const unsigned char *b, size_t n, char *text, size_t text_size, double *value)
{
    size_t i = 0, k = 0, digits = 0;
    const char *point = localeconv()->decimal_point;
    const unsigned char *word;
    size_t word_length;
    int negative = 0;
    if (n == 0 || n + 8 + strlen(point) > text_size)
        return -1;
    if (b[0] == '+' || b[0] == '-') {
        negative = b[0] == '-';
        i = 1;
    }
    word = b + i;
    word_length = n - i;
    if (ascii_lower_equals(word, word_length, "inf") || ascii_lower_equals(word, word_length, "infinity")) {
        *value = negative ? -HUGE_VAL : HUGE_VAL;
        return 0;
    }
    if (ascii_lower_equals(word, word_length, "nan")) {
        *value = negative ? -NAN : NAN;
        return 0;
    }
    if (negative)
        text[k++] = '-';
#define DIGITS()                                                                              \
    do {                                                                                      \
        size_t run = 0;                                                                       \
        while (i < n && ((b[i] >= '0' && b[i] <= '9') ||                                      \
                         (b[i] == '_' && run > 0 && i + 1 < n && b[i + 1] >= '0' && b[i + 1] <= '9'))) { \
            if (b[i] != '_') {                                                                \
                text[k++] = (char)b[i];                                                       \
                run++;                                                                        \
            }                                                                                 \
            i++;                                                                              \
        }                                                                                     \
        digits = run;                                                                         \
    } while (0)
    DIGITS();
    {
        size_t integer_digits = digits;
        if (i < n && b[i] == '.') {
            size_t p;
            i++;
            for (p = 0; point[p] != '\0'; p++)
                text[k++] = point[p];
            DIGITS();
            if (integer_digits == 0 && digits == 0)
                return -1;
        } else if (integer_digits == 0) {
            return -1;
        }
    }
    if (i < n && (b[i] == 'e' || b[i] == 'E')) {
        text[k++] = 'e';
        i++;
        if (i < n && (b[i] == '+' || b[i] == '-'))
            text[k++] = (char)b[i++];
        DIGITS();
        if (digits == 0)
            return -1;
    }
#undef DIGITS
    if (i != n)
        return -1;
    text[k] = '\0';
    *value = strtod(text, NULL);
    return 0;
}

static void csv_free_reader(CsvReader *r)
{
    release(r->allocator, r->buffer);
    release(r->allocator, r->field_start);
    release(r->allocator, r->field_length);
}

/* CsvRoad.from_file: read, parse, validate; errors name the file and the row
 * (header = row 1). Unlike road.py, a message never quotes the file's text
 * (header or cell): it names the row and the column. */
static int csv_load(MrcRoad *road, const char *name, char *message, size_t size)
{
    CsvReader r;
    unsigned char *text = NULL;
    size_t length = 0, position = 0, row = 0, i_d = 0, i_h = 0, samples = 0, capacity = 0, scratch_size;
    char *scratch = NULL;
    int have_header = 0, rc;
    double *distances = NULL, *heights = NULL;
    char detail[MRC_MESSAGE_SIZE / 2];
    if (csv_read_file(name, &road->allocator, &text, &length, message, size) != 0)
        return -1;
    memset(&r, 0, sizeof r);
    r.text = text;
    r.length = length;
    r.name = name;
    r.allocator = &road->allocator;
    r.buffer = (unsigned char *)allocate(&road->allocator, length + 1, 1);
    /* a cell as strtod reads it: at most the cell, a sign, a longer decimal point, the NUL */
    scratch_size = length + 16 + strlen(localeconv()->decimal_point);
    scratch = (char *)allocate(&road->allocator, scratch_size, 1);
    if (r.buffer == NULL || scratch == NULL) {
        release(&road->allocator, scratch);
        csv_free_reader(&r);
        release(&road->allocator, text);
        return out_of_memory(message, size, "the CSV file");
    }
    /* Python reads every row before validating one: a field too large fails first */
    while ((rc = csv_next_record(&r, &position)) == 1)
        samples++;
    if (rc != 0) {
        csv_free_reader(&r);
        release(&road->allocator, scratch);
        release(&road->allocator, text);
        if (rc == -2) {
            mrc_format(detail, sizeof detail, "cannot read: field larger than field limit (%d)", CSV_FIELD_LIMIT);
            csv_message(message, size, name, detail);
            return -1;
        }
        return out_of_memory(message, size, "the CSV file");
    }
    capacity = samples > 2 ? samples : 2;
    distances = (double *)allocate(&road->allocator, capacity, sizeof(double));
    heights = (double *)allocate(&road->allocator, capacity, sizeof(double));
    if (distances == NULL || heights == NULL) {
        rc = out_of_memory(message, size, "the CSV samples");
        goto done;
    }
    samples = 0;
    position = 0;
    rc = 0;
    while (csv_next_record(&r, &position) == 1) {
        size_t f, blank = 1;
        row++;
        for (f = 0; f < r.field_count && blank; f++) {
            const unsigned char *b = r.buffer + r.field_start[f];
            size_t n = r.field_length[f];
            strip(&b, &n);
            if (n > 0)
                blank = 0;
        }
        if (blank)
            continue;
        if (!have_header) {
            int found_d = 0, found_h = 0;
            for (f = 0; f < r.field_count; f++) {
                const unsigned char *b = r.buffer + r.field_start[f];
                size_t n = r.field_length[f];
                strip(&b, &n);
                if (!found_d && ascii_lower_equals(b, n, "distance")) {
                    found_d = 1;
                    i_d = f;
                }
                if (!found_h && ascii_lower_equals(b, n, "height")) {
                    found_h = 1;
                    i_h = f;
                }
            }
            if (!found_d || !found_h) {
                mrc_format(detail, sizeof detail, "row %lu: the header lacks column(s) %s "
                           "(expected a header row distance,height, in m)", (unsigned long)row,
                           !found_d && !found_h ? "distance, height" : (!found_d ? "distance" : "height"));
                csv_message(message, size, name, detail);
                rc = -1;
                goto done;
            }
            have_header = 1;
            continue;
        }
        {
            double values[2];
            size_t columns[2];
            const char *labels[2] = {"distance", "height"};
            int c;
            columns[0] = i_d;
            columns[1] = i_h;
            for (c = 0; c < 2; c++) {
                const unsigned char *b = (const unsigned char *)"";
                size_t n = 0;
                if (columns[c] < r.field_count) {
                    b = r.buffer + r.field_start[columns[c]];
                    n = r.field_length[columns[c]];
                    strip(&b, &n);
                }
                if (parse_python_float(b, n, scratch, scratch_size, &values[c]) != 0) {
                    mrc_format(detail, sizeof detail, "row %lu: %s is not a number (expected a decimal number, m)",
                               (unsigned long)row, labels[c]);
                    csv_message(message, size, name, detail);
                    rc = -1;
                    goto done;
                }
                if (!isfinite(values[c])) {
                    mrc_format(detail, sizeof detail, "row %lu: %s is not finite (expected a finite number, m)",
                               (unsigned long)row, labels[c]);
                    csv_message(message, size, name, detail);
                    rc = -1;
                    goto done;
                }
            }
            if (samples > 0 && values[0] <= distances[samples - 1]) {
                char now[64], before[64];
                mrc_repr_double(now, sizeof now, values[0]);
                mrc_repr_double(before, sizeof before, distances[samples - 1]);
                mrc_format(detail, sizeof detail, "row %lu: distance %s m is not greater than the previous %s m "
                           "(distance must increase)", (unsigned long)row, now, before);
                csv_message(message, size, name, detail);
                rc = -1;
                goto done;
            }
            distances[samples] = values[0];
            heights[samples] = values[1];
            samples++;
        }
    }
    if (!have_header) {
        csv_message(message, size, name, "empty file, expected a header row 'distance,height'");
        rc = -1;
        goto done;
    }
    if (samples < 2) {
        mrc_format(detail, sizeof detail, "need at least 2 data rows, got %lu", (unsigned long)samples);
        csv_message(message, size, name, detail);
        rc = -1;
        goto done;
    }
done:
    csv_free_reader(&r);
    release(&road->allocator, scratch);
    release(&road->allocator, text);
    if (rc != 0) {
        release(&road->allocator, distances);
        release(&road->allocator, heights);
        return -1;
    }
    road->distances = distances;
    road->heights = heights;
    road->samples = samples;
    return 0;
}

/* ------------------------------------------------------------------ construction */

static int init_iso8608(MrcRoad *road, char *message, size_t size)
{
    double a = 2.0 * PI * road->cutoff;   /* filtered_noise_variance with n00 = cutoff */
    double b = 2.0 * PI * N0 * sqrt(road->gd_n0);
    road->variance = b * b / (4.0 * a);
    road->phi = exp(-2.0 * PI * road->cutoff * road->spatial_step);
    road->sigma = sqrt(road->variance * (1.0 - road->phi * road->phi));
    mrc_random_seed(&road->rng, road->seed);
    road->grid_capacity = 1 + GRID_CHUNK;
    road->grid = (double *)allocate(&road->allocator, road->grid_capacity, sizeof(double));
    if (road->grid == NULL)
        return out_of_memory(message, size, "the iso8608 grid");
    road->grid[0] = 0.0;
    road->grid_length = 1;
    return 0;
}

static int init_sines(MrcRoad *road, double n_min, double n_max, char *message, size_t size)
{
    size_t count = road->count, i;
    double ratio = n_max / n_min;
    road->edges = (double *)allocate(&road->allocator, count + 1, sizeof(double));
    road->frequencies = (double *)allocate(&road->allocator, count, sizeof(double));
    road->wavenumbers = (double *)allocate(&road->allocator, count, sizeof(double));
    road->amplitudes = (double *)allocate(&road->allocator, count, sizeof(double));
    road->phases = (double *)allocate(&road->allocator, count, sizeof(double));
    if (!road->edges || !road->frequencies || !road->wavenumbers || !road->amplitudes || !road->phases)
        return out_of_memory(message, size, "the sinusoids (sines.count)");
    for (i = 0; i <= count; i++)
        road->edges[i] = n_min * pow(ratio, (double)i / (double)count);
    road->edges[count] = n_max;
    mrc_random_seed(&road->rng, road->seed);
    {
        Fsum f;
        for (i = 0; i < count; i++) {
            double lo = road->edges[i], hi = road->edges[i + 1];
            double n = sqrt(lo * hi);
            double psd = road->gd_n0 * pow(N0 / n, 2.0);   /* iso8608_psd */
            road->frequencies[i] = n;
            road->amplitudes[i] = sqrt(2.0 * psd * (hi - lo));
            road->phases[i] = mrc_random_uniform(&road->rng, 0.0, 2.0 * PI);
            road->wavenumbers[i] = 2.0 * PI * n;
        }
        fsum_init(&f);
        for (i = 0; i < count; i++)
            fsum_add(&f, road->amplitudes[i] * road->amplitudes[i]);
        if (fsum_result(&f, &road->variance) != 0)
            road->variance = NAN;
        road->variance = 0.5 * road->variance;
    }
    return 0;
}

int mrc_road_init(MrcRoad *road, const MrcRoadParameters *p, const MrcAllocator *allocator,
                  char *message, size_t size)
{
    const char *profile = p->profile != NULL ? p->profile : "";
    int kind = -1, i;
    memset(road, 0, sizeof *road);
    road->allocator = *allocator;
    for (i = 0; i < PROFILE_COUNT; i++)
        if (strcmp(profile, PROFILE_NAMES[i]) == 0)
            kind = i;
    if (kind < 0) {
        char repr[MRC_MESSAGE_SIZE / 2];
        mrc_repr_string(repr, sizeof repr, profile);
        mrc_format(message, size, "unknown road profile %s; known: iso8608, iso8608_sines, bump, sine, csv", repr);
        return -1;
    }
    road->profile = (MrcRoadProfile)kind;
    if (check_number("speed", "m/s", p->speed, NONNEGATIVE, message, size) != 0 ||
        check_number("start_distance", "m", p->start_distance, ANY, message, size) != 0)
        return -1;
    road->speed = p->speed;
    road->start_distance = p->start_distance;
    road->seed = p->seed;
    switch (road->profile) {
    case MRC_ROAD_ISO8608:
        if (check_roughness(p->roughness_class, &road->gd_n0, message, size) != 0 ||
            check_number("iso.spatial_step", "m", p->iso_spatial_step, POSITIVE, message, size) != 0 ||
            check_number("iso.cutoff", "cycle/m", p->iso_cutoff, POSITIVE, message, size) != 0)
            return -1;
        road->spatial_step = p->iso_spatial_step;
        road->cutoff = p->iso_cutoff;
        if (init_iso8608(road, message, size) != 0) {
            mrc_road_free(road);
            return -1;
        }
        return 0;
    case MRC_ROAD_ISO8608_SINES:
        if (check_number("sines.n_min", "cycle/m", p->sines_n_min, POSITIVE, message, size) != 0 ||
            check_number("sines.n_max", "cycle/m", p->sines_n_max, POSITIVE, message, size) != 0)
            return -1;
        if (!(p->sines_n_max > p->sines_n_min)) {
            char lo[64], hi[64];
            mrc_repr_double(lo, sizeof lo, p->sines_n_min);
            mrc_repr_double(hi, sizeof hi, p->sines_n_max);
            mrc_format(message, size, "road parameter 'sines.n_max' (%s cycle/m) must exceed "
                       "'sines.n_min' (%s cycle/m)", hi, lo);
            return -1;
        }
        if (check_roughness(p->roughness_class, &road->gd_n0, message, size) != 0)
            return -1;
        if (p->sines_count < 1) {
            mrc_format(message, size, "road parameter 'sines.count' must be >= 1, got %lld",
                       (long long)p->sines_count);
            return -1;
        }
        if (p->sines_count > ROAD_MAX_POINTS) {   /* road.py PARAMETER_LIMITS; model.c checks the bound */
            mrc_format(message, size, "road parameter 'sines.count' = %lld is more than ROAD_MAX_POINTS = %ld",
                       (long long)p->sines_count, (long)ROAD_MAX_POINTS);
            return -1;
        }
        if ((uint64_t)p->sines_count > (uint64_t)((size_t)-1 / (4 * sizeof(double)))) {
            mrc_format(message, size, "road: out of memory for the sinusoids (sines.count)");
            return -1;
        }
        road->count = (size_t)p->sines_count;
        if (init_sines(road, p->sines_n_min, p->sines_n_max, message, size) != 0) {
            mrc_road_free(road);
            return -1;
        }
        return 0;
    case MRC_ROAD_BUMP:
        if (check_number("bump.height", "m", p->bump_height, ANY, message, size) != 0 ||
            check_number("bump.length", "m", p->bump_length, POSITIVE, message, size) != 0 ||
            check_number("bump.position", "m", p->bump_position, ANY, message, size) != 0)
            return -1;
        road->bump_height = p->bump_height;
        road->bump_length = p->bump_length;
        road->bump_position = p->bump_position;
        return 0;
    case MRC_ROAD_SINE:
        if (check_number("sine.amplitude", "m", p->sine_amplitude, ANY, message, size) != 0 ||
            check_number("sine.wavelength", "m", p->sine_wavelength, POSITIVE, message, size) != 0)
            return -1;
        road->sine_amplitude = p->sine_amplitude;
        road->sine_wavelength = p->sine_wavelength;
        road->sine_k = 2.0 * PI / p->sine_wavelength;
        return 0;
    case MRC_ROAD_CSV:
    default: {
        const char *path = p->csv_file != NULL ? p->csv_file : "";
        const unsigned char *b = (const unsigned char *)path;
        size_t n = strlen(path);
        strip(&b, &n);
        if (n == 0) {
            char repr[MRC_MESSAGE_SIZE / 2];
            mrc_repr_string(repr, sizeof repr, path);
            mrc_format(message, size, "road parameter 'csv.file' must name a CSV file, got %s", repr);
            return -1;
        }
        return csv_load(road, path, message, size);
    }
    }
}

void mrc_road_free(MrcRoad *road)
{
    const MrcAllocator *a = &road->allocator;
    if (a->release == NULL)
        return;
    release(a, road->grid);
    release(a, road->edges);
    release(a, road->frequencies);
    release(a, road->wavenumbers);
    release(a, road->amplitudes);
    release(a, road->phases);
    release(a, road->distances);
    release(a, road->heights);
    road->grid = road->edges = road->frequencies = road->wavenumbers = NULL;
    road->amplitudes = road->phases = road->distances = road->heights = NULL;
    road->grid_length = road->grid_capacity = road->count = road->samples = 0;
}

/* ------------------------------------------------------------------ evaluation */

static int check_s(double s, char *message, size_t size)
{
    if (!isfinite(s)) {
        char repr[64];
        mrc_repr_double(repr, sizeof repr, s);
        mrc_format(message, size, "road distance s must be a finite number (m), got %s", repr);
        return -1;
    }
    return 0;
}

/* road.py CsvRoad._segment: bisect.bisect_right(distances, s) - 1, then a node within NODE_SNAP of s */
static long csv_segment(const MrcRoad *road, double s)
{
    size_t lo = 0, hi = road->samples;
    while (lo < hi) {
        size_t mid = lo + (hi - lo) / 2;
        if (s < road->distances[mid])
            hi = mid;
        else
            lo = mid + 1;
    }
    if (lo < road->samples && road->distances[lo] - s <= NODE_SNAP * fabs(road->distances[lo]))
        lo++;
    return (long)lo - 1;
}

static int sines_sum(const MrcRoad *road, double s, int derivative, double *out, char *message, size_t size)
{
    Fsum f;   /* 17 kB of stack, uninitialised but for the counters: cheaper than any allocation */
    size_t i;
    fsum_init(&f);
    if (derivative)
        for (i = 0; i < road->count; i++)
            fsum_add(&f, road->amplitudes[i] * road->wavenumbers[i] *
                             cos(road->wavenumbers[i] * s + road->phases[i]));
    else
        for (i = 0; i < road->count; i++)
            fsum_add(&f, road->amplitudes[i] * sin(road->wavenumbers[i] * s + road->phases[i]));
    if (fsum_result(&f, out) != 0)
        return fail(message, size, f.overflow ? "intermediate overflow in fsum" : "-inf + inf in fsum");
    return 0;
}

int mrc_road_height(MrcRoad *road, double s, double *height, char *message, size_t size)
{
    if (check_s(s, message, size) != 0)
        return -1;
    switch (road->profile) {
    case MRC_ROAD_ISO8608: {
        size_t j;
        double frac, h0;
        if (s <= 0.0) {
            *height = 0.0;
            return 0;
        }
        if (grid_segment(road, s, &j, &frac, message, size) != 0)
            return -1;
        h0 = road->grid[j];
        *height = h0 + frac * (road->grid[j + 1] - h0);
        return 0;
    }
    case MRC_ROAD_ISO8608_SINES:
        return sines_sum(road, s, 0, height, message, size);
    case MRC_ROAD_BUMP: {
        double x = s - road->bump_position;
        if (x < 0.0 || x > road->bump_length)
            *height = 0.0;
        else
            *height = 0.5 * road->bump_height * (1.0 - cos(2.0 * PI * x / road->bump_length));
        return 0;
    }
    case MRC_ROAD_SINE:
        *height = road->sine_amplitude * sin(road->sine_k * s);
        return 0;
    case MRC_ROAD_CSV:
    default: {
        long i = csv_segment(road, s);
        const double *d = road->distances, *h = road->heights;
        if (i < 0)
            *height = h[0];
        else if ((size_t)i >= road->samples - 1)
            *height = h[road->samples - 1];
        else
            *height = h[i] + (s - d[i]) * (h[i + 1] - h[i]) / (d[i + 1] - d[i]);
        return 0;
    }
    }
}

int mrc_road_slope(MrcRoad *road, double s, double *slope, char *message, size_t size)
{
    if (check_s(s, message, size) != 0)
        return -1;
    switch (road->profile) {
    case MRC_ROAD_ISO8608: {
        size_t j;
        double frac;
        if (s < 0.0) {
            *slope = 0.0;
            return 0;
        }
        if (grid_segment(road, s, &j, &frac, message, size) != 0)
            return -1;
        *slope = (road->grid[j + 1] - road->grid[j]) / road->spatial_step;
        return 0;
    }
    case MRC_ROAD_ISO8608_SINES:
        return sines_sum(road, s, 1, slope, message, size);
    case MRC_ROAD_BUMP: {
        double x = s - road->bump_position, w;
        if (x < 0.0 || x > road->bump_length) {
            *slope = 0.0;
            return 0;
        }
        w = 2.0 * PI / road->bump_length;
        *slope = 0.5 * road->bump_height * w * sin(w * x);
        return 0;
    }
    case MRC_ROAD_SINE:
        *slope = road->sine_amplitude * road->sine_k * cos(road->sine_k * s);
        return 0;
    case MRC_ROAD_CSV:
    default: {
        long i = csv_segment(road, s);
        const double *d = road->distances, *h = road->heights;
        if (i < 0 || (size_t)i >= road->samples - 1)
            *slope = 0.0;
        else
            *slope = (h[i + 1] - h[i]) / (d[i + 1] - d[i]);
        return 0;
    }
    }
}

double mrc_road_distance(const MrcRoad *road, double t)
{
    return road->start_distance + road->speed * t;
}

int mrc_road_next_corner(const MrcRoad *road, double s, double *corner)
{
    if (!isfinite(s))
        return 0;
    switch (road->profile) {
    case MRC_ROAD_ISO8608: {
        double ds = road->spatial_step, c;
        if (s < 0.0) {
            *corner = 0.0;   /* flat before the first node */
            return 1;
        }
        c = (floor(s / ds) + 1.0) * ds;
        if (c <= s)
            c += ds;
        *corner = c;
        return isfinite(c);
    }
    case MRC_ROAD_BUMP: {
        double start = road->bump_position, end = road->bump_position + road->bump_length;
        if (start > s) {
            *corner = start;
            return 1;
        }
        if (end > s) {
            *corner = end;
            return 1;
        }
        return 0;
    }
    case MRC_ROAD_CSV: {
        size_t lo = 0, hi = road->samples;   /* the first distance > s */
        while (lo < hi) {
            size_t mid = lo + (hi - lo) / 2;
            if (road->distances[mid] > s)
                hi = mid;
            else
                lo = mid + 1;
        }
        if (lo >= road->samples)
            return 0;
        *corner = road->distances[lo];
        return 1;
    }
    default:
        return 0;   /* smooth */
    }
}

int mrc_road_height_at(MrcRoad *road, double t, double *height, char *message, size_t size)
{
    return mrc_road_height(road, mrc_road_distance(road, t), height, message, size);
}

int mrc_road_velocity_at(MrcRoad *road, double t, double *velocity, char *message, size_t size)
{
    double slope;
    if (mrc_road_slope(road, mrc_road_distance(road, t), &slope, message, size) != 0)
        return -1;
    *velocity = slope * road->speed;
    return 0;
}

/* ------------------------------------------------------------------ state */

/* The arrays a road owns, with their lengths: one table for copy, serialize, deserialize. */
typedef struct {
    double **pointer;
    size_t length;
} OwnedArray;

static size_t owned_arrays(MrcRoad *road, OwnedArray *arrays)
{
    size_t n = 0;
    arrays[n].pointer = &road->grid;
    arrays[n++].length = road->grid_length;
    arrays[n].pointer = &road->edges;
    arrays[n++].length = road->count ? road->count + 1 : 0;
    arrays[n].pointer = &road->frequencies;
    arrays[n++].length = road->count;
    arrays[n].pointer = &road->wavenumbers;
    arrays[n++].length = road->count;
    arrays[n].pointer = &road->amplitudes;
    arrays[n++].length = road->count;
    arrays[n].pointer = &road->phases;
    arrays[n++].length = road->count;
    arrays[n].pointer = &road->distances;
    arrays[n++].length = road->samples;
    arrays[n].pointer = &road->heights;
    arrays[n++].length = road->samples;
    return n;
}

#define OWNED_ARRAYS 8
static const char ROAD_STATE_MAGIC[8] = {'m', 'r', 'c', 'R', 'o', 'a', 'd', '1'};

/* dst takes src's scalars and fresh copies of src's arrays (lengths from src). */
static int copy_arrays(MrcRoad *dst, MrcRoad *src_view, char *message, size_t size)
{
    OwnedArray from[OWNED_ARRAYS], to[OWNED_ARRAYS];
    size_t n = owned_arrays(src_view, from), i;
    owned_arrays(dst, to);
    for (i = 0; i < n; i++)
        *to[i].pointer = NULL;
    for (i = 0; i < n; i++) {
        if (from[i].length == 0 || *from[i].pointer == NULL)
            continue;
        *to[i].pointer = (double *)allocate(&dst->allocator, from[i].length, sizeof(double));
        if (*to[i].pointer == NULL) {
            mrc_road_free(dst);
            return out_of_memory(message, size, "a copy of the road state");
        }
        memcpy(*to[i].pointer, *from[i].pointer, from[i].length * sizeof(double));
    }
    dst->grid_capacity = dst->grid_length;
    return 0;
}

int mrc_road_copy(MrcRoad *dst, const MrcRoad *src, char *message, size_t size)
{
    MrcRoad view;
    memcpy(&view, src, sizeof view);   /* memcpy, not assignment: padding bytes stay as they were (zero) */
    memcpy(dst, src, sizeof *dst);
    return copy_arrays(dst, &view, message, size);
}

size_t mrc_road_serialized_size(const MrcRoad *road)
{
    OwnedArray arrays[OWNED_ARRAYS];
    MrcRoad view = *road;
    size_t n = owned_arrays(&view, arrays), i, total = sizeof ROAD_STATE_MAGIC + sizeof(uint64_t) + sizeof(MrcRoad);
    for (i = 0; i < n; i++)
        total += arrays[i].length * sizeof(double);
    return total;
}

int mrc_road_serialize(const MrcRoad *road, unsigned char *buffer, size_t size)
{
    OwnedArray arrays[OWNED_ARRAYS];
    MrcRoad view = *road;
    size_t n = owned_arrays(&view, arrays), i, at = 0;
    uint64_t struct_size = sizeof(MrcRoad);
    if (size < mrc_road_serialized_size(road))
        return -1;
    memcpy(buffer + at, ROAD_STATE_MAGIC, sizeof ROAD_STATE_MAGIC);
    at += sizeof ROAD_STATE_MAGIC;
    memcpy(buffer + at, &struct_size, sizeof struct_size);
    at += sizeof struct_size;
    {
        /* no addresses in a state blob: the arrays follow, the allocator is the loader's */
        MrcRoad scalars;
        memcpy(&scalars, road, sizeof scalars);
        OwnedArray own[OWNED_ARRAYS];
        size_t k, m = owned_arrays(&scalars, own);
        for (k = 0; k < m; k++)
            *own[k].pointer = NULL;
        memset(&scalars.allocator, 0, sizeof scalars.allocator);
        scalars.grid_capacity = 0;   /* a property of this process's memory, not of the state */
        memcpy(buffer + at, &scalars, sizeof(MrcRoad));
        at += sizeof(MrcRoad);
    }
    for (i = 0; i < n; i++) {
        if (arrays[i].length == 0)
            continue;
        memcpy(buffer + at, *arrays[i].pointer, arrays[i].length * sizeof(double));
        at += arrays[i].length * sizeof(double);
    }
    return 0;
}

int mrc_road_deserialize(MrcRoad *road, const unsigned char *buffer, size_t size,
                         const MrcAllocator *allocator, char *message, size_t message_size)
{
    MrcRoad view;
    OwnedArray arrays[OWNED_ARRAYS];
    size_t n, i, at = sizeof ROAD_STATE_MAGIC + sizeof(uint64_t) + sizeof(MrcRoad), need = at;
    uint64_t struct_size;
    memset(road, 0, sizeof *road);
    road->allocator = *allocator;
    if (size < at || memcmp(buffer, ROAD_STATE_MAGIC, sizeof ROAD_STATE_MAGIC) != 0)
        return fail(message, message_size, "road state: not a serialized Road state of this build");
    memcpy(&struct_size, buffer + sizeof ROAD_STATE_MAGIC, sizeof struct_size);
    if (struct_size != sizeof(MrcRoad))
        return fail(message, message_size, "road state: serialized by a different build (layout differs)");
    memcpy(&view, buffer + sizeof ROAD_STATE_MAGIC + sizeof struct_size, sizeof view);
    if ((int)view.profile < 0 || (int)view.profile >= PROFILE_COUNT ||
        view.grid_length > (size_t)ROAD_MAX_POINTS ||
        (view.profile == MRC_ROAD_ISO8608) != (view.grid_length >= 1) ||
        (view.profile == MRC_ROAD_ISO8608_SINES) != (view.count >= 1) ||
        (view.profile == MRC_ROAD_CSV) != (view.samples >= 2) ||
        view.count > (size_t)-1 / (8 * sizeof(double)) || view.samples > (size_t)-1 / (8 * sizeof(double)) ||
        view.rng.index < 0 || view.rng.index > MRC_MT_N || (view.rng.has_gauss_next != 0 && view.rng.has_gauss_next != 1) ||
        (view.profile == MRC_ROAD_ISO8608 && !(view.spatial_step > 0.0 && isfinite(view.spatial_step))))
        return fail(message, message_size, "road state: inconsistent serialized state");
    n = owned_arrays(&view, arrays);
    for (i = 0; i < n; i++)
        need += arrays[i].length * sizeof(double);
    if (need != size)
        return fail(message, message_size, "road state: serialized size does not match its contents");
    memcpy(road, &view, sizeof *road);
    road->allocator = *allocator;
    {
        OwnedArray to[OWNED_ARRAYS];
        owned_arrays(road, to);
        for (i = 0; i < n; i++)
            *to[i].pointer = NULL;
        for (i = 0; i < n; i++) {
            if (arrays[i].length == 0)
                continue;
            *to[i].pointer = (double *)allocate(allocator, arrays[i].length, sizeof(double));
            if (*to[i].pointer == NULL) {
                mrc_road_free(road);
                return out_of_memory(message, message_size, "the restored road state");
            }
            memcpy(*to[i].pointer, buffer + at, arrays[i].length * sizeof(double));
            at += arrays[i].length * sizeof(double);
        }
    }
    road->grid_capacity = road->grid_length;
    return 0;
}
