/*
 * mtu_leg_plant_model.c - the hopping MTU-leg plant behind fmi2_cs.c (native twin of
 * fmu_src/mtu_leg_plant.py).
 *
 * The numerics are CasADi-generated from the library's expressions (mtu_leg_plant_casadi.c, see
 * cosim/native/plant.py): one RK4 sub-step per contraction model, the tendon force of the state
 * and the standing equilibrium, all with the muscle/body/activation parameters as inputs. This
 * file adds what the pythonfmu plant does around them: the excitation pulse train (as
 * fmu_src.activation.PulseTrain, sampled at the step start and held, with its hop-to-hop
 * variability drawn by the same counter-based generator, bit for bit), ceil(h / 0.1 ms) RK4
 * sub-steps per communication step, the step refusal on non-finite states, and the outputs.
 *
 * The actuator (fmu_src/actuator.py, as fmu_src/mtu_leg_plant.py applies it): the command passes
 * a transport delay of actuator_delay, a FIFO of whole communication steps fixed at the first step
 * (fmu_src.actuator.TransportDelay), then a first-order lag of actuator_time_constant and a rate
 * limit of actuator_force_rate_limit, whose applied force advances with the generated actuated RK4
 * step; without a lag and a rate limit the plain step takes the delayed command.
 * applied_actuator_force is the applied force at the end of the step.
 */
#include <math.h>
#include <stdint.h>
#include <string.h>

#include "model.h"
#include "config.h"
#include "mtu_leg_plant_casadi.h"

typedef int (*StepFunction)(const casadi_real **arg, casadi_real **res, casadi_int *iw,
                            casadi_real *w, int mem);

static const char *const MODEL_NAMES[PLANT_N_MODELS] = PLANT_MODEL_NAMES;
static const StepFunction MODEL_STEPS[PLANT_N_MODELS] = PLANT_MODEL_STEPS;
static const StepFunction MODEL_ACTUATED_STEPS[PLANT_N_MODELS] = PLANT_MODEL_ACTUATED_STEPS;
static const int PARAMETER_VRS[PLANT_N_PARAMETERS] = PLANT_PARAMETER_VRS;

/* fmu_src.actuator._STEP_TOLERANCE: a delay within this fraction of a step of n steps is n steps */
#define DELAY_STEP_TOLERANCE 1e-6

typedef struct {
    double x[4];                    /* [fiber_length, mtu_length, mtu_velocity, activation] */
    double p[PLANT_N_PARAMETERS];   /* the generated Functions' parameter vector */
    int model;                      /* index into MODEL_STEPS */
    double applied;                 /* applied actuator force [N] (the lag's state) */
    int delay_started;              /* the delay's step count is fixed (at the first step) */
    double delay_step;              /* the communication step it counts [s] */
    int delay_steps;                /* commands in the queue */
    int delay_head;                 /* index of the oldest (next to act) in the ring */
    double pending[PLANT_MAX_DELAY_STEPS]; /* commands sent, not yet acting [N] (a ring) */
    /* the variable pulse train's hop under way (a cache: any time can be looked up from hop 0) */
    double hop;                     /* its index (exact in a double) */
    double hop_onset;               /* its onset t_i [s] */
    double hop_period;              /* its period T_i [s] */
} PlantData;

const size_t MODEL_DATA_SIZE = sizeof(PlantData);
const size_t MODEL_SCRATCH_SIZE = 0; /* the generated Functions' work fits on the stack */

/* fmu_src.activation.PulseTrain.__call__ without variability */
static double pulse_train(double time, double frequency, double duty_cycle, double amplitude,
                          double onset) {
    double period, phase;
    if (time < onset) return 0.0;
    period = 1.0 / frequency;
    phase = fmod(time - onset, period);
    if (period - phase < 1e-12) phase = 0.0; /* k * period is always "on" */
    return phase < duty_cycle * period - 1e-12 ? amplitude : 0.0;
}

/* fmu_src.activation.splitmix64 (integers modulo 2^64) */
static uint64_t splitmix64(uint64_t key) {
    uint64_t z = key + UINT64_C(0x9E3779B97F4A7C15);
    z = (z ^ (z >> 30)) * UINT64_C(0xBF58476D1CE4E5B9);
    z = (z ^ (z >> 27)) * UINT64_C(0x94D049BB133111EB);
    return z ^ (z >> 31);
}

