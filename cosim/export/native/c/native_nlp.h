/*
 * native_nlp.h - one generated NLP of the native controller FMU, as a constant descriptor.
 *
 * A native controller build may carry several NLPs (the robust NMPC: the one it starts with and
 * the actuator-aware one it may hand over to). cosim/export/native/nmpc.py generates, for each,
 * the CasADi C of its solver, cold-start rollout and one-interval step under a prefix of its own
 * (<prefix>_solver, <prefix>_rollout, <prefix>_step: no symbol of one NLP clashes with
 * another's) and a file <prefix>_nlp.c that defines `const NativeNlp <prefix>_nlp` from
 * controller.nlp.formulation.Formulation (layout, scaling, bounds pattern, p's layout by name).
 * native_nmpc.c runs any of them on the NMPC core (controller/nlp/csrc/nmpc_core.h) with the
 * instance's buffers (sized by the NATIVE_MAX_* macros of the generated native_nlps.h).
 *
 * A generated CasADi Function a mechanism needs (controller/clib/csrc/estimation.h's
 * EstFunction: the standing residual, the slope regressor, an NLP's next tendon force) is a
 * NativeFunction: its eval and its work sizes.
 */
#ifndef NATIVE_NLP_H
#define NATIVE_NLP_H

#include "nmpc_core.h"

/* A CasADi-generated function and its work sizes (sz_arg, sz_res, sz_iw, sz_w). */
typedef struct {
    nmpc_core_eval eval;
    int sz_arg, sz_res, sz_iw, sz_w;
} NativeFunction;

/* p's entries that native_nmpc.c writes itself, by name (-1: the NLP has no such entry). */
typedef struct {
    int force_threshold, weight_u, weight_du, weight_force, weight_impulse;
    int positive_work_weight;
    int body_weight, tendon_slack_length;   /* in the model slice */
    int actuator_time_constant;             /* the "lag" model's tau, in the model slice */
} NativeNlpParameters;

typedef struct {
    const char *name;          /* the prefix */
    /* NmpcCoreProblem's layout (Formulation.layout, settings) */
    int horizon;               /* N */
    int n_w, n_g, n_p;
    int n_state, n_decided, n_intervals;
    const int *state_index;    /* (n_intervals + 1) x n_decided, node-major */
    const int *control_index, *slack_index;   /* n_intervals */
    const int *decided;        /* n_decided */
    const int *shift_w, *shift_g;             /* n_w, n_g */
    const double *state_scale, *state_offset; /* n_state */
    const double *lbx, *ubx;   /* Formulation.bounds(1.0): the controls' upper bound is u_max = 1 N */
    const double *lbg, *ubg;   /* Formulation.bounds(1.0, 0.0): no rate limit */
    /* the command-change rows (Formulation.layout.rate; the actuator_rate_limit structure, else
     * none): row rate_rows[i] of g bounds u_i - u_{i-1} by +-R command_spacing[i] /
     * actuator_force_scale for a told rate limit R [N/s] (Formulation.bounds, same order of
     * operations); command_spacing [s] is Formulation.command_spacing */
    int n_rate_rows;
    const int *rate_rows;            /* n_rate_rows */
    const double *command_spacing;   /* n_rate_rows [s] */
    double actuator_force_scale, variable_force_scale, min_tendon_force, sample_time;
    int p_model, n_model, p_forecast, p_applied, p_offset, p_slope;
    NativeNlpParameters p_index;
    /* p entry i comes from the FMU variable p_vrs[i] (-1: the measurement, the previous
     * command, a forecast, the applied force, the offset or an entry p_index names) */
    const int *p_vrs;
    /* samples of each interval (coarse ones in whole samples), for the excitation forecast */
    const int *interval_samples;
    int lag;                   /* 1: the "lag" actuator model */
    int periodic;              /* 1: activation_prediction "periodic" (p_forecast >= 0) */
    int impulse_cost, positive_work_penalty, force_rate_offset, force_velocity_slope_parameter;
    int condensed;             /* 1: the condensed QP solver (needs w_u > 0 or w_du > 0) */
    /* the solver takes a memory object from its pool (checkout/release; -1: none free) */
    int (*solver_checkout)(void);
    void (*solver_release)(int mem);
    NativeFunction solver;     /* the nlpsol ABI */
    NativeFunction rollout;    /* (z0, u, e, model) -> z_1..z_N */
    NativeFunction step;       /* (z, u, e, model) -> z after one fine interval */
    NativeFunction next_tendon_force;   /* (z, u, e, model) -> F_T [N] (the offset estimator's) */
} NativeNlp;

#endif
