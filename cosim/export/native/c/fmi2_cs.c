/*
 * fmi2_cs.c - a small generic FMI 2.0 co-simulation adapter.
 *
 * It implements the FMI 2.0 CS API once for every native FMU of the project: the instance, the
 * call-sequence state machine (each function checks the state it is called in and returns
 * fmi2Error with a logged message otherwise), value access by value reference with type,
 * causality, variability and range checks, FMU state copies and logging through the host's
 * callback. The numerics live behind model.h; the variable table comes from the generated
 * config.h. Written for this project (in the style of the modelica Reference-FMUs: model code
 * separate from the FMI layer); the FMI headers are the standard's, taken from the fmpy package
 * at build time.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "model.h"
#include "config.h"

/* ------------------------------------------------------------------------------------------ */
/* Instance and states                                                                         */
/* ------------------------------------------------------------------------------------------ */

typedef enum {
    STATE_INSTANTIATED = 1 << 0,
    STATE_INITIALIZATION = 1 << 1,
    STATE_STEP_COMPLETE = 1 << 2,
    STATE_STEP_FAILED = 1 << 3,
    STATE_TERMINATED = 1 << 4,
    STATE_ERROR = 1 << 5,
    STATE_FATAL = 1 << 6
} InstanceState;

/* States in which each function may be called (FMI 2.0 section 4.2.4, co-simulation). */
#define MASK_SETUP_EXPERIMENT STATE_INSTANTIATED
#define MASK_ENTER_INITIALIZATION STATE_INSTANTIATED
#define MASK_EXIT_INITIALIZATION STATE_INITIALIZATION
#define MASK_DO_STEP STATE_STEP_COMPLETE
#define MASK_TERMINATE (STATE_STEP_COMPLETE | STATE_STEP_FAILED)
#define MASK_RESET (STATE_INSTANTIATED | STATE_INITIALIZATION | STATE_STEP_COMPLETE \
                    | STATE_STEP_FAILED | STATE_TERMINATED | STATE_ERROR)
/* Getting values: the standard allows it from initialization mode on. Parameters and inputs
 * may also be read right after instantiation (their start values or what was set), which lets
 * a master copy plant parameters to a controller before initialising either. */
#define MASK_GET (STATE_INITIALIZATION | STATE_STEP_COMPLETE | STATE_STEP_FAILED \
                  | STATE_TERMINATED | STATE_ERROR)
#define MASK_GET_START STATE_INSTANTIATED
#define MASK_SET (STATE_INSTANTIATED | STATE_INITIALIZATION | STATE_STEP_COMPLETE)
#define MASK_STATUS (STATE_STEP_COMPLETE | STATE_STEP_FAILED | STATE_TERMINATED)
#define MASK_FMU_STATE (STATE_INSTANTIATED | STATE_INITIALIZATION | STATE_STEP_COMPLETE \
                        | STATE_STEP_FAILED | STATE_TERMINATED | STATE_ERROR)

#define MESSAGE_SIZE 1024

typedef struct {
    char *name;
    fmi2CallbackFunctions callbacks;
    fmi2Boolean logging_on;
    InstanceState state;
    double start_time;
    double time;
    int stop_time_defined;
    double stop_time;
    int terminate_requested;
    fmi2Status last_step_status;
    double values[N_VARIABLES];
    char *strings[N_VARIABLES];
    unsigned char *data; /* MODEL_DATA_SIZE bytes */
    unsigned char *scratch; /* MODEL_SCRATCH_SIZE bytes */
    ModelContext context;
    int collecting;               /* 1: remember error messages as the reason of a refusal */
    int reasons;                  /* error messages remembered */
    char reason[MESSAGE_SIZE]; /* the last one, without the identifier prefix */
} Instance;

/* A copy of everything that defines an instance's behaviour (fmi2GetFMUstate). */
typedef struct {
    unsigned int magic;
    InstanceState state;
    double start_time, time, stop_time;
    int stop_time_defined, terminate_requested;
    fmi2Status last_step_status;
    double values[N_VARIABLES];
    char *strings[N_VARIABLES];
    unsigned char *data; /* MODEL_DATA_SIZE bytes */
} Snapshot;

#define SNAPSHOT_MAGIC 0x4e464d55u /* "NFMU" */
#define MAX_STRING 256

static const char *state_name(InstanceState state) {
    switch (state) {
    case STATE_INSTANTIATED: return "instantiated";
    case STATE_INITIALIZATION: return "initialization mode";
    case STATE_STEP_COMPLETE: return "step complete";
    case STATE_STEP_FAILED: return "step failed";
    case STATE_TERMINATED: return "terminated";
    case STATE_ERROR: return "error";
    case STATE_FATAL: return "fatal";
    }
    return "unknown";
}

/* ------------------------------------------------------------------------------------------ */
/* Logging                                                                                     */
/* ------------------------------------------------------------------------------------------ */

