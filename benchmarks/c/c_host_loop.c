/*
 * c_host_loop.c - a minimal C co-simulation host for the native FMUs (no Python anywhere).
 *
 * Loads the plant and the controller binaries with dlopen, instantiates both and steps them in
 * Gauss-Seidel order at a fixed step, as cosim/master.py does: plant outputs at t -> controller
 * inputs -> controller doStep -> actuator_force -> plant input -> plant doStep. Prints one JSON
 * line with the per-step timings. Used by cosim/native/measure.py; not part of the FMUs.
 *
 * usage: c_host_loop PLANT.so PLANT_GUID CONTROLLER.so CONTROLLER_GUID STEPS STEP_SIZE
 *        VR_PLANT_OUT[5] VR_CONTROLLER_IN[5] VR_PLANT_IN VR_CONTROLLER_OUT VR_SOLVE_TIME
 * (the plant outputs are the controller's inputs, tendon_force first).
 */
#define _POSIX_C_SOURCE 200809L
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "fmi2Functions.h"

typedef struct {
    void *handle;
    fmi2InstantiateTYPE *instantiate;
    fmi2FreeInstanceTYPE *free_instance;
    fmi2SetupExperimentTYPE *setup;
    fmi2EnterInitializationModeTYPE *enter;
    fmi2ExitInitializationModeTYPE *exit_init;
    fmi2GetRealTYPE *get_real;
    fmi2SetRealTYPE *set_real;
    fmi2DoStepTYPE *do_step;
    fmi2TerminateTYPE *terminate;
} Api;

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
    va_list args;
    (void)env;
    (void)category;
    if (status == fmi2OK) return;
    fprintf(stderr, "[%s] ", name);
    va_start(args, message);
    vfprintf(stderr, message, args);
    va_end(args);
    fputc('\n', stderr);
}

static void *symbol(void *handle, const char *name) {
    void *p = dlsym(handle, name);
    if (!p) {
        fprintf(stderr, "missing %s\n", name);
        exit(2);
    }
    return p;
}

static Api load(const char *path) {
    Api api;
    api.handle = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!api.handle) {
        fprintf(stderr, "dlopen %s: %s\n", path, dlerror());
        exit(2);
    }
    api.instantiate = (fmi2InstantiateTYPE *)symbol(api.handle, "fmi2Instantiate");
    api.free_instance = (fmi2FreeInstanceTYPE *)symbol(api.handle, "fmi2FreeInstance");
    api.setup = (fmi2SetupExperimentTYPE *)symbol(api.handle, "fmi2SetupExperiment");
    api.enter = (fmi2EnterInitializationModeTYPE *)symbol(api.handle, "fmi2EnterInitializationMode");
    api.exit_init = (fmi2ExitInitializationModeTYPE *)symbol(api.handle, "fmi2ExitInitializationMode");
    api.get_real = (fmi2GetRealTYPE *)symbol(api.handle, "fmi2GetReal");
    api.set_real = (fmi2SetRealTYPE *)symbol(api.handle, "fmi2SetReal");
    api.do_step = (fmi2DoStepTYPE *)symbol(api.handle, "fmi2DoStep");
    api.terminate = (fmi2TerminateTYPE *)symbol(api.handle, "fmi2Terminate");
    return api;
}

