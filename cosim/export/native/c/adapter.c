/*
 * adapter.c - the FMI-version-free half of the native FMUs' FMI adapters (see adapter.h):
 * logging, start values, value checks by value reference, FMU state copies and their
 * serialised form. Moved out of fmi2_cs.c unchanged so that fmi3_cs.c shares it; the FMI calls,
 * their types and the state machines stay in the two wrappers.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "adapter.h"

/* The FMU state copies of the two versions never mix: another magic per version. */
#if FMI_VERSION == 2
#define SNAPSHOT_MAGIC 0x4e464d55u /* "NFMU" */
#else
#define SNAPSHOT_MAGIC 0x4e464d33u /* "NFM3" */
#endif

/* ------------------------------------------------------------------------------------------ */
/* Logging                                                                                     */
/* ------------------------------------------------------------------------------------------ */

/* Remember an error message as the reason of the refusal being prepared (see `collect`). */
static void note_reason(Instance *inst, const char *text) {
    size_t prefix = strlen(MODEL_IDENTIFIER_STRING);
    if (!inst->collecting) return;
    if (strncmp(text, MODEL_IDENTIFIER_STRING, prefix) == 0 && strncmp(text + prefix, ": ", 2) == 0)
        text += prefix + 2;
    snprintf(inst->reason, sizeof inst->reason, "%s", text);
    inst->reasons++;
}

void collect(Instance *inst) {
    inst->collecting = 1;
    inst->reasons = 0;
    inst->reason[0] = '\0';
}

static void vlog_message(Instance *inst, int status, const char *format, va_list args) {
    char text[MESSAGE_SIZE];
    const char *category = "logAll";
    if (status == STATUS_OK && !inst->logging_on) return;
    vsnprintf(text, sizeof text, format, args);
    if (status >= STATUS_DISCARD) note_reason(inst, text);
    if (status == STATUS_WARNING) category = "logStatusWarning";
    else if (status == STATUS_DISCARD) category = "logStatusDiscard";
    else if (status == STATUS_ERROR) category = "logStatusError";
    else if (status == STATUS_FATAL) category = "logStatusFatal";
    adapter_emit(inst, status, category, text);
}

void log_message(Instance *inst, int status, const char *format, ...) {
    va_list args;
    if (!inst) return;
    va_start(args, format);
    vlog_message(inst, status, format, args);
    va_end(args);
}

void model_log(const ModelContext *ctx, int is_error, const char *format, ...) {
    va_list args;
    va_start(args, format);
    vlog_message((Instance *)ctx->host, is_error ? STATUS_ERROR : STATUS_OK, format, args);
    va_end(args);
}

void model_warn(const ModelContext *ctx, const char *format, ...) {
    va_list args;
    va_start(args, format);
    vlog_message((Instance *)ctx->host, STATUS_WARNING, format, args);
    va_end(args);
}

int allowed(Instance *inst, const char *function, int mask) {
    if (!inst) return 0;
    if (inst->state & mask) return 1;
    log_message(inst, STATUS_ERROR, "%s: %s must not be called in state '%s'",
                MODEL_IDENTIFIER_STRING, function, adapter_state_name(inst->state));
    return 0;
}

/* ------------------------------------------------------------------------------------------ */
/* Memory and start values                                                                     */
/* ------------------------------------------------------------------------------------------ */

char *duplicate(const Instance *inst, const char *text) {
    size_t n = strlen(text) + 1;
    char *copy = (char *)adapter_allocate(inst, n, 1);
    if (copy) memcpy(copy, text, n);
    return copy;
}

void free_strings(const Instance *inst, char **strings) {
    for (int vr = 0; vr < N_VARIABLES; ++vr) {
        adapter_release(inst, strings[vr]);
        strings[vr] = NULL;
    }
}

