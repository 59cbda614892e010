/*
 * status_controller_fmu.c - a user's native FMI 2.0 co-simulation controller whose fmi2DoStep
 * returns FAIL_STATUS (3 = fmi2Error, 4 = fmi2Fatal; a compile-time define) once the step starts
 * after FAIL_TIME seconds. It also checks the host against the FMI 2.0 state machine (section
 * 2.1.3): after fmi2Fatal no function of any existing instance may be called (not even
 * fmi2FreeInstance), after fmi2Error only fmi2Reset and fmi2FreeInstance, fmi2Terminate only
 * after initialisation. A call that breaks that rule prints one line
 * "status_controller: VIOLATION: ..." on stderr (and is refused), so a test sees it.
 *
 * Variables: input tendon_force (vr 0), output actuator_force (vr 1, always 0 N).
 * Built by tests/fmu_factory.py:build_status_controller_fmu (gcc, headers from fmpy's c-code).
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#ifndef FAIL_STATUS
#define FAIL_STATUS fmi2Error
#endif
#ifndef FAIL_TIME
#define FAIL_TIME 0.5
#endif

typedef struct {
    fmi2CallbackFunctions callbacks;
    char name[256];
    fmi2Real values[2];   /* tendon_force, actuator_force */
    int initialised;      /* fmi2ExitInitializationMode returned */
    int error;            /* this instance returned fmi2Error */
} Instance;

static int fatal_seen = 0;   /* some instance of this FMU returned fmi2Fatal */

/* 0 if `name` may be called on `c` now; else print the violation and return 1. */
static int violates(fmi2Component c, const char *name, int allowed_after_error) {
    const Instance *instance = (const Instance *)c;
    if (fatal_seen) {
        fprintf(stderr, "status_controller: VIOLATION: %s called after fmi2Fatal\n", name);
        return 1;
    }
    if (instance != NULL && instance->error && !allowed_after_error) {
        fprintf(stderr, "status_controller: VIOLATION: %s called after fmi2Error\n", name);
        return 1;
    }
    return 0;
}

#define GUARD(c, name, after_error)                                                           \
    do {                                                                                      \
        if (violates((c), (name), (after_error))) return fatal_seen ? fmi2Fatal : fmi2Error;  \
    } while (0)

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) {
    (void)on; (void)n; (void)cat;
    GUARD(c, "fmi2SetDebugLogging", 1);
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String res,
                              const fmi2CallbackFunctions *callbacks, fmi2Boolean visible,
                              fmi2Boolean logging) {
    (void)guid; (void)res; (void)visible; (void)logging;
    /* a new instance after fmi2Fatal is not a call to an existing one: allowed */
    if (type != fmi2CoSimulation || callbacks == NULL) {
        return NULL;
    }
    Instance *instance = calloc(1, sizeof *instance);
    if (instance == NULL) return NULL;
    instance->callbacks = *callbacks;
    snprintf(instance->name, sizeof instance->name, "%s", name ? name : "?");
    return instance;
}

