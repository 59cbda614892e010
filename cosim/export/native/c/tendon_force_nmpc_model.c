/*
 * tendon_force_nmpc_model.c - the tendon-force NMPC behind fmi2_cs.c (native twin of
 * controller/fmu/tendon_force_nmpc.py).
 *
 * The solver is the real-time back-end of controller/nlp/solvers.py with its built QP solver: the
 * condensed iteration (CasADi-generated condensing in tendon_force_nmpc_casadi.c, the driver
 * nmpc_rti_condensed.c, the dense QP solver dense_qp.c) or the CasADi-generated sqpmethod + qrqp,
 * both Gauss-Newton; the layout, scaling and bounds come from
 * controller.nlp.formulation.Formulation (tendon_force_nmpc_constants.h). The sample itself is not
 * written here: the NMPC core (controller/nlp/csrc/nmpc_core.c, copied into sources/, the same C
 * that controller.nmpc.NmpcController runs through ctypes) checks and sanitises the measurement,
 * predicts it over the commands in flight, packs the measured part of p, warm-starts (cold start:
 * the model rollout with the previous force held), solves, reads the plan out and makes the
 * command - always finite and within [0, actuator_force_max]; on a non-finite input, a failed
 * solve or a deadline miss the previous plan shifted by one step is applied (0 N once it is used
 * up). This file gives it the NLP (NmpcCoreProblem: the generated solver, rollout and
 * one-interval step nmpc_step, the constants' layout), packs p's parameter entries from the FMU
 * variables, places the steps on the sample grid and sets the outputs. A restored FMU state is
 * run only if the core's state check passes. With input_delay_steps = d > 0 (a Jacobi master
 * applies each command one step late) the core predicts the measured state over the d commands
 * already sent and not yet acting; actuator_delay (what the NMPC is told of the actuator's
 * transport delay, a whole number of sample_time) adds its samples to d.
 *
 * This NMPC models an ideal actuator and has no estimator: actuator_time_constant > 0,
 * standing_calibration and offset_estimation are refused by name at initialisation (the
 * pythonfmu TendonForceNmpc runs them), and so is actuator_force_rate_limit > 0 (its NLP has no
 * command-change bounds).
 *
 * Communication steps are placed on the controller's sample grid t_0 + k sample_time as
 * controller/fmu/sample_grid.py does (same rule, same tolerances): a step ending within rounding of
 * the next grid point is a sample, one ending within rounding of the grid point already reached
 * is a remainder of the host's rounding (no sample, outputs held), anything else is refused.
 *
 * The generated solver keeps a static pool of CasADi memory objects (CASADI_MAX_NUM_THREADS, set
 * at the top of the generated source by cosim/native/nmpc_fmu.py): each solve checks one out
 * under a spin lock, so instances may be stepped from several threads at once (up to that many
 * solves in parallel; beyond, a solve counts as failed and the shifted plan is applied).
 */
#define _POSIX_C_SOURCE 200809L
#include <float.h>
#include <math.h>
#include <string.h>

#include "model.h"
#include "config.h"
#include "nmpc_core.h"
#include "tendon_force_nmpc_casadi.h"
#include "tendon_force_nmpc_constants.h"

#if NMPC_N > NMPC_CORE_MAX_HORIZON
#error "horizon_steps exceeds the NMPC core's NMPC_CORE_MAX_HORIZON (controller/nlp/csrc/nmpc_core.h)"
#endif
#if NMPC_N_Z > NMPC_CORE_MAX_STATE || NMPC_N_INTERVALS > NMPC_CORE_MAX_INTERVALS
#error "the NLP is larger than nmpc_core_step handles (NMPC_CORE_MAX_STATE, _INTERVALS in nmpc_core.h)"
#endif
#if NMPC_MAX_DELAY > NMPC_CORE_MAX_DELAY
#error "input_delay_steps + actuator_delay in samples can exceed NMPC_CORE_MAX_DELAY (nmpc_core.h)"
#endif