int set_start_values(Instance *inst) {
    free_strings(inst, inst->strings);
    for (int vr = 0; vr < N_VARIABLES; ++vr) {
        const VariableInfo *v = &VARIABLES[vr];
        inst->values[vr] = v->type == TYPE_STRING ? 0.0 : v->start;
        if (v->type == TYPE_STRING) {
            inst->strings[vr] = duplicate(inst, v->start_string ? v->start_string : "");
            if (!inst->strings[vr]) return -1;
        }
    }
    memset(inst->data, 0, MODEL_DATA_SIZE);
    inst->time = inst->start_time = 0.0;
    inst->stop_time_defined = 0;
    inst->stop_time = 0.0;
    inst->terminate_requested = 0;
    inst->last_step_status = STATUS_OK;
    return 0;
}

void attach_context(Instance *inst) {
    inst->context.scratch = inst->scratch;
    inst->context.values = inst->values;
    inst->context.strings = inst->strings;
    inst->context.data = inst->data;
    inst->context.host = inst;
}

/* ------------------------------------------------------------------------------------------ */
/* Value checks                                                                                */
/* ------------------------------------------------------------------------------------------ */

static void describe_range(const VariableInfo *v, char *out, size_t size) {
    snprintf(out, size, "%s%.17g, %.17g%s%s%s", v->low_inclusive ? "[" : "(", v->low, v->high,
             v->high_inclusive ? "]" : ")", v->unit && v->unit[0] ? " " : "", v->unit ? v->unit : "");
}

/* 1 if `value` is allowed for variable v, else log (naming variable, value, range) and 0. */
int value_allowed(Instance *inst, const VariableInfo *v, double value) {
    int ok;
    char range[160];
    if (!v->has_range) {
        /* inputs may be non-finite: the model decides (refuse the step or fall back) */
        if (v->type == TYPE_REAL && v->causality == CAUSALITY_PARAMETER && !isfinite(value)) {
            log_message(inst, STATUS_ERROR, "%s: %s = %.17g is not finite (allowed: a finite number)",
                        MODEL_IDENTIFIER_STRING, v->name, value);
            return 0;
        }
        return 1;
    }
    ok = isfinite(value) || (isinf(value) && value > 0 && isinf(v->high));
    ok = ok && (v->low_inclusive ? value >= v->low : value > v->low);
    ok = ok && (v->high_inclusive ? value <= v->high : value < v->high);
    if (!ok) {
        describe_range(v, range, sizeof range);
        log_message(inst, STATUS_ERROR, "%s: %s = %.17g is out of range (allowed: %s)",
                    MODEL_IDENTIFIER_STRING, v->name, value, range);
    }
    return ok;
}

int string_allowed(Instance *inst, const VariableInfo *v, const char *value) {
    const char *p = v->choices;
    size_t n;
    if (!value) {
        log_message(inst, STATUS_ERROR, "%s: %s = NULL (allowed: a string)", MODEL_IDENTIFIER_STRING,
                    v->name);
        return 0;
    }
    if (strlen(value) >= MAX_STRING) {
        log_message(inst, STATUS_ERROR, "%s: %s is %zu characters long (allowed: < %d)",
                    MODEL_IDENTIFIER_STRING, v->name, strlen(value), MAX_STRING);
        return 0;
    }
    if (!p) return 1;
    n = strlen(value);
    while (*p) {
        const char *end = strstr(p, ", ");
        size_t len = end ? (size_t)(end - p) : strlen(p);
        if (len == n && strncmp(p, value, n) == 0) return 1;
        if (!end) break;
        p = end + 2;
    }
    log_message(inst, STATUS_ERROR, "%s: %s = '%s' is not supported by this FMU (allowed: %s)",
                MODEL_IDENTIFIER_STRING, v->name, value, v->choices);
    return 0;
}

/* Every variable that has a value now is valid (run at exit of initialization mode). */
int all_values_allowed(Instance *inst) {
    int ok = 1;
    for (int vr = 0; vr < N_VARIABLES; ++vr) {
        const VariableInfo *v = &VARIABLES[vr];
        if (v->causality == CAUSALITY_OUTPUT || v->causality == CAUSALITY_LOCAL) continue;
        if (v->type == TYPE_STRING) ok = string_allowed(inst, v, inst->strings[vr]) && ok;
        else ok = value_allowed(inst, v, inst->values[vr]) && ok;
    }
    return ok;
}