void fmi2FreeInstance(fmi2Component c) {
    if (violates(c, "fmi2FreeInstance", 1)) return;
    free(c);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean td, fmi2Real tol, fmi2Real start,
                               fmi2Boolean sd, fmi2Real stop) {
    (void)td; (void)tol; (void)start; (void)sd; (void)stop;
    GUARD(c, "fmi2SetupExperiment", 0);
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    GUARD(c, "fmi2EnterInitializationMode", 0);
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    GUARD(c, "fmi2ExitInitializationMode", 0);
    ((Instance *)c)->initialised = 1;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    GUARD(c, "fmi2Terminate", 0);
    if (!((Instance *)c)->initialised) {   /* allowed in the stepping states only */
        fprintf(stderr, "status_controller: VIOLATION: fmi2Terminate before initialisation\n");
        return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    GUARD(c, "fmi2Reset", 1);
    Instance *instance = (Instance *)c;
    instance->error = 0;
    instance->initialised = 0;
    memset(instance->values, 0, sizeof instance->values);
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    GUARD(c, "fmi2GetReal", 0);
    const Instance *instance = (const Instance *)c;
    for (size_t i = 0; i < n; ++i) {
        if (vr[i] > 1) return fmi2Error;
        v[i] = instance->values[vr[i]];
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    GUARD(c, "fmi2SetReal", 0);
    Instance *instance = (Instance *)c;
    for (size_t i = 0; i < n; ++i) {
        if (vr[i] != 0) return fmi2Error;
        instance->values[0] = v[i];
    }
    return fmi2OK;
}

#define NO_VARIABLES(kind, type, constness)                                                    \
    fmi2Status fmi2Get##kind(fmi2Component c, const fmi2ValueReference vr[], size_t n,         \
                             type v[]) {                                                       \
        (void)vr; (void)v;                                                                     \
        GUARD(c, "fmi2Get" #kind, 0);                                                          \
        return n == 0 ? fmi2OK : fmi2Error;                                                    \
    }                                                                                          \
    fmi2Status fmi2Set##kind(fmi2Component c, const fmi2ValueReference vr[], size_t n,         \
                             constness type v[]) {                                             \
        (void)vr; (void)v;                                                                     \
        GUARD(c, "fmi2Set" #kind, 0);                                                          \
        return n == 0 ? fmi2OK : fmi2Error;                                                    \
    }
NO_VARIABLES(Integer, fmi2Integer, const)
NO_VARIABLES(Boolean, fmi2Boolean, const)
NO_VARIABLES(String, fmi2String, const)

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_prior) {
    (void)h; (void)no_prior;
    GUARD(c, "fmi2DoStep", 0);
    Instance *instance = (Instance *)c;
    if (t > FAIL_TIME) {
        if (FAIL_STATUS >= fmi2Fatal) {
            fatal_seen = 1;
        } else {
            instance->error = 1;
        }
        /* formatted here: a host's logger need not format (fmpy-based ones cannot) */
        char message[128];
        snprintf(message, sizeof message, "the user controller fails on purpose at t = %g s", t);
        instance->callbacks.logger(instance->callbacks.componentEnvironment, instance->name,
                                   FAIL_STATUS, "logStatusError", message);
        return FAIL_STATUS;
    }
    instance->values[1] = 0.0;
    return fmi2OK;
}

/* Everything else: not supported (capability flags false), but present for the loader. */
#define UNSUPPORTED(c, name)                                                                   \
    do {                                                                                       \
        GUARD(c, name, 0);                                                                     \
        return fmi2Error;                                                                      \
    } while (0)

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) { (void)s; UNSUPPORTED(c, "fmi2GetFMUstate"); }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) { (void)s; UNSUPPORTED(c, "fmi2SetFMUstate"); }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) { (void)s; UNSUPPORTED(c, "fmi2FreeFMUstate"); }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n) {
    (void)s; (void)n; UNSUPPORTED(c, "fmi2SerializedFMUstateSize");
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) {
    (void)s; (void)b; (void)n; UNSUPPORTED(c, "fmi2SerializeFMUstate");
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s) {
    (void)b; (void)n; (void)s; UNSUPPORTED(c, "fmi2DeSerializeFMUstate");
}
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference z[], size_t nz,
                                        const fmi2Real dv[], fmi2Real dz[]) {
    (void)u; (void)nu; (void)z; (void)nz; (void)dv; (void)dz;
    UNSUPPORTED(c, "fmi2GetDirectionalDerivative");
}
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                       const fmi2Integer o[], const fmi2Real v[]) {
    (void)vr; (void)n; (void)o; (void)v; UNSUPPORTED(c, "fmi2SetRealInputDerivatives");
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                        const fmi2Integer o[], fmi2Real v[]) {
    (void)vr; (void)n; (void)o; (void)v; UNSUPPORTED(c, "fmi2GetRealOutputDerivatives");
}
fmi2Status fmi2CancelStep(fmi2Component c) { UNSUPPORTED(c, "fmi2CancelStep"); }
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind k, fmi2Status *v) {
    (void)k; (void)v; UNSUPPORTED(c, "fmi2GetStatus");
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real *v) {
    (void)k; (void)v; UNSUPPORTED(c, "fmi2GetRealStatus");
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind k, fmi2Integer *v) {
    (void)k; (void)v; UNSUPPORTED(c, "fmi2GetIntegerStatus");
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v) {
    (void)k; (void)v; UNSUPPORTED(c, "fmi2GetBooleanStatus");
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind k, fmi2String *v) {
    (void)k; (void)v; UNSUPPORTED(c, "fmi2GetStringStatus");
}
