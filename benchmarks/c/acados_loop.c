/*
 * acados_loop.c - the acados anchor from C: replay recorded initial states through the solver
 * that acados_template generated for the NMPC's OCP (benchmarks/acados_worker.py), with acados'
 * shifted warm start. Times set x0 + solve + get u0 per step (the shift is not timed, as in the
 * Python loop). Prints JSON: call times [ns], acados' own time_tot [s], u0, status.
 *
 * usage: acados_loop STATES.bin   (int32 count nx, then count x nx doubles)
 */
#define _POSIX_C_SOURCE 200809L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "acados_c/ocp_nlp_interface.h"
#include "acados_solver_tendon_nmpc.h"

#ifndef NMPC_N
#define NMPC_N 15
#endif

static long long now_ns(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (long long)t.tv_sec * 1000000000LL + t.tv_nsec;
}

int main(int argc, char **argv) {
    int header[2], count, nx, status_or = 0;
    double *states, x[64], u[8];
    FILE *file;
    tendon_nmpc_solver_capsule *capsule;
    ocp_nlp_config *config;
    ocp_nlp_dims *dims;
    ocp_nlp_in *in;
    ocp_nlp_out *out;
    ocp_nlp_solver *solver;
    long long *ns;
    double *time_tot, *u0;
    if (argc != 2 || !(file = fopen(argv[1], "rb")) || fread(header, sizeof(int), 2, file) != 2) {
        fprintf(stderr, "usage: acados_loop STATES.bin\n");
        return 2;
    }
    count = header[0];
    nx = header[1];
    states = malloc(sizeof(double) * count * nx);
    if (fread(states, sizeof(double), (size_t)count * nx, file) != (size_t)count * nx) return 2;
    fclose(file);
    capsule = tendon_nmpc_acados_create_capsule();
    if (tendon_nmpc_acados_create(capsule) != 0) { fprintf(stderr, "acados_create failed\n"); return 2; }
    config = tendon_nmpc_acados_get_nlp_config(capsule);
    dims = tendon_nmpc_acados_get_nlp_dims(capsule);
    in = tendon_nmpc_acados_get_nlp_in(capsule);
    out = tendon_nmpc_acados_get_nlp_out(capsule);
    solver = tendon_nmpc_acados_get_nlp_solver(capsule);
    ns = malloc(sizeof(long long) * count);
    time_tot = malloc(sizeof(double) * count);
    u0 = malloc(sizeof(double) * count);
    /* first iterate: the initial state held over the horizon (ours starts from a rollout) */
    for (int j = 0; j <= NMPC_N; ++j) ocp_nlp_out_set(config, dims, out, j, "x", states);
    for (int k = 0; k < count; ++k) {
        double *x0 = states + (size_t)k * nx;
        long long t0 = now_ns();
        ocp_nlp_constraints_model_set(config, dims, in, 0, "lbx", x0);
        ocp_nlp_constraints_model_set(config, dims, in, 0, "ubx", x0);
        status_or |= tendon_nmpc_acados_solve(capsule);
        ocp_nlp_out_get(config, dims, out, 0, "u", u);
        ns[k] = now_ns() - t0;
        u0[k] = u[0];
        ocp_nlp_get(config, solver, "time_tot", &time_tot[k]);
        for (int j = 0; j < NMPC_N; ++j) { /* shifted warm start */
            ocp_nlp_out_get(config, dims, out, j + 1, "x", x);
            ocp_nlp_out_set(config, dims, out, j, "x", x);
            if (j < NMPC_N - 1) {
                ocp_nlp_out_get(config, dims, out, j + 1, "u", u);
                ocp_nlp_out_set(config, dims, out, j, "u", u);
            }
        }
    }
    printf("{\"status_or\": %d, \"ns\": [", status_or);
    for (int k = 0; k < count; ++k) printf("%s%lld", k ? "," : "", ns[k]);
    printf("], \"time_tot_s\": [");
    for (int k = 0; k < count; ++k) printf("%s%.9g", k ? "," : "", time_tot[k]);
    printf("], \"u0\": [");
    for (int k = 0; k < count; ++k) printf("%s%.17g", k ? "," : "", u0[k]);
    printf("]}\n");
    tendon_nmpc_acados_free(capsule);
    tendon_nmpc_acados_free_capsule(capsule);
    return 0;
}
