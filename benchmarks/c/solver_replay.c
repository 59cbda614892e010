/*
 * solver_replay.c - time NMPC solver libraries with the nlpsol ABI (nmpc_solver: x0 p lbx ubx lbg
 * ubg lam_x0 lam_g0 -> x f g lam_x lam_g lam_p) on recorded problems, from C (no Python).
 *
 * usage: solver_replay PASSES LIB_1 DATA_1 [LIB_2 DATA_2 ...]
 * DATA: int32 n_w n_g n_p count, then count records of doubles
 *       x0[n_w] p[n_p] lbx[n_w] ubx[n_w] lbg[n_g] ubg[n_g] lam_x0[n_w] lam_g0[n_g].
 * The libraries are called in turn on their record i (interleaved, so that they share the machine's
 * load), PASSES times over all records. Prints one JSON object: per library the wall time of each
 * call [ns] and the number of calls that returned non-zero. Used by benchmarks/solvers.py; the
 * callgrind figures run it under valgrind with --toggle-collect=nmpc_solver.
 */
#define _POSIX_C_SOURCE 200809L
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

typedef long long int casadi_int;
typedef int (*solver_fn)(const double **, double **, casadi_int *, double *, int);
typedef int (*work_fn)(casadi_int *, casadi_int *, casadi_int *, casadi_int *);
typedef int (*checkout_fn)(void);
typedef void (*void_fn)(void);
typedef void (*release_fn)(int);

typedef struct {
    int n_w, n_g, n_p, count;
    double *records;
    solver_fn solve;
    release_fn release;
    void_fn decref;
    int mem;
    casadi_int *iw;
    double *w;
    const double **arg;
    double **res;
    double *x, *f, *g, *lam_x, *lam_g;
    long long *ns;
    int failures;
} Lib;

static void *symbol(void *handle, const char *name) {
    void *p = dlsym(handle, name);
    if (!p) {
        fprintf(stderr, "missing %s\n", name);
        exit(2);
    }
    return p;
}

static long long now_ns(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (long long)t.tv_sec * 1000000000LL + t.tv_nsec;
}

static void load(Lib *lib, const char *path, const char *data, int passes) {
    int header[4];
    size_t record;
    FILE *file = fopen(data, "rb");
    void *handle = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    casadi_int sz_arg, sz_res, sz_iw, sz_w;
    if (!handle) { fprintf(stderr, "dlopen %s: %s\n", path, dlerror()); exit(2); }
    if (!file || fread(header, sizeof(int), 4, file) != 4) { fprintf(stderr, "bad data %s\n", data); exit(2); }
    lib->n_w = header[0]; lib->n_g = header[1]; lib->n_p = header[2]; lib->count = header[3];
    record = 4 * (size_t)lib->n_w + 3 * (size_t)lib->n_g + (size_t)lib->n_p;
    lib->records = malloc(record * lib->count * sizeof(double));
    if (fread(lib->records, sizeof(double), record * lib->count, file) != record * lib->count) {
        fprintf(stderr, "short data %s\n", data);
        exit(2);
    }
    fclose(file);
    lib->solve = (solver_fn)symbol(handle, "nmpc_solver");
    ((work_fn)symbol(handle, "nmpc_solver_work"))(&sz_arg, &sz_res, &sz_iw, &sz_w);
    ((void_fn)symbol(handle, "nmpc_solver_incref"))();
    lib->release = (release_fn)symbol(handle, "nmpc_solver_release");
    lib->decref = (void_fn)symbol(handle, "nmpc_solver_decref");
    lib->mem = ((checkout_fn)symbol(handle, "nmpc_solver_checkout"))();
    lib->iw = calloc(sz_iw + 1, sizeof(casadi_int));
    lib->w = calloc(sz_w + 1, sizeof(double));
    lib->arg = calloc(sz_arg + 8, sizeof(double *));
    lib->res = calloc(sz_res + 6, sizeof(double *));
    lib->x = calloc(lib->n_w, sizeof(double));
    lib->lam_x = calloc(lib->n_w, sizeof(double));
    lib->g = calloc(lib->n_g, sizeof(double));
    lib->lam_g = calloc(lib->n_g, sizeof(double));
    lib->f = calloc(1, sizeof(double));
    lib->ns = calloc((size_t)lib->count * passes, sizeof(long long));
    lib->failures = 0;
}

static void call(Lib *lib, int i, long long *out) {
    size_t record = 4 * (size_t)lib->n_w + 3 * (size_t)lib->n_g + (size_t)lib->n_p;
    const double *r = lib->records + record * i;
    long long t0;
    int status;
    lib->arg[0] = r;                                   /* x0 */
    lib->arg[1] = r + lib->n_w;                        /* p */
    lib->arg[2] = lib->arg[1] + lib->n_p;              /* lbx */
    lib->arg[3] = lib->arg[2] + lib->n_w;              /* ubx */
    lib->arg[4] = lib->arg[3] + lib->n_w;              /* lbg */
    lib->arg[5] = lib->arg[4] + lib->n_g;              /* ubg */
    lib->arg[6] = lib->arg[5] + lib->n_g;              /* lam_x0 */
    lib->arg[7] = lib->arg[6] + lib->n_w;              /* lam_g0 */
    lib->res[0] = lib->x;
    lib->res[1] = lib->f;
    lib->res[2] = lib->g;
    lib->res[3] = lib->lam_x;
    lib->res[4] = lib->lam_g;
    lib->res[5] = NULL;
    t0 = now_ns();
    status = lib->solve(lib->arg, lib->res, lib->iw, lib->w, lib->mem);
    *out = now_ns() - t0;
    if (status != 0) lib->failures++;
}

int main(int argc, char **argv) {
    int passes, n_lib, max_count = 0;
    Lib *libs;
    if (argc < 4 || (argc - 2) % 2 != 0) {
        fprintf(stderr, "usage: solver_replay PASSES LIB DATA [LIB DATA ...]\n");
        return 2;
    }
    passes = atoi(argv[1]);
    n_lib = (argc - 2) / 2;
    libs = calloc(n_lib, sizeof(Lib));
    for (int l = 0; l < n_lib; ++l) {
        load(&libs[l], argv[2 + 2 * l], argv[3 + 2 * l], passes);
        if (libs[l].count > max_count) max_count = libs[l].count;
    }
    for (int pass = 0; pass < passes; ++pass)
        for (int i = 0; i < max_count; ++i)
            for (int l = 0; l < n_lib; ++l)
                if (i < libs[l].count) call(&libs[l], i, &libs[l].ns[(size_t)pass * libs[l].count + i]);
    printf("{\"passes\": %d, \"libraries\": [", passes);
    for (int l = 0; l < n_lib; ++l) {
        printf("%s{\"library\": \"%s\", \"failures\": %d, \"ns\": [", l ? ", " : "", argv[2 + 2 * l],
               libs[l].failures);
        for (size_t i = 0; i < (size_t)libs[l].count * passes; ++i) printf("%s%lld", i ? "," : "", libs[l].ns[i]);
        printf("]}");
        libs[l].release(libs[l].mem);
        libs[l].decref();
    }
    printf("]}\n");
    return 0;
}
