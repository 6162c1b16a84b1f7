/* state.c: the FMU state's format and checks (state.h). */
#define MC_DEFINE_VARIABLE_TABLE
#include "state.h"

#include <math.h>
#include <string.h>

static const char MAGIC[8] = {'M', 'R', 'C', 'O', 'S', 'I', 'M', 'S'};
static const char TAG[8] = {'M', 'R', 'C', 'O', 'S', 'I', 'M', 'F'};

#define ID_BYTES 32
#define GUID_BYTES 40
#define AT_IDENTIFIER 16
#define AT_GUID (AT_IDENTIFIER + ID_BYTES)
#define AT_TOTAL (AT_GUID + GUID_BYTES)
#define AT_CHECKSUM (AT_TOTAL + 8)

typedef char header_size_matches[(AT_CHECKSUM + 8 == MC_STATE_HEADER) ? 1 : -1];

static uint64_t fnv1a(uint64_t h, const unsigned char *p, size_t n) {
    for (size_t i = 0; i < n; i++) {
        h ^= p[i];
        h *= 1099511628211ull;
    }
    return h;
}

static uint64_t checksum(const unsigned char *bytes, size_t size) {
    uint64_t h = fnv1a(14695981039346656037ull, bytes, AT_CHECKSUM);
    return fnv1a(h, bytes + MC_STATE_HEADER, size - MC_STATE_HEADER);
}

/* ------------------------------------------------------------------ writing */

static size_t body_size(const mc_instance *inst, const mc_state_layer *layer) {
    size_t n = 4 + 3 * 4 + 2 * 8 + 8 + (layer->set_up ? model_state_size(inst) : 0);
    for (int vr = 0; vr < MODEL_N_VARIABLES; vr++) {
        mc_type type = MODEL_VARIABLES[vr].type;
        n += type == MC_REAL ? 8 : type == MC_STRING ? 4 + strlen(mc_string(inst, vr)) : 4;
    }
    return n;
}

static unsigned char *put(unsigned char *p, const void *data, size_t n) {
    if (n) memcpy(p, data, n);
    return p + n;
}

static void encode(const mc_instance *inst, const mc_state_layer *layer, unsigned char *bytes, size_t size) {
    uint32_t version = MC_STATE_VERSION, header = MC_STATE_HEADER, n_vars = MODEL_N_VARIABLES;
    uint64_t total = size, model_size = layer->set_up ? model_state_size(inst) : 0;
    char id[ID_BYTES] = {0}, guid[GUID_BYTES] = {0};
    strncpy(id, MODEL_NAME, sizeof id - 1);
    strncpy(guid, MODEL_GUID, sizeof guid - 1);
    unsigned char *p = put(bytes, MAGIC, 8);
    p = put(p, &version, 4);
    p = put(p, &header, 4);
    p = put(p, id, sizeof id);
    p = put(p, guid, sizeof guid);
    p = put(p, &total, 8);
    p += 8;   /* checksum: last */
    p = put(p, &n_vars, 4);
    int32_t flags[3] = {layer->state, layer->set_up, layer->outputs_stale};
    p = put(p, flags, sizeof flags);
    p = put(p, &layer->time, 8);
    p = put(p, &layer->last_successful_time, 8);
    for (int vr = 0; vr < MODEL_N_VARIABLES; vr++) {
        const mc_value *v = &inst->values[vr];
        switch (MODEL_VARIABLES[vr].type) {
        case MC_REAL: p = put(p, &v->real, 8); break;
        case MC_STRING: {
            const char *text = mc_string(inst, vr);
            uint32_t n = (uint32_t)strlen(text);
            p = put(p, &n, 4);
            p = put(p, text, n);
            break;
        }
        default: p = put(p, &v->integer, 4); break;
        }
    }
    p = put(p, &model_size, 8);
    if (model_size) model_state_save(inst, p);
    uint64_t sum = checksum(bytes, size);
    memcpy(bytes + AT_CHECKSUM, &sum, 8);
}

int mc_state_get(mc_instance *inst, const mc_state_layer *layer, mc_state **state) {
    if (*state && !mc_state_of(inst, *state, NULL)) return MC_ERROR;
    size_t size = MC_STATE_HEADER + body_size(inst, layer);
    unsigned char *bytes = mc_alloc(inst, size, 1);
    if (!bytes) return mc_fail(inst, "out of memory (a state of %zu bytes)", size);
    encode(inst, layer, bytes, size);
    mc_state *s = *state;
    if (!s) {
        s = mc_alloc(inst, 1, sizeof *s);
        if (!s) {
            mc_free(inst, bytes);
            return mc_fail(inst, "out of memory");
        }
        memcpy(s->tag, TAG, sizeof TAG);
        s->self = s;
    } else {
        mc_free(inst, s->bytes);
    }
    s->bytes = bytes;
    s->size = size;
    *state = s;
    return MC_OK;
}

