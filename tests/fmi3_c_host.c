/*
 * fmi3_c_host.c - a minimal FMI 3.0 co-simulation host in C: the closed loop of the native
 * FMI 3.0 FMUs on the platforms Python cannot load them on here. tests/test_native_fmi3.py
 * compiles it with aarch64-linux-gnu-gcc (run under qemu-aarch64 on the aarch64-linux binaries)
 * and with MinGW-w64 (run under Wine on the x86_64-windows DLLs), and natively as a check of the
 * host itself.
 *
 * It loads the plant and the controller binaries of two extracted FMUs
 * (binaries/<platform tuple>/ID.so or .dll, the tuple of the platform it was compiled for) and
 * steps them in Gauss-Seidel order as cosim/master/cosimulation.py does: plant outputs at t_k ->
 * controller inputs -> controller doStep -> controller output -> plant input -> plant doStep.
 * It prints one line "steps=N time=T peak_tendon_force=F peak_actuator_force=U", preceded with
 * --trajectory by one line "t_k tendon_force actuator_force" (%.17g) per step.
 *
 * usage: fmi3_c_host [--trajectory] STEPS STEP_SIZE
 *            PLANT_DIR PLANT_ID PLANT_TOKEN CONTROLLER_DIR CONTROLLER_ID CONTROLLER_TOKEN
 *            N_IN  (PLANT_OUT_VR CONTROLLER_IN_VR) x N_IN
 *            CONTROLLER_OUT_VR PLANT_IN_VR  PLANT_TENDON_FORCE_VR
 *            N_SET (CONTROLLER_FLOAT64_VR VALUE) x N_SET
 * (the arguments of tests/pythonfmu_c_host.c, with the instantiation tokens for the GUIDs).
 */
#if !defined _WIN32
#define _POSIX_C_SOURCE 200809L
#endif
#include <stdbool.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#if defined _WIN32
#include <windows.h>
typedef HMODULE Library;
#define PLATFORM_BINARY "%s/binaries/x86_64-windows/%s.dll"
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
#if defined __aarch64__
#define PLATFORM_BINARY "%s/binaries/aarch64-linux/%s.so"
#else
#define PLATFORM_BINARY "%s/binaries/x86_64-linux/%s.so"
#endif
static Library open_library(const char *path) { return dlopen(path, RTLD_NOW | RTLD_LOCAL); }
static void *library_symbol(Library library, const char *name) { return dlsym(library, name); }
static const char *library_error(void) { return dlerror(); }
#endif

#include "fmi3Functions.h"

#define MAX_CONNECTIONS 32
#define MAX_SETTINGS 64

typedef struct {
    const char *name;
    Library library;
    fmi3Instance instance;
    fmi3InstantiateCoSimulationTYPE *instantiate;
    fmi3FreeInstanceTYPE *free_instance;
    fmi3EnterInitializationModeTYPE *enter_initialization;
    fmi3ExitInitializationModeTYPE *exit_initialization;
    fmi3GetFloat64TYPE *get_float64;
    fmi3SetFloat64TYPE *set_float64;
    fmi3DoStepTYPE *do_step;
    fmi3TerminateTYPE *terminate;
} Fmu;

/* The instance environment is the FMU's name: FMI 3.0 passes no instance name to the logger. */
static void log_message(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category,
                        fmi3String message) {
    (void)category;
    if (status != fmi3OK) fprintf(stderr, "[%s status %d] %s\n", (const char *)env, (int)status,
                                  message);
}

static void *symbol(Fmu *fmu, const char *name) {
    void *address = library_symbol(fmu->library, name);
    if (address == NULL) {
        fprintf(stderr, "error: %s: no symbol %s\n", fmu->name, name);
        exit(1);
    }
    return address;
}

static void check(const Fmu *fmu, fmi3Status status, const char *what) {
    if (status > fmi3Warning) {
        fprintf(stderr, "error: %s: %s returned status %d\n", fmu->name, what, (int)status);
        exit(1);
    }
}

static void load(Fmu *fmu, const char *name, const char *dir, const char *id, const char *token) {
    char path[4096];
    char resources[4200];
    fmu->name = name;
    snprintf(path, sizeof path, PLATFORM_BINARY, dir, id);
    fmu->library = open_library(path);
    if (fmu->library == NULL) {
        fprintf(stderr, "error: %s: cannot load %s: %s\n", name, path, library_error());
        exit(1);
    }
    fmu->instantiate = (fmi3InstantiateCoSimulationTYPE *)symbol(fmu, "fmi3InstantiateCoSimulation");
    fmu->free_instance = (fmi3FreeInstanceTYPE *)symbol(fmu, "fmi3FreeInstance");
    fmu->enter_initialization =
        (fmi3EnterInitializationModeTYPE *)symbol(fmu, "fmi3EnterInitializationMode");
    fmu->exit_initialization =
        (fmi3ExitInitializationModeTYPE *)symbol(fmu, "fmi3ExitInitializationMode");
    fmu->get_float64 = (fmi3GetFloat64TYPE *)symbol(fmu, "fmi3GetFloat64");
    fmu->set_float64 = (fmi3SetFloat64TYPE *)symbol(fmu, "fmi3SetFloat64");
    fmu->do_step = (fmi3DoStepTYPE *)symbol(fmu, "fmi3DoStep");
    fmu->terminate = (fmi3TerminateTYPE *)symbol(fmu, "fmi3Terminate");
    snprintf(resources, sizeof resources, "%s/resources/", dir);
    fmu->instance = fmu->instantiate(name, token, resources, false, true, false, false, NULL, 0,
                                     (fmi3InstanceEnvironment)name, log_message, NULL);
    if (fmu->instance == NULL) {
        fprintf(stderr, "error: %s: fmi3InstantiateCoSimulation failed\n", name);
        exit(1);
    }
}