/* The FMI logger treats the message as a printf format: escape every '%'. */
static void emit(const Instance *inst, fmi2Status status, const char *category, const char *text) {
    char escaped[2 * MESSAGE_SIZE];
    size_t j = 0;
    if (!inst || !inst->callbacks.logger) return;
    for (size_t i = 0; text[i] && j + 2 < sizeof escaped; ++i) {
        if (text[i] == '%') escaped[j++] = '%';
        escaped[j++] = text[i];
    }
    escaped[j] = '\0';
    inst->callbacks.logger(inst->callbacks.componentEnvironment, inst->name, status, category,
                           escaped);
}

/* Remember an error message as the reason of the refusal being prepared (see `collect`). */
static void note_reason(Instance *inst, const char *text) {
    size_t prefix = strlen(MODEL_IDENTIFIER_STRING);
    if (!inst->collecting) return;
    if (strncmp(text, MODEL_IDENTIFIER_STRING, prefix) == 0 && strncmp(text + prefix, ": ", 2) == 0)
        text += prefix + 2;
    snprintf(inst->reason, sizeof inst->reason, "%s", text);
    inst->reasons++;
}

static void collect(Instance *inst) {
    inst->collecting = 1;
    inst->reasons = 0;
    inst->reason[0] = '\0';
}

static void vlog_message(Instance *inst, fmi2Status status, const char *format, va_list args) {
    char text[MESSAGE_SIZE];
    const char *category = "logAll";
    if (status == fmi2OK && !inst->logging_on) return;
    vsnprintf(text, sizeof text, format, args);
    if (status >= fmi2Discard) note_reason(inst, text);
    if (status == fmi2Warning) category = "logStatusWarning";
    else if (status == fmi2Discard) category = "logStatusDiscard";
    else if (status == fmi2Error) category = "logStatusError";
    else if (status == fmi2Fatal) category = "logStatusFatal";
    emit(inst, status, category, text);
}

static void log_message(Instance *inst, fmi2Status status, const char *format, ...)
#if defined __GNUC__
    __attribute__((format(MODEL_PRINTF_FORMAT, 3, 4)))
#endif
    ;

static void log_message(Instance *inst, fmi2Status status, const char *format, ...) {
    va_list args;
    va_start(args, format);
    vlog_message(inst, status, format, args);
    va_end(args);
}

void model_log(const ModelContext *ctx, int is_error, const char *format, ...) {
    va_list args;
    va_start(args, format);
    vlog_message((Instance *)ctx->host, is_error ? fmi2Error : fmi2OK, format, args);
    va_end(args);
}

void model_warn(const ModelContext *ctx, const char *format, ...) {
    va_list args;
    va_start(args, format);
    vlog_message((Instance *)ctx->host, fmi2Warning, format, args);
    va_end(args);
}

/* Refuse a call made in the wrong state (the instance keeps its state). */
static int allowed(Instance *inst, const char *function, int mask) {
    if (!inst) return 0;
    if (inst->state & mask) return 1;
    log_message(inst, fmi2Error, "%s: %s must not be called in state '%s'", MODEL_IDENTIFIER_STRING,
                function, state_name(inst->state));
    return 0;
}

/* ------------------------------------------------------------------------------------------ */
/* Memory                                                                                      */
/* ------------------------------------------------------------------------------------------ */

static void *allocate(const Instance *inst, size_t n, size_t size) {
    return inst->callbacks.allocateMemory ? inst->callbacks.allocateMemory(n, size) : calloc(n, size);
}

static void release(const Instance *inst, void *p) {
    if (!p) return;
    if (inst->callbacks.freeMemory) inst->callbacks.freeMemory(p);
    else free(p);
}

static char *duplicate(const Instance *inst, const char *text) {
    size_t n = strlen(text) + 1;
    char *copy = (char *)allocate(inst, n, 1);
    if (copy) memcpy(copy, text, n);
    return copy;
}

static void free_strings(const Instance *inst, char **strings) {
    for (int vr = 0; vr < N_VARIABLES; ++vr) {
        release(inst, strings[vr]);
        strings[vr] = NULL;
    }
}

/* Start values of every variable, and a zeroed model memory. 0 on success. */
static int set_start_values(Instance *inst) {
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
    inst->last_step_status = fmi2OK;
    return 0;
}

/* ------------------------------------------------------------------------------------------ */
/* Value checks                                                                                */
/* ------------------------------------------------------------------------------------------ */

static void describe_range(const VariableInfo *v, char *out, size_t size) {
    snprintf(out, size, "%s%.17g, %.17g%s%s%s", v->low_inclusive ? "[" : "(", v->low, v->high,
             v->high_inclusive ? "]" : ")", v->unit && v->unit[0] ? " " : "", v->unit ? v->unit : "");
}