static const char *type_name(VariableType type) {
#if FMI_VERSION == 2
    switch (type) {
    case TYPE_REAL: return "Real";
    case TYPE_INTEGER: return "Integer";
    case TYPE_BOOLEAN: return "Boolean";
    case TYPE_STRING: return "String";
    }
#else
    switch (type) {
    case TYPE_REAL: return "Float64";
    case TYPE_INTEGER: return "Int32";
    case TYPE_BOOLEAN: return "Boolean";
    case TYPE_STRING: return "String";
    }
#endif
    return "?";
}

/* The variable of a value reference if it has the expected type, else NULL (logged). */
const VariableInfo *lookup(Instance *inst, const char *function, unsigned int vr,
                           VariableType type) {
    if (vr >= (unsigned int)N_VARIABLES) {
        log_message(inst, STATUS_ERROR, "%s: %s: unknown value reference %u (allowed: 0 .. %d)",
                    MODEL_IDENTIFIER_STRING, function, vr, N_VARIABLES - 1);
        return NULL;
    }
    if (VARIABLES[vr].type != type) {
        log_message(inst, STATUS_ERROR, "%s: %s: value reference %u is %s, a %s variable",
                    MODEL_IDENTIFIER_STRING, function, vr, VARIABLES[vr].name,
                    type_name(VARIABLES[vr].type));
        return NULL;
    }
    return &VARIABLES[vr];
}

int readable(Instance *inst, const char *function, const VariableInfo *v, int get_mask,
             int start_mask) {
    if (inst->state & get_mask) return 1;
    if ((inst->state & start_mask) && v->causality != CAUSALITY_OUTPUT
        && v->causality != CAUSALITY_LOCAL)
        return 1;
    log_message(inst, STATUS_ERROR, "%s: %s of %s must not be called in state '%s'",
                MODEL_IDENTIFIER_STRING, function, v->name, adapter_state_name(inst->state));
    return 0;
}

int settable(Instance *inst, const char *function, const VariableInfo *v) {
    if (v->causality == CAUSALITY_OUTPUT || v->causality == CAUSALITY_LOCAL
        || v->variability == VARIABILITY_CONSTANT) {
        log_message(inst, STATUS_ERROR, "%s: %s: %s is not settable (it is computed by the FMU)",
                    MODEL_IDENTIFIER_STRING, function, v->name);
        return 0;
    }
    if (inst->state == STATE_STEP_COMPLETE && v->causality == CAUSALITY_PARAMETER
        && v->variability != VARIABILITY_TUNABLE) {
        log_message(inst, STATUS_ERROR, "%s: %s: %s is a fixed parameter and cannot be set after "
                    "initialisation (reset first)", MODEL_IDENTIFIER_STRING, function, v->name);
        return 0;
    }
    return 1;
}

int tunables_changed(Instance *inst, int changed) {
    if (!changed || inst->state != STATE_STEP_COMPLETE) return 0;
    if (model_parameters_changed(&inst->context) != MODEL_OK) {
        log_message(inst, STATUS_ERROR, "%s: the new parameter values were refused",
                    MODEL_IDENTIFIER_STRING);
        return -1;
    }
    return 0;
}

/* ------------------------------------------------------------------------------------------ */
/* FMU state: a deep copy of values, strings and the model memory                              */
/* ------------------------------------------------------------------------------------------ */

void snapshot_free(const Instance *inst, Snapshot *s) {
    if (!s) return;
    free_strings(inst, s->strings);
    adapter_release(inst, s->data);
    adapter_release(inst, s);
}

static int copy_strings(const Instance *inst, char **to, char *const *from) {
    for (int vr = 0; vr < N_VARIABLES; ++vr) {
        char *copy = NULL;
        if (from[vr] && !(copy = duplicate(inst, from[vr]))) return -1;
        adapter_release(inst, to[vr]);
        to[vr] = copy;
    }
    return 0;
}