/* fmu_src.activation.hop_normal: 12 uniforms of 53 bits, summed in order, minus 6 (exact
 * products, a fixed order of sums: the Python draw's bits) */
static double hop_normal(double seed, double hop, int stream) {
    uint64_t base = ((uint64_t)seed << 32) + ((uint64_t)hop * 2u + (uint64_t)stream) * 12u;
    double total = 0.0;
    for (uint64_t j = 0; j < 12u; ++j)
        total += (double)(splitmix64(base + j) >> 11) * 0x1.0p-53;
    return total - 6.0;
}

/* fmu_src.activation.PulseTrain.hop_period */
static double hop_period(const double *v, double hop) {
    double cv = v[VR_HOP_PERIOD_VARIABILITY], period = 1.0 / v[VR_HOP_FREQUENCY], factor;
    if (cv == 0.0) return period;
    factor = fmin(fmax(1.0 + cv * hop_normal(v[VR_VARIABILITY_SEED], hop, 0), 0.5), 1.5);
    return period * factor;
}

/* fmu_src.activation.PulseTrain.hop_amplitude */
static double hop_amplitude(const double *v, double hop) {
    double cv = v[VR_EXCITATION_AMPLITUDE_VARIABILITY], amplitude = v[VR_EXCITATION_AMPLITUDE];
    if (cv == 0.0) return amplitude;
    return fmin(fmax(amplitude * (1.0 + cv * hop_normal(v[VR_VARIABILITY_SEED], hop, 1)), 0.0),
                1.0);
}

/* fmu_src.activation.PulseTrain.__call__ with variability: the hop under way is the last i with
 * t_i - 1e-12 <= time, the onsets summed hop by hop (t_{i+1} = t_i + T_i) as in Python; the
 * cached hop moves forwards, and restarts from hop 0 for an earlier time. */
static double variable_pulse_train(PlantData *d, const double *v, double time) {
    double onset = v[VR_EXCITATION_ONSET];
    if (time < onset) return 0.0;
    if (d->hop_period <= 0.0 || time < d->hop_onset - 1e-12) {
        d->hop = 0.0;
        d->hop_onset = onset;
        d->hop_period = hop_period(v, 0.0);
    }
    while (d->hop_onset + d->hop_period - 1e-12 <= time) {
        d->hop_onset = d->hop_onset + d->hop_period;
        d->hop += 1.0;
        d->hop_period = hop_period(v, d->hop);
    }
    return time - d->hop_onset < v[VR_DUTY_CYCLE] * d->hop_period - 1e-12
               ? hop_amplitude(v, d->hop) : 0.0;
}

static double excitation_at(ModelContext *ctx, double time) {
    const double *v = ctx->values;
    if (v[VR_USE_EXTERNAL_EXCITATION] != 0.0) return v[VR_EXCITATION_INPUT];
    if (v[VR_HOP_PERIOD_VARIABILITY] > 0.0 || v[VR_EXCITATION_AMPLITUDE_VARIABILITY] > 0.0)
        return variable_pulse_train((PlantData *)ctx->data, v, time);
    return pulse_train(time, v[VR_HOP_FREQUENCY], v[VR_DUTY_CYCLE], v[VR_EXCITATION_AMPLITUDE],
                       v[VR_EXCITATION_ONSET]);
}

static int tendon_force(const PlantData *d, const double *x, double *force) {
    const casadi_real *arg[2] = {x, d->p};
    casadi_real *res[1] = {force};
    casadi_int iw[PLANT_SZ_IW + 1];
    casadi_real w[PLANT_SZ_W + 1];
    return mtu_leg_tendon_force(arg, res, iw, w, 0);
}

static void update_outputs(ModelContext *ctx, double time) {
    PlantData *d = (PlantData *)ctx->data;
    double *v = ctx->values;
    double force = NAN;
    tendon_force(d, d->x, &force);
    v[VR_FIBER_LENGTH] = d->x[0];
    v[VR_MTU_LENGTH] = d->x[1];
    v[VR_MTU_VELOCITY] = d->x[2];
    v[VR_ACTIVATION] = d->x[3];
    v[VR_TENDON_FORCE] = force;
    v[VR_EXCITATION] = excitation_at(ctx, time);
    v[VR_APPLIED_ACTUATOR_FORCE] = d->applied;
}