/* controller.fmu.sample_grid.StepKind */
enum { STEP_SAMPLE = 0, STEP_REMAINDER = 1, STEP_MISMATCH = -1 };

static const int MEASUREMENT_VRS[NMPC_N_MEASUREMENT] = NMPC_MEASUREMENT_VRS;
static const int P_PARAMETER_VRS[NMPC_N_P] = NMPC_P_PARAMETER_VRS;
static const int FIXED_VRS[NMPC_N_FIXED] = NMPC_FIXED_VRS;
static const double FIXED_VALUES[NMPC_N_FIXED] = NMPC_FIXED_VALUES;

typedef struct {
    double x[NMPC_N_W], lam_x[NMPC_N_W], lam_g[NMPC_N_G], g[NMPC_N_G], f;  /* last solution */
    double x0[NMPC_N_W], lam_x0[NMPC_N_W], lam_g0[NMPC_N_G];               /* next iterate */
    double p[NMPC_N_P];
    double lbx[NMPC_N_W], ubx[NMPC_N_W];
    int has_solution;
    double deadline;
    /* the command rules' settings and state (plan, previous command, the commands in flight,
     * input_delay_steps + the actuator delay's samples of them, the counters) */
    NmpcCoreSettings core_settings;
    NmpcCoreState core;
    int grid_started;                      /* the sample grid (controller.fmu.sample_grid.SampleGrid) */
    double grid_origin;                    /* t_0 [s]: the first communication point */
    long long grid_samples;                /* samples taken since t_0 */
    int logged_rounded_sample, logged_remainder;
} NmpcData;

typedef struct {
    casadi_int iw[NMPC_SZ_IW];
    casadi_real w[NMPC_SZ_W];
    /* pointer tables of the three generated functions (the core writes them) */
    const casadi_real *solver_arg[NMPC_SZ_ARG], *rollout_arg[NMPC_ROLLOUT_SZ_ARG],
        *step_arg[NMPC_STEP_SZ_ARG];
    casadi_real *solver_res[NMPC_SZ_RES], *rollout_res[NMPC_ROLLOUT_SZ_RES],
        *step_res[NMPC_STEP_SZ_RES];
} NmpcScratch;

const size_t MODEL_DATA_SIZE = sizeof(NmpcData);
const size_t MODEL_SCRATCH_SIZE = sizeof(NmpcScratch);

/* fmu_src.actuator.delay_steps of actuator_delay in samples of the built sample_time, or -1
 * (logged, naming actuator_delay) if it is no whole number of them or too long. */
static int actuator_delay_steps(const ModelContext *ctx) {
    double delay = ctx->values[VR_ACTUATOR_DELAY], n = floor(delay / NMPC_SAMPLE_TIME + 0.5);
    if (!(fabs(n * NMPC_SAMPLE_TIME - delay) <= 1e-6 * NMPC_SAMPLE_TIME)
        || n < 0.0 || n > NMPC_MAX_ACTUATOR_DELAY) {
        model_log(ctx, 1, "actuator_delay = %.17g s is not a whole number of %g s steps (allowed: 0, "
                  "%g, %g, ... up to %g s)", delay, NMPC_SAMPLE_TIME, NMPC_SAMPLE_TIME,
                  2.0 * NMPC_SAMPLE_TIME, NMPC_MAX_ACTUATOR_DELAY * NMPC_SAMPLE_TIME);
        return -1;
    }
    return (int)n;
}

