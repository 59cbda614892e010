/*
 * fmi3_cs.c - the FMI 3.0 co-simulation wrapper of the native FMUs.
 *
 * The same model (model.h) and the same version-free adapter (adapter.c: instance, logging,
 * value checks, FMU state copies and their serialised form) as the FMI 2.0 wrapper fmi2_cs.c;
 * this file holds only what FMI 3.0 says differently: the function signatures, the state machine
 * of FMI 3.0 section 2.3 (an fmi3Error leaves the instance Terminated, where only Get, the FMU
 * state functions, Reset and FreeInstance remain), the independent variable `time`, and the
 * DoStep outputs. It exports every function fmi3Functions.h declares (FMI 3.0.1 requires it;
 * hosts resolve them all): the model-exchange, scheduled-execution, clock, event-mode,
 * configuration-mode and derivative functions log why they are not available and return
 * fmi3Error. Written for this project in the style of modelica Reference-FMUs'
 * src/fmi3Functions.c; the FMI headers are the standard's, from the fmpy package at build time.
 */
#include <math.h>
#include <stdbool.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "adapter.h"

#if FMI_VERSION != 3
#error "fmi3_cs.c is the FMI 3.0 wrapper: config.h must define FMI_VERSION 3"
#endif

/* ------------------------------------------------------------------------------------------ */
/* States (FMI 3.0 section 2.3 and 4.2; STATE_STEP_COMPLETE is Step Mode)                      */
/* ------------------------------------------------------------------------------------------ */

#define MASK_ENTER_INITIALIZATION STATE_INSTANTIATED
#define MASK_EXIT_INITIALIZATION STATE_INITIALIZATION
#define MASK_DO_STEP STATE_STEP_COMPLETE
#define MASK_TERMINATE STATE_STEP_COMPLETE
#define MASK_RESET (STATE_INSTANTIATED | STATE_INITIALIZATION | STATE_STEP_COMPLETE \
                    | STATE_TERMINATED)
/* Start values (parameters and inputs) may be read in Instantiated (FMI 3.0 2.3.2); every
 * variable from Initialization Mode on, and in Terminated (the last values). */
#define MASK_GET (STATE_INITIALIZATION | STATE_STEP_COMPLETE | STATE_TERMINATED)
#define MASK_GET_START STATE_INSTANTIATED
#define MASK_SET (STATE_INSTANTIATED | STATE_INITIALIZATION | STATE_STEP_COMPLETE)
#define MASK_FMU_STATE (STATE_INSTANTIATED | STATE_INITIALIZATION | STATE_STEP_COMPLETE \
                        | STATE_TERMINATED)

#define INSTANCE(i) ((Instance *)(i))

const char *adapter_state_name(InstanceState state) {
    switch (state) {
    case STATE_INSTANTIATED: return "Instantiated";
    case STATE_INITIALIZATION: return "Initialization Mode";
    case STATE_STEP_COMPLETE: return "Step Mode";
    case STATE_STEP_FAILED: return "Step Mode (failed step)";
    case STATE_TERMINATED: return "Terminated";
    case STATE_ERROR: return "Terminated (error)";
    case STATE_FATAL: return "fatal";
    }
    return "unknown";
}

/* ------------------------------------------------------------------------------------------ */
/* Logging and memory (adapter.h)                                                              */
/* ------------------------------------------------------------------------------------------ */

/* The FMI 3.0 logger takes plain text (no printf format, no instance name): passed as it is.
 * With loggingOn false the FMU must not call it at all (FMI 3.0 2.3.1). */
void adapter_emit(const Instance *inst, int status, const char *category, const char *text) {
    if (!inst || !inst->log_message || !inst->logging_on) return;
    inst->log_message(inst->environment, (fmi3Status)status, category, text);
}

void *adapter_allocate(const Instance *inst, size_t n, size_t size) {
    (void)inst;
    return calloc(n, size);
}

void adapter_release(const Instance *inst, void *p) {
    (void)inst;
    free(p);
}

/* An fmi3Error: the instance is Terminated from now on (FMI 3.0 2.3: "fmi3Error ... the FMU
 * enters the state Terminated"); after fmi3Fatal nothing is allowed. */
static fmi3Status fail(Instance *inst) {
    if (inst && inst->state != STATE_FATAL) inst->state = STATE_TERMINATED;
    return fmi3Error;
}

static fmi3Status check_allowed(Instance *inst, const char *function, int mask) {
    if (!inst) return fmi3Error;
    return allowed(inst, function, mask) ? fmi3OK : fail(inst);
}

/* A function these FMUs do not provide: logged, then fmi3Error. */
static fmi3Status unsupported(fmi3Instance instance, const char *function, const char *why) {
    Instance *inst = INSTANCE(instance);
    if (!inst) return fmi3Error;
    log_message(inst, STATUS_ERROR, "%s: %s is not supported: %s", MODEL_IDENTIFIER_STRING,
                function, why);
    return fail(inst);
}