/* fmu_src.actuator.delay_steps at the first step; later steps must keep that step while
 * commands are pending (PlantData.delay_step). MODEL_ERROR with a log line naming actuator_delay. */
static int delay_line(ModelContext *ctx, double step) {
    PlantData *d = (PlantData *)ctx->data;
    double delay = ctx->values[VR_ACTUATOR_DELAY], n;
    if (!d->delay_started) {
        n = floor(delay / step + 0.5);
        if (fabs(n * step - delay) > DELAY_STEP_TOLERANCE * step) {
            model_log(ctx, 1, "actuator_delay = %.17g s is not a whole number of %g s steps "
                      "(allowed: 0, %g, %g, ... up to 0.1 s)", delay, step, step, 2.0 * step);
            return MODEL_ERROR;
        }
        if (n > PLANT_MAX_DELAY_STEPS) {
            model_log(ctx, 1, "actuator_delay = %.17g s is %.0f steps of %g s (allowed: at most "
                      "%d steps in this native plant)", delay, n, step, PLANT_MAX_DELAY_STEPS);
            return MODEL_ERROR;
        }
        d->delay_started = 1;
        d->delay_step = step;
        d->delay_steps = (int)n;
        d->delay_head = 0;
        for (int i = 0; i < d->delay_steps; ++i) d->pending[i] = 0.0;
    } else if (d->delay_steps > 0 && fabs(step - d->delay_step) > 1e-12) { /* the pythonfmu key */
        model_log(ctx, 1, "actuator_delay = %.17g s counts whole communication steps of the first "
                  "step, %.9g s; this step is %.9g s (allowed with a delay: a constant step)",
                  delay, d->delay_step, step);
        return MODEL_ERROR;
    }
    return MODEL_OK;
}

int model_check_parameters(const ModelContext *ctx) {
    const char *model = ctx->strings[VR_CONTRACTION_MODEL];
    for (int i = 0; i < PLANT_N_MODELS; ++i)
        if (strcmp(model, MODEL_NAMES[i]) == 0) return MODEL_OK;
    model_log(ctx, 1, "contraction_model = '%s' is not supported by the native plant", model);
    return MODEL_ERROR;
}

int model_initialize(ModelContext *ctx, double start_time) {
    PlantData *d = (PlantData *)ctx->data;
    const char *model = ctx->strings[VR_CONTRACTION_MODEL];
    double x0[4], ok = 0.0, model_index;
    const casadi_real *arg[2];
    casadi_real *res[2];
    casadi_int iw[PLANT_SZ_IW + 1];
    casadi_real w[PLANT_SZ_W + 1];
    memset(d, 0, sizeof *d);
    for (int i = 0; i < PLANT_N_PARAMETERS; ++i) d->p[i] = ctx->values[PARAMETER_VRS[i]];
    d->model = -1;
    for (int i = 0; i < PLANT_N_MODELS; ++i)
        if (strcmp(model, MODEL_NAMES[i]) == 0) d->model = i;
    if (d->model < 0) return MODEL_ERROR;
    model_index = (double)d->model; /* each model stands in its own equilibrium */
    arg[0] = d->p;
    arg[1] = &model_index;
    res[0] = x0;
    res[1] = &ok;
    if (mtu_leg_standing(arg, res, iw, w, 0) != 0 || ok == 0.0) {
        model_log(ctx, 1, "no passive standing equilibrium for body_weight = %.17g N, "
                  "max_isometric_force = %.17g N, optimal_fiber_length = %.17g m, "
                  "pennation_angle = %.17g rad, damping = %.17g (the fibre-velocity root is not "
                  "bracketed in (max(1.0001 w, 0.3 l_opt), 2 l_opt))", ctx->values[VR_BODY_WEIGHT],
                  ctx->values[VR_MAX_ISOMETRIC_FORCE], ctx->values[VR_OPTIMAL_FIBER_LENGTH],
                  ctx->values[VR_PENNATION_ANGLE], ctx->values[VR_DAMPING]);
        return MODEL_ERROR;
    }
    memcpy(d->x, x0, sizeof x0);
    update_outputs(ctx, start_time);
    return MODEL_OK;
}

