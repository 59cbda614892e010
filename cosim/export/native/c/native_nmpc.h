/*
 * native_nmpc.h - one NMPC of the native controller FMU: a generated NLP (native_nlp.h) run by the
 * NMPC core (controller/nlp/csrc/nmpc_core.h), and the ops table through which the robust
 * composition (controller/clib/csrc/robust_composition.h) drives it.
 *
 * This is the native counterpart of what controller.nmpc.NmpcController adds to the core (and
 * controller/estimation/nmpc_ops.py to the ops): the run-time values in p, the solver's buffers,
 * the excitation forecast (controller/clib/csrc/excitation_forecast.c), the estimated slope and
 * offset, and the changes of model and actuator a mechanism asks for. The sample itself, the
 * mechanisms and their composition are not written here: they are the C both FMUs run.
 *
 * NativeNmpcState is plain data (it lives in the FMU's model data, which fmi2GetFMUstate
 * copies); NativeNmpc holds the pointers (in the model's scratch) and is bound once.
 */
#ifndef NATIVE_NMPC_H
#define NATIVE_NMPC_H

#include "excitation_forecast.h"
#include "native_nlp.h"
#include "native_nlps.h"
#include "robust_composition.h"

/* What the NMPC's sample needs besides the measurement: its forecast's lengths and means. */
#define NATIVE_MAX_FORECAST (NMPC_CORE_MAX_DELAY + NATIVE_MAX_INTERVALS)

typedef struct {
    double x[NATIVE_MAX_W], lam_x[NATIVE_MAX_W], x0[NATIVE_MAX_W], lam_x0[NATIVE_MAX_W];
    double lbx[NATIVE_MAX_W], ubx[NATIVE_MAX_W];
    double g[NATIVE_MAX_G], lam_g[NATIVE_MAX_G], lam_g0[NATIVE_MAX_G];
    double lbg[NATIVE_MAX_G], ubg[NATIVE_MAX_G];
    double p[NATIVE_MAX_P];
    double f;
    double forecast_means[NATIVE_MAX_FORECAST];
    NmpcCoreSettings core_settings;
    NmpcCoreState core;
    ExcitationForecastState forecast;
    ExcitationForecastSettings forecast_settings;  /* its expected period set from hop_frequency */
    double slope;                   /* the estimated force-velocity slope [1] (NaN: the model's) */
    double model_slope;             /* the inner model's own [1] */
    double actuator_force_rate_limit;   /* told R [N/s] (0: none): the rate rows' bounds */
    double offset;                  /* dF_T/dt offset [N/s] for the next solves */
    double actuator_time_constant;  /* its inner model's actuator lag [s] */
    double actuator_delay;          /* and transport delay [s] */
    double deadline;                /* solve-time budget [s] (INFINITY: none) */
    int input_delay_steps;          /* samples between measurement and action (a Jacobi master) */
    int has_solution;               /* a last solution to shift */
} NativeNmpcState;

/* The work one instance shares between all its generated functions (never nested). */
typedef struct {
    long long iw[NATIVE_SZ_IW];
    double w[NATIVE_SZ_W];
    const double *arg[NATIVE_SZ_ARG];
    double *res[NATIVE_SZ_RES];
} NativeWork;

typedef struct {
    const NativeNlp *nlp;
    NativeNmpcState *st;
    NativeWork *work;
    NmpcCoreProblem problem;        /* the core's view of nlp with st's buffers */
    EstFunction next_tendon_force;  /* the offset estimator's function of this NLP */
    EstFunction standing_residual;  /* the standing calibration's (NULL eval: none) */
    RobustNmpcOps ops;              /* context: this object */
    double solve_time;              /* the last solve's [s] (the solve op's) */
    int n_base_model;               /* the model constants before the lag's tau and the slope */
} NativeNmpc;

/* f as a mechanism takes it (estimation.h), with the instance's work (f NULL: no eval). */
EstFunction native_est_function(const NativeFunction *f, NativeWork *work);

/* Bind nlp, the state and the work (no state changes); residual: the standing calibration's
 * residual (NULL: none). */
void native_nmpc_bind(NativeNmpc *n, const NativeNlp *nlp, NativeNmpcState *st, NativeWork *work,
                      const NativeFunction *residual);

/* The run-time values from the FMU's variables: p's entries by the descriptor's p_vrs (values by
 * value reference), then u_max [N], the told force rate limit R [N/s] (0: none; > 0: every
 * command change within +-R sample_time, the NLP's rate rows bounded as Formulation.bounds and
 * the core's max_command_change = R sample_time, as NmpcController.set_runtime), the contact
 * gate's force [N] (0: none), the told actuator (lag [s], delay [s]), input_delay_steps, the
 * deadline [s] (<= 0: none), the inner model's force-velocity slope [1] (the NLP's slope
 * parameter until an estimate), the forecast's settings and expected period [s] (0: none;
 * periodic NLPs only). Forgets the plan, the commands in flight, the warm start, the estimates
 * and the forecast. 0, or the number of the failed check: 1 u_max / contact force, 2 the delays
 * (too long for the core's queue), 3 R (not finite and >= 0, or > 0 for an NLP without rate
 * rows). */
int native_nmpc_configure(NativeNmpc *n, const double *values, double actuator_force_max,
                          double actuator_force_rate_limit, double contact_force, double actuator_time_constant,
                          double actuator_delay, int input_delay_steps, double deadline,
                          double model_slope, const ExcitationForecastSettings *forecast,
                          double expected_period);

/* p's entry `index` (a descriptor's p_index field; -1 is ignored) = value. */
void native_nmpc_set_parameter(NativeNmpc *n, int index, double value);

/* u_max [N] and the deadline [s] (<= 0: none) changed at run time. 0, or -1 if refused. */
int native_nmpc_set_limits(NativeNmpc *n, double actuator_force_max, double deadline);

/* One sample (NmpcController.step): measurement [F_T N, L_MT m, V_MT m/s, a 1, e 1], the force
 * sensor's applied force [N] (used by a "lag" NLP when with_applied and finite). Returns the
 * command [N] (finite, in [0, u_max]); *status the StepStatus, *solve_time [s]. */
double native_nmpc_step(NativeNmpc *n, const double *measurement, double applied_force,
                        int with_applied, int *status, double *solve_time);

/* The inner model's tendon slack length [m] in use. */
double native_nmpc_tendon_slack_length(const NativeNmpc *n);

/* 0 if a restored state fits: the core's check, the forecast's, the flags; else the number of
 * the failed check, which native_nmpc_check_name names. */
int native_nmpc_state_check(const NativeNmpc *n);
const char *native_nmpc_check_name(int code);

#endif
