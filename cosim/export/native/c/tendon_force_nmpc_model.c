/*
 * tendon_force_nmpc_model.c - the tendon-force NMPC behind fmi2_cs.c / fmi3_cs.c (native twin of
 * controller/fmu/tendon_force_nmpc.py).
 *
 * Nothing of the controller is written here. The NLPs are generated (cosim/export/native/nmpc.py:
 * the real-time solver, the cold start's rollout and the one-interval step of each, described by
 * a NativeNlp, native_nlp.h); one NMPC is such an NLP run by the NMPC core
 * (controller/nlp/csrc/nmpc_core.c, the same C that controller.nmpc.NmpcController runs), with
 * the run-time values, the forecast and the estimates of native_nmpc.c. The `robust` build adds
 * the mechanisms and their composition (controller/clib/csrc: the standing calibration, the
 * actuator identification with its probe and the hand-over to the actuator-aware NMPC, the
 * force-velocity slope with the slope-scaled w_P, the dF_T/dt offset, the cost switch at
 * binding), the same C the PythonFMU controller calls, with the settings its Python factories
 * make (cosim/export/native/robust_build.py writes them into native_robust.c). This file places
 * the steps on the sample grid, fills the NMPCs' run-time values and the few settings that
 * follow the FMU's parameters, points the composition at the instance's states, and sets the
 * outputs.
 *
 * Every state is in the model data (plain data, no pointers: fmi2GetFMUstate copies it); the
 * pointers (the NMPCs' problems, the ops tables, the mechanisms' settings) are in the scratch,
 * bound from the data at each step. A restored state runs only if every check passes.
 *
 * Served (cosim/export/native/nmpc_fmu.py): the built configuration only (String parameters
 * allow only it); with `paper` and `default` a told lag (actuator_time_constant > 0) and the
 * estimation switches (standing_calibration, offset_estimation) are refused by name at
 * initialisation. The told rate limit is a structure of the build (NATIVE_RATE_LIMITED: its NLPs
 * have the command-change rows): a build without them refuses actuator_force_rate_limit > 0 by
 * name, one with them serves every value > 0 and refuses 0 (its NLPs are not the unlimited
 * ones).
 *
 * Communication steps are placed on the controller's sample grid t_0 + k sample_time as
 * controller/fmu/sample_grid.py does (same rule, same tolerances): a step ending within rounding of
 * the next grid point is a sample, one ending within rounding of the grid point already reached
 * is a remainder of the host's rounding (no sample, outputs held), anything else is refused.
 */
#define _POSIX_C_SOURCE 200809L
#include <float.h>
#include <math.h>
#include <string.h>

#include "model.h"
#include "config.h"
#include "native_nmpc.h"
#if NATIVE_ROBUST
#include "native_robust.h"
#else
#include "native_single.h"
#endif

/* controller.fmu.sample_grid.StepKind */
enum { STEP_SAMPLE = 0, STEP_REMAINDER = 1, STEP_MISMATCH = -1 };

static const int MEASUREMENT_VRS[5] = NATIVE_MEASUREMENT_VRS;
static const int FIXED_VRS[NATIVE_N_FIXED + 1] = NATIVE_FIXED_VRS;
static const double FIXED_VALUES[NATIVE_N_FIXED + 1] = NATIVE_FIXED_VALUES;

#if NATIVE_ROBUST
#define N_NMPC 2   /* the start NMPC, the actuator-aware one it may hand over to */
#else
#define N_NMPC 1
#endif