int model_do_step(ModelContext *ctx, double time, double step) {
    PlantData *d = (PlantData *)ctx->data;
    const double *v = ctx->values;
    double actuator_force = v[VR_ACTUATOR_FORCE];
    double excitation = excitation_at(ctx, time); /* zero-order hold from the step start */
    double tau = v[VR_ACTUATOR_TIME_CONSTANT], rate_limit = v[VR_ACTUATOR_FORCE_RATE_LIMIT];
    double x[4], x_next[4], h, acting, applied, applied_next;
    int substeps, status;
    const casadi_real *arg[8];
    casadi_real *res[2];
    casadi_int iw[PLANT_SZ_IW + 1];
    casadi_real w[PLANT_SZ_W + 1];
    if (!isfinite(actuator_force)) {
        model_log(ctx, 1, "actuator_force = %.17g is not finite (allowed: any finite number N)",
                  actuator_force);
        return MODEL_DISCARD;
    }
    if (!(excitation >= 0.0 && excitation <= 1.0)) {
        model_log(ctx, 1, "excitation_input = %.17g is out of range (allowed: [0, 1])", excitation);
        return MODEL_DISCARD;
    }
    status = delay_line(ctx, step);
    if (status != MODEL_OK) return status;
    acting = d->delay_steps > 0 ? d->pending[d->delay_head] : actuator_force; /* delayed command */
    /* fmu_src.mtu_leg_plant.substeps_for */
    substeps = (int)ceil(step / PLANT_MAX_SUBSTEP - 1e-9);
    if (substeps < 1) substeps = 1;
    h = step / substeps;
    memcpy(x, d->x, sizeof x);
    applied = d->applied;
    if (tau > 0.0 || rate_limit > 0.0) { /* fmu_src.leg.actuated_rk4_step_function, per sub-step */
        arg[0] = x;
        arg[1] = &applied;
        arg[2] = &acting;
        arg[3] = &excitation;
        arg[4] = d->p;
        arg[5] = &h;
        arg[6] = &tau;
        arg[7] = &rate_limit;
        res[0] = x_next;
        res[1] = &applied_next;
        for (int k = 0; k < substeps; ++k) {
            if (MODEL_ACTUATED_STEPS[d->model](arg, res, iw, w, 0) != 0) return MODEL_ERROR;
            memcpy(x, x_next, sizeof x);
            applied = applied_next;
        }
    } else {
        arg[0] = x;
        arg[1] = &acting;
        arg[2] = &excitation;
        arg[3] = d->p;
        arg[4] = &h;
        res[0] = x_next;
        for (int k = 0; k < substeps; ++k) {
            if (MODEL_STEPS[d->model](arg, res, iw, w, 0) != 0) return MODEL_ERROR;
            memcpy(x, x_next, sizeof x);
        }
        applied = acting;
    }
    for (int i = 0; i < 5; ++i) {
        if (!isfinite(i < 4 ? x[i] : applied)) {
            int undamped = strcmp(MODEL_NAMES[d->model], "undamped") == 0;
            model_log(ctx, 1, "the %s model's state became non-finite (%.6g, %.6g, %.6g, %.6g) at "
                      "activation %.3g%s", MODEL_NAMES[d->model], x[0], x[1], x[2], x[3], d->x[3],
                      undamped ? "; the undamped model is singular near zero activation"
                               : (ctx->values[VR_DAMPING] == 0.0
                                  ? "; with damping = 0 the model is singular at zero activation"
                                  : ""));
            return MODEL_DISCARD;
        }
    }
    memcpy(d->x, x, sizeof x); /* commit only a good step */
    d->applied = applied;
    if (d->delay_steps > 0) { /* this command joins the queue; the oldest has acted */
        d->pending[d->delay_head] = actuator_force;
        d->delay_head = (d->delay_head + 1) % d->delay_steps;
    }
    update_outputs(ctx, time + step);
    return MODEL_OK;
}

int model_parameters_changed(ModelContext *ctx) {
    (void)ctx; /* every plant parameter is fixed: the adapter refuses changes after init */
    return MODEL_OK;
}
