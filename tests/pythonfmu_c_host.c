/*
 * pythonfmu_c_host.c - a minimal non-Python FMI 2.0 co-simulation host, used by
 * tests/test_other_masters.py to check the recipe of docs/other-tools.md for tools that are not
 * Python programs (Simulink, Modelica tools, the FMU Compliance Checker): the PythonFMU binary
 * of an FMU is not linked to libpython, so the host process needs LD_PRELOAD=libpython3.X.so,
 * PYTHONHOME and PYTHONPATH. Compiled for win64 (MinGW) it is also the Windows host of
 * tests/test_native_win64.py, which runs the native FMUs' win64 DLLs under Wine.
 *
 * It loads the plant and the controller binaries (extracted FMUs; binaries/linux64/ID.so, on
 * Windows binaries/win64/ID.dll) and steps them in Gauss-Seidel order as cosim/master.py does:
 * plant outputs at t_k -> controller inputs -> controller doStep -> controller output -> plant
 * input -> plant doStep. It prints one line:
 * "steps=N time=T peak_tendon_force=F peak_actuator_force=U".
 *
 * usage: pythonfmu_c_host [--trajectory] [--no-finalize] [--abandon] STEPS STEP_SIZE
 *            PLANT_DIR PLANT_ID PLANT_GUID CONTROLLER_DIR CONTROLLER_ID CONTROLLER_GUID
 *            N_IN  (PLANT_OUT_VR CONTROLLER_IN_VR) x N_IN
 *            CONTROLLER_OUT_VR PLANT_IN_VR  PLANT_TENDON_FORCE_VR
 *            N_SET (CONTROLLER_REAL_VR VALUE) x N_SET
 * The first connected plant output is the tendon force. DIR is the folder an FMU was extracted
 * to; ID its modelIdentifier. With --trajectory, one line "t_k tendon_force actuator_force"
 * (%.17g) per step precedes the summary: the tendon force at t_k and the actuator force the
 * controller computed from it for [t_k, t_k+1) (0 in the last line: no step follows).
 *
 * Before exit it calls the exported finalizePythonInterpreter() of the binaries: PythonFMU
 * 0.6.4 .. 0.7.0 otherwise touch freed memory at exit (PythonFMU issue #229).
 *
 * --no-finalize: do not call finalizePythonInterpreter(), as a host that does not know PythonFMU
 *     (Simulink, Dymola, OMSimulator, the FMU Compliance Checker): the interpreter is then
 *     finalised by PythonFMU's static destructor inside exit(), after CasADi's static objects are
 *     gone, so no CasADi object may be left for that finalisation to destroy.
 * --abandon: neither fmi2Terminate nor fmi2FreeInstance (what FMI 2.0 requires after fmi2Fatal:
 *     no further call to any instance of that FMU); the instances are still alive at exit.
 */
#if !defined _WIN32
#define _POSIX_C_SOURCE 200809L
#endif
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#if defined _WIN32
#include <windows.h>
typedef HMODULE Library;
#define PLATFORM_BINARY "%s/binaries/win64/%s.dll"
static Library open_library(const char *path) { return LoadLibraryA(path); }
static void *library_symbol(Library library, const char *name) {
    return (void *)GetProcAddress(library, name);
}
static const char *library_error(void) {
    static char text[64];
    snprintf(text, sizeof text, "Windows error %lu", (unsigned long)GetLastError());
    return text;
}
#else
#include <dlfcn.h>
typedef void *Library;
#define PLATFORM_BINARY "%s/binaries/linux64/%s.so"
static Library open_library(const char *path) { return dlopen(path, RTLD_NOW | RTLD_LOCAL); }
static void *library_symbol(Library library, const char *name) { return dlsym(library, name); }
static const char *library_error(void) { return dlerror(); }
#endif

#include "fmi2Functions.h"

#define MAX_CONNECTIONS 32
#define MAX_SETTINGS 64

typedef struct {
    const char *name;
    Library library;
    fmi2Component instance;
    fmi2InstantiateTYPE *instantiate;
    fmi2FreeInstanceTYPE *free_instance;
    fmi2SetupExperimentTYPE *setup_experiment;
    fmi2EnterInitializationModeTYPE *enter_initialization;
    fmi2ExitInitializationModeTYPE *exit_initialization;
    fmi2GetRealTYPE *get_real;
    fmi2SetRealTYPE *set_real;
    fmi2DoStepTYPE *do_step;
    fmi2TerminateTYPE *terminate;
} Fmu;