typedef struct {
    NativeNmpcState nmpc[N_NMPC];
#if NATIVE_ROBUST
    double identifier[NATIVE_IDENTIFIER_STATE_DOUBLES];   /* ActuatorIdentificationState */
    ActuatorProbeState probe;
    StandingCalibrationState calibration;
    ForceVelocitySlopeState slope;
    ForceRateOffsetState offset[N_NMPC];
    RobustAdaptationState adaptation;
    RobustCompositionState composition;
    HopPeakFeedbackState peak_feedback;
    ActuatorIdentificationSettings identifier_settings;   /* with the FMU's gravity, weight */
    RobustAdaptationSettings adaptation_numbers;          /* (pointers NULL: set in scratch) */
    RobustCompositionSettings composition_numbers;
    int told_lag;            /* told a lag: the actuator-aware NMPC from the start */
    int calibration_reported;
#endif
    int grid_started;                      /* the sample grid (controller.fmu.sample_grid.SampleGrid) */
    double grid_origin;                    /* t_0 [s]: the first communication point */
    long long grid_samples;                /* samples taken since t_0 */
    int logged_rounded_sample, logged_remainder;
} NmpcData;

typedef struct {
    /* 1 once the pointers below are bound to the data and the data passed its checks (after
     * initialisation, or at the first step after a state was set: the adapter zeroes the
     * scratch then, model.h) */
    int verified;
    NativeWork work;
    NativeNmpc nmpc[N_NMPC];
#if NATIVE_ROBUST
    RobustAdaptationSettings adaptation;
    RobustCompositionSettings composition;
    EstFunction slope_regressor;
#endif
} NmpcScratch;

const size_t MODEL_DATA_SIZE = sizeof(NmpcData);
const size_t MODEL_SCRATCH_SIZE = sizeof(NmpcScratch);

static const NativeNlp *const NLPS[N_NMPC] = NATIVE_NLPS;

#if NATIVE_ROBUST
/* named_configurations.runtime_for: the contact gate at a fraction of the body weight (both
 * NMPCs); the actuator-aware NMPC's excitation forecast (variants.with_estimation) */
static const double CONTACT_FRACTION[N_NMPC] = {NATIVE_CONTACT_FRACTION, NATIVE_CONTACT_FRACTION};
static const ExcitationForecastSettings *forecast_settings(int i) {
    /* the start NMPC's (it forecasts with a told rate limit: the actuator-aware horizon) */
    return i == 1 ? &native_lag_forecast_settings : &native_start_forecast_settings;
}
#else
/* the configuration's contact gate and forecast (named_configurations.runtime_for, the
 * NmpcController's forecast settings): robust_build.generate_single */
static const double CONTACT_FRACTION[N_NMPC] = {NATIVE_SINGLE_CONTACT_FRACTION};
static const ExcitationForecastSettings *forecast_settings(int i) {
    (void)i;
    return &native_single_forecast_settings;
}
#endif

/* fmu_src.actuator.delay_steps of actuator_delay in samples of the built sample_time, or -1
 * (logged, naming actuator_delay) if it is no whole number of them or too long. */
static int actuator_delay_steps(const ModelContext *ctx) {
    double sample = NLPS[0]->sample_time;
    double delay = ctx->values[VR_ACTUATOR_DELAY], n = floor(delay / sample + 0.5);
    if (!(fabs(n * sample - delay) <= 1e-6 * sample) || n < 0.0 || n > NATIVE_MAX_ACTUATOR_DELAY) {
        model_log(ctx, 1, "actuator_delay = %.17g s is not a whole number of %g s steps (allowed: 0, "
                  "%g, %g, ... up to %g s)", delay, sample, sample, 2.0 * sample,
                  NATIVE_MAX_ACTUATOR_DELAY * sample);
        return -1;
    }
    return (int)n;
}