int snapshot_take(Instance *inst, const char *function, Snapshot **state) {
    Snapshot *s = *state ? *state : (Snapshot *)adapter_allocate(inst, 1, sizeof(Snapshot));
    if (!s) {
        log_message(inst, STATUS_ERROR, "%s: %s: out of memory", MODEL_IDENTIFIER_STRING, function);
        return -1;
    }
    if (s->magic != SNAPSHOT_MAGIC) {
        memset(s, 0, sizeof *s);
        s->data = (unsigned char *)adapter_allocate(inst, MODEL_DATA_SIZE > 0 ? MODEL_DATA_SIZE : 1, 1);
        if (!s->data) {
            adapter_release(inst, s);
            *state = NULL;
            log_message(inst, STATUS_ERROR, "%s: %s: out of memory", MODEL_IDENTIFIER_STRING,
                        function);
            return -1;
        }
    }
    s->magic = SNAPSHOT_MAGIC;
    s->state = inst->state;
    s->start_time = inst->start_time;
    s->time = inst->time;
    s->stop_time = inst->stop_time;
    s->stop_time_defined = inst->stop_time_defined;
    s->terminate_requested = inst->terminate_requested;
    s->last_step_status = inst->last_step_status;
    memcpy(s->values, inst->values, sizeof s->values);
    memcpy(s->data, inst->data, MODEL_DATA_SIZE);
    if (copy_strings(inst, s->strings, inst->strings) != 0) {
        snapshot_free(inst, s);
        *state = NULL;
        log_message(inst, STATUS_ERROR, "%s: %s: out of memory", MODEL_IDENTIFIER_STRING, function);
        return -1;
    }
    *state = s;
    return 0;
}

int snapshot_restore(Instance *inst, const char *function, const Snapshot *s) {
    if (!s || s->magic != SNAPSHOT_MAGIC) {
        log_message(inst, STATUS_ERROR, "%s: %s: not a state of this FMU", MODEL_IDENTIFIER_STRING,
                    function);
        return -1;
    }
    if (copy_strings(inst, inst->strings, s->strings) != 0) {
        log_message(inst, STATUS_ERROR, "%s: %s: out of memory", MODEL_IDENTIFIER_STRING, function);
        return -1;
    }
    inst->state = s->state;
    inst->start_time = s->start_time;
    inst->time = s->time;
    inst->stop_time = s->stop_time;
    inst->stop_time_defined = s->stop_time_defined;
    inst->terminate_requested = s->terminate_requested;
    inst->last_step_status = s->last_step_status;
    memcpy(inst->values, s->values, sizeof inst->values);
    memcpy(inst->data, s->data, MODEL_DATA_SIZE);
    /* the model's work memory refers to the state it replaced: zeroed, so that a model that
     * keeps what it derived from its data there (pointers, a mark that the data was checked)
     * derives and checks it again from the restored data (model.h) */
    memset(inst->scratch, 0, MODEL_SCRATCH_SIZE);
    return 0;
}

/* Serialised form (fmi2SerializeFMUstate, fmi3SerializeFMUState): a header, the snapshot's
 * fields one by one, the model memory, each string inlined (MAX_STRING bytes per variable) and a
 * checksum. The bytes a host hands to fmi2DeSerializeFMUstate / fmi3DeserializeFMUState are
 * untrusted (a saved file): every field is checked before anything is copied, and a refusal
 * names the check that failed.
 *
 *   offset  size                 field
 *   0       16                   tag "TFN-NATIVE-STATE"
 *   16      4                    format version (STATE_FORMAT_VERSION)
 *   20      4                    byte-order mark 0x01020304 (written in the host's byte order)
 *   24      8                    total size in bytes
 *   32      GUID_FIELD           the FMU's GUID (FMI 3.0: instantiation token), NUL-padded
 *   ...     4 x 4                state, stop_time_defined, terminate_requested, last_step_status
 *   ...     3 x 8                start_time, time, stop_time
 *   ...     8 x N_VARIABLES      values
 *   ...     MODEL_DATA_SIZE      model memory
 *   ...     MAX_STRING x N       strings
 *   end-8   8                    FNV-1a 64 checksum of every byte before it
 */
