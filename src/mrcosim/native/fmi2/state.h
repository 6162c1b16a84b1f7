/* state.h: the FMU state of every native mrcosim FMU, in memory and serialized, with its checks.
 *
 * One format and one set of checks for every FMI layer (fmi2_cs.c; an FMI 3.0 layer calls the same
 * functions with its own state-machine codes in mc_state_rules): a state is refused unless this FMU
 * type wrote it and it is consistent, because a host may hand over anything (another FMU's state, a
 * file from elsewhere, a damaged copy) and restoring it must neither crash the FMU nor let it report
 * values it could never have computed.
 *
 * A state is a byte string, the same in memory and serialized (serialization copies it):
 *
 *   header (MC_STATE_HEADER bytes, this platform's byte order)
 *     "MRCOSIMS"; uint32 format version (MC_STATE_VERSION); uint32 header size;
 *     model identifier (MODEL_NAME, 32 bytes, zero padded); GUID (MODEL_GUID, 40 bytes, zero padded);
 *     uint64 total size; uint64 checksum (FNV-1a 64 of every byte but the checksum's own 8)
 *   body
 *     uint32 number of variables; int32 layer state code, set_up (0/1), outputs_stale (0/1);
 *     double time, last successful time; per variable in value-reference order a double (Real),
 *     an int32 (Integer; Boolean 0/1) or a uint32 length and that many bytes (String, no NUL);
 *     uint64 model state size and the model's bytes (model_state_save; none unless set_up).
 *
 * In memory (fmi2FMUstate) it is an mc_state: a tag, a pointer to itself and the bytes. The tag and
 * self pointer are checked before anything else is read, then the bytes as on deserialization, so
 * another mrcosim FMU's state (same struct) is refused by its identifier, not read past its end.
 * The checksum catches damage, not forgery: a crafted state with a correct checksum is caught by the
 * consistency checks (sizes, flags against the rules, finite times, Booleans, string contents), by
 * model_setup (parameters) and model_state_load (the model's bytes).
 */
#ifndef MRCOSIM_STATE_H
#define MRCOSIM_STATE_H

#include <stddef.h>
#include <stdint.h>

#include "model.h"

#define MC_STATE_VERSION 2u
#define MC_STATE_HEADER 104u

/* What the layer keeps beside the model's values. */
typedef struct {
    int32_t state;          /* the layer's state-machine code */
    int32_t set_up;         /* model_setup succeeded: the model's bytes are part of the state */
    int32_t outputs_stale;  /* an input was set since the outputs were computed */
    double time, last_successful_time;
} mc_state_layer;

/* A state-machine code a state may carry, and whether the model must be set up in it. */
typedef struct {
    int32_t code;
    int set_up;             /* 1 required, 0 forbidden, -1 either */
} mc_state_rule;

typedef struct {
    const mc_state_rule *rules;
    size_t n_rules;
    int (*valid_string)(const char *text);   /* what the layer's setters accept (UTF-8), or NULL */
} mc_state_rules;

typedef struct mc_state {
    char tag[8];                    /* "MRCOSIMF" while alive */
    const struct mc_state *self;
    size_t size;
    unsigned char *bytes;
} mc_state;

/* Every function that can fail returns MC_OK or MC_ERROR with the reason in inst->message. */

/* The instance and layer into *state: a new state if *state is NULL, else that one (checked first). */
int mc_state_get(mc_instance *inst, const mc_state_layer *layer, mc_state **state);

/* pointer as one of this FMU type's in-memory states, or NULL (reason in inst->message). */
const mc_state *mc_state_of(mc_instance *inst, const void *pointer, const mc_state_rules *rules);

/* Release a state (checked first: a foreign pointer is refused, not freed). NULL is fine. */
int mc_state_free(mc_instance *inst, mc_state **state);

size_t mc_state_serialized_size(const mc_state *state);
int mc_state_serialize(mc_instance *inst, const mc_state *state, void *buffer, size_t size);

/* A new in-memory state from serialized bytes (checked) into *state (a previous one there is freed). */
int mc_state_deserialize(mc_instance *inst, const void *bytes, size_t size, const mc_state_rules *rules,
                         mc_state **state);

/* The content of a checked state: layer fields, values (strings: new copies from mc_alloc, the
 * caller owns them), and the model's bytes (pointing into the state). */
int mc_state_decode(mc_instance *inst, const mc_state *state, mc_state_layer *layer, mc_value values[],
                    const unsigned char **model_bytes, size_t *model_size);

#endif
