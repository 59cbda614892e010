/*
 * fmi2_cs.c - a small generic FMI 2.0 co-simulation adapter.
 *
 * It implements the FMI 2.0 CS API once for every native FMU of the project: the instance, the
 * call-sequence state machine (each function checks the state it is called in and returns
 * fmi2Error with a logged message otherwise), value access by value reference with type,
 * causality, variability and range checks, FMU state copies and logging through the host's
 * callback. The numerics live behind model.h; the variable table comes from the generated
 * config.h; the version-free half (instance layout, logging, value checks, FMU state copies and
 * their serialised form) is adapter.c, shared with the FMI 3.0 wrapper fmi3_cs.c. Written for
 * this project (in the style of the modelica Reference-FMUs: model code separate from the FMI
 * layer); the FMI headers are the standard's, taken from the fmpy package at build time.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "adapter.h"

#if FMI_VERSION != 2
#error "fmi2_cs.c is the FMI 2.0 wrapper: config.h must define FMI_VERSION 2"
#endif

/* ------------------------------------------------------------------------------------------ */
/* States                                                                                      */
/* ------------------------------------------------------------------------------------------ */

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

static const char *state_names(InstanceState state) {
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

const char *adapter_state_name(InstanceState state) { return state_names(state); }

/* ------------------------------------------------------------------------------------------ */
/* Logging and memory through the host's callbacks (adapter.h)                                 */
/* ------------------------------------------------------------------------------------------ */

/* The FMI 2.0 logger treats the message as a printf format: escape every '%'. */
void adapter_emit(const Instance *inst, int status, const char *category, const char *text) {
    char escaped[2 * MESSAGE_SIZE];
    size_t j = 0;
    if (!inst || !inst->callbacks.logger) return;
    for (size_t i = 0; text[i] && j + 2 < sizeof escaped; ++i) {
        if (text[i] == '%') escaped[j++] = '%';
        escaped[j++] = text[i];
    }
    escaped[j] = '\0';
    inst->callbacks.logger(inst->callbacks.componentEnvironment, inst->name, (fmi2Status)status,
                           category, escaped);
}

void *adapter_allocate(const Instance *inst, size_t n, size_t size) {
    return inst->callbacks.allocateMemory ? inst->callbacks.allocateMemory(n, size) : calloc(n, size);
}

void adapter_release(const Instance *inst, void *p) {
    if (!p) return;
    if (inst->callbacks.freeMemory) inst->callbacks.freeMemory(p);
    else free(p);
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
    inst = (Instance *)adapter_allocate(&probe, 1, sizeof(Instance));
    if (!inst) {
        log_message(&probe, fmi2Error, "%s: fmi2Instantiate: out of memory", MODEL_IDENTIFIER_STRING);
        return NULL;
    }
    memset(inst, 0, sizeof *inst);
    inst->callbacks = *functions;
    inst->logging_on = loggingOn;
    inst->name = duplicate(inst, instanceName);
    inst->data = (unsigned char *)adapter_allocate(inst, MODEL_DATA_SIZE > 0 ? MODEL_DATA_SIZE : 1,
                                                   1);
    inst->scratch = (unsigned char *)adapter_allocate(
        inst, MODEL_SCRATCH_SIZE > 0 ? MODEL_SCRATCH_SIZE : 1, 1);
    attach_context(inst);
    if (!inst->name || !inst->data || !inst->scratch || set_start_values(inst) != 0) {
        log_message(&probe, fmi2Error, "%s: fmi2Instantiate: out of memory", MODEL_IDENTIFIER_STRING);
        free_strings(inst, inst->strings);
        adapter_release(inst, inst->scratch);
        adapter_release(inst, inst->data);
        adapter_release(inst, inst->name);
        adapter_release(&probe, inst);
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
    adapter_release(inst, inst->scratch);
    adapter_release(inst, inst->data);
    adapter_release(inst, inst->name);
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
        if (!v || !readable(inst, function, v, MASK_GET, MASK_GET_START)) return fmi2Error;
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
    return tunables_changed(inst, changed) == 0 ? fmi2OK : fmi2Error;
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
        if (!v || !readable(inst, "fmi2GetString", v, MASK_GET, MASK_GET_START))
            return fmi2Error;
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
        adapter_release(inst, inst->strings[vr[i]]);
        inst->strings[vr[i]] = copy;
        changed = changed || v->causality == CAUSALITY_PARAMETER;
    }
    return tunables_changed(inst, changed) == 0 ? fmi2OK : fmi2Error;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    Instance *inst = INSTANCE(c);
    if (!allowed(inst, "fmi2GetFMUstate", MASK_FMU_STATE)) return fmi2Error;
    if (!FMUstate) return fmi2Error;
    return snapshot_take(inst, "fmi2GetFMUstate", (Snapshot **)FMUstate) == 0 ? fmi2OK : fmi2Error;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    Instance *inst = INSTANCE(c);
    if (!allowed(inst, "fmi2SetFMUstate", MASK_FMU_STATE)) return fmi2Error;
    return snapshot_restore(inst, "fmi2SetFMUstate", (const Snapshot *)FMUstate) == 0 ? fmi2OK
                                                                                       : fmi2Error;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    Instance *inst = INSTANCE(c);
    if (!inst || !FMUstate) return fmi2Error;
    snapshot_free(inst, (Snapshot *)*FMUstate);
    *FMUstate = NULL;
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    Instance *inst = INSTANCE(c);
    if (!inst || !FMUstate || !size) return fmi2Error;
    *size = serialized_size();
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[],
                                 size_t size) {
    return snapshot_serialize(INSTANCE(c), "fmi2SerializeFMUstate", (const Snapshot *)FMUstate,
                              (unsigned char *)serializedState, size) == 0 ? fmi2OK : fmi2Error;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    Instance *inst = INSTANCE(c);
    if (!inst || !FMUstate) return fmi2Error;
    return snapshot_deserialize(inst, "fmi2DeSerializeFMUstate",
                                (const unsigned char *)serializedState, size,
                                (Snapshot **)FMUstate) == 0 ? fmi2OK : fmi2Error;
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
        inst->last_step_status = STATUS_OK;
        return fmi2OK;
    }
    inst->last_step_status = status == MODEL_DISCARD ? STATUS_DISCARD : STATUS_ERROR;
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
