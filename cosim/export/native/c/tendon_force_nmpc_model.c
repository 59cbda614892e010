/*
 * tendon_force_nmpc_model.c - the tendon-force NMPC behind fmi2_cs.c (native twin of
 * controller/fmu/tendon_force_nmpc.py).
 *
 * The solver is the real-time back-end of controller/nlp/solvers.py with its built QP solver: the
 * condensed iteration (CasADi-generated condensing in tendon_force_nmpc_casadi.c, the driver
 * nmpc_rti_condensed.c, the dense QP solver dense_qp.c) or the CasADi-generated sqpmethod + qrqp,
 * both Gauss-Newton; the layout, scaling and bounds come from
 * controller.nlp.formulation.Formulation (tendon_force_nmpc_constants.h). This file is the C version
 * of controller.nmpc.NmpcController.step: measurement check and sanitising, parameter packing,
 * shifted warm start (cold start: model rollout with the previous force held) and the solve. The
 * command rules are not written here: the NMPC core (controller/nlp/csrc/nmpc_core.c, copied into
 * sources/, the same C that NmpcController runs through ctypes) keeps the plan, the previous
 * command, the commands in flight and the counters, and makes the output - always finite and
 * within [0, actuator_force_max]; on a non-finite input, a failed solve or a deadline miss the
 * previous plan shifted by one step is applied (0 N once it is used up). A restored FMU state is
 * run only if the core's state check passes. With input_delay_steps = d > 0 (a Jacobi master applies each command one
 * step late) the measured state is first predicted over the d commands already sent and not yet
 * acting, with the inner model's one-interval step (nmpc_step, the formulation's
 * step_function), as NmpcController._predict_over_delay does. actuator_delay (what the NMPC is
 * told of the actuator's transport delay, a whole number of sample_time) adds its samples to d.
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
#include <time.h>

#include "model.h"
#include "config.h"
#include "nmpc_core.h"
#include "tendon_force_nmpc_casadi.h"
#include "tendon_force_nmpc_constants.h"

#if NMPC_N > NMPC_CORE_MAX_HORIZON
#error "horizon_steps exceeds the NMPC core's NMPC_CORE_MAX_HORIZON (controller/nlp/csrc/nmpc_core.h)"
#endif
#if NMPC_MAX_DELAY > NMPC_CORE_MAX_DELAY
#error "input_delay_steps + actuator_delay in samples can exceed NMPC_CORE_MAX_DELAY (nmpc_core.h)"
#endif

enum { STATUS_OK = 0, STATUS_SOLVER_FAILURE = 1, STATUS_DEADLINE_MISS = 2, STATUS_INVALID_INPUT = 3 };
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
} NmpcScratch;

const size_t MODEL_DATA_SIZE = sizeof(NmpcData);
const size_t MODEL_SCRATCH_SIZE = sizeof(NmpcScratch);

#if defined _WIN32
#include <windows.h>
static double now_seconds(void) {
    LARGE_INTEGER count, frequency;
    QueryPerformanceCounter(&count);
    QueryPerformanceFrequency(&frequency);
    return (double)count.QuadPart / (double)frequency.QuadPart;
}
#else
static double now_seconds(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}
#endif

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
    v[VR_SOLVER_STATUS] = STATUS_OK;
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

/* Formulation.initial_guess: the model rolled out with the previous force held, slacks at
 * their least feasible value, zero multipliers. */
