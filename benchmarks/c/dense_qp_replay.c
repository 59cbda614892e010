/*
 * dense_qp_replay.c - time the dense QP solver (controller/nlp/csrc/dense_qp.c) alone on recorded
 * condensed QPs, from C (no Python).
 *
 * usage: dense_qp_replay PASSES DATA warm|cold
 * DATA: int32 n m count, then count records of doubles
 *       H[n*n] (column-major) g[n] A'[n*m] (= A row-major) lb[n] ub[n] lbA[m] ubA[m] guess[n+m].
 * warm passes the recorded multiplier guess (the shifted previous solution, as the driver does),
 * cold none. Prints one JSON object: the wall time of each solve [ns], the failures and the
 * working-set changes. Used by benchmarks/solvers.py (also under callgrind, whose count covers
 * dense_qp_solve with --toggle-collect).
 */
#define _POSIX_C_SOURCE 200809L
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "dense_qp.h"

static long long now_ns(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (long long)t.tv_sec * 1000000000LL + t.tv_nsec;
}

int main(int argc, char **argv) {
    int header[3], n, m, count, passes, warm, failures = 0;
    long long iterations = 0, *ns;
    size_t record;
    double *data, *work, *x, *lambda;
    int *iwork;
    FILE *file;
    if (argc != 4) {
        fprintf(stderr, "usage: dense_qp_replay PASSES DATA warm|cold\n");
        return 2;
    }
    passes = atoi(argv[1]);
    warm = strcmp(argv[3], "warm") == 0;
    file = fopen(argv[2], "rb");
    if (!file || fread(header, sizeof header, 1, file) != 1) {
        fprintf(stderr, "cannot read %s\n", argv[2]);
        return 2;
    }
    n = header[0];
    m = header[1];
    count = header[2];
    record = (size_t)(n * n + n + n * m + 2 * n + 2 * m + n + m);
    data = malloc(record * (size_t)count * sizeof *data);
    ns = malloc((size_t)count * (size_t)passes * sizeof *ns);
    work = malloc((size_t)DENSE_QP_WORK_REALS(n, m) * sizeof *work);
    iwork = malloc((size_t)DENSE_QP_WORK_INTS(n, m) * sizeof *iwork);
    x = malloc((size_t)n * sizeof *x);
    lambda = malloc((size_t)(n + m) * sizeof *lambda);
    if (!data || !ns || !work || !iwork || !x || !lambda
        || fread(data, sizeof *data, record * (size_t)count, file) != record * (size_t)count) {
        fprintf(stderr, "cannot read %s\n", argv[2]);
        return 2;
    }
    fclose(file);
    for (int pass = 0; pass < passes; ++pass)
        for (int k = 0; k < count; ++k) {
            const double *d = data + record * (size_t)k;
            DenseQp qp;
            DenseQpInfo info;
            long long start;
            int status;
            qp.n = n;
            qp.m = m;
            qp.H = d;
            qp.g = d + n * n;
            qp.A = qp.g + n;
            qp.lb = qp.A + n * m;
            qp.ub = qp.lb + n;
            qp.lbA = qp.ub + n;
            qp.ubA = qp.lbA + m;
            start = now_ns();
            status = dense_qp_solve(&qp, NULL, warm ? qp.ubA + m : NULL, x, lambda, work, iwork,
                                    &info);
            ns[pass * count + k] = now_ns() - start;
            failures += status != DENSE_QP_OPTIMAL;
            iterations += info.iterations;
        }
    printf("{\"failures\": %d, \"iterations\": %lld, \"ns\": [", failures, iterations);
    for (int i = 0; i < count * passes; ++i) printf(i ? ", %lld" : "%lld", ns[i]);
    printf("]}\n");
    free(data);
    free(ns);
    free(work);
    free(iwork);
    free(x);
    free(lambda);
    return 0;
}