#define STATE_TAG "TFN-NATIVE-STATE"
#define STATE_TAG_SIZE 16
#define STATE_FORMAT_VERSION 1u
#define STATE_BYTE_ORDER 0x01020304u
#define GUID_FIELD 64
#define HEADER_SIZE (STATE_TAG_SIZE + 4 + 4 + 8 + GUID_FIELD)
#define FIELDS_SIZE (4 * 4 + 3 * 8 + (size_t)N_VARIABLES * 8)
#define STRINGS_OFFSET (HEADER_SIZE + FIELDS_SIZE + MODEL_DATA_SIZE)
#define CHECKSUM_OFFSET (STRINGS_OFFSET + (size_t)N_VARIABLES * MAX_STRING)
#define SERIALIZED_SIZE (CHECKSUM_OFFSET + 8)

size_t serialized_size(void) { return SERIALIZED_SIZE; }

static unsigned long long fnv1a64(const unsigned char *bytes, size_t n) {
    unsigned long long hash = 0xcbf29ce484222325ull;
    for (size_t i = 0; i < n; ++i) {
        hash ^= bytes[i];
        hash *= 0x100000001b3ull;
    }
    return hash;
}

static unsigned char *put(unsigned char *at, const void *value, size_t size) {
    memcpy(at, value, size);
    return at + size;
}

static const unsigned char *take(const unsigned char *at, void *value, size_t size) {
    memcpy(value, at, size);
    return at + size;
}

int snapshot_serialize(Instance *inst, const char *function, const Snapshot *s,
                       unsigned char *bytes, size_t size) {
    unsigned char *at = bytes;
    unsigned int version = STATE_FORMAT_VERSION, order = STATE_BYTE_ORDER;
    unsigned long long total = SERIALIZED_SIZE, checksum;
    int fields[4];
    char guid[GUID_FIELD];
    if (!inst || !s || s->magic != SNAPSHOT_MAGIC || !bytes || size < SERIALIZED_SIZE) {
        log_message(inst, STATUS_ERROR, "%s: %s: invalid state or buffer (need %zu bytes)",
                    MODEL_IDENTIFIER_STRING, function, (size_t)SERIALIZED_SIZE);
        return -1;
    }
    memset(bytes, 0, SERIALIZED_SIZE);
    memset(guid, 0, sizeof guid);
    strncpy(guid, MODEL_GUID, sizeof guid - 1);
    fields[0] = (int)s->state;
    fields[1] = s->stop_time_defined;
    fields[2] = s->terminate_requested;
    fields[3] = s->last_step_status;
    at = put(at, STATE_TAG, STATE_TAG_SIZE);
    at = put(at, &version, 4);
    at = put(at, &order, 4);
    at = put(at, &total, 8);
    at = put(at, guid, GUID_FIELD);
    at = put(at, fields, sizeof fields);
    at = put(at, &s->start_time, 8);
    at = put(at, &s->time, 8);
    at = put(at, &s->stop_time, 8);
    at = put(at, s->values, sizeof s->values);
    put(at, s->data, MODEL_DATA_SIZE);
    for (int vr = 0; vr < N_VARIABLES; ++vr)
        if (s->strings[vr])
            strncpy((char *)bytes + STRINGS_OFFSET + (size_t)vr * MAX_STRING, s->strings[vr],
                    MAX_STRING - 1);
    checksum = fnv1a64(bytes, CHECKSUM_OFFSET);
    memcpy(bytes + CHECKSUM_OFFSET, &checksum, 8);
    return 0;
}

static int is_instance_state(int value) {
    switch (value) {
    case STATE_INSTANTIATED: case STATE_INITIALIZATION: case STATE_STEP_COMPLETE:
    case STATE_STEP_FAILED: case STATE_TERMINATED: case STATE_ERROR:
        return 1;   /* STATE_FATAL is never saved: getting the FMU state is not allowed there */
    default:
        return 0;
    }
}