int mc_state_free(mc_instance *inst, mc_state **state) {
    if (!*state) return MC_OK;
    if (!mc_state_of(inst, *state, NULL)) return MC_ERROR;
    mc_state *s = *state;
    mc_free(inst, s->bytes);
    memset(s, 0, sizeof *s);   /* a stale pointer to it is then refused by its tag */
    mc_free(inst, s);
    *state = NULL;
    return MC_OK;
}

size_t mc_state_serialized_size(const mc_state *state) {
    return state->size;
}

int mc_state_serialize(mc_instance *inst, const mc_state *state, void *buffer, size_t size) {
    if (size < state->size)
        return mc_fail(inst, "the buffer has %zu bytes, the state needs %zu (fmi2SerializedFMUstateSize)", size,
                       state->size);
    memcpy(buffer, state->bytes, state->size);
    return MC_OK;
}

/* ------------------------------------------------------------------ reading */

typedef struct {
    const unsigned char *p;
    size_t left;
} Reader;

static int take(Reader *r, void *out, size_t n) {
    if (r->left < n) return 0;
    if (out && n) memcpy(out, r->p, n);
    r->p += n;
    r->left -= n;
    return 1;
}

/* A fixed-size text field as printable text for a message (or "?"). */
static const char *field_text(const unsigned char *field, size_t n, char *out) {
    size_t k = 0;
    for (; k < n && field[k]; k++)
        if (field[k] < 0x20 || field[k] > 0x7e) return "?";
    if (k == n) return "?";
    memcpy(out, field, k + 1);
    return out;
}

static int check_header(mc_instance *inst, const unsigned char *bytes, size_t size) {
    char text[GUID_BYTES];
    uint32_t version, header;
    uint64_t total, sum;
    if (size < 8 || memcmp(bytes, MAGIC, 8) != 0)
        return mc_fail(inst, "not an FMU state of an mrcosim FMU (no MRCOSIMS header)");
    if (size < MC_STATE_HEADER)
        return mc_fail(inst, "the state is truncated: %zu bytes, its header alone has %u", size, MC_STATE_HEADER);
    memcpy(&version, bytes + 8, 4);
    memcpy(&header, bytes + 12, 4);
    if (version != MC_STATE_VERSION || header != MC_STATE_HEADER)
        return mc_fail(inst, "state format version %u, this FMU reads version %u", (unsigned)version,
                       MC_STATE_VERSION);
    const unsigned char *id = bytes + AT_IDENTIFIER, *guid = bytes + AT_GUID;
    char expected[ID_BYTES] = {0};
    strncpy(expected, MODEL_NAME, sizeof expected - 1);
    if (memcmp(id, expected, ID_BYTES) != 0)
        return mc_fail(inst, "the state is of FMU '%s', not of %s", field_text(id, ID_BYTES, text), MODEL_NAME);
    char expected_guid[GUID_BYTES] = {0};
    strncpy(expected_guid, MODEL_GUID, sizeof expected_guid - 1);
    if (memcmp(guid, expected_guid, GUID_BYTES) != 0)
        return mc_fail(inst, "the state is of GUID %s, not this FMU's %s: another build of %s",
                       field_text(guid, GUID_BYTES, text), MODEL_GUID, MODEL_NAME);
    memcpy(&total, bytes + AT_TOTAL, 8);
    if (total != size)
        return mc_fail(inst, "the state says %llu bytes, got %zu (truncated or padded)", (unsigned long long)total,
                       size);
    memcpy(&sum, bytes + AT_CHECKSUM, 8);
    if (sum != checksum(bytes, size)) return mc_fail(inst, "the state is damaged (checksum mismatch)");
    return MC_OK;
}

static int rule_allows(const mc_state_rules *rules, int32_t code, int32_t set_up) {
    for (size_t k = 0; k < rules->n_rules; k++)
        if (rules->rules[k].code == code) return rules->rules[k].set_up < 0 || rules->rules[k].set_up == set_up;
    return 0;
}

static void free_values(mc_instance *inst, mc_value values[]) {
    for (int vr = 0; vr < MODEL_N_VARIABLES; vr++) {
        mc_free(inst, values[vr].string);
        values[vr].string = NULL;
    }
}