static void logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
    (void)env;
    (void)category;
    if (status == fmi2OK) {
        return;
    }
    va_list args;
    va_start(args, message);
    fprintf(stderr, "[%s status %d] ", instance ? instance : "?", (int)status);
    vfprintf(stderr, message, args);
    fputc('\n', stderr);
    va_end(args);
}

static void *symbol(Fmu *fmu, const char *name) {
    void *address = library_symbol(fmu->library, name);
    if (address == NULL) {
        fprintf(stderr, "error: %s: no symbol %s\n", fmu->name, name);
        exit(1);
    }
    return address;
}

static void check(const Fmu *fmu, fmi2Status status, const char *what) {
    if (status > fmi2Warning) {
        fprintf(stderr, "error: %s: %s returned status %d\n", fmu->name, what, (int)status);
        exit(1);
    }
}

static void load(Fmu *fmu, const char *name, const char *dir, const char *id, const char *guid,
                 const fmi2CallbackFunctions *callbacks) {
    char path[4096];
    char resources[4200];
    fmu->name = name;
    snprintf(path, sizeof path, PLATFORM_BINARY, dir, id);
    fmu->library = open_library(path);
    if (fmu->library == NULL) {
        fprintf(stderr, "error: %s: cannot load %s: %s\n", name, path, library_error());
        exit(1);
    }
    fmu->instantiate = (fmi2InstantiateTYPE *)symbol(fmu, "fmi2Instantiate");
    fmu->free_instance = (fmi2FreeInstanceTYPE *)symbol(fmu, "fmi2FreeInstance");
    fmu->setup_experiment = (fmi2SetupExperimentTYPE *)symbol(fmu, "fmi2SetupExperiment");
    fmu->enter_initialization =
        (fmi2EnterInitializationModeTYPE *)symbol(fmu, "fmi2EnterInitializationMode");
    fmu->exit_initialization =
        (fmi2ExitInitializationModeTYPE *)symbol(fmu, "fmi2ExitInitializationMode");
    fmu->get_real = (fmi2GetRealTYPE *)symbol(fmu, "fmi2GetReal");
    fmu->set_real = (fmi2SetRealTYPE *)symbol(fmu, "fmi2SetReal");
    fmu->do_step = (fmi2DoStepTYPE *)symbol(fmu, "fmi2DoStep");
    fmu->terminate = (fmi2TerminateTYPE *)symbol(fmu, "fmi2Terminate");
    snprintf(resources, sizeof resources, "file://%s/resources", dir);
    fmu->instance = fmu->instantiate(name, fmi2CoSimulation, guid, resources, callbacks, fmi2False,
                                     fmi2True);
    if (fmu->instance == NULL) {
        fprintf(stderr, "error: %s: fmi2Instantiate failed\n", name);
        exit(1);
    }
}

static void finalize_python(Fmu *fmu) {
    void (*finalize)(void) =
        (void (*)(void))library_symbol(fmu->library, "finalizePythonInterpreter");
    if (finalize != NULL) {
        finalize();
    }
}