static void step(const Fmu *fmu, double t, double h) {
    fmi3Boolean event = false, terminate = false, early = false;
    fmi3Float64 last = 0.0;
    check(fmu, fmu->do_step(fmu->instance, t, h, true, &event, &terminate, &early, &last),
          "fmi3DoStep");
}

int main(int argc, char **argv) {
    int a = 1;
    int trajectory = 0;
    for (; a < argc && strncmp(argv[a], "--", 2) == 0; ++a) {
        if (strcmp(argv[a], "--trajectory") == 0) {
            trajectory = 1;
        } else {
            fprintf(stderr, "error: unknown option %s\n", argv[a]);
            return 2;
        }
    }
    if (argc - a < 12) {
        fprintf(stderr, "error: too few arguments (see the header of fmi3_c_host.c)\n");
        return 2;
    }
    const long steps = strtol(argv[a++], NULL, 10);
    const double h = strtod(argv[a++], NULL);
    const char *plant_dir = argv[a++], *plant_id = argv[a++], *plant_token = argv[a++];
    const char *ctrl_dir = argv[a++], *ctrl_id = argv[a++], *ctrl_token = argv[a++];
    const int n_in = atoi(argv[a++]);
    if (n_in < 1 || n_in > MAX_CONNECTIONS || argc < a + 2 * n_in + 4) {
        fprintf(stderr, "error: bad connection count %d\n", n_in);
        return 2;
    }
    fmi3ValueReference plant_out[MAX_CONNECTIONS], ctrl_in[MAX_CONNECTIONS];
    for (int i = 0; i < n_in; ++i) {
        plant_out[i] = (fmi3ValueReference)strtoul(argv[a++], NULL, 10);
        ctrl_in[i] = (fmi3ValueReference)strtoul(argv[a++], NULL, 10);
    }
    const fmi3ValueReference ctrl_out = (fmi3ValueReference)strtoul(argv[a++], NULL, 10);
    const fmi3ValueReference plant_in = (fmi3ValueReference)strtoul(argv[a++], NULL, 10);
    const fmi3ValueReference tendon_vr = (fmi3ValueReference)strtoul(argv[a++], NULL, 10);
    const int n_set = atoi(argv[a++]);
    if (n_set < 0 || n_set > MAX_SETTINGS || argc != a + 2 * n_set) {
        fprintf(stderr, "error: bad start value count %d\n", n_set);
        return 2;
    }
    fmi3ValueReference set_vr[MAX_SETTINGS];
    fmi3Float64 set_value[MAX_SETTINGS];
    for (int i = 0; i < n_set; ++i) {
        set_vr[i] = (fmi3ValueReference)strtoul(argv[a++], NULL, 10);
        set_value[i] = strtod(argv[a++], NULL);
    }

    Fmu plant, controller;
    load(&plant, "plant", plant_dir, plant_id, plant_token);
    load(&controller, "controller", ctrl_dir, ctrl_id, ctrl_token);
    if (n_set > 0) {
        check(&controller, controller.set_float64(controller.instance, set_vr, (size_t)n_set,
                                                  set_value, (size_t)n_set), "fmi3SetFloat64");
    }
    check(&plant, plant.enter_initialization(plant.instance, false, 0.0, 0.0, false, 0.0),
          "fmi3EnterInitializationMode");
    check(&controller, controller.enter_initialization(controller.instance, false, 0.0, 0.0, false,
                                                       0.0), "fmi3EnterInitializationMode");
    check(&plant, plant.exit_initialization(plant.instance), "fmi3ExitInitializationMode");
    check(&controller, controller.exit_initialization(controller.instance),
          "fmi3ExitInitializationMode");

    fmi3Float64 y[MAX_CONNECTIONS], u = 0.0, tendon = 0.0;
    double peak_tendon = -1e300, peak_actuator = -1e300, t = 0.0;
    long k;
    for (k = 0; k <= steps; ++k) {
        t = (double)k * h;
        check(&plant, plant.get_float64(plant.instance, &tendon_vr, 1, &tendon, 1),
              "fmi3GetFloat64");
        if (tendon > peak_tendon) peak_tendon = tendon;
        if (k == steps) {
            if (trajectory) printf("%.17g %.17g 0\n", t, tendon);
            break;
        }
        check(&plant, plant.get_float64(plant.instance, plant_out, (size_t)n_in, y, (size_t)n_in),
              "fmi3GetFloat64");
        check(&controller, controller.set_float64(controller.instance, ctrl_in, (size_t)n_in, y,
                                                  (size_t)n_in), "fmi3SetFloat64");
        step(&controller, t, h);
        check(&controller, controller.get_float64(controller.instance, &ctrl_out, 1, &u, 1),
              "fmi3GetFloat64");
        if (trajectory) printf("%.17g %.17g %.17g\n", t, tendon, u);
        if (u > peak_actuator) peak_actuator = u;
        check(&plant, plant.set_float64(plant.instance, &plant_in, 1, &u, 1), "fmi3SetFloat64");
        step(&plant, t, h);
    }
    check(&controller, controller.terminate(controller.instance), "fmi3Terminate");
    check(&plant, plant.terminate(plant.instance), "fmi3Terminate");
    controller.free_instance(controller.instance);
    plant.free_instance(plant.instance);
    printf("steps=%ld time=%.9g peak_tendon_force=%.17g peak_actuator_force=%.17g\n", k, t,
           peak_tendon, peak_actuator);
    fflush(stdout);
    return 0;
}