#define NOT_CO_SIMULATION "this FMU is co-simulation only (no model exchange)"
#define NO_EVENT_MODE "this FMU has no event mode (hasEventMode = false)"
#define NO_CLOCKS "this FMU has no clocks"
#define NO_CONFIGURATION "this FMU has no structural parameters"
#define NO_DERIVATIVES "partial derivatives are not provided"

/* ------------------------------------------------------------------------------------------ */
/* Common functions                                                                            */
/* ------------------------------------------------------------------------------------------ */

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
    Instance *inst = INSTANCE(instance);
    if (!inst || inst->state == STATE_FATAL) return fmi3Error;
    if (nCategories > 0 && !categories) {
        log_message(inst, STATUS_ERROR, "%s: fmi3SetDebugLogging: NULL categories",
                    MODEL_IDENTIFIER_STRING);
        return fail(inst);
    }
    inst->logging_on = loggingOn ? 1 : 0;
    return fmi3OK;
}

/* Log through a host's callback before an instance exists (a refused instantiation). */
static void refuse_instantiation(fmi3InstanceEnvironment environment,
                                 fmi3LogMessageCallback logMessage, const char *text) {
    char message[2 * MESSAGE_SIZE];
    if (!logMessage) return;
    snprintf(message, sizeof message, "%s: %s", MODEL_IDENTIFIER_STRING, text);
    logMessage(environment, fmi3Error, "logStatusError", message);
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible,
                                          fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage) {
    (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible;
    (void)loggingOn;
    refuse_instantiation(instanceEnvironment, logMessage, "fmi3InstantiateModelExchange: "
                         NOT_CO_SIMULATION);
    return NULL;
}

fmi3Instance fmi3InstantiateScheduledExecution(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
    fmi3Boolean visible, fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
    fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
    fmi3LockPreemptionCallback lockPreemption, fmi3UnlockPreemptionCallback unlockPreemption) {
    (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible;
    (void)loggingOn; (void)clockUpdate; (void)lockPreemption; (void)unlockPreemption;
    refuse_instantiation(instanceEnvironment, logMessage, "fmi3InstantiateScheduledExecution: "
                         "this FMU is co-simulation only (no scheduled execution)");
    return NULL;
}

fmi3Instance fmi3InstantiateCoSimulation(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
    fmi3Boolean visible, fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
    fmi3Boolean earlyReturnAllowed, const fmi3ValueReference requiredIntermediateVariables[],
    size_t nRequiredIntermediateVariables, fmi3InstanceEnvironment instanceEnvironment,
    fmi3LogMessageCallback logMessage, fmi3IntermediateUpdateCallback intermediateUpdate) {
    char text[MESSAGE_SIZE];
    Instance *inst;
    (void)resourcePath;   /* no resources are needed */
    (void)visible;
    (void)earlyReturnAllowed;   /* the FMU never returns early */
    (void)requiredIntermediateVariables;
    (void)intermediateUpdate;   /* never called: providesIntermediateUpdate = false */
    if (!instanceName || !instanceName[0]) {
        refuse_instantiation(instanceEnvironment, logMessage,
                             "fmi3InstantiateCoSimulation: missing instance name");
        return NULL;
    }
    if (!instantiationToken || strcmp(instantiationToken, MODEL_GUID) != 0) {
        snprintf(text, sizeof text, "fmi3InstantiateCoSimulation: instantiation token %s does not "
                 "match this binary's %s (modelDescription.xml and binary are from different "
                 "builds)", instantiationToken ? instantiationToken : "(null)", MODEL_GUID);
        refuse_instantiation(instanceEnvironment, logMessage, text);
        return NULL;
    }
    if (eventModeUsed) {
        refuse_instantiation(instanceEnvironment, logMessage, "fmi3InstantiateCoSimulation: "
                             "eventModeUsed = true, but " NO_EVENT_MODE);
        return NULL;
    }
    if (nRequiredIntermediateVariables > 0) {
        refuse_instantiation(instanceEnvironment, logMessage, "fmi3InstantiateCoSimulation: "
                             "requiredIntermediateVariables given, but this FMU has no variable "
                             "with intermediateUpdate = true");
        return NULL;
    }
    inst = (Instance *)calloc(1, sizeof(Instance));
    if (!inst) {
        refuse_instantiation(instanceEnvironment, logMessage,
                             "fmi3InstantiateCoSimulation: out of memory");
        return NULL;
    }
    inst->environment = instanceEnvironment;
    inst->log_message = logMessage;
    inst->logging_on = loggingOn ? 1 : 0;
    inst->name = duplicate(inst, instanceName);
    inst->data = (unsigned char *)calloc(MODEL_DATA_SIZE > 0 ? MODEL_DATA_SIZE : 1, 1);
    inst->scratch = (unsigned char *)calloc(MODEL_SCRATCH_SIZE > 0 ? MODEL_SCRATCH_SIZE : 1, 1);
    attach_context(inst);
    if (!inst->name || !inst->data || !inst->scratch || set_start_values(inst) != 0) {
        refuse_instantiation(instanceEnvironment, logMessage,
                             "fmi3InstantiateCoSimulation: out of memory");
        free_strings(inst, inst->strings);
        free(inst->scratch);
        free(inst->data);
        free(inst->name);
        free(inst);
        return NULL;
    }
    inst->state = STATE_INSTANTIATED;
    log_message(inst, STATUS_OK, "%s: instantiated '%s'", MODEL_IDENTIFIER_STRING, instanceName);
    return inst;
}

void fmi3FreeInstance(fmi3Instance instance) {
    Instance *inst = INSTANCE(instance);
    if (!inst) return;
    free_strings(inst, inst->strings);
    free(inst->scratch);
    free(inst->data);
    free(inst->name);
    memset(inst, 0, sizeof *inst);   /* a stale pointer finds no callback and no state */
    free(inst);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined,
                                       fmi3Float64 tolerance, fmi3Float64 startTime,
                                       fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    Instance *inst = INSTANCE(instance);
    (void)toleranceDefined;
    (void)tolerance;
    if (check_allowed(inst, "fmi3EnterInitializationMode", MASK_ENTER_INITIALIZATION) != fmi3OK)
        return fmi3Error;
    if (!isfinite(startTime) || (stopTimeDefined && !(stopTime >= startTime))) {
        log_message(inst, STATUS_ERROR, "%s: fmi3EnterInitializationMode: startTime = %g, stopTime "
                    "= %g (allowed: finite, stopTime >= startTime)", MODEL_IDENTIFIER_STRING,
                    startTime, stopTime);
        return fail(inst);
    }
    inst->start_time = inst->time = startTime;
    inst->stop_time_defined = stopTimeDefined ? 1 : 0;
    inst->stop_time = stopTime;
    inst->state = STATE_INITIALIZATION;
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    Instance *inst = INSTANCE(instance);
    int valid;
    if (check_allowed(inst, "fmi3ExitInitializationMode", MASK_EXIT_INITIALIZATION) != fmi3OK)
        return fmi3Error;
    collect(inst);
    valid = all_values_allowed(inst);
    valid = valid && model_check_parameters(&inst->context) == MODEL_OK;
    valid = valid && model_initialize(&inst->context, inst->start_time) == MODEL_OK;
    inst->collecting = 0;
    if (!valid) {
        if (inst->reasons > 1)
            log_message(inst, STATUS_ERROR, "%s: fmi3ExitInitializationMode refused: %s (and %d "
                        "more problems above)", MODEL_IDENTIFIER_STRING, inst->reason,
                        inst->reasons - 1);
        else
            log_message(inst, STATUS_ERROR, "%s: fmi3ExitInitializationMode refused: %s",
                        MODEL_IDENTIFIER_STRING, inst->reasons ? inst->reason
                                                               : "initialisation failed");
        return fail(inst);
    }
    inst->time = inst->start_time;
    inst->state = STATE_STEP_COMPLETE;   /* co-simulation without event mode: Step Mode */
    return fmi3OK;
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance) {
    return unsupported(instance, "fmi3EnterEventMode", NO_EVENT_MODE);
}

fmi3Status fmi3Terminate(fmi3Instance instance) {
    Instance *inst = INSTANCE(instance);
    if (check_allowed(inst, "fmi3Terminate", MASK_TERMINATE) != fmi3OK) return fmi3Error;
    inst->state = STATE_TERMINATED;
    return fmi3OK;
}

fmi3Status fmi3Reset(fmi3Instance instance) {
    Instance *inst = INSTANCE(instance);
    if (check_allowed(inst, "fmi3Reset", MASK_RESET) != fmi3OK) return fmi3Error;
    if (set_start_values(inst) != 0) {
        log_message(inst, STATUS_FATAL, "%s: fmi3Reset: out of memory", MODEL_IDENTIFIER_STRING);
        inst->state = STATE_FATAL;
        return fmi3Fatal;
    }
    inst->state = STATE_INSTANTIATED;
    return fmi3OK;
}

/* ------------------------------------------------------------------------------------------ */
/* Getting and setting values                                                                  */
/* ------------------------------------------------------------------------------------------ */

/* The arrays of a Get/Set call: all scalars, so nValues must equal nValueReferences. */
static int arrays_valid(Instance *inst, const char *function, const fmi3ValueReference vr[],
                        size_t nvr, const void *values, size_t n_values) {
    if (nvr != n_values) {
        log_message(inst, STATUS_ERROR, "%s: %s: nValues = %zu, but nValueReferences = %zu (all "
                    "variables are scalars)", MODEL_IDENTIFIER_STRING, function, n_values, nvr);
        return 0;
    }
    if (nvr > 0 && (!vr || !values)) {
        log_message(inst, STATUS_ERROR, "%s: %s: NULL array", MODEL_IDENTIFIER_STRING, function);
        return 0;
    }
    return 1;
}

static fmi3Status get_numbers(Instance *inst, const char *function, const fmi3ValueReference vr[],
                              size_t nvr, VariableType type, void *out, size_t n_values) {
    if (!inst) return fmi3Error;
    if (!arrays_valid(inst, function, vr, nvr, out, n_values)) return fail(inst);
    for (size_t i = 0; i < nvr; ++i) {
        const VariableInfo *v;
        double value;
        if (type == TYPE_REAL && vr[i] == VR_TIME) {   /* the independent variable */
            if (!(inst->state & (MASK_GET | MASK_GET_START))) {
                log_message(inst, STATUS_ERROR, "%s: %s of time must not be called in state '%s'",
                            MODEL_IDENTIFIER_STRING, function, adapter_state_name(inst->state));
                return fail(inst);
            }
            ((fmi3Float64 *)out)[i] = inst->time;
            continue;
        }
        v = lookup(inst, function, vr[i], type);
        if (!v || !readable(inst, function, v, MASK_GET, MASK_GET_START)) return fail(inst);
        value = inst->values[vr[i]];
        if (type == TYPE_REAL) ((fmi3Float64 *)out)[i] = value;
        else if (type == TYPE_INTEGER) ((fmi3Int32 *)out)[i] = (fmi3Int32)value;
        else ((fmi3Boolean *)out)[i] = value != 0.0;
    }
    return fmi3OK;
}

static fmi3Status set_numbers(Instance *inst, const char *function, const fmi3ValueReference vr[],
                              size_t nvr, VariableType type, const void *in, size_t n_values) {
    int changed = 0;
    if (check_allowed(inst, function, MASK_SET) != fmi3OK) return fmi3Error;
    if (!arrays_valid(inst, function, vr, nvr, in, n_values)) return fail(inst);
    for (size_t i = 0; i < nvr; ++i) {
        const VariableInfo *v;
        double value;
        if (type == TYPE_REAL && vr[i] == VR_TIME) {
            log_message(inst, STATUS_ERROR, "%s: %s: time (value reference %u) is the independent "
                        "variable and cannot be set", MODEL_IDENTIFIER_STRING, function,
                        (unsigned)vr[i]);
            return fail(inst);
        }
        v = lookup(inst, function, vr[i], type);
        if (!v || !settable(inst, function, v)) return fail(inst);
        if (type == TYPE_REAL) value = ((const fmi3Float64 *)in)[i];
        else if (type == TYPE_INTEGER) value = (double)((const fmi3Int32 *)in)[i];
        else value = ((const fmi3Boolean *)in)[i] ? 1.0 : 0.0;
        /* a value outside min/max: fmi3Discard, not applied, the instance unchanged (FMI 3.0
         * 2.2.6 allows Discard or Error here; Discard keeps the earlier values usable) */
        if (!value_allowed(inst, v, value)) return fmi3Discard;
        inst->values[vr[i]] = value;
        changed = changed || v->causality == CAUSALITY_PARAMETER;
    }
    return tunables_changed(inst, changed) == 0 ? fmi3OK : fail(inst);
}

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, fmi3Float64 values[], size_t nValues) {
    return get_numbers(INSTANCE(instance), "fmi3GetFloat64", valueReferences, nValueReferences,
                       TYPE_REAL, values, nValues);
}

fmi3Status fmi3GetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, fmi3Int32 values[], size_t nValues) {
    return get_numbers(INSTANCE(instance), "fmi3GetInt32", valueReferences, nValueReferences,
                       TYPE_INTEGER, values, nValues);
}