int main(int argc, char **argv) {
    int a = 1;
    int trajectory = 0, finalize = 1, release = 1;
    for (; a < argc && strncmp(argv[a], "--", 2) == 0; ++a) {
        if (strcmp(argv[a], "--trajectory") == 0) {
            trajectory = 1;
        } else if (strcmp(argv[a], "--no-finalize") == 0) {
            finalize = 0;
        } else if (strcmp(argv[a], "--abandon") == 0) {
            release = 0;
        } else {
            fprintf(stderr, "error: unknown option %s\n", argv[a]);
            return 2;
        }
    }
    if (argc - a < 12) {
        fprintf(stderr, "error: too few arguments (see the header of pythonfmu_c_host.c)\n");
        return 2;
    }
    const long steps = strtol(argv[a++], NULL, 10);
    const double h = strtod(argv[a++], NULL);
    const char *plant_dir = argv[a++], *plant_id = argv[a++], *plant_guid = argv[a++];
    const char *ctrl_dir = argv[a++], *ctrl_id = argv[a++], *ctrl_guid = argv[a++];
    const int n_in = atoi(argv[a++]);
    if (n_in < 1 || n_in > MAX_CONNECTIONS || argc < a + 2 * n_in + 4) {
        fprintf(stderr, "error: bad connection count %d\n", n_in);
        return 2;
    }
    fmi2ValueReference plant_out[MAX_CONNECTIONS], ctrl_in[MAX_CONNECTIONS];
    for (int i = 0; i < n_in; ++i) {
        plant_out[i] = (fmi2ValueReference)strtoul(argv[a++], NULL, 10);
        ctrl_in[i] = (fmi2ValueReference)strtoul(argv[a++], NULL, 10);
    }
    const fmi2ValueReference ctrl_out = (fmi2ValueReference)strtoul(argv[a++], NULL, 10);
    const fmi2ValueReference plant_in = (fmi2ValueReference)strtoul(argv[a++], NULL, 10);
    const fmi2ValueReference tendon_vr = (fmi2ValueReference)strtoul(argv[a++], NULL, 10);
    const int n_set = atoi(argv[a++]);
    if (n_set < 0 || n_set > MAX_SETTINGS || argc != a + 2 * n_set) {
        fprintf(stderr, "error: bad start value count %d\n", n_set);
        return 2;
    }
    fmi2ValueReference set_vr[MAX_SETTINGS];
    fmi2Real set_value[MAX_SETTINGS];
    for (int i = 0; i < n_set; ++i) {
        set_vr[i] = (fmi2ValueReference)strtoul(argv[a++], NULL, 10);
        set_value[i] = strtod(argv[a++], NULL);
    }

    const fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    Fmu plant, controller;
    load(&plant, "plant", plant_dir, plant_id, plant_guid, &callbacks);
    load(&controller, "controller", ctrl_dir, ctrl_id, ctrl_guid, &callbacks);
    check(&plant, plant.setup_experiment(plant.instance, fmi2False, 0.0, 0.0, fmi2False, 0.0),
          "fmi2SetupExperiment");
    check(&controller,
          controller.setup_experiment(controller.instance, fmi2False, 0.0, 0.0, fmi2False, 0.0),
          "fmi2SetupExperiment");
    if (n_set > 0) {
        check(&controller, controller.set_real(controller.instance, set_vr, (size_t)n_set, set_value),
              "fmi2SetReal");
    }
    check(&plant, plant.enter_initialization(plant.instance), "fmi2EnterInitializationMode");
    check(&controller, controller.enter_initialization(controller.instance),
          "fmi2EnterInitializationMode");
    check(&plant, plant.exit_initialization(plant.instance), "fmi2ExitInitializationMode");
    check(&controller, controller.exit_initialization(controller.instance),
          "fmi2ExitInitializationMode");

    fmi2Real y[MAX_CONNECTIONS], u = 0.0, tendon = 0.0;
    double peak_tendon = -1e300, peak_actuator = -1e300, t = 0.0;
    long k;
    for (k = 0; k <= steps; ++k) {
        t = (double)k * h;
        check(&plant, plant.get_real(plant.instance, &tendon_vr, 1, &tendon), "fmi2GetReal");
        if (tendon > peak_tendon) {
            peak_tendon = tendon;
        }
        if (k == steps) {
            if (trajectory) {
                printf("%.17g %.17g 0\n", t, tendon);
            }
            break;
        }
        check(&plant, plant.get_real(plant.instance, plant_out, (size_t)n_in, y), "fmi2GetReal");
        check(&controller, controller.set_real(controller.instance, ctrl_in, (size_t)n_in, y),
              "fmi2SetReal");
        check(&controller, controller.do_step(controller.instance, t, h, fmi2True), "fmi2DoStep");
        check(&controller, controller.get_real(controller.instance, &ctrl_out, 1, &u), "fmi2GetReal");
        if (trajectory) {
            printf("%.17g %.17g %.17g\n", t, tendon, u);
        }
        if (u > peak_actuator) {
            peak_actuator = u;
        }
        check(&plant, plant.set_real(plant.instance, &plant_in, 1, &u), "fmi2SetReal");
        check(&plant, plant.do_step(plant.instance, t, h, fmi2True), "fmi2DoStep");
    }
    if (release) {
        check(&controller, controller.terminate(controller.instance), "fmi2Terminate");
        check(&plant, plant.terminate(plant.instance), "fmi2Terminate");
        controller.free_instance(controller.instance);
        plant.free_instance(plant.instance);
    }
    printf("steps=%ld time=%.9g peak_tendon_force=%.17g peak_actuator_force=%.17g\n", k, t,
           peak_tendon, peak_actuator);
    fflush(stdout);
    if (finalize) {
        finalize_python(&controller);
        finalize_python(&plant);
    }
    return 0;
}