/* Pointers from the data: the NMPCs, and for robust the mechanisms' settings and the ops. */
static void bind(ModelContext *ctx) {
    NmpcData *d = (NmpcData *)ctx->data;
    NmpcScratch *s = (NmpcScratch *)ctx->scratch;
    for (int i = 0; i < N_NMPC; ++i)
        native_nmpc_bind(&s->nmpc[i], NLPS[i], &d->nmpc[i], &s->work,
#if NATIVE_ROBUST
                         &native_standing_residual_function
#else
                         NULL
#endif
        );
#if NATIVE_ROBUST
    {   /* told a lag, the actuator-aware NMPC (nmpc[1]) is also the one it starts with */
        RobustAdaptationSettings *a = &s->adaptation;
        RobustCompositionSettings *c = &s->composition;
        NativeNmpc *start = &s->nmpc[d->told_lag ? 1 : 0], *lag = &s->nmpc[1];
        *a = d->adaptation_numbers;
        a->identifier_settings = &d->identifier_settings;
        a->identifier = (ActuatorIdentificationState *)d->identifier;
        a->probe_settings = &native_probe_settings;
        a->probe = &d->probe;
        a->start = &start->ops;
        a->lag = &lag->ops;
        a->lag_offset_settings = d->told_lag ? &native_told_lag_offset_settings
                                             : &native_lag_offset_settings;
        a->lag_offset = &d->offset[d->told_lag ? 0 : 1];
        *c = d->composition_numbers;
        c->start = &start->ops;
        c->adaptation = a;
        c->adaptation_state = &d->adaptation;
        c->calibration_settings = &native_calibration_settings;
        c->calibration = &d->calibration;
        c->slope_settings = &native_slope_settings;
        c->slope = &d->slope;
        s->slope_regressor = native_est_function(&native_slope_regressor_function, &s->work);
        c->slope_regressor = &s->slope_regressor;
        c->offset_settings = d->told_lag ? &native_told_lag_offset_settings
                                         : &native_start_offset_settings;
        c->offset = &d->offset[0];
        c->offset_next_force = &start->next_tendon_force;
        c->lag_offset_next_force = &lag->next_tendon_force;
        c->peak_feedback_settings = &native_peak_feedback_settings;
        c->peak_feedback = &d->peak_feedback;
    }
#endif
}

/* p's entries the descriptor names (NativeNlpParameters) that are FMU variables of the same
 * name (the others, w_P and w_I of robust, are its configuration's: initialize_robust). */
static void set_named_parameters(NativeNmpc *n, const double *v) {
    const NativeNlpParameters *ix = &n->nlp->p_index;
    native_nmpc_set_parameter(n, ix->force_threshold, v[VR_FORCE_THRESHOLD]);
    native_nmpc_set_parameter(n, ix->weight_u, v[VR_WEIGHT_U]);
    native_nmpc_set_parameter(n, ix->weight_du, v[VR_WEIGHT_DU]);
    native_nmpc_set_parameter(n, ix->weight_force, v[VR_WEIGHT_FORCE]);
    native_nmpc_set_parameter(n, ix->body_weight, v[VR_BODY_WEIGHT]);
    native_nmpc_set_parameter(n, ix->tendon_slack_length, v[VR_TENDON_SLACK_LENGTH]);
}

