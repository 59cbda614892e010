/*
 * state_c_host.c - a minimal FMI 2.0 C host that hands serialised FMU states to an FMU
 * (tests/test_state_security.py): the bytes of a saved state are untrusted input, and a C host
 * (Simulink, a Modelica tool) passes them on as they are.
 *
 * usage: state_c_host FMU_DIR MODEL_ID GUID ROUND_TRIP_STEPS OUTPUT_VR STATE_FILE...
 *
 * It instantiates the FMU (extracted to FMU_DIR; binaries/linux64/MODEL_ID.so), then for each
 * STATE_FILE calls fmi2DeSerializeFMUstate with the file's bytes and, if that succeeds,
 * fmi2SetFMUstate, and prints one line "FILE deserialize=S set=S" (S: the fmi2Status, or - if
 * not called). After an fmi2Fatal it calls nothing more (FMI 2.0: no function of that FMU after
 * fmi2Fatal) and exits 0 without freeing. Otherwise, with ROUND_TRIP_STEPS > 0, it initialises
 * the instance, takes steps of 1 ms, serialises the state, records the Real OUTPUT_VR over
 * ROUND_TRIP_STEPS more steps, restores the state from the bytes into a second instance and
 * records the same steps again: "round-trip equal=E steps=N" (E: 1 if every value is bit for bit
 * the same). The state files are read before the FMU is called.
 *
 * A PythonFMU binary is not linked to libpython: run it with LD_PRELOAD=libpython3.X.so,
 * PYTHONHOME and PYTHONPATH (cosim.export.c_host.python_host_environment). Before exit it calls
 * finalizePythonInterpreter() where the binary exports it (PythonFMU issue #229).
 */
#define _POSIX_C_SOURCE 200809L
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#define MAX_FILES 64
#define MAX_STEPS 10000

typedef struct {
    void *library;
    fmi2InstantiateTYPE *instantiate;
    fmi2FreeInstanceTYPE *free_instance;
    fmi2SetupExperimentTYPE *setup_experiment;
    fmi2EnterInitializationModeTYPE *enter_initialization;
    fmi2ExitInitializationModeTYPE *exit_initialization;
    fmi2DoStepTYPE *do_step;
    fmi2GetRealTYPE *get_real;
    fmi2GetFMUstateTYPE *get_state;
    fmi2SetFMUstateTYPE *set_state;
    fmi2FreeFMUstateTYPE *free_state;
    fmi2SerializedFMUstateSizeTYPE *serialized_size;
    fmi2SerializeFMUstateTYPE *serialize;
    fmi2DeSerializeFMUstateTYPE *deserialize;
    fmi2TerminateTYPE *terminate;
} Api;

static void logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
    va_list args;
    (void)env;
    (void)category;
    va_start(args, message);
    fprintf(stderr, "[%s status %d] ", instance ? instance : "?", (int)status);
    vfprintf(stderr, message, args);
    fputc('\n', stderr);
    va_end(args);
}

static void *symbol(void *library, const char *name) {
    void *address = dlsym(library, name);
    if (!address) {
        fprintf(stderr, "error: no symbol %s\n", name);
        exit(1);
    }
    return address;
}

static void finalize(void *library) {
    void (*finalize_python)(void) = (void (*)(void))dlsym(library, "finalizePythonInterpreter");
    if (finalize_python) finalize_python();
}

static char *read_file(const char *path, size_t *size) {
    FILE *f = fopen(path, "rb");
    char *bytes;
    long n;
    if (!f || fseek(f, 0, SEEK_END) != 0 || (n = ftell(f)) < 0 || fseek(f, 0, SEEK_SET) != 0) {
        fprintf(stderr, "error: cannot read %s\n", path);
        exit(1);
    }
    bytes = malloc((size_t)n + 1);
    if (!bytes || fread(bytes, 1, (size_t)n, f) != (size_t)n) {
        fprintf(stderr, "error: cannot read %s\n", path);
        exit(1);
    }
    fclose(f);
    *size = (size_t)n;
    return bytes;
}

static fmi2Component instantiate(const Api *api, const char *name, const char *guid,
                                 const char *resources, const fmi2CallbackFunctions *callbacks) {
    fmi2Component c = api->instantiate(name, fmi2CoSimulation, guid, resources, callbacks, fmi2False,
                                       fmi2True);   /* logging on: the refusals' reasons */
    if (!c) {
        fprintf(stderr, "error: fmi2Instantiate failed\n");
        exit(1);
    }
    return c;
}

static int initialise(const Api *api, fmi2Component c) {
    return api->setup_experiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0) <= fmi2Warning
           && api->enter_initialization(c) <= fmi2Warning
           && api->exit_initialization(c) <= fmi2Warning;
}

/* Steps k0 .. k0 + n - 1 of 1 ms; the output after each into out (NULL: not recorded). */
static int run(const Api *api, fmi2Component c, int k0, int n, fmi2ValueReference vr, double *out) {
    for (int k = k0; k < k0 + n; ++k) {
        if (api->do_step(c, k * 1e-3, 1e-3, fmi2True) > fmi2Warning) return 0;
        if (out && api->get_real(c, &vr, 1, &out[k - k0]) > fmi2Warning) return 0;
    }
    return 1;
}