fmi3Status fmi3GetBoolean(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, fmi3Boolean values[], size_t nValues) {
    return get_numbers(INSTANCE(instance), "fmi3GetBoolean", valueReferences, nValueReferences,
                       TYPE_BOOLEAN, values, nValues);
}

fmi3Status fmi3GetString(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                         size_t nValueReferences, fmi3String values[], size_t nValues) {
    Instance *inst = INSTANCE(instance);
    if (!inst) return fmi3Error;
    if (!arrays_valid(inst, "fmi3GetString", valueReferences, nValueReferences, values, nValues))
        return fail(inst);
    for (size_t i = 0; i < nValueReferences; ++i) {
        const VariableInfo *v = lookup(inst, "fmi3GetString", valueReferences[i], TYPE_STRING);
        if (!v || !readable(inst, "fmi3GetString", v, MASK_GET, MASK_GET_START))
            return fail(inst);
        values[i] = inst->strings[valueReferences[i]];   /* owned by the FMU, never NULL */
    }
    return fmi3OK;
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, const fmi3Float64 values[], size_t nValues) {
    return set_numbers(INSTANCE(instance), "fmi3SetFloat64", valueReferences, nValueReferences,
                       TYPE_REAL, values, nValues);
}

fmi3Status fmi3SetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, const fmi3Int32 values[], size_t nValues) {
    return set_numbers(INSTANCE(instance), "fmi3SetInt32", valueReferences, nValueReferences,
                       TYPE_INTEGER, values, nValues);
}