int model_check_parameters(const ModelContext *ctx) {
    const double *v = ctx->values;
    int ok = 1;
    for (int i = 0; i < NATIVE_N_FIXED; ++i) {
        const VariableInfo *var = &VARIABLES[FIXED_VRS[i]];
        double value = v[FIXED_VRS[i]], built = FIXED_VALUES[i];
        if (!(fabs(value - built) <= 1e-12 * fmax(1.0, fabs(built)))) {
            model_log(ctx, 1, "%s = %.17g is not supported by this native NMPC (allowed: %.17g%s%s, "
                      "the value its solver was generated for; rebuild the native FMU for another)",
                      var->name, value, built, var->unit[0] ? " " : "", var->unit);
            ok = 0;
        }
    }
    for (int i = 0; i < N_NMPC; ++i) {
        /* controller.nlp.condensing.convexity_problem: the dense QP solver needs a strictly
         * convex QP (the actuator-aware NMPC of robust has eq. 8's weights of its own) */
        double w_u = v[VR_WEIGHT_U], w_du = v[VR_WEIGHT_DU];
        if (i == 0 && NLPS[i]->condensed && !(w_u > 0.0 || w_du > 0.0)) {
            model_log(ctx, 1, "weight_u = %.17g and weight_du = %.17g leave the condensed QP's "
                      "Hessian without a positive-definite input block (allowed with this native "
                      "NMPC's condensed QP solver: weight_u > 0 or weight_du > 0; a build with "
                      "qp_solver qrqp accepts both 0)", w_u, w_du);
            ok = 0;
        }
    }
    if (!(v[VR_INPUT_DELAY_STEPS] >= 0.0 && v[VR_INPUT_DELAY_STEPS] <= NATIVE_MAX_INPUT_DELAY)) {
        model_log(ctx, 1, "input_delay_steps = %.17g is out of range (allowed: [0, %d])",
                  v[VR_INPUT_DELAY_STEPS], NATIVE_MAX_INPUT_DELAY);
        ok = 0;
    }
    if (actuator_delay_steps(ctx) < 0) ok = 0;
#if !NATIVE_ROBUST && !NATIVE_SINGLE_LAG
    if (v[VR_ACTUATOR_TIME_CONSTANT] != 0.0) {
        model_log(ctx, 1, "actuator_time_constant = %.17g s is not supported by this native NMPC "
                  "(allowed: 0 s: its NLP models an ideal actuator; configuration robust serves a "
                  "told lag, and a build of actuator_aware told one: cosim.export.native.nmpc_fmu"
                  ".spec({\"configuration\": \"actuator_aware\", \"actuator_time_constant\": "
                  "tau}))", v[VR_ACTUATOR_TIME_CONSTANT]);
        ok = 0;
    }
#elif !NATIVE_ROBUST
    if (!(v[VR_ACTUATOR_TIME_CONSTANT] > 0.0)) {
        model_log(ctx, 1, "actuator_time_constant = %.17g s is not supported by this native NMPC "
                  "(allowed: > 0 s: it was built for a told lag, its NLP has the lag state; the "
                  "build told 0 s serves an ideal actuator)", v[VR_ACTUATOR_TIME_CONSTANT]);
        ok = 0;
    }
#endif
#if NATIVE_RATE_LIMITED
    if (!(v[VR_ACTUATOR_FORCE_RATE_LIMIT] > 0.0)) {
        model_log(ctx, 1, "actuator_force_rate_limit = %.17g N/s is not supported by this native "
                  "NMPC (allowed: (0, %g] N/s: it was built for a told rate limit, its NLPs have "
                  "the command-change rows; the default build serves 0 N/s, no limit)",
                  v[VR_ACTUATOR_FORCE_RATE_LIMIT], VARIABLES[VR_ACTUATOR_FORCE_RATE_LIMIT].high);
        ok = 0;
    }
#else
    if (v[VR_ACTUATOR_FORCE_RATE_LIMIT] != 0.0) {
        model_log(ctx, 1, "actuator_force_rate_limit = %.17g N/s is not supported by this native "
                  "NMPC (allowed: 0 N/s, no limit: its NLPs have no command-change rows; a "
                  "native build that serves every told limit > 0: cosim.export.native.nmpc_fmu."
                  "spec({\"actuator_force_rate_limit\": R}) with R > 0, or TendonForceNmpc)",
                  v[VR_ACTUATOR_FORCE_RATE_LIMIT]);
        ok = 0;
    }
#endif
#if !NATIVE_ROBUST
    if (v[VR_STANDING_CALIBRATION] != 0.0) {
        model_log(ctx, 1, "standing_calibration = true is not supported by this native NMPC "
                  "(allowed: false; configuration robust calibrates, natively too)");
        ok = 0;
    }
    if (v[VR_OFFSET_ESTIMATION] != 0.0) {
        model_log(ctx, 1, "offset_estimation = true is not supported by this native NMPC "
                  "(allowed: false; configuration robust estimates the offset, natively too)");
        ok = 0;
    }
#endif
    return ok ? MODEL_OK : MODEL_ERROR;
}