static int round_trip(const Api *api, fmi2Component c, const char *guid, const char *resources,
                      const fmi2CallbackFunctions *callbacks, int steps, fmi2ValueReference vr) {
    static double first[MAX_STEPS], second[MAX_STEPS];
    fmi2FMUstate state = NULL, restored = NULL;
    fmi2Component other;
    size_t size = 0;
    fmi2Byte *bytes;
    int equal;
    if (!initialise(api, c) || !run(api, c, 0, steps, vr, NULL)
        || api->get_state(c, &state) != fmi2OK || api->serialized_size(c, state, &size) != fmi2OK
        || !(bytes = malloc(size)) || api->serialize(c, state, bytes, size) != fmi2OK
        || !run(api, c, steps, steps, vr, first)) {
        fprintf(stderr, "error: the run to be saved failed\n");
        return 0;
    }
    other = instantiate(api, "restored", guid, resources, callbacks);
    if (api->deserialize(other, bytes, size, &restored) != fmi2OK
        || api->set_state(other, restored) != fmi2OK || !run(api, other, steps, steps, vr, second)) {
        fprintf(stderr, "error: the restored run failed\n");
        return 0;
    }
    equal = memcmp(first, second, (size_t)steps * sizeof first[0]) == 0;
    printf("round-trip equal=%d steps=%d\n", equal, steps);
    api->free_state(c, &state);
    api->free_state(other, &restored);
    api->terminate(other);
    api->free_instance(other);
    free(bytes);
    return 1;
}

int main(int argc, char **argv) {
    char path[4096], resources[4200];
    const char *dir, *id, *guid;
    char *files[MAX_FILES];
    size_t sizes[MAX_FILES];
    int n_files, steps;
    fmi2ValueReference output;
    fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    fmi2Component c;
    Api api;
    if (argc < 6 || argc - 6 > MAX_FILES) {
        fprintf(stderr, "usage: state_c_host FMU_DIR MODEL_ID GUID ROUND_TRIP_STEPS OUTPUT_VR "
                        "STATE_FILE...\n");
        return 2;
    }
    dir = argv[1];
    id = argv[2];
    guid = argv[3];
    steps = atoi(argv[4]);
    output = (fmi2ValueReference)strtoul(argv[5], NULL, 10);
    if (steps < 0 || steps > MAX_STEPS) {
        fprintf(stderr, "error: ROUND_TRIP_STEPS must be in [0, %d]\n", MAX_STEPS);
        return 2;
    }
    n_files = argc - 6;
    for (int i = 0; i < n_files; ++i) files[i] = read_file(argv[6 + i], &sizes[i]);
    snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", dir, id);
    snprintf(resources, sizeof resources, "file://%s/resources", dir);
    if (!(api.library = dlopen(path, RTLD_NOW | RTLD_LOCAL))) {
        fprintf(stderr, "error: cannot load %s: %s\n", path, dlerror());
        return 1;
    }
    api.instantiate = (fmi2InstantiateTYPE *)symbol(api.library, "fmi2Instantiate");
    api.free_instance = (fmi2FreeInstanceTYPE *)symbol(api.library, "fmi2FreeInstance");
    api.setup_experiment = (fmi2SetupExperimentTYPE *)symbol(api.library, "fmi2SetupExperiment");
    api.enter_initialization =
        (fmi2EnterInitializationModeTYPE *)symbol(api.library, "fmi2EnterInitializationMode");
    api.exit_initialization =
        (fmi2ExitInitializationModeTYPE *)symbol(api.library, "fmi2ExitInitializationMode");
    api.do_step = (fmi2DoStepTYPE *)symbol(api.library, "fmi2DoStep");
    api.get_real = (fmi2GetRealTYPE *)symbol(api.library, "fmi2GetReal");
    api.get_state = (fmi2GetFMUstateTYPE *)symbol(api.library, "fmi2GetFMUstate");
    api.set_state = (fmi2SetFMUstateTYPE *)symbol(api.library, "fmi2SetFMUstate");
    api.free_state = (fmi2FreeFMUstateTYPE *)symbol(api.library, "fmi2FreeFMUstate");
    api.serialized_size =
        (fmi2SerializedFMUstateSizeTYPE *)symbol(api.library, "fmi2SerializedFMUstateSize");
    api.serialize = (fmi2SerializeFMUstateTYPE *)symbol(api.library, "fmi2SerializeFMUstate");
    api.deserialize = (fmi2DeSerializeFMUstateTYPE *)symbol(api.library, "fmi2DeSerializeFMUstate");
    api.terminate = (fmi2TerminateTYPE *)symbol(api.library, "fmi2Terminate");

    c = instantiate(&api, "host", guid, resources, &callbacks);
    for (int i = 0; i < n_files; ++i) {
        fmi2FMUstate state = NULL;
        fmi2Status read = api.deserialize(c, files[i], sizes[i], &state), set = fmi2OK;
        int called_set = read == fmi2OK;
        if (called_set) set = api.set_state(c, state);
        if (called_set) printf("%s deserialize=%d set=%d\n", argv[6 + i], (int)read, (int)set);
        else printf("%s deserialize=%d set=-\n", argv[6 + i], (int)read);
        fflush(stdout);
        if (read == fmi2Fatal || set == fmi2Fatal) {
            finalize(api.library);   /* nothing more of this FMU is called */
            return 0;
        }
        if (state) api.free_state(c, &state);
    }
    if (steps > 0 && !round_trip(&api, c, guid, resources, &callbacks, steps, output)) return 1;
    api.free_instance(c);
    finalize(api.library);
    return 0;
}