fmi3Status fmi3SetBoolean(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, const fmi3Boolean values[], size_t nValues) {
    return set_numbers(INSTANCE(instance), "fmi3SetBoolean", valueReferences, nValueReferences,
                       TYPE_BOOLEAN, values, nValues);
}

fmi3Status fmi3SetString(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                         size_t nValueReferences, const fmi3String values[], size_t nValues) {
    Instance *inst = INSTANCE(instance);
    int changed = 0;
    if (check_allowed(inst, "fmi3SetString", MASK_SET) != fmi3OK) return fmi3Error;
    if (!arrays_valid(inst, "fmi3SetString", valueReferences, nValueReferences, values, nValues))
        return fail(inst);
    for (size_t i = 0; i < nValueReferences; ++i) {
        fmi3ValueReference vr = valueReferences[i];
        const VariableInfo *v = lookup(inst, "fmi3SetString", vr, TYPE_STRING);
        char *copy;
        if (!v || !settable(inst, "fmi3SetString", v)) return fail(inst);
        if (!string_allowed(inst, v, values[i])) return fmi3Discard;   /* as a min/max violation */
        copy = duplicate(inst, values[i]);
        if (!copy) {
            log_message(inst, STATUS_ERROR, "%s: fmi3SetString: out of memory",
                        MODEL_IDENTIFIER_STRING);
            return fail(inst);
        }
        free(inst->strings[vr]);
        inst->strings[vr] = copy;
        changed = changed || v->causality == CAUSALITY_PARAMETER;
    }
    return tunables_changed(inst, changed) == 0 ? fmi3OK : fail(inst);
}