int model_check_parameters(const ModelContext *ctx) {
    int ok = 1;
    for (int i = 0; i < NMPC_N_FIXED; ++i) {
        const VariableInfo *v = &VARIABLES[FIXED_VRS[i]];
        double value = ctx->values[FIXED_VRS[i]], built = FIXED_VALUES[i];
        if (!(fabs(value - built) <= 1e-12 * fmax(1.0, fabs(built)))) {
            model_log(ctx, 1, "%s = %.17g is not supported by this native NMPC (allowed: %.17g%s%s, "
                      "the value its solver was generated for; rebuild the native FMU for another)",
                      v->name, value, built, v->unit[0] ? " " : "", v->unit);
            ok = 0;
        }
    }
#if NMPC_QP_CONDENSED
    { /* controller.nlp.condensing.convexity_problem: the dense QP solver needs a strictly convex QP
       * (slack_weight_quadratic > 0 is its declared range, checked when it is set) */
        double w_u = ctx->values[VR_WEIGHT_U], w_du = ctx->values[VR_WEIGHT_DU];
        if (!(w_u > 0.0 || w_du > 0.0)) {
            model_log(ctx, 1, "weight_u = %.17g and weight_du = %.17g leave the condensed QP's "
                      "Hessian without a positive-definite input block (allowed with this native "
                      "NMPC's condensed QP solver: weight_u > 0 or weight_du > 0; a build with "
                      "qp_solver qrqp accepts both 0)", w_u, w_du);
            ok = 0;
        }
    }
#endif
    {
        double delay = ctx->values[VR_INPUT_DELAY_STEPS];
        if (!(delay >= 0.0 && delay <= NMPC_MAX_INPUT_DELAY)) {
            model_log(ctx, 1, "input_delay_steps = %.17g is out of range (allowed: [0, %d])", delay,
                      NMPC_MAX_INPUT_DELAY);
            ok = 0;
        }
    }
    if (actuator_delay_steps(ctx) < 0) ok = 0;
    if (ctx->values[VR_ACTUATOR_TIME_CONSTANT] != 0.0) {
        model_log(ctx, 1, "actuator_time_constant = %.17g s is not supported by this native NMPC "
                  "(allowed: 0 s: it models an ideal actuator; TendonForceNmpc with configuration "
                  "actuator_aware models a lag)", ctx->values[VR_ACTUATOR_TIME_CONSTANT]);
        ok = 0;
    }
    if (ctx->values[VR_STANDING_CALIBRATION] != 0.0) {
        model_log(ctx, 1, "standing_calibration = true is not supported by this native NMPC "
                  "(allowed: false; the estimation runs in TendonForceNmpc)");
        ok = 0;
    }
    if (ctx->values[VR_OFFSET_ESTIMATION] != 0.0) {
        model_log(ctx, 1, "offset_estimation = true is not supported by this native NMPC "
                  "(allowed: false; the estimation runs in TendonForceNmpc)");
        ok = 0;
    }
    if (ctx->values[VR_ACTUATOR_FORCE_RATE_LIMIT] != 0.0) {
        model_log(ctx, 1, "actuator_force_rate_limit = %.17g N/s is not supported by this native "
                  "NMPC (allowed: 0 N/s, no limit: its NLP has no command-change bounds; "
                  "TendonForceNmpc bounds them)", ctx->values[VR_ACTUATOR_FORCE_RATE_LIMIT]);
        ok = 0;
    }
    return ok ? MODEL_OK : MODEL_ERROR;
}

static void set_bounds(NmpcData *d, double actuator_force_max) {
    memcpy(d->lbx, NMPC_LBX, sizeof d->lbx);
    memcpy(d->ubx, NMPC_UBX, sizeof d->ubx);
    for (int k = 0; k < NMPC_N; ++k)
        d->ubx[NMPC_CONTROL_INDEX[k]] = actuator_force_max / NMPC_ACTUATOR_FORCE_SCALE;
    d->core_settings.actuator_force_max = actuator_force_max;
}

/* An ideal actuator (no lag), no rate limit, no contact gate: what this build refuses otherwise
 * (model_check_parameters); delay: the commands in flight. */
static void reset_controller(NmpcData *d, int delay) {
    memset(d, 0, sizeof *d);
    d->core_settings.max_command_change = INFINITY;
    d->core_settings.horizon = NMPC_N;
    d->core_settings.delay = delay;
    nmpc_core_reset(&d->core_settings, &d->core);
}