static void cold_start(NmpcData *d, NmpcScratch *s) {
    double z0[NMPC_N_STATE], u[NMPC_N], zs[NMPC_N_STATE * NMPC_N];
    const casadi_real *arg[4] = {z0, u, &d->p[NMPC_P_EXCITATION], &d->p[NMPC_P_MODEL]};
    casadi_real *res[1] = {zs};
    int finite = 1;
    for (int i = 0; i < NMPC_N_STATE; ++i) z0[i] = (d->p[i] - NMPC_STATE_OFFSET[i]) / NMPC_STATE_SCALE[i];
    for (int k = 0; k < NMPC_N; ++k) u[k] = d->p[NMPC_P_PREVIOUS_FORCE] / NMPC_ACTUATOR_FORCE_SCALE;
    if (nmpc_rollout(arg, res, s->iw, s->w, 0) != 0) finite = 0;
    for (int i = 0; i < NMPC_N_STATE * NMPC_N && finite; ++i) finite = isfinite(zs[i]);
    if (!finite)
        for (int k = 0; k < NMPC_N; ++k) memcpy(&zs[k * NMPC_N_STATE], z0, sizeof z0);
    memset(d->x0, 0, sizeof d->x0);
    for (int i = 0; i < NMPC_N_STATE; ++i) d->x0[NMPC_STATE_INDEX[i]] = z0[i];
    for (int k = 0; k < NMPC_N; ++k) {
        for (int i = 0; i < NMPC_N_STATE; ++i)
            d->x0[NMPC_STATE_INDEX[(k + 1) * NMPC_N_STATE + i]] = zs[k * NMPC_N_STATE + i];
        d->x0[NMPC_CONTROL_INDEX[k]] = u[k];
        d->x0[NMPC_SLACK_INDEX[k]] =
            fmax(zs[k * NMPC_N_STATE] - d->p[NMPC_P_FORCE_THRESHOLD] / NMPC_VARIABLE_FORCE_SCALE, 0.0);
    }
    memset(d->lam_x0, 0, sizeof d->lam_x0);
    memset(d->lam_g0, 0, sizeof d->lam_g0);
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

static int solve(NmpcData *d, NmpcScratch *s) {
    const casadi_real *arg[NMPC_SZ_ARG];
    casadi_real *res[NMPC_SZ_RES];
    int mem, status;
    memset(arg, 0, sizeof arg);
    memset(res, 0, sizeof res);
    arg[0] = d->x0;
    arg[1] = d->p;
    arg[2] = d->lbx;
    arg[3] = d->ubx;
    arg[4] = NMPC_LBG;
    arg[5] = NMPC_UBG;
    arg[6] = d->lam_x0;
    arg[7] = d->lam_g0;
    res[0] = d->x;
    res[1] = &d->f;
    res[2] = d->g;
    res[3] = d->lam_x;
    res[4] = d->lam_g;
    res[5] = NULL; /* lam_p is not computed */
    lock_pool();
    mem = nmpc_solver_checkout();
    unlock_pool();
    if (mem < 0) return -1;
    status = nmpc_solver(arg, res, s->iw, s->w, mem);
    lock_pool();
    nmpc_solver_release(mem);
    unlock_pool();
    if (status != 0) return status;
    for (int i = 0; i < NMPC_N_W; ++i)
        if (!isfinite(d->x[i])) return -2;
    return 0;
}

/* NmpcController._predict_over_delay: advance the measured [F_T, L_MT, V_MT, a] of m over the
 * pending commands with the inner model (model constants: p's model part), excitation held;
 * then sanitise again. */
static void predict_over_delay(NmpcData *d, NmpcScratch *s, double m[NMPC_N_MEASUREMENT]) {
    double z[NMPC_N_STATE], z_next[NMPC_N_STATE], u;
    const casadi_real *arg[NMPC_STEP_SZ_ARG];
    casadi_real *res[NMPC_STEP_SZ_RES];
    memset(arg, 0, sizeof arg);
    memset(res, 0, sizeof res);
    for (int j = 0; j < d->core.n_pending; ++j) {
        double command = d->core.pending[j];
        for (int i = 0; i < 4; ++i) z[i] = (m[i] - NMPC_STATE_OFFSET[i]) / NMPC_STATE_SCALE[i];
        z[4] = (command - NMPC_STATE_OFFSET[4]) / NMPC_STATE_SCALE[4];
        u = command / NMPC_ACTUATOR_FORCE_SCALE;
        arg[0] = z;
        arg[1] = &u;
        arg[2] = &m[4];
        arg[3] = &d->p[NMPC_P_MODEL];
        res[0] = z_next;
        if (nmpc_step(arg, res, s->iw, s->w, 0) != 0)
            for (int i = 0; i < NMPC_N_STATE; ++i) z_next[i] = NAN; /* the solve then fails */
        for (int i = 0; i < 4; ++i) m[i] = z_next[i] * NMPC_STATE_SCALE[i] + NMPC_STATE_OFFSET[i];
    }
    m[0] = fmax(m[0], NMPC_MIN_TENDON_FORCE);
    m[3] = fmin(fmax(m[3], 0.0), 1.0);
    m[4] = fmin(fmax(m[4], 0.0), 1.0);
}

/* p from the measurement, the parameters and the previous force (Formulation.parameter_vector);
 * cosim/export/native/nmpc_fmu.py generates no other entry (it refuses NLPs that have one) */
static void pack_parameters(NmpcData *d, const double *v, const double m[NMPC_N_MEASUREMENT]) {
    for (int i = 0; i < NMPC_N_P; ++i) {
        if (NMPC_P_MEASUREMENT[i] >= 0) d->p[i] = m[NMPC_P_MEASUREMENT[i]];
        else if (P_PARAMETER_VRS[i] >= 0) d->p[i] = v[P_PARAMETER_VRS[i]];
        else if (i == NMPC_P_PREVIOUS_FORCE) d->p[i] = d->core.previous_force;
        else d->p[i] = NAN; /* unreachable: the solve would fail, never guess */
    }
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
    double m[NMPC_N_MEASUREMENT], plan[NMPC_N], plan_force[NMPC_N], start, solve_time, u0, peak;
    double force;
    int finite = 1, ok, late, problem;
    /* a state restored from a host's bytes is untrusted: no out-of-range index is run on */
    problem = nmpc_core_state_check(&d->core_settings, &d->core);
    if (problem != 0 || d->core_settings.horizon != NMPC_N || d->core_settings.lag != 0) {
        model_log(ctx, 1, "the NMPC core's state fails its check %d (nmpc_core_state_check; "
                  "allowed: a state of this FMU, horizon %d): a corrupt FMU state was set", problem,
                  NMPC_N);
        return MODEL_ERROR;
    }
    switch (classify_step(ctx, time, step)) {
    case STEP_SAMPLE: break;
    case STEP_REMAINDER: return MODEL_OK; /* no sample: outputs and state stay */
    default: return MODEL_DISCARD;
    }
    d->core.steps++;
    for (int i = 0; i < NMPC_N_MEASUREMENT; ++i) {
        m[i] = v[MEASUREMENT_VRS[i]];
        finite = finite && isfinite(m[i]);
    }
    if (!finite) {
        d->has_solution = 0; /* the warm start no longer matches the state */
        force = nmpc_core_invalid_input(&d->core_settings, &d->core);
        set_outputs(ctx, force, 0.0, STATUS_INVALID_INPUT);
        return MODEL_OK;
    }
    /* controller.nlp.formulation.sanitize_measurement */
    m[0] = fmax(m[0], NMPC_MIN_TENDON_FORCE);
    m[3] = fmin(fmax(m[3], 0.0), 1.0);
    m[4] = fmin(fmax(m[4], 0.0), 1.0);

    start = now_seconds();
    pack_parameters(d, v, m);
    if (d->core.n_pending > 0) { /* the state when this command starts to act */
        predict_over_delay(d, s, m);
        pack_parameters(d, v, m);
    }
    if (d->has_solution) { /* shift primal and dual by one interval */
        for (int i = 0; i < NMPC_N_W; ++i) {
            d->x0[i] = d->x[NMPC_SHIFT_W[i]];
            d->lam_x0[i] = d->lam_x[NMPC_SHIFT_W[i]];
        }
        for (int i = 0; i < NMPC_N_G; ++i) d->lam_g0[i] = d->lam_g[NMPC_SHIFT_G[i]];
    } else {
        cold_start(d, s);
    }
    for (int i = 0; i < NMPC_N_STATE; ++i)
        d->x0[NMPC_STATE_INDEX[i]] = (d->p[i] - NMPC_STATE_OFFSET[i]) / NMPC_STATE_SCALE[i];
    ok = solve(d, s) == 0;
    d->has_solution = ok;
    u0 = d->x[NMPC_CONTROL_INDEX[0]] * NMPC_ACTUATOR_FORCE_SCALE;
    solve_time = now_seconds() - start;
    if (!ok) {
        d->has_solution = 0;
        force = nmpc_core_solve_failed(&d->core_settings, &d->core, m[0]);
        set_outputs(ctx, force, solve_time, STATUS_SOLVER_FAILURE);
        return MODEL_OK;
    }
    late = d->deadline > 0.0 && solve_time > d->deadline;
    peak = -INFINITY;
    for (int k = 0; k < NMPC_N; ++k) {
        plan[k] = d->x[NMPC_CONTROL_INDEX[k]] * NMPC_ACTUATOR_FORCE_SCALE;
        plan_force[k] = d->x[NMPC_STATE_INDEX[(k + 1) * NMPC_N_STATE]] * NMPC_STATE_SCALE[0]
                        + NMPC_STATE_OFFSET[0];
        peak = fmax(peak, plan_force[k]);
    }
    /* late: the old plan's fallback is sent, the new plan kept for later fallbacks */
    force = nmpc_core_solved(&d->core_settings, &d->core, plan, plan_force, u0, peak, late, m[0]);
    set_outputs(ctx, force, solve_time, late ? STATUS_DEADLINE_MISS : STATUS_OK);
    return MODEL_OK;
}