/* The types these FMUs have no variable of: an empty call is fine, any value reference is not. */
static fmi3Status no_variable_of_type(fmi3Instance instance, const char *function,
                                      const char *type, const fmi3ValueReference vr[], size_t nvr) {
    Instance *inst = INSTANCE(instance);
    if (!inst) return fmi3Error;
    if (nvr == 0) return fmi3OK;
    log_message(inst, STATUS_ERROR, "%s: %s: there is no %s variable (value reference %u)",
                MODEL_IDENTIFIER_STRING, function, type, vr ? (unsigned)vr[0] : 0u);
    return fail(inst);
}

#define NO_GETTER(T, C)                                                                        \
    fmi3Status fmi3Get##T(fmi3Instance instance, const fmi3ValueReference valueReferences[],   \
                          size_t nValueReferences, C values[], size_t nValues) {               \
        (void)values; (void)nValues;                                                           \
        return no_variable_of_type(instance, "fmi3Get" #T, #T, valueReferences,                \
                                   nValueReferences);                                          \
    }
#define NO_SETTER(T, C)                                                                        \
    fmi3Status fmi3Set##T(fmi3Instance instance, const fmi3ValueReference valueReferences[],   \
                          size_t nValueReferences, const C values[], size_t nValues) {         \
        (void)values; (void)nValues;                                                           \
        return no_variable_of_type(instance, "fmi3Set" #T, #T, valueReferences,                \
                                   nValueReferences);                                          \
    }