int model_initialize(ModelContext *ctx, double start_time) {
    NmpcData *d = (NmpcData *)ctx->data;
    double *v = ctx->values;
    (void)start_time;
    /* checked: input_delay_steps in [0, NMPC_MAX_INPUT_DELAY], the actuator's in [0, ..._ACTUATOR_DELAY] */
    reset_controller(d, (int)v[VR_INPUT_DELAY_STEPS] + actuator_delay_steps(ctx));
    set_bounds(d, v[VR_ACTUATOR_FORCE_MAX]);
    if (nmpc_core_settings_changed(&d->core_settings, &d->core) != 0) {
        model_log(ctx, 1, "actuator_force_max = %.17g N is not finite and >= 0 (allowed: [0, inf) N)",
                  v[VR_ACTUATOR_FORCE_MAX]);
        return MODEL_ERROR;
    }
    d->deadline = v[VR_SOLVE_DEADLINE];
    v[VR_ACTUATOR_FORCE] = 0.0;
    v[VR_SOLVE_TIME] = 0.0;
    v[VR_SOLVER_STATUS] = NMPC_CORE_OK;
    v[VR_PREDICTED_PEAK_TENDON_FORCE] = 0.0;
    v[VR_DEADLINE_MISSES] = 0.0;
    v[VR_SOLVER_FAILURES] = 0.0;
    v[VR_INVALID_INPUTS] = 0.0;
    return MODEL_OK;
}

int model_parameters_changed(ModelContext *ctx) {
    NmpcData *d = (NmpcData *)ctx->data;
    set_bounds(d, ctx->values[VR_ACTUATOR_FORCE_MAX]);
    d->deadline = ctx->values[VR_SOLVE_DEADLINE];
    return MODEL_OK;
}

/* The outputs of a sample whose command the core made. */
static void set_outputs(ModelContext *ctx, double force, double solve_time, int status) {
    const NmpcData *d = (const NmpcData *)ctx->data;
    double *v = ctx->values;
    v[VR_ACTUATOR_FORCE] = force;
    v[VR_SOLVE_TIME] = solve_time;
    v[VR_SOLVER_STATUS] = status;
    v[VR_PREDICTED_PEAK_TENDON_FORCE] = d->core.peak;
    v[VR_DEADLINE_MISSES] = (double)d->core.deadline_misses;
    v[VR_SOLVER_FAILURES] = (double)d->core.failures;
    v[VR_INVALID_INPUTS] = (double)d->core.invalid_inputs;
}

/* A spin lock around CasADi's memory pool (its checkout/release are not thread-safe). */
#if defined _MSC_VER
#include <intrin.h>
static volatile long pool_lock = 0;
static void lock_pool(void) { while (_InterlockedExchange(&pool_lock, 1)) {} }
static void unlock_pool(void) { _InterlockedExchange(&pool_lock, 0); }
#elif defined __GNUC__
static char pool_lock = 0;
static void lock_pool(void) { while (__atomic_test_and_set(&pool_lock, __ATOMIC_ACQUIRE)) {} }
static void unlock_pool(void) { __atomic_clear(&pool_lock, __ATOMIC_RELEASE); }
#else
static void lock_pool(void) {}
static void unlock_pool(void) {}
#endif

/* The solver under the pool's lock (the core calls it with the nlpsol ABI; mem unused): -1 if
 * no memory object is free. */
static int locked_solver(const double **arg, double **res, long long *iw, double *w, int mem) {
    int status;
    (void)mem;
    lock_pool();
    mem = nmpc_solver_checkout();
    unlock_pool();
    if (mem < 0) return -1;
    status = nmpc_solver(arg, res, (casadi_int *)iw, w, mem);
    lock_pool();
    nmpc_solver_release(mem);
    unlock_pool();
    return status;
}

static int rollout(const double **arg, double **res, long long *iw, double *w, int mem) {
    return nmpc_rollout(arg, res, (casadi_int *)iw, w, mem);
}