static double now(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

static int compare(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static double quantile(double *sorted, long n, double q) {
    long i = (long)(q * (double)(n - 1) + 0.5);
    return sorted[i < 0 ? 0 : (i >= n ? n - 1 : i)];
}

#define CHECK(call)                                                                 \
    do {                                                                            \
        if ((call) > fmi2Warning) {                                                 \
            fprintf(stderr, "%s failed\n", #call);                                  \
            return 1;                                                               \
        }                                                                           \
    } while (0)

int main(int argc, char **argv) {
    fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    fmi2ValueReference plant_out[5], controller_in[5], plant_in, controller_out, solve_time_vr,
        force_vr;
    Api plant, controller;
    fmi2Component p, c;
    long steps;
    double h, *step_us, *controller_us, *solve_us, peak = 0.0, start, wall;
    if (argc != 20) {
        fprintf(stderr, "usage: see the header of c_host_loop.c\n");
        return 2;
    }
    steps = atol(argv[5]);
    h = atof(argv[6]);
    for (int i = 0; i < 5; ++i) {
        plant_out[i] = (fmi2ValueReference)atoi(argv[7 + i]);
        controller_in[i] = (fmi2ValueReference)atoi(argv[12 + i]);
    }
    plant_in = (fmi2ValueReference)atoi(argv[17]);
    controller_out = (fmi2ValueReference)atoi(argv[18]);
    solve_time_vr = (fmi2ValueReference)atoi(argv[19]);
    force_vr = plant_out[0];
    plant = load(argv[1]);
    controller = load(argv[3]);
    p = plant.instantiate("plant", fmi2CoSimulation, argv[2], "", &callbacks, fmi2False, fmi2False);
    c = controller.instantiate("controller", fmi2CoSimulation, argv[4], "", &callbacks, fmi2False,
                               fmi2False);
    if (!p || !c) return 1;
    CHECK(plant.setup(p, fmi2False, 0.0, 0.0, fmi2False, 0.0));
    CHECK(controller.setup(c, fmi2False, 0.0, 0.0, fmi2False, 0.0));
    CHECK(plant.enter(p));
    CHECK(controller.enter(c));
    CHECK(plant.exit_init(p));
    CHECK(controller.exit_init(c));
    step_us = (double *)calloc((size_t)steps, sizeof(double));
    controller_us = (double *)calloc((size_t)steps, sizeof(double));
    solve_us = (double *)calloc((size_t)steps, sizeof(double));
    start = now();
    for (long k = 0; k < steps; ++k) {
        double y[5], u, t = (double)k * h, t0 = now(), t1, solve, force;
        CHECK(plant.get_real(p, plant_out, 5, y));
        CHECK(controller.set_real(c, controller_in, 5, y));
        CHECK(controller.do_step(c, t, h, fmi2True));
        CHECK(controller.get_real(c, &controller_out, 1, &u));
        t1 = now();
        CHECK(plant.set_real(p, &plant_in, 1, &u));
        CHECK(plant.do_step(p, t, h, fmi2True));
        step_us[k] = 1e6 * (now() - t0);
        controller_us[k] = 1e6 * (t1 - t0);
        CHECK(controller.get_real(c, &solve_time_vr, 1, &solve));
        solve_us[k] = 1e6 * solve;
        CHECK(plant.get_real(p, &force_vr, 1, &force));
        if (force > peak) peak = force;
    }
    wall = now() - start;
    qsort(step_us, (size_t)steps, sizeof(double), compare);
    qsort(controller_us, (size_t)steps, sizeof(double), compare);
    qsort(solve_us, (size_t)steps, sizeof(double), compare);
    printf("{\"steps\": %ld, \"wall_time_s\": %.6f, \"real_time_factor\": %.3f, "
           "\"loop_step_us\": {\"median\": %.3f, \"p99\": %.3f, \"max\": %.3f}, "
           "\"controller_step_us\": {\"median\": %.3f, \"p99\": %.3f, \"max\": %.3f}, "
           "\"solve_time_us\": {\"median\": %.3f, \"p99\": %.3f, \"max\": %.3f}, "
           "\"peak_tendon_force_N\": %.9f}\n",
           steps, wall, (double)steps * h / wall, quantile(step_us, steps, 0.5),
           quantile(step_us, steps, 0.99), step_us[steps - 1], quantile(controller_us, steps, 0.5),
           quantile(controller_us, steps, 0.99), controller_us[steps - 1],
           quantile(solve_us, steps, 0.5), quantile(solve_us, steps, 0.99), solve_us[steps - 1],
           peak);
    plant.terminate(p);
    controller.terminate(c);
    plant.free_instance(p);
    controller.free_instance(c);
    free(step_us);
    free(controller_us);
    free(solve_us);
    dlclose(plant.handle);
    dlclose(controller.handle);
    return 0;
}