NO_GETTER(Float32, fmi3Float32)
NO_GETTER(Int8, fmi3Int8)
NO_GETTER(UInt8, fmi3UInt8)
NO_GETTER(Int16, fmi3Int16)
NO_GETTER(UInt16, fmi3UInt16)
NO_GETTER(UInt32, fmi3UInt32)
NO_GETTER(Int64, fmi3Int64)
NO_GETTER(UInt64, fmi3UInt64)
NO_SETTER(Float32, fmi3Float32)
NO_SETTER(Int8, fmi3Int8)
NO_SETTER(UInt8, fmi3UInt8)
NO_SETTER(Int16, fmi3Int16)
NO_SETTER(UInt16, fmi3UInt16)
NO_SETTER(UInt32, fmi3UInt32)
NO_SETTER(Int64, fmi3Int64)
NO_SETTER(UInt64, fmi3UInt64)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                         size_t nValueReferences, size_t valueSizes[], fmi3Binary values[],
                         size_t nValues) {
    (void)valueSizes; (void)values; (void)nValues;
    return no_variable_of_type(instance, "fmi3GetBinary", "Binary", valueReferences,
                               nValueReferences);
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                         size_t nValueReferences, const size_t valueSizes[],
                         const fmi3Binary values[], size_t nValues) {
    (void)valueSizes; (void)values; (void)nValues;
    return no_variable_of_type(instance, "fmi3SetBinary", "Binary", valueReferences,
                               nValueReferences);
}

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, fmi3Clock values[]) {
    (void)valueReferences; (void)nValueReferences; (void)values;
    return unsupported(instance, "fmi3GetClock", NO_CLOCKS);
}

fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, const fmi3Clock values[]) {
    (void)valueReferences; (void)nValueReferences; (void)values;
    return unsupported(instance, "fmi3SetClock", NO_CLOCKS);
}

/* ------------------------------------------------------------------------------------------ */
/* Dependencies and derivatives                                                                */
/* ------------------------------------------------------------------------------------------ */

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance,
                                               fmi3ValueReference valueReference,
                                               size_t *nDependencies) {
    (void)valueReference; (void)nDependencies;
    return unsupported(instance, "fmi3GetNumberOfVariableDependencies",
                       "providesPerElementDependencies = false (the dependencies are in "
                       "modelDescription.xml)");
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[],
                                       fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[],
                                       fmi3DependencyKind dependencyKinds[], size_t nDependencies) {
    (void)dependent; (void)elementIndicesOfDependent; (void)independents;
    (void)elementIndicesOfIndependents; (void)dependencyKinds; (void)nDependencies;
    return unsupported(instance, "fmi3GetVariableDependencies",
                       "providesPerElementDependencies = false (the dependencies are in "
                       "modelDescription.xml)");
}

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[],
                                        size_t nUnknowns, const fmi3ValueReference knowns[],
                                        size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
                                        fmi3Float64 sensitivity[], size_t nSensitivity) {
    (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed;
    (void)sensitivity; (void)nSensitivity;
    return unsupported(instance, "fmi3GetDirectionalDerivative", NO_DERIVATIVES);
}

fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[],
                                    size_t nUnknowns, const fmi3ValueReference knowns[],
                                    size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
                                    fmi3Float64 sensitivity[], size_t nSensitivity) {
    (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed;
    (void)sensitivity; (void)nSensitivity;
    return unsupported(instance, "fmi3GetAdjointDerivative", NO_DERIVATIVES);
}

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance,
                                    const fmi3ValueReference valueReferences[],
                                    size_t nValueReferences, const fmi3Int32 orders[],
                                    fmi3Float64 values[], size_t nValues) {
    (void)valueReferences; (void)nValueReferences; (void)orders; (void)values; (void)nValues;
    return unsupported(instance, "fmi3GetOutputDerivatives", "maxOutputDerivativeOrder = 0");
}

/* ------------------------------------------------------------------------------------------ */
/* FMU state: the shared snapshot of adapter.c                                                 */
/* ------------------------------------------------------------------------------------------ */

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    Instance *inst = INSTANCE(instance);
    if (check_allowed(inst, "fmi3GetFMUState", MASK_FMU_STATE) != fmi3OK) return fmi3Error;
    if (!FMUState) {
        log_message(inst, STATUS_ERROR, "%s: fmi3GetFMUState: FMUState = NULL",
                    MODEL_IDENTIFIER_STRING);
        return fail(inst);
    }
    return snapshot_take(inst, "fmi3GetFMUState", (Snapshot **)FMUState) == 0 ? fmi3OK
                                                                              : fail(inst);
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) {
    Instance *inst = INSTANCE(instance);
    if (check_allowed(inst, "fmi3SetFMUState", MASK_FMU_STATE) != fmi3OK) return fmi3Error;
    return snapshot_restore(inst, "fmi3SetFMUState", (const Snapshot *)FMUState) == 0
               ? fmi3OK : fail(inst);
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    Instance *inst = INSTANCE(instance);
    if (!inst) return fmi3Error;
    if (!FMUState) return fmi3OK;   /* nothing to free */
    snapshot_free(inst, (Snapshot *)*FMUState);
    *FMUState = NULL;
    return fmi3OK;
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size) {
    Instance *inst = INSTANCE(instance);
    if (!inst) return fmi3Error;
    if (!FMUState || !size) {
        log_message(inst, STATUS_ERROR, "%s: fmi3SerializedFMUStateSize: NULL state or size",
                    MODEL_IDENTIFIER_STRING);
        return fail(inst);
    }
    *size = serialized_size();
    return fmi3OK;
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState,
                                 fmi3Byte serializedState[], size_t size) {
    Instance *inst = INSTANCE(instance);
    if (!inst) return fmi3Error;
    return snapshot_serialize(inst, "fmi3SerializeFMUState", (const Snapshot *)FMUState,
                              serializedState, size) == 0 ? fmi3OK : fail(inst);
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[],
                                   size_t size, fmi3FMUState *FMUState) {
    Instance *inst = INSTANCE(instance);
    if (!inst) return fmi3Error;
    if (!FMUState) {
        log_message(inst, STATUS_ERROR, "%s: fmi3DeserializeFMUState: FMUState = NULL",
                    MODEL_IDENTIFIER_STRING);
        return fail(inst);
    }
    return snapshot_deserialize(inst, "fmi3DeserializeFMUState", serializedState, size,
                                (Snapshot **)FMUState) == 0 ? fmi3OK : fail(inst);
}