#if NATIVE_ROBUST
/* The settings' numbers that follow the FMU's parameters (the Python factories' rules,
 * cosim/export/native/robust_build.py), then every mechanism's state reset. */
static int initialize_robust(ModelContext *ctx, int told_delay_steps) {
    NmpcData *d = (NmpcData *)ctx->data;
    NmpcScratch *s = (NmpcScratch *)ctx->scratch;
    const double *v = ctx->values;
    const int cost_vrs[3] = {VR_WEIGHT_U, VR_WEIGHT_DU, VR_WEIGHT_FORCE};
    const RobustCompositionSettings *composition = d->told_lag
        ? &native_told_lag_composition_template : &native_composition_template;
    int switch_cost = composition->has_cost_switch, code;
    EstFunction lag_sample = native_est_function(&native_lag_sample_function, &s->work);
    /* the identifier's bank for the lag it is told (actuator_identification_grid, _configure:
     * variants.actuator_adaptation's ActuatorIdentifier), its gravity and told weight */
    d->identifier_settings = native_identifier_settings;
    d->identifier_settings.gravity = v[VR_GRAVITY];
    d->identifier_settings.told_body_weight = v[VR_BODY_WEIGHT];
    code = actuator_identification_grid(&d->identifier_settings, NATIVE_IDENTIFIER_LAG_GRID,
                                        NATIVE_IDENTIFIER_LAGS, NATIVE_IDENTIFIER_DELAY_GRID,
                                        NATIVE_IDENTIFIER_DELAYS, v[VR_ACTUATOR_TIME_CONSTANT]);
    if (code == AI_OK) code = actuator_identification_configure(&d->identifier_settings, &lag_sample);
    if (code != AI_OK || actuator_identification_state_size(&d->identifier_settings)
                             > (long)sizeof d->identifier) {
        model_log(ctx, 1, "the actuator identification refuses its bank for actuator_time_constant "
                  "= %.17g s (code %d; allowed: [0, 1] s)", v[VR_ACTUATOR_TIME_CONSTANT], code);
        return MODEL_ERROR;
    }
    d->adaptation_numbers = d->told_lag ? native_told_lag_adaptation_template
                                        : native_adaptation_template;
    d->adaptation_numbers.told_delay = v[VR_ACTUATOR_DELAY];
    d->adaptation_numbers.told_delay_steps = told_delay_steps;
    d->adaptation_numbers.n_sent = told_delay_steps + NATIVE_MAX_CANDIDATE_DELAY + 1;
    if (d->adaptation_numbers.n_sent > ROBUST_MAX_SENT) {
        model_log(ctx, 1, "input_delay_steps + actuator_delay = %d samples (allowed: at most %d "
                  "with the identifier's candidate delays)", told_delay_steps,
                  ROBUST_MAX_SENT - 1 - NATIVE_MAX_CANDIDATE_DELAY);
        return MODEL_ERROR;
    }
    d->composition_numbers = *composition;
    /* a cost switch only with eq. 8's weights (weights a user chose hold throughout) */
    for (int i = 0; i < 3; ++i) {
        d->composition_numbers.unbound_cost[i] = v[cost_vrs[i]];
        if (v[cost_vrs[i]] != NATIVE_EQ8_COST_WEIGHTS[i]) switch_cost = 0;
    }
    d->composition_numbers.has_cost_switch = switch_cost;
    d->composition_numbers.force_threshold = v[VR_FORCE_THRESHOLD];   /* the peak feedback's */
    bind(ctx);
    if (d->told_lag) {   /* the actuator-aware NMPC from the start: the configuration's w_P */
        NativeNmpc *lag = &s->nmpc[1];
        native_nmpc_set_parameter(lag, lag->nlp->p_index.positive_work_weight,
                                  NATIVE_TOLD_LAG_POSITIVE_WORK_WEIGHT);
    } else {   /* the one it may hand over to has its own run-time values (actuator_adaptation) */
        NativeNmpc *lag = &s->nmpc[1], *start = &s->nmpc[0];
        const NativeNlpParameters *ix = &lag->nlp->p_index;
        native_nmpc_set_parameter(lag, ix->positive_work_weight, NATIVE_LAG_POSITIVE_WORK_WEIGHT);
        native_nmpc_set_parameter(lag, ix->weight_u, NATIVE_LAG_COST_WEIGHTS[0]);
        native_nmpc_set_parameter(lag, ix->weight_du, NATIVE_LAG_COST_WEIGHTS[1]);
        native_nmpc_set_parameter(lag, ix->weight_force, NATIVE_LAG_COST_WEIGHTS[2]);
        native_nmpc_set_parameter(lag, ix->weight_impulse, NATIVE_LAG_COST_WEIGHTS[3]);
        native_nmpc_set_parameter(start, start->nlp->p_index.positive_work_weight,
                                  NATIVE_START_POSITIVE_WORK_WEIGHT);
        native_nmpc_set_parameter(start, start->nlp->p_index.weight_impulse,
                                  NATIVE_START_WEIGHT_IMPULSE);
    }
    force_rate_offset_reset(&d->offset[1]);   /* (the start NMPC's: the composition's reset) */
    if (robust_composition_reset(&s->composition, &d->composition) != ROBUST_OK) {
        model_log(ctx, 1, "the robust composition's reset failed (an NMPC refused its start "
                  "values)");
        return MODEL_ERROR;
    }
    d->calibration_reported = 0;
    return MODEL_OK;
}
#endif