/* NULL if the serialised state may be read, else which check failed. */
static const char *serialized_state_problem(const unsigned char *bytes, size_t size) {
    unsigned int version, order;
    unsigned long long total, checksum;
    int fields[4];
    double times[3];
    char guid[GUID_FIELD];
    const unsigned char *at;
    if (size != SERIALIZED_SIZE) return "size: not the size of a serialised state of this FMU";
    if (memcmp(bytes, STATE_TAG, STATE_TAG_SIZE) != 0)
        return "tag: the bytes are not a serialised state of this project's native FMUs";
    at = take(bytes + STATE_TAG_SIZE, &version, 4);
    at = take(at, &order, 4);
    at = take(at, &total, 8);
    at = take(at, guid, GUID_FIELD);
    if (order != STATE_BYTE_ORDER) return "byte order: written on a machine of another byte order";
    if (version != STATE_FORMAT_VERSION) return "version: another format version";
    if (total != SERIALIZED_SIZE) return "size: the header's size is not the state's";
    take(bytes + CHECKSUM_OFFSET, &checksum, 8);
    if (checksum != fnv1a64(bytes, CHECKSUM_OFFSET))
        return "checksum: the state is corrupted";
    if (guid[GUID_FIELD - 1] != '\0' || strcmp(guid, MODEL_GUID) != 0)
        return "GUID: the state is of another build of this FMU";
    at = take(at, fields, sizeof fields);
    at = take(at, times, sizeof times);
    if (!is_instance_state(fields[0])) return "fields: not an instance state";
    if ((fields[1] != 0 && fields[1] != 1) || (fields[2] != 0 && fields[2] != 1))
        return "fields: a flag is neither 0 nor 1";
    if (fields[3] < STATUS_OK || fields[3] > STATUS_PENDING)
        return "fields: not an FMI status";
    if (!isfinite(times[0]) || !isfinite(times[1]) || (fields[1] && !isfinite(times[2])))
        return "fields: a time is not finite";
    for (int vr = 0; vr < N_VARIABLES; ++vr)
        if (VARIABLES[vr].type == TYPE_STRING
            && memchr(bytes + STRINGS_OFFSET + (size_t)vr * MAX_STRING, '\0', MAX_STRING) == NULL)
            return "strings: a string is not terminated";
    return NULL;
}

int snapshot_deserialize(Instance *inst, const char *function, const unsigned char *bytes,
                         size_t size, Snapshot **state) {
    const unsigned char *at;
    const char *problem;
    int fields[4];
    Snapshot *s;
    problem = bytes ? serialized_state_problem(bytes, size) : "bytes: NULL";
    if (problem) {
        log_message(inst, STATUS_ERROR, "%s: %s: refused (%s); the FMU state was not read",
                    MODEL_IDENTIFIER_STRING, function, problem);
        return -1;
    }
    s = (Snapshot *)adapter_allocate(inst, 1, sizeof(Snapshot));
    if (!s) return -1;
    s->magic = SNAPSHOT_MAGIC;
    at = take(bytes + HEADER_SIZE, fields, sizeof fields);
    s->state = (InstanceState)fields[0];
    s->stop_time_defined = fields[1];
    s->terminate_requested = fields[2];
    s->last_step_status = fields[3];
    at = take(at, &s->start_time, 8);
    at = take(at, &s->time, 8);
    at = take(at, &s->stop_time, 8);
    at = take(at, s->values, sizeof s->values);
    for (int vr = 0; vr < N_VARIABLES; ++vr) {   /* a parameter in its range, as when set */
        const VariableInfo *v = &VARIABLES[vr];
        if (v->causality == CAUSALITY_PARAMETER && v->type != TYPE_STRING
            && !value_allowed(inst, v, s->values[vr])) {
            log_message(inst, STATUS_ERROR, "%s: %s: refused (parameter %s); the FMU state was "
                        "not read", MODEL_IDENTIFIER_STRING, function, v->name);
            adapter_release(inst, s);
            return -1;
        }
    }
    s->data = (unsigned char *)adapter_allocate(inst, MODEL_DATA_SIZE > 0 ? MODEL_DATA_SIZE : 1, 1);
    if (!s->data) {
        adapter_release(inst, s);
        return -1;
    }
    take(at, s->data, MODEL_DATA_SIZE);
    for (int vr = 0; vr < N_VARIABLES; ++vr) {
        if (VARIABLES[vr].type != TYPE_STRING) continue;
        if (!(s->strings[vr] = duplicate(inst, (const char *)bytes + STRINGS_OFFSET
                                                   + (size_t)vr * MAX_STRING))) {
            snapshot_free(inst, s);
            return -1;
        }
    }
    snapshot_free(inst, *state);
    *state = s;
    return 0;
}