/* The body of a state whose header was checked: into layer/values/model (values NULL: check only). */
static int read_body(mc_instance *inst, const unsigned char *bytes, size_t size, const mc_state_rules *rules,
                     mc_state_layer *layer, mc_value values[], const unsigned char **model, size_t *model_size) {
    Reader r = {bytes + MC_STATE_HEADER, size - MC_STATE_HEADER};
    uint32_t n_vars;
    int32_t flags[3];
    if (!take(&r, &n_vars, 4) || !take(&r, flags, sizeof flags) || !take(&r, &layer->time, 8) ||
        !take(&r, &layer->last_successful_time, 8))
        return mc_fail(inst, "the state is malformed: truncated before its values");
    if (n_vars != MODEL_N_VARIABLES)
        return mc_fail(inst, "the state has %u variables, %s has %d", (unsigned)n_vars, MODEL_NAME, MODEL_N_VARIABLES);
    layer->state = flags[0];
    layer->set_up = flags[1];
    layer->outputs_stale = flags[2];
    if ((flags[1] != 0 && flags[1] != 1) || (flags[2] != 0 && flags[2] != 1))
        return mc_fail(inst, "the state is malformed: set_up %d, outputs_stale %d (0 or 1)", (int)flags[1],
                       (int)flags[2]);
    if (rules && !rule_allows(rules, flags[0], flags[1]))
        return mc_fail(inst, "the state is malformed: state code %d with the model %s is not a state this FMU "
                       "can be in", (int)flags[0], flags[1] ? "set up" : "not set up");
    if (!isfinite(layer->time) || !isfinite(layer->last_successful_time))
        return mc_fail(inst, "the state is malformed: its time is not finite");
    for (int vr = 0; vr < MODEL_N_VARIABLES; vr++) {
        const mc_variable *var = &MODEL_VARIABLES[vr];
        mc_value v = {0.0, 0, NULL};
        int ok = 1;
        if (var->type == MC_REAL) {
            ok = take(&r, &v.real, 8);
        } else if (var->type == MC_STRING) {
            uint32_t n;
            ok = take(&r, &n, 4) && n <= r.left && !memchr(r.p, '\0', n);
            if (ok) {
                v.string = mc_alloc(inst, (size_t)n + 1, 1);
                if (!v.string) {
                    if (values) free_values(inst, values);
                    return mc_fail(inst, "out of memory");
                }
                take(&r, v.string, n);
                v.string[n] = '\0';
                if (rules && rules->valid_string && !rules->valid_string(v.string)) {
                    mc_free(inst, v.string);
                    if (values) free_values(inst, values);
                    return mc_fail(inst, "the state is malformed: the value of '%s' is not valid UTF-8", var->name);
                }
            }
        } else {
            ok = take(&r, &v.integer, 4) && (var->type != MC_BOOLEAN || v.integer == 0 || v.integer == 1);
        }
        if (!ok) {
            if (values) free_values(inst, values);
            return mc_fail(inst, "the state is malformed at the value of '%s'", var->name);
        }
        if (values) values[vr] = v;
        else mc_free(inst, v.string);
    }
    uint64_t n_model;
    if (!take(&r, &n_model, 8) || n_model != r.left || (!flags[1] && n_model != 0)) {
        if (values) free_values(inst, values);
        return mc_fail(inst, "the state is malformed: the model's part does not fill the rest of it");
    }
    *model = r.p;
    *model_size = (size_t)n_model;
    return MC_OK;
}

static int check_bytes(mc_instance *inst, const unsigned char *bytes, size_t size, const mc_state_rules *rules) {
    mc_state_layer layer;
    const unsigned char *model;
    size_t model_size;
    if (check_header(inst, bytes, size) != MC_OK) return MC_ERROR;
    return read_body(inst, bytes, size, rules, &layer, NULL, &model, &model_size);
}

const mc_state *mc_state_of(mc_instance *inst, const void *pointer, const mc_state_rules *rules) {
    const mc_state *s = pointer;
    if (memcmp(s->tag, TAG, sizeof TAG) != 0 || s->self != s) {
        mc_fail(inst, "not an FMU state of an mrcosim FMU, or one already freed");
        return NULL;
    }
    if (!s->bytes) {
        mc_fail(inst, "the state holds no bytes");
        return NULL;
    }
    /* the header names the FMU type; the rest is read only for a state this FMU type wrote */
    if (rules ? check_bytes(inst, s->bytes, s->size, rules) != MC_OK : check_header(inst, s->bytes, s->size) != MC_OK)
        return NULL;
    return s;
}

int mc_state_deserialize(mc_instance *inst, const void *bytes, size_t size, const mc_state_rules *rules,
                         mc_state **state) {
    if (*state && !mc_state_of(inst, *state, NULL)) return MC_ERROR;
    if (check_bytes(inst, bytes, size, rules) != MC_OK) return MC_ERROR;
    unsigned char *copy = mc_alloc(inst, size, 1);
    mc_state *s = mc_alloc(inst, 1, sizeof *s);
    if (!copy || !s) {
        mc_free(inst, copy);
        mc_free(inst, s);
        return mc_fail(inst, "out of memory (a state of %zu bytes)", size);
    }
    memcpy(copy, bytes, size);
    memcpy(s->tag, TAG, sizeof TAG);
    s->self = s;
    s->bytes = copy;
    s->size = size;
    if (mc_state_free(inst, state) != MC_OK) return MC_ERROR;   /* checked above: cannot fail */
    *state = s;
    return MC_OK;
}

int mc_state_decode(mc_instance *inst, const mc_state *state, mc_state_layer *layer, mc_value values[],
                    const unsigned char **model_bytes, size_t *model_size) {
    for (int vr = 0; vr < MODEL_N_VARIABLES; vr++) values[vr].string = NULL;
    return read_body(inst, state->bytes, state->size, NULL, layer, values, model_bytes, model_size);
}