static int one_interval_step(const double **arg, double **res, long long *iw, double *w, int mem) {
    return nmpc_step(arg, res, (casadi_int *)iw, w, mem);
}

/* The NLP as the core takes it: this instance's buffers, the generated layout and functions. */
static NmpcCoreProblem problem(NmpcData *d, NmpcScratch *s) {
    NmpcCoreProblem pr;
    memset(&pr, 0, sizeof pr);
    pr.n_w = NMPC_N_W;
    pr.n_g = NMPC_N_G;
    pr.n_state = NMPC_N_Z;
    pr.n_decided = NMPC_N_STATE;
    pr.n_intervals = NMPC_N_INTERVALS;
    pr.x0 = d->x0, pr.p = d->p, pr.lbx = d->lbx, pr.ubx = d->ubx;
    pr.lbg = NMPC_LBG, pr.ubg = NMPC_UBG;
    pr.lam_x0 = d->lam_x0, pr.lam_g0 = d->lam_g0;
    pr.x = d->x, pr.f = &d->f, pr.g = d->g, pr.lam_x = d->lam_x, pr.lam_g = d->lam_g;
    pr.shift_w = NMPC_SHIFT_W, pr.shift_g = NMPC_SHIFT_G;
    pr.state_index = NMPC_STATE_INDEX, pr.control_index = NMPC_CONTROL_INDEX;
    pr.slack_index = NMPC_SLACK_INDEX, pr.decided = NMPC_DECIDED;
    pr.state_scale = NMPC_STATE_SCALE, pr.state_offset = NMPC_STATE_OFFSET;
    pr.actuator_force_scale = NMPC_ACTUATOR_FORCE_SCALE;
    pr.variable_force_scale = NMPC_VARIABLE_FORCE_SCALE;
    pr.min_tendon_force = NMPC_MIN_TENDON_FORCE;
    pr.sample_time = NMPC_SAMPLE_TIME;
    /* cosim/export/native/nmpc_fmu.py refuses NLPs with a forecast, a lag, an offset or a slope */
    pr.p_model = NMPC_P_MODEL, pr.n_model = NMPC_N_P_MODEL;
    pr.p_forecast = pr.p_applied = pr.p_offset = pr.p_slope = -1;
    pr.solver.eval = locked_solver, pr.solver.arg = s->solver_arg, pr.solver.res = s->solver_res;
    pr.rollout.eval = rollout, pr.rollout.arg = s->rollout_arg, pr.rollout.res = s->rollout_res;
    pr.step.eval = one_interval_step, pr.step.arg = s->step_arg, pr.step.res = s->step_res;
    pr.solver.iw = pr.rollout.iw = pr.step.iw = (long long *)s->iw;
    pr.solver.w = pr.rollout.w = pr.step.w = s->w;
    return pr;
}

/* p's entries from the FMU's parameters (Formulation.parameter_vector; the core packs the
 * measurement and the previous command) */
static void pack_parameters(NmpcData *d, const double *v) {
    for (int i = 0; i < NMPC_N_P; ++i)
        if (P_PARAMETER_VRS[i] >= 0) d->p[i] = v[P_PARAMETER_VRS[i]];
}

/* ---- the sample grid: controller/fmu/sample_grid.py SampleGrid, same arithmetic ---- */
static double grid_point(const NmpcData *d, long long k, double sample) {
    return d->grid_origin + (double)k * sample;
}

static double grid_tolerance(const NmpcData *d, double end, double sample) {
    double accumulated = (double)d->grid_samples * DBL_EPSILON * fmax(fabs(end), sample);
    return fmin(NMPC_STEP_TOLERANCE * sample + accumulated, NMPC_GRID_TOLERANCE_CAP * sample);
}

/* What the step is (a sample is counted); a mismatch is logged. The first step that is not
 * exactly sample_time of each kind is logged once, as a warning. */