int model_initialize(ModelContext *ctx, double start_time) {
    NmpcData *d = (NmpcData *)ctx->data;
    NmpcScratch *s = (NmpcScratch *)ctx->scratch;
    double *v = ctx->values;
    int input_delay = (int)v[VR_INPUT_DELAY_STEPS], delay = actuator_delay_steps(ctx);
    double hop_frequency = v[VR_HOP_FREQUENCY], expected = 0.0;
    (void)start_time;
    memset(d, 0, sizeof *d);
    s->verified = 0;   /* until initialisation has made the whole state */
#if NATIVE_ROBUST
    d->told_lag = v[VR_ACTUATOR_TIME_CONSTANT] > 0.0;
#endif
    bind(ctx);
    /* named_configurations.runtime_for: the forecast's expected period from hop_frequency */
    if (hop_frequency > 0.0) expected = fmin(1.0 / hop_frequency, NATIVE_MAX_EXPECTED_PERIOD);
    for (int i = 0; i < N_NMPC; ++i) {
        double contact = CONTACT_FRACTION[i] * v[VR_BODY_WEIGHT];
        /* the told lag is the actuator-aware NMPC's (model_check_parameters: robust only) */
        double told_lag = NLPS[i]->lag ? v[VR_ACTUATOR_TIME_CONSTANT] : 0.0;
        int code = native_nmpc_configure(
            &s->nmpc[i], v, v[VR_ACTUATOR_FORCE_MAX], v[VR_ACTUATOR_FORCE_RATE_LIMIT], contact,
            told_lag, v[VR_ACTUATOR_DELAY],
            input_delay, v[VR_SOLVE_DEADLINE], NATIVE_MODEL_FORCE_VELOCITY_SLOPE,
            forecast_settings(i), expected);
        if (code == 1) {
            model_log(ctx, 1, "actuator_force_max = %.17g N is not finite and >= 0 (allowed: "
                      "[0, inf) N)", v[VR_ACTUATOR_FORCE_MAX]);
            return MODEL_ERROR;
        }
        if (code == 3) {
            model_log(ctx, 1, "actuator_force_rate_limit = %.17g N/s is not finite and >= 0, or "
                      "this NLP has no command-change rows (allowed: [0, inf) N/s, > 0 only with "
                      "a build for a told rate limit)", v[VR_ACTUATOR_FORCE_RATE_LIMIT]);
            return MODEL_ERROR;
        }
        if (code != 0) {
            model_log(ctx, 1, "input_delay_steps + actuator_delay = %d samples is more than the "
                      "NMPC core's queue holds (allowed: at most %d)", input_delay + delay,
                      NMPC_CORE_MAX_DELAY);
            return MODEL_ERROR;
        }
        set_named_parameters(&s->nmpc[i], v);
    }
#if NATIVE_ROBUST
    if (initialize_robust(ctx, input_delay + delay) != MODEL_OK) return MODEL_ERROR;
#else
    native_nmpc_set_parameter(&s->nmpc[0], NLPS[0]->p_index.positive_work_weight,
                              NATIVE_SINGLE_POSITIVE_WORK_WEIGHT);
    native_nmpc_set_parameter(&s->nmpc[0], NLPS[0]->p_index.weight_impulse,
                              NATIVE_SINGLE_WEIGHT_IMPULSE);
#endif
    v[VR_TENDON_FORCE_RATE_OFFSET] = 0.0;
    v[VR_CALIBRATED_TENDON_SLACK_LENGTH] = native_nmpc_tendon_slack_length(&s->nmpc[0]);
    s->verified = 1;   /* the state initialisation made */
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
    NmpcScratch *s = (NmpcScratch *)ctx->scratch;
    bind(ctx);
    for (int i = 0; i < N_NMPC; ++i)
        if (native_nmpc_set_limits(&s->nmpc[i], ctx->values[VR_ACTUATOR_FORCE_MAX],
                                   ctx->values[VR_SOLVE_DEADLINE]) != 0) {
            model_log(ctx, 1, "actuator_force_max = %.17g N is not finite and >= 0 (allowed: "
                      "[0, inf) N)", ctx->values[VR_ACTUATOR_FORCE_MAX]);
            return MODEL_ERROR;
        }
    return MODEL_OK;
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

/* The outputs of a sample: the command and what the NMPC that runs now reports. */
static void set_outputs(ModelContext *ctx, const NativeNmpc *running, double force,
                        double solve_time, int status, double peak) {
    const NmpcCoreState *core = &running->st->core;
    double *v = ctx->values;
    v[VR_ACTUATOR_FORCE] = force;
    v[VR_SOLVE_TIME] = solve_time;
    v[VR_SOLVER_STATUS] = status;
    v[VR_PREDICTED_PEAK_TENDON_FORCE] = peak;
    v[VR_DEADLINE_MISSES] = (double)core->deadline_misses;
    v[VR_SOLVER_FAILURES] = (double)core->failures;
    v[VR_INVALID_INPUTS] = (double)core->invalid_inputs;
    v[VR_TENDON_FORCE_RATE_OFFSET] = running->st->offset;
    v[VR_CALIBRATED_TENDON_SLACK_LENGTH] = native_nmpc_tendon_slack_length(running);
}

/* NULL if every state restored from a host's bytes may be run on (no out-of-range index), else
 * the name of the check that fails (and of its part in *part). */
static const char *state_check(ModelContext *ctx, const char **part) {
    NmpcScratch *s = (NmpcScratch *)ctx->scratch;
    for (int i = 0; i < N_NMPC; ++i) {
        int code = native_nmpc_state_check(&s->nmpc[i]);
        if (code != 0) {
            *part = NLPS[i]->name;
            return native_nmpc_check_name(code);
        }
    }
#if NATIVE_ROBUST
    {
        NmpcData *d = (NmpcData *)ctx->data;
        *part = "the robust composition";
        if (actuator_identification_check_state(&d->identifier_settings,
                                                (const ActuatorIdentificationState *)d->identifier))
            return "actuator_identification_check_state";
        if (actuator_probe_check_state(&native_probe_settings, &d->probe))
            return "actuator_probe_check_state";
        if (standing_calibration_state_check(&d->calibration))
            return "standing_calibration_state_check";
        if (!force_velocity_slope_state_valid(&d->slope, &native_slope_settings))
            return "force_velocity_slope_state_valid";   /* its ring's index and length */
        if (robust_adaptation_state_check(&s->adaptation, &d->adaptation))
            return "robust_adaptation_state_check";
        if (robust_composition_state_check(&s->composition, &d->composition))
            return "robust_composition_state_check";
    }
#endif
    return NULL;
}

#if NATIVE_ROBUST
/* The calibration's outcome, logged once (TendonForceNmpc._estimation_outputs). */
static void report_calibration(ModelContext *ctx, double time) {
    NmpcData *d = (NmpcData *)ctx->data;
    const StandingCalibrationOutputs *out = &d->calibration.outputs;
    if (d->calibration_reported || !out->done) return;
    d->calibration_reported = 1;
    if (out->outcome == 1)
        model_log(ctx, 0, "standing calibration at t = %.6g s: tendon_slack_length %.6g m -> "
                  "%.6g m in the inner model", time, ctx->values[VR_TENDON_SLACK_LENGTH],
                  out->tendon_slack_length);
    else
        model_warn(ctx, "standing calibration gave up at t = %.6g s: the inner model keeps "
                   "tendon_slack_length", time);
}
#endif

int model_do_step(ModelContext *ctx, double time, double step) {
    NmpcScratch *s = (NmpcScratch *)ctx->scratch;
    const double *v = ctx->values;
    double m[ROBUST_MAX_MEASUREMENT];
    const char *failed, *part = "";
    if (!s->verified) {
        /* a state restored from a host's bytes is untrusted: no out-of-range index is run on */
        bind(ctx);
        failed = state_check(ctx, &part);
        if (failed != NULL) {
            model_log(ctx, 1, "the controller's state fails %s of %s (allowed: a state of this "
                      "FMU): a corrupt FMU state was set", failed, part);
            return MODEL_ERROR;
        }
        s->verified = 1;
    }
    switch (classify_step(ctx, time, step)) {
    case STEP_SAMPLE: break;
    case STEP_REMAINDER: return MODEL_OK; /* no sample: outputs and state stay */
    default: return MODEL_DISCARD;
    }
    for (int i = 0; i < 5; ++i) m[i] = v[MEASUREMENT_VRS[i]];
#if NATIVE_ROBUST
    {
        NmpcData *d = (NmpcData *)ctx->data;
        RobustStepOutput out;
        const NativeNmpc *running;
        /* the force sensor is optional: NaN (not measured) leaves the prediction in charge */
        robust_composition_step(&s->composition, &d->composition, m, 5,
                                v[VR_APPLIED_ACTUATOR_FORCE], 1, &out);
        running = &s->nmpc[robust_adaptation_running(&s->adaptation, &d->adaptation)
                           == &s->nmpc[1].ops ? 1 : 0];
        /* (EstimatingNmpc.step: a standing sample is OK, a failed one SOLVER_FAILURE) */
        set_outputs(ctx, running, out.command,
                    out.kind == ROBUST_SOLVED ? running->solve_time : 0.0, out.status,
                    out.peak);
        report_calibration(ctx, time);
    }
#else
    {
        int status;
        double solve_time, force;
        force = native_nmpc_step(&s->nmpc[0], m, v[VR_APPLIED_ACTUATOR_FORCE], 1, &status,
                                 &solve_time);
        set_outputs(ctx, &s->nmpc[0], force, solve_time, status, s->nmpc[0].st->core.peak);
    }
#endif
    return MODEL_OK;
}