/* ------------------------------------------------------------------------------------------ */
/* Configuration, clocks, events (not provided)                                                */
/* ------------------------------------------------------------------------------------------ */

fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) {
    return unsupported(instance, "fmi3EnterConfigurationMode", NO_CONFIGURATION);
}

fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) {
    return unsupported(instance, "fmi3ExitConfigurationMode", NO_CONFIGURATION);
}

fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, fmi3Float64 intervals[],
                                  fmi3IntervalQualifier qualifiers[]) {
    (void)valueReferences; (void)nValueReferences; (void)intervals; (void)qualifiers;
    return unsupported(instance, "fmi3GetIntervalDecimal", NO_CLOCKS);
}

fmi3Status fmi3GetIntervalFraction(fmi3Instance instance,
                                   const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, fmi3UInt64 counters[],
                                   fmi3UInt64 resolutions[], fmi3IntervalQualifier qualifiers[]) {
    (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions;
    (void)qualifiers;
    return unsupported(instance, "fmi3GetIntervalFraction", NO_CLOCKS);
}

fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, fmi3Float64 shifts[]) {
    (void)valueReferences; (void)nValueReferences; (void)shifts;
    return unsupported(instance, "fmi3GetShiftDecimal", NO_CLOCKS);
}

fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, fmi3UInt64 counters[],
                                fmi3UInt64 resolutions[]) {
    (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions;
    return unsupported(instance, "fmi3GetShiftFraction", NO_CLOCKS);
}

fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, const fmi3Float64 intervals[]) {
    (void)valueReferences; (void)nValueReferences; (void)intervals;
    return unsupported(instance, "fmi3SetIntervalDecimal", NO_CLOCKS);
}

fmi3Status fmi3SetIntervalFraction(fmi3Instance instance,
                                   const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, const fmi3UInt64 counters[],
                                   const fmi3UInt64 resolutions[]) {
    (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions;
    return unsupported(instance, "fmi3SetIntervalFraction", NO_CLOCKS);
}

fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, const fmi3Float64 shifts[]) {
    (void)valueReferences; (void)nValueReferences; (void)shifts;
    return unsupported(instance, "fmi3SetShiftDecimal", NO_CLOCKS);
}

fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, const fmi3UInt64 counters[],
                                const fmi3UInt64 resolutions[]) {
    (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions;
    return unsupported(instance, "fmi3SetShiftFraction", NO_CLOCKS);
}

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance) {
    return unsupported(instance, "fmi3EvaluateDiscreteStates", NO_EVENT_MODE);
}

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation,
                                    fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged,
                                    fmi3Boolean *nextEventTimeDefined, fmi3Float64 *nextEventTime) {
    (void)discreteStatesNeedUpdate; (void)terminateSimulation;
    (void)nominalsOfContinuousStatesChanged; (void)valuesOfContinuousStatesChanged;
    (void)nextEventTimeDefined; (void)nextEventTime;
    return unsupported(instance, "fmi3UpdateDiscreteStates", NO_EVENT_MODE);
}

/* ------------------------------------------------------------------------------------------ */
/* Model exchange and scheduled execution (not provided)                                       */
/* ------------------------------------------------------------------------------------------ */

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) {
    return unsupported(instance, "fmi3EnterContinuousTimeMode", NOT_CO_SIMULATION);
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance,
                                       fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode,
                                       fmi3Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint; (void)enterEventMode; (void)terminateSimulation;
    return unsupported(instance, "fmi3CompletedIntegratorStep", NOT_CO_SIMULATION);
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) {
    (void)time;
    return unsupported(instance, "fmi3SetTime", NOT_CO_SIMULATION);
}

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[],
                                   size_t nContinuousStates) {
    (void)continuousStates; (void)nContinuousStates;
    return unsupported(instance, "fmi3SetContinuousStates", NOT_CO_SIMULATION);
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[],
                                             size_t nContinuousStates) {
    (void)derivatives; (void)nContinuousStates;
    return unsupported(instance, "fmi3GetContinuousStateDerivatives", NOT_CO_SIMULATION);
}

fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[],
                                  size_t nEventIndicators) {
    (void)eventIndicators; (void)nEventIndicators;
    return unsupported(instance, "fmi3GetEventIndicators", NOT_CO_SIMULATION);
}

fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[],
                                   size_t nContinuousStates) {
    (void)continuousStates; (void)nContinuousStates;
    return unsupported(instance, "fmi3GetContinuousStates", NOT_CO_SIMULATION);
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[],
                                             size_t nContinuousStates) {
    (void)nominals; (void)nContinuousStates;
    return unsupported(instance, "fmi3GetNominalsOfContinuousStates", NOT_CO_SIMULATION);
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators) {
    (void)nEventIndicators;
    return unsupported(instance, "fmi3GetNumberOfEventIndicators", NOT_CO_SIMULATION);
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates) {
    (void)nContinuousStates;
    return unsupported(instance, "fmi3GetNumberOfContinuousStates", NOT_CO_SIMULATION);
}

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime) {
    (void)clockReference; (void)activationTime;
    return unsupported(instance, "fmi3ActivateModelPartition",
                       "this FMU is co-simulation only (no scheduled execution)");
}

/* ------------------------------------------------------------------------------------------ */
/* Co-simulation                                                                               */
/* ------------------------------------------------------------------------------------------ */

fmi3Status fmi3EnterStepMode(fmi3Instance instance) {
    return unsupported(instance, "fmi3EnterStepMode", NO_EVENT_MODE " (Step Mode follows "
                       "fmi3ExitInitializationMode directly)");
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                      fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation,
                      fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    Instance *inst = INSTANCE(instance);
    double tolerance, end;
    int status;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (check_allowed(inst, "fmi3DoStep", MASK_DO_STEP) != fmi3OK) return fmi3Error;
    if (!eventHandlingNeeded || !terminateSimulation || !earlyReturn || !lastSuccessfulTime) {
        log_message(inst, STATUS_ERROR, "%s: fmi3DoStep: NULL output argument",
                    MODEL_IDENTIFIER_STRING);
        return fail(inst);
    }
    *eventHandlingNeeded = false;
    *earlyReturn = false;
    *terminateSimulation = false;
    *lastSuccessfulTime = inst->time;
    if (!(communicationStepSize > 0.0) || !isfinite(communicationStepSize)) {
        log_message(inst, STATUS_ERROR, "%s: fmi3DoStep: communicationStepSize = %.17g (allowed: "
                    "> 0 s)", MODEL_IDENTIFIER_STRING, communicationStepSize);
        return fail(inst);
    }
    tolerance = 1e-8 * fmax(1.0, fabs(inst->time));
    if (!isfinite(currentCommunicationPoint)
        || fabs(currentCommunicationPoint - inst->time) > tolerance) {
        log_message(inst, STATUS_ERROR, "%s: fmi3DoStep: currentCommunicationPoint = %.17g s, but "
                    "the FMU is at t = %.17g s (steps must be contiguous)", MODEL_IDENTIFIER_STRING,
                    currentCommunicationPoint, inst->time);
        return fail(inst);
    }
    end = currentCommunicationPoint + communicationStepSize;
    if (inst->stop_time_defined && end > inst->stop_time + 1e-8 * fmax(1.0, fabs(inst->stop_time))) {
        log_message(inst, STATUS_ERROR, "%s: fmi3DoStep: the step ends at t = %.17g s, after "
                    "stopTime = %.17g s (allowed: up to stopTime)", MODEL_IDENTIFIER_STRING, end,
                    inst->stop_time);
        return fail(inst);
    }
    collect(inst);
    status = model_do_step(&inst->context, currentCommunicationPoint, communicationStepSize);
    inst->collecting = 0;
    if (status == MODEL_OK) {
        inst->time = end;
        inst->last_step_status = STATUS_OK;
        *terminateSimulation = inst->terminate_requested ? true : false;
        *lastSuccessfulTime = end;
        return fmi3OK;
    }
    /* A refused step changed the model memory already, so fmi3Discard ("the state as before the
     * call") cannot be promised: fmi3Error, and the instance is Terminated. */
    inst->last_step_status = STATUS_ERROR;
    log_message(inst, STATUS_ERROR, "%s: fmi3DoStep from t = %.17g s by %.17g s refused: %s",
                MODEL_IDENTIFIER_STRING, currentCommunicationPoint, communicationStepSize,
                inst->reasons ? inst->reason : "the model reported a failure");
    return fail(inst);
}