static int classify_step(ModelContext *ctx, double time, double step) {
    NmpcData *d = (NmpcData *)ctx->data;
    double sample = ctx->values[VR_SAMPLE_TIME], end, tolerance, next, reached;
    if (!isfinite(step) || !(step > 0.0)) {
        model_log(ctx, 1, "communication step %.17g s (allowed: > 0 s, equal to sample_time = "
                  "%.17g s)", step, sample);
        return STEP_MISMATCH;
    }
    if (!d->grid_started) {
        d->grid_started = 1;
        d->grid_origin = time;
    }
    end = time + step;
    tolerance = grid_tolerance(d, end, sample);
    next = grid_point(d, d->grid_samples + 1, sample);
    reached = grid_point(d, d->grid_samples, sample);
    if (fabs(end - next) <= tolerance) {
        d->grid_samples++;
        if (step != sample && !d->logged_rounded_sample) {
            d->logged_rounded_sample = 1;
            model_warn(ctx, "communication step %.17g s from t = %.17g s differs from sample_time "
                       "= %.17g s by %.3g s and ends %.3g s from the sample grid point %.17g s: "
                       "the rounding of the host's communication time. Each step that ends within "
                       "rounding of the next grid point t_0 + k * sample_time is one sample, as "
                       "this one (logged once)", step, time, sample, step - sample, end - next, next);
        }
        return STEP_SAMPLE;
    }
    if (fabs(end - reached) <= tolerance) {
        if (!d->logged_remainder) {
            d->logged_remainder = 1;
            model_warn(ctx, "communication step %.17g s from t = %.17g s ends within rounding "
                       "(%.3g s) of the sample grid point %.17g s that the last sample already "
                       "reaches: a remainder of the host's rounded communication time, not a new "
                       "sample. The command of the last sample stays applied and every output is "
                       "held (logged once)", step, time, tolerance, reached);
        }
        return STEP_REMAINDER;
    }
    model_log(ctx, 1, "communication step %.17g s from t = %.17g s ends at %.17g s, off the sample "
              "grid (next sample point %.17g s, tolerance %.3g s): the NMPC runs on its sample "
              "grid; set the master's step to sample_time = %.17g s", step, time, end, next,
              tolerance, sample);
    return STEP_MISMATCH;
}

int model_do_step(ModelContext *ctx, double time, double step) {
    NmpcData *d = (NmpcData *)ctx->data;
    NmpcScratch *s = (NmpcScratch *)ctx->scratch;
    const double *v = ctx->values;
    double m[NMPC_N_MEASUREMENT], force;
    NmpcCoreProblem pr;
    NmpcCoreSample sample;
    int problem_code;
    /* a state restored from a host's bytes is untrusted: no out-of-range index is run on */
    problem_code = nmpc_core_state_check(&d->core_settings, &d->core);
    if (problem_code != 0 || d->core_settings.horizon != NMPC_N || d->core_settings.lag != 0) {
        model_log(ctx, 1, "the NMPC core's state fails its check %d (nmpc_core_state_check; "
                  "allowed: a state of this FMU, horizon %d): a corrupt FMU state was set",
                  problem_code, NMPC_N);
        return MODEL_ERROR;
    }
    switch (classify_step(ctx, time, step)) {
    case STEP_SAMPLE: break;
    case STEP_REMAINDER: return MODEL_OK; /* no sample: outputs and state stay */
    default: return MODEL_DISCARD;
    }
    d->core.steps++;
    for (int i = 0; i < NMPC_N_MEASUREMENT; ++i) m[i] = v[MEASUREMENT_VRS[i]];
    pack_parameters(d, v);
    pr = problem(d, s);
    memset(&sample, 0, sizeof sample);
    sample.measurement = m;
    sample.deadline = d->deadline > 0.0 ? d->deadline : INFINITY;
    sample.has_solution = d->has_solution;
    force = nmpc_core_step(&d->core_settings, &d->core, &pr, &sample);
    d->has_solution = sample.has_solution;
    set_outputs(ctx, force, sample.solve_time, sample.status);
    return MODEL_OK;
}