/* 1 if `value` is allowed for variable v, else log (naming variable, value, range) and 0. */
static int value_allowed(Instance *inst, const VariableInfo *v, double value) {
    int ok;
    char range[160];
    if (!v->has_range) {
        /* inputs may be non-finite: the model decides (refuse the step or fall back) */
        if (v->type == TYPE_REAL && v->causality == CAUSALITY_PARAMETER && !isfinite(value)) {
            log_message(inst, fmi2Error, "%s: %s = %.17g is not finite (allowed: a finite number)",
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
        log_message(inst, fmi2Error, "%s: %s = %.17g is out of range (allowed: %s)",
                    MODEL_IDENTIFIER_STRING, v->name, value, range);
    }
    return ok;
}

static int string_allowed(Instance *inst, const VariableInfo *v, const char *value) {
    const char *p = v->choices;
    size_t n;
    if (!value) {
        log_message(inst, fmi2Error, "%s: %s = NULL (allowed: a string)", MODEL_IDENTIFIER_STRING,
                    v->name);
        return 0;
    }
    if (strlen(value) >= MAX_STRING) {
        log_message(inst, fmi2Error, "%s: %s is %zu characters long (allowed: < %d)",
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
    log_message(inst, fmi2Error, "%s: %s = '%s' is not supported by this FMU (allowed: %s)",
                MODEL_IDENTIFIER_STRING, v->name, value, v->choices);
    return 0;
}

/* Every variable that has a value now is valid (run at exit of initialization mode). */
static int all_values_allowed(Instance *inst) {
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
    switch (type) {
    case TYPE_REAL: return "Real";
    case TYPE_INTEGER: return "Integer";
    case TYPE_BOOLEAN: return "Boolean";
    case TYPE_STRING: return "String";
    }
    return "?";
}

/* The variable of a value reference if it has the expected type, else NULL (logged). */
static const VariableInfo *lookup(Instance *inst, const char *function, fmi2ValueReference vr,
                                  VariableType type) {
    if (vr >= (fmi2ValueReference)N_VARIABLES) {
        log_message(inst, fmi2Error, "%s: %s: unknown value reference %u (allowed: 0 .. %d)",
                    MODEL_IDENTIFIER_STRING, function, (unsigned)vr, N_VARIABLES - 1);
        return NULL;
    }
    if (VARIABLES[vr].type != type) {
        log_message(inst, fmi2Error, "%s: %s: value reference %u is %s, a %s variable",
                    MODEL_IDENTIFIER_STRING, function, (unsigned)vr, VARIABLES[vr].name,
                    type_name(VARIABLES[vr].type));
        return NULL;
    }
    return &VARIABLES[vr];
}

/* May variable v be read now? */
static int readable(Instance *inst, const char *function, const VariableInfo *v) {
    if (inst->state & MASK_GET) return 1;
    if ((inst->state & MASK_GET_START) && v->causality != CAUSALITY_OUTPUT
        && v->causality != CAUSALITY_LOCAL)
        return 1;
    log_message(inst, fmi2Error, "%s: %s of %s must not be called in state '%s'",
                MODEL_IDENTIFIER_STRING, function, v->name, state_name(inst->state));
    return 0;
}

/* May variable v be set now? */
static int settable(Instance *inst, const char *function, const VariableInfo *v) {
    if (v->causality == CAUSALITY_OUTPUT || v->causality == CAUSALITY_LOCAL
        || v->variability == VARIABILITY_CONSTANT) {
        log_message(inst, fmi2Error, "%s: %s: %s is not settable (it is computed by the FMU)",
                    MODEL_IDENTIFIER_STRING, function, v->name);
        return 0;
    }
    if (inst->state == STATE_STEP_COMPLETE && v->causality == CAUSALITY_PARAMETER
        && v->variability != VARIABILITY_TUNABLE) {
        log_message(inst, fmi2Error, "%s: %s: %s is a fixed parameter and cannot be set after "
                    "initialisation (reset first)", MODEL_IDENTIFIER_STRING, function, v->name);
        return 0;
    }
    return 1;
}

static fmi2Status tunables_changed(Instance *inst, int changed) {
    if (!changed || inst->state != STATE_STEP_COMPLETE) return fmi2OK;
    if (model_parameters_changed(&inst->context) != MODEL_OK) {
        log_message(inst, fmi2Error, "%s: the new parameter values were refused",
                    MODEL_IDENTIFIER_STRING);
        return fmi2Error;
    }
    return fmi2OK;
}

#define INSTANCE(c) ((Instance *)(c))

/* ------------------------------------------------------------------------------------------ */
/* Common functions                                                                            */
/* ------------------------------------------------------------------------------------------ */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    Instance *inst = INSTANCE(c);
    (void)nCategories;
    (void)categories;
    if (!inst) return fmi2Error;
    if (inst->state == STATE_FATAL) return fmi2Error;
    inst->logging_on = loggingOn;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn) {
    Instance probe;
    Instance *inst;
    (void)fmuResourceLocation;
    (void)visible;
    if (!functions || !functions->logger) return NULL;
    memset(&probe, 0, sizeof probe);
    probe.callbacks = *functions;
    probe.name = (char *)(instanceName ? instanceName : "?");
    if (!instanceName || !instanceName[0]) {
        log_message(&probe, fmi2Error, "%s: fmi2Instantiate: missing instance name",
                    MODEL_IDENTIFIER_STRING);
        return NULL;
    }
    if (fmuType != fmi2CoSimulation) {
        log_message(&probe, fmi2Error, "%s: fmi2Instantiate: only co-simulation is supported "
                    "(fmuType = %d)", MODEL_IDENTIFIER_STRING, (int)fmuType);
        return NULL;
    }
    if (!fmuGUID || strcmp(fmuGUID, MODEL_GUID) != 0) {
        log_message(&probe, fmi2Error, "%s: fmi2Instantiate: GUID %s does not match this "
                    "binary's %s (modelDescription.xml and binary are from different builds)",
                    MODEL_IDENTIFIER_STRING, fmuGUID ? fmuGUID : "(null)", MODEL_GUID);
        return NULL;
    }
    inst = (Instance *)allocate(&probe, 1, sizeof(Instance));
    if (!inst) {
        log_message(&probe, fmi2Error, "%s: fmi2Instantiate: out of memory", MODEL_IDENTIFIER_STRING);
        return NULL;
    }
    memset(inst, 0, sizeof *inst);
    inst->callbacks = *functions;
    inst->logging_on = loggingOn;
    inst->name = duplicate(inst, instanceName);
    inst->data = (unsigned char *)allocate(inst, MODEL_DATA_SIZE > 0 ? MODEL_DATA_SIZE : 1, 1);
    inst->scratch = (unsigned char *)allocate(inst, MODEL_SCRATCH_SIZE > 0 ? MODEL_SCRATCH_SIZE : 1, 1);
    inst->context.scratch = inst->scratch;
    inst->context.values = inst->values;
    inst->context.strings = inst->strings;
    inst->context.data = inst->data;
    inst->context.host = inst;
    if (!inst->name || !inst->data || !inst->scratch || set_start_values(inst) != 0) {
        log_message(&probe, fmi2Error, "%s: fmi2Instantiate: out of memory", MODEL_IDENTIFIER_STRING);
        free_strings(inst, inst->strings);
        release(inst, inst->scratch);
        release(inst, inst->data);
        release(inst, inst->name);
        release(&probe, inst);
        return NULL;
    }
    inst->state = STATE_INSTANTIATED;
    log_message(inst, fmi2OK, "%s: instantiated '%s'", MODEL_IDENTIFIER_STRING, instanceName);
    return inst;
}

void fmi2FreeInstance(fmi2Component c) {
    Instance *inst = INSTANCE(c);
    fmi2CallbackFunctions callbacks;
    if (!inst) return;
    callbacks = inst->callbacks;
    free_strings(inst, inst->strings);
    release(inst, inst->scratch);
    release(inst, inst->data);
    release(inst, inst->name);
    if (callbacks.freeMemory) callbacks.freeMemory(inst);
    else free(inst);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    Instance *inst = INSTANCE(c);
    (void)toleranceDefined;
    (void)tolerance;
    if (!allowed(inst, "fmi2SetupExperiment", MASK_SETUP_EXPERIMENT)) return fmi2Error;
    if (!isfinite(startTime) || (stopTimeDefined && !(stopTime >= startTime))) {
        log_message(inst, fmi2Error, "%s: fmi2SetupExperiment: startTime = %g, stopTime = %g "
                    "(allowed: finite, stopTime >= startTime)", MODEL_IDENTIFIER_STRING,
                    startTime, stopTime);
        return fmi2Error;
    }
    inst->start_time = inst->time = startTime;
    inst->stop_time_defined = stopTimeDefined ? 1 : 0;
    inst->stop_time = stopTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    Instance *inst = INSTANCE(c);
    if (!allowed(inst, "fmi2EnterInitializationMode", MASK_ENTER_INITIALIZATION)) return fmi2Error;
    inst->state = STATE_INITIALIZATION;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    Instance *inst = INSTANCE(c);
    int valid;
    if (!allowed(inst, "fmi2ExitInitializationMode", MASK_EXIT_INITIALIZATION)) return fmi2Error;
    collect(inst);
    valid = all_values_allowed(inst);
    valid = valid && model_check_parameters(&inst->context) == MODEL_OK;
    valid = valid && model_initialize(&inst->context, inst->start_time) == MODEL_OK;
    inst->collecting = 0;
    if (!valid) {
        if (inst->reasons > 1)
            log_message(inst, fmi2Error, "%s: fmi2ExitInitializationMode refused: %s (and %d more "
                        "problems above)", MODEL_IDENTIFIER_STRING, inst->reason, inst->reasons - 1);
        else
            log_message(inst, fmi2Error, "%s: fmi2ExitInitializationMode refused: %s",
                        MODEL_IDENTIFIER_STRING, inst->reasons ? inst->reason
                                                               : "initialisation failed");
        inst->state = STATE_ERROR;
        return fmi2Error;
    }
    inst->time = inst->start_time;
    inst->state = STATE_STEP_COMPLETE;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    Instance *inst = INSTANCE(c);
    if (!allowed(inst, "fmi2Terminate", MASK_TERMINATE)) return fmi2Error;
    inst->state = STATE_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    Instance *inst = INSTANCE(c);
    if (!allowed(inst, "fmi2Reset", MASK_RESET)) return fmi2Error;
    if (set_start_values(inst) != 0) {
        log_message(inst, fmi2Fatal, "%s: fmi2Reset: out of memory", MODEL_IDENTIFIER_STRING);
        inst->state = STATE_FATAL;
        return fmi2Fatal;
    }
    inst->state = STATE_INSTANTIATED;
    return fmi2OK;
}

/* ------------------------------------------------------------------------------------------ */
/* Getting and setting values                                                                  */
/* ------------------------------------------------------------------------------------------ */

static fmi2Status get_numbers(Instance *inst, const char *function, const fmi2ValueReference vr[],
                              size_t nvr, VariableType type, void *out) {
    if (!inst) return fmi2Error;
    if (nvr > 0 && (!vr || !out)) {
        log_message(inst, fmi2Error, "%s: %s: NULL array", MODEL_IDENTIFIER_STRING, function);
        return fmi2Error;
    }
    for (size_t i = 0; i < nvr; ++i) {
        const VariableInfo *v = lookup(inst, function, vr[i], type);
        double value;
        if (!v || !readable(inst, function, v)) return fmi2Error;
        value = inst->values[vr[i]];
        if (type == TYPE_REAL) ((fmi2Real *)out)[i] = value;
        else if (type == TYPE_INTEGER) ((fmi2Integer *)out)[i] = (fmi2Integer)value;
        else ((fmi2Boolean *)out)[i] = value != 0.0 ? fmi2True : fmi2False;
    }
    return fmi2OK;
}

static fmi2Status set_numbers(Instance *inst, const char *function, const fmi2ValueReference vr[],
                              size_t nvr, VariableType type, const void *in) {
    int changed = 0;
    if (!allowed(inst, function, MASK_SET)) return fmi2Error;
    if (nvr > 0 && (!vr || !in)) {
        log_message(inst, fmi2Error, "%s: %s: NULL array", MODEL_IDENTIFIER_STRING, function);
        return fmi2Error;
    }
    for (size_t i = 0; i < nvr; ++i) {
        const VariableInfo *v = lookup(inst, function, vr[i], type);
        double value;
        if (!v || !settable(inst, function, v)) return fmi2Error;
        if (type == TYPE_REAL) value = ((const fmi2Real *)in)[i];
        else if (type == TYPE_INTEGER) value = (double)((const fmi2Integer *)in)[i];
        else value = ((const fmi2Boolean *)in)[i] ? 1.0 : 0.0;
        if (!value_allowed(inst, v, value)) return fmi2Error;
        inst->values[vr[i]] = value;
        changed = changed || v->causality == CAUSALITY_PARAMETER;
    }
    return tunables_changed(inst, changed);
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    return get_numbers(INSTANCE(c), "fmi2GetReal", vr, nvr, TYPE_REAL, value);
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Integer value[]) {
    return get_numbers(INSTANCE(c), "fmi2GetInteger", vr, nvr, TYPE_INTEGER, value);
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Boolean value[]) {
    return get_numbers(INSTANCE(c), "fmi2GetBoolean", vr, nvr, TYPE_BOOLEAN, value);
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         fmi2String value[]) {
    Instance *inst = INSTANCE(c);
    if (!inst) return fmi2Error;
    if (nvr > 0 && (!vr || !value)) {
        log_message(inst, fmi2Error, "%s: fmi2GetString: NULL array", MODEL_IDENTIFIER_STRING);
        return fmi2Error;
    }
    for (size_t i = 0; i < nvr; ++i) {
        const VariableInfo *v = lookup(inst, "fmi2GetString", vr[i], TYPE_STRING);
        if (!v || !readable(inst, "fmi2GetString", v)) return fmi2Error;
        value[i] = inst->strings[vr[i]];
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       const fmi2Real value[]) {
    return set_numbers(INSTANCE(c), "fmi2SetReal", vr, nvr, TYPE_REAL, value);
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[]) {
    return set_numbers(INSTANCE(c), "fmi2SetInteger", vr, nvr, TYPE_INTEGER, value);
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[]) {
    return set_numbers(INSTANCE(c), "fmi2SetBoolean", vr, nvr, TYPE_BOOLEAN, value);
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[]) {
    Instance *inst = INSTANCE(c);
    int changed = 0;
    if (!allowed(inst, "fmi2SetString", MASK_SET)) return fmi2Error;
    if (nvr > 0 && (!vr || !value)) {
        log_message(inst, fmi2Error, "%s: fmi2SetString: NULL array", MODEL_IDENTIFIER_STRING);
        return fmi2Error;
    }
    for (size_t i = 0; i < nvr; ++i) {
        const VariableInfo *v = lookup(inst, "fmi2SetString", vr[i], TYPE_STRING);
        char *copy;
        if (!v || !settable(inst, "fmi2SetString", v) || !string_allowed(inst, v, value[i]))
            return fmi2Error;
        copy = duplicate(inst, value[i]);
        if (!copy) {
            log_message(inst, fmi2Error, "%s: fmi2SetString: out of memory", MODEL_IDENTIFIER_STRING);
            return fmi2Error;
        }
        release(inst, inst->strings[vr[i]]);
        inst->strings[vr[i]] = copy;
        changed = changed || v->causality == CAUSALITY_PARAMETER;
    }
    return tunables_changed(inst, changed);
}

/* ------------------------------------------------------------------------------------------ */
/* FMU state: a deep copy of values, strings and the model memory                              */
/* ------------------------------------------------------------------------------------------ */

static void snapshot_free(const Instance *inst, Snapshot *s) {
    if (!s) return;
    free_strings(inst, s->strings);
    release(inst, s->data);
    release(inst, s);
}

static int copy_strings(const Instance *inst, char **to, char *const *from) {
    for (int vr = 0; vr < N_VARIABLES; ++vr) {
        char *copy = NULL;
        if (from[vr] && !(copy = duplicate(inst, from[vr]))) return -1;
        release(inst, to[vr]);
        to[vr] = copy;
    }
    return 0;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    Instance *inst = INSTANCE(c);
    Snapshot *s;
    if (!allowed(inst, "fmi2GetFMUstate", MASK_FMU_STATE)) return fmi2Error;
    if (!FMUstate) return fmi2Error;
    s = (Snapshot *)(*FMUstate ? *FMUstate : allocate(inst, 1, sizeof(Snapshot)));
    if (!s) {
        log_message(inst, fmi2Error, "%s: fmi2GetFMUstate: out of memory", MODEL_IDENTIFIER_STRING);
        return fmi2Error;
    }
    if (s->magic != SNAPSHOT_MAGIC) {
        memset(s, 0, sizeof *s);
        s->data = (unsigned char *)allocate(inst, MODEL_DATA_SIZE > 0 ? MODEL_DATA_SIZE : 1, 1);
        if (!s->data) {
            release(inst, s);
            *FMUstate = NULL;
            log_message(inst, fmi2Error, "%s: fmi2GetFMUstate: out of memory",
                        MODEL_IDENTIFIER_STRING);
            return fmi2Error;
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
        *FMUstate = NULL;
        log_message(inst, fmi2Error, "%s: fmi2GetFMUstate: out of memory", MODEL_IDENTIFIER_STRING);
        return fmi2Error;
    }
    *FMUstate = s;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    Instance *inst = INSTANCE(c);
    const Snapshot *s = (const Snapshot *)FMUstate;
    if (!allowed(inst, "fmi2SetFMUstate", MASK_FMU_STATE)) return fmi2Error;
    if (!s || s->magic != SNAPSHOT_MAGIC) {
        log_message(inst, fmi2Error, "%s: fmi2SetFMUstate: not a state of this FMU",
                    MODEL_IDENTIFIER_STRING);
        return fmi2Error;
    }
    if (copy_strings(inst, inst->strings, s->strings) != 0) {
        log_message(inst, fmi2Error, "%s: fmi2SetFMUstate: out of memory", MODEL_IDENTIFIER_STRING);
        return fmi2Error;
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
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    Instance *inst = INSTANCE(c);
    if (!inst || !FMUstate) return fmi2Error;
    snapshot_free(inst, (Snapshot *)*FMUstate);
    *FMUstate = NULL;
    return fmi2OK;
}

/* Serialised form (fmi2SerializeFMUstate): a header, the snapshot's fields one by one, the model
 * memory, each string inlined (MAX_STRING bytes per variable) and a checksum. The bytes a host
 * hands to fmi2DeSerializeFMUstate are untrusted (a saved file): every field is checked before
 * anything is copied, and a refusal names the check that failed.
 *
 *   offset  size                 field
 *   0       16                   tag "TFN-NATIVE-STATE"
 *   16      4                    format version (STATE_FORMAT_VERSION)
 *   20      4                    byte-order mark 0x01020304 (written in the host's byte order)
 *   24      8                    total size in bytes
 *   32      GUID_FIELD           the FMU's GUID, NUL-padded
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

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    Instance *inst = INSTANCE(c);
    if (!inst || !FMUstate || !size) return fmi2Error;
    *size = SERIALIZED_SIZE;
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[],
                                 size_t size) {
    Instance *inst = INSTANCE(c);
    const Snapshot *s = (const Snapshot *)FMUstate;
    unsigned char *at = (unsigned char *)serializedState;
    unsigned int version = STATE_FORMAT_VERSION, order = STATE_BYTE_ORDER;
    unsigned long long total = SERIALIZED_SIZE, checksum;
    int fields[4];
    char guid[GUID_FIELD];
    if (!inst || !s || s->magic != SNAPSHOT_MAGIC || !serializedState || size < SERIALIZED_SIZE) {
        log_message(inst, fmi2Error, "%s: fmi2SerializeFMUstate: invalid state or buffer "
                    "(need %zu bytes)", MODEL_IDENTIFIER_STRING, (size_t)SERIALIZED_SIZE);
        return fmi2Error;
    }
    memset(serializedState, 0, SERIALIZED_SIZE);
    memset(guid, 0, sizeof guid);
    strncpy(guid, MODEL_GUID, sizeof guid - 1);
    fields[0] = (int)s->state;
    fields[1] = s->stop_time_defined;
    fields[2] = s->terminate_requested;
    fields[3] = (int)s->last_step_status;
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
            strncpy(serializedState + STRINGS_OFFSET + (size_t)vr * MAX_STRING, s->strings[vr],
                    MAX_STRING - 1);
    checksum = fnv1a64((const unsigned char *)serializedState, CHECKSUM_OFFSET);
    memcpy(serializedState + CHECKSUM_OFFSET, &checksum, 8);
    return fmi2OK;
}

static int is_instance_state(int value) {
    switch (value) {
    case STATE_INSTANTIATED: case STATE_INITIALIZATION: case STATE_STEP_COMPLETE:
    case STATE_STEP_FAILED: case STATE_TERMINATED: case STATE_ERROR:
        return 1;   /* STATE_FATAL is never saved: fmi2GetFMUstate is not allowed there */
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
    if (fields[3] < (int)fmi2OK || fields[3] > (int)fmi2Pending)
        return "fields: not an FMI status";
    if (!isfinite(times[0]) || !isfinite(times[1]) || (fields[1] && !isfinite(times[2])))
        return "fields: a time is not finite";
    for (int vr = 0; vr < N_VARIABLES; ++vr)
        if (VARIABLES[vr].type == TYPE_STRING
            && memchr(bytes + STRINGS_OFFSET + (size_t)vr * MAX_STRING, '\0', MAX_STRING) == NULL)
            return "strings: a string is not terminated";
    return NULL;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    Instance *inst = INSTANCE(c);
    const unsigned char *bytes = (const unsigned char *)serializedState;
    const unsigned char *at;
    const char *problem;
    int fields[4];
    Snapshot *s;
    if (!inst || !FMUstate) return fmi2Error;
    problem = serializedState ? serialized_state_problem(bytes, size) : "bytes: NULL";
    if (problem) {
        log_message(inst, fmi2Error, "%s: fmi2DeSerializeFMUstate: refused (%s); the FMU state "
                    "was not read", MODEL_IDENTIFIER_STRING, problem);
        return fmi2Error;
    }
    s = (Snapshot *)allocate(inst, 1, sizeof(Snapshot));
    if (!s) return fmi2Error;
    s->magic = SNAPSHOT_MAGIC;
    at = take(bytes + HEADER_SIZE, fields, sizeof fields);
    s->state = (InstanceState)fields[0];
    s->stop_time_defined = fields[1];
    s->terminate_requested = fields[2];
    s->last_step_status = (fmi2Status)fields[3];
    at = take(at, &s->start_time, 8);
    at = take(at, &s->time, 8);
    at = take(at, &s->stop_time, 8);
    at = take(at, s->values, sizeof s->values);
    for (int vr = 0; vr < N_VARIABLES; ++vr) {   /* a parameter in its range, as when set */
        const VariableInfo *v = &VARIABLES[vr];
        if (v->causality == CAUSALITY_PARAMETER && v->type != TYPE_STRING
            && !value_allowed(inst, v, s->values[vr])) {
            log_message(inst, fmi2Error, "%s: fmi2DeSerializeFMUstate: refused (parameter %s); "
                        "the FMU state was not read", MODEL_IDENTIFIER_STRING, v->name);
            release(inst, s);
            return fmi2Error;
        }
    }
    s->data = (unsigned char *)allocate(inst, MODEL_DATA_SIZE > 0 ? MODEL_DATA_SIZE : 1, 1);
    if (!s->data) {
        release(inst, s);
        return fmi2Error;
    }
    take(at, s->data, MODEL_DATA_SIZE);
    for (int vr = 0; vr < N_VARIABLES; ++vr) {
        if (VARIABLES[vr].type != TYPE_STRING) continue;
        if (!(s->strings[vr] = duplicate(inst, serializedState + STRINGS_OFFSET
                                                   + (size_t)vr * MAX_STRING))) {
            snapshot_free(inst, s);
            return fmi2Error;
        }
    }
    snapshot_free(inst, (Snapshot *)*FMUstate);
    *FMUstate = s;
    return fmi2OK;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[],
                                        size_t nKnown, const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown;
    (void)dvUnknown;
    log_message(INSTANCE(c), fmi2Error, "%s: fmi2GetDirectionalDerivative is not provided",
                MODEL_IDENTIFIER_STRING);
    return fmi2Error;
}

/* ------------------------------------------------------------------------------------------ */
/* Co-simulation                                                                               */
/* ------------------------------------------------------------------------------------------ */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr; (void)nvr; (void)order; (void)value;
    log_message(INSTANCE(c), fmi2Error, "%s: fmi2SetRealInputDerivatives is not supported "
                "(canInterpolateInputs = false)", MODEL_IDENTIFIER_STRING);
    return fmi2Error;
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    (void)vr; (void)nvr; (void)order; (void)value;
    log_message(INSTANCE(c), fmi2Error, "%s: fmi2GetRealOutputDerivatives is not supported "
                "(maxOutputDerivativeOrder = 0)", MODEL_IDENTIFIER_STRING);
    return fmi2Error;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    Instance *inst = INSTANCE(c);
    double tolerance;
    int status;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!allowed(inst, "fmi2DoStep", MASK_DO_STEP)) return fmi2Error;
    if (!(communicationStepSize > 0.0) || !isfinite(communicationStepSize)) {
        log_message(inst, fmi2Error, "%s: fmi2DoStep: communicationStepSize = %.17g (allowed: > 0 s)",
                    MODEL_IDENTIFIER_STRING, communicationStepSize);
        return fmi2Error;
    }
    tolerance = 1e-8 * fmax(1.0, fabs(inst->time));
    if (!isfinite(currentCommunicationPoint)
        || fabs(currentCommunicationPoint - inst->time) > tolerance) {
        log_message(inst, fmi2Error, "%s: fmi2DoStep: currentCommunicationPoint = %.17g s, but the "
                    "FMU is at t = %.17g s (steps must be contiguous)", MODEL_IDENTIFIER_STRING,
                    currentCommunicationPoint, inst->time);
        return fmi2Error;
    }
    collect(inst);
    status = model_do_step(&inst->context, currentCommunicationPoint, communicationStepSize);
    inst->collecting = 0;
    if (status == MODEL_OK) {
        inst->time = currentCommunicationPoint + communicationStepSize;
        inst->last_step_status = fmi2OK;
        return fmi2OK;
    }
    inst->last_step_status = status == MODEL_DISCARD ? fmi2Discard : fmi2Error;
    inst->state = status == MODEL_DISCARD ? STATE_STEP_FAILED : STATE_ERROR;
    log_message(inst, inst->last_step_status, "%s: fmi2DoStep from t = %.17g s by %.17g s refused: %s",
                MODEL_IDENTIFIER_STRING, currentCommunicationPoint, communicationStepSize,
                inst->reasons ? inst->reason : "the model reported a failure");
    return inst->last_step_status;
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    log_message(INSTANCE(c), fmi2Error, "%s: fmi2CancelStep: steps are synchronous, nothing to "
                "cancel", MODEL_IDENTIFIER_STRING);
    return fmi2Error;
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    Instance *inst = INSTANCE(c);
    if (!allowed(inst, "fmi2GetStatus", MASK_STATUS) || !value) return fmi2Error;
    if (s == fmi2DoStepStatus) {
        *value = inst->last_step_status;
        return fmi2OK;
    }
    log_message(inst, fmi2Discard, "%s: fmi2GetStatus: status kind %d is not provided",
                MODEL_IDENTIFIER_STRING, (int)s);
    return fmi2Discard;
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    Instance *inst = INSTANCE(c);
    if (!allowed(inst, "fmi2GetRealStatus", MASK_STATUS) || !value) return fmi2Error;
    if (s == fmi2LastSuccessfulTime) {
        *value = inst->time;
        return fmi2OK;
    }
    log_message(inst, fmi2Discard, "%s: fmi2GetRealStatus: status kind %d is not provided",
                MODEL_IDENTIFIER_STRING, (int)s);
    return fmi2Discard;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    Instance *inst = INSTANCE(c);
    (void)value;
    if (!allowed(inst, "fmi2GetIntegerStatus", MASK_STATUS)) return fmi2Error;
    log_message(inst, fmi2Discard, "%s: fmi2GetIntegerStatus: status kind %d is not provided",
                MODEL_IDENTIFIER_STRING, (int)s);
    return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    Instance *inst = INSTANCE(c);
    if (!allowed(inst, "fmi2GetBooleanStatus", MASK_STATUS) || !value) return fmi2Error;
    if (s == fmi2Terminated) {
        *value = inst->terminate_requested ? fmi2True : fmi2False;
        return fmi2OK;
    }
    log_message(inst, fmi2Discard, "%s: fmi2GetBooleanStatus: status kind %d is not provided",
                MODEL_IDENTIFIER_STRING, (int)s);
    return fmi2Discard;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    Instance *inst = INSTANCE(c);
    (void)value;
    if (!allowed(inst, "fmi2GetStringStatus", MASK_STATUS)) return fmi2Error;
    log_message(inst, fmi2Discard, "%s: fmi2GetStringStatus: status kind %d is not provided",
                MODEL_IDENTIFIER_STRING, (int)s);
    return fmi2Discard;
}
