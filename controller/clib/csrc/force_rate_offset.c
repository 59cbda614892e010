/* The dF_T/dt offset estimator (force_rate_offset.h has the equations).
 *
 * The arithmetic keeps the evaluation order of the expressions in the header's formulas, and
 * the clips are written as comparisons (not fmin/fmax), so a host that checks the numbers
 * against another implementation sees the same rounding. */
#include <math.h>

#include "force_rate_offset.h"

int force_rate_offset_settings_size(void) { return (int)sizeof(ForceRateOffsetSettings); }

int force_rate_offset_state_size(void) { return (int)sizeof(ForceRateOffsetState); }

int force_rate_offset_max_state(void) { return FORCE_RATE_OFFSET_MAX_STATE; }

double force_rate_offset_steady_state_gain(double process_noise, double measurement_noise,
                                           double sample_time) {
    const double h = sample_time, q = process_noise, r = measurement_noise;
    /* Riccati: P = P^- (1 - K h), P^- = P + q, K = P^- h / (h^2 P^- + r), a quadratic in the
     * prior variance P^-: h^2 P^-^2 - q h^2 P^- - q r = 0 */
    const double prior = 0.5 * (q + sqrt(q * q + 4.0 * q * r / (h * h)));
    return prior * h / (h * h * prior + r);
}

/* The weight w = K T_s of the newest error rate, at most 1 [1]. */
static double weight_of(const ForceRateOffsetSettings *s, double gain) {
    const double weight = gain * s->sample_time;
    return 1.0 < weight ? 1.0 : weight;
}

int force_rate_offset_set_measurement_noise(const ForceRateOffsetSettings *s,
                                            ForceRateOffsetState *state, double force_sigma) {
    if (!(force_sigma >= 0.0 && force_sigma <= 1e5)) return -1; /* NaN fails both */
    const double variance = pow(force_sigma, 2.0); /* [N^2] */
    state->force_sigma = force_sigma;
    if (variance == 0.0) { /* an exact measurement: F_hat = F_T, the offset's own r */
        state->force_gain = 1.0;
        state->gain = force_rate_offset_steady_state_gain(s->process_noise,
                                                          s->measurement_noise, s->sample_time);
        state->offset_noise = 0.0;
        return 0;
    }
    const double q = s->prediction_noise;
    const double prior = 0.5 * (q + sqrt(q * q + 4.0 * q * variance)); /* P [N^2] */
    state->force_gain = prior / (prior + variance);
    const double innovation = s->measurement_noise + prior + variance; /* r_y [N^2] */
    state->gain = force_rate_offset_steady_state_gain(s->process_noise, innovation,
                                                      s->sample_time);
    const double weight = weight_of(s, state->gain);
    state->offset_noise = sqrt(weight / (2.0 - weight) * innovation) / s->sample_time;
    return 0;
}

void force_rate_offset_reset(ForceRateOffsetState *state) {
    state->offset = 0.0;
    state->prediction = NAN;
    state->last_error = 0.0;
    state->filtered_force = NAN;
}

double force_rate_offset_nmpc_offset(const ForceRateOffsetSettings *s,
                                     const ForceRateOffsetState *state) {
    const double allowance = s->noise_sigmas * state->offset_noise; /* [N/s] */
    if (allowance == 0.0) return state->offset;
    double shrunk = fabs(state->offset) - allowance;
    if (0.0 > shrunk) shrunk = 0.0;
    return copysign(shrunk, state->offset);
}

double force_rate_offset_update(const ForceRateOffsetSettings *s, ForceRateOffsetState *state,
                                double tendon_force) {
    const double prediction = state->prediction;
    state->filtered_force = tendon_force;
    state->prediction = NAN; /* used once */
    if (!isfinite(tendon_force)) return force_rate_offset_nmpc_offset(s, state);
    if (isfinite(prediction) && state->force_gain < 1.0)
        state->filtered_force = prediction + state->force_gain * (tendon_force - prediction);
    if (tendon_force < s->active_force) {
        state->offset *= s->decay; /* flight: nothing to predict, fade out */
    } else if (isfinite(prediction)) {
        const double error = tendon_force - prediction; /* y - T_s d: the innovation [N] */
        state->last_error = error;
        double offset = state->offset + state->gain * error;
        if (s->min_offset > offset) offset = s->min_offset;
        if (s->max_offset < offset) offset = s->max_offset;
        state->offset = offset;
    }
    return force_rate_offset_nmpc_offset(s, state);
}

/* x clipped to [low, high] (x itself when NaN). */
static double clip(double x, double low, double high) {
    if (low > x) x = low;
    return high < x ? high : x;
}

int force_rate_offset_predict(const ForceRateOffsetSettings *s, ForceRateOffsetState *state,
                              const EstFunction *next_tendon_force, const double *measurement,
                              double actuator_force, const double *model,
                              double applied_force) {
    state->prediction = NAN;
    for (int i = 0; i < FORCE_RATE_OFFSET_N_MEASUREMENT; ++i)
        if (!isfinite(measurement[i])) return 0;
    if (!isfinite(actuator_force) || !isfinite(applied_force)) return 0;
    /* the inner model's physical state: F_T [N], L_MT [m], V_MT [m/s], a [1], commanded
     * force [N], applied force [N] (lag model) */
    double physical[FORCE_RATE_OFFSET_MAX_STATE];
    physical[0] = s->min_tendon_force > measurement[0] ? s->min_tendon_force : measurement[0];
    physical[1] = measurement[1];
    physical[2] = measurement[2];
    physical[3] = clip(measurement[3], 0.0, 1.0);
    physical[4] = actuator_force;
    physical[5] = applied_force;
    double z[FORCE_RATE_OFFSET_MAX_STATE]; /* the NLP's scaled state */
    for (int i = 0; i < s->n_state; ++i)
        z[i] = (physical[i] - s->state_offset[i]) / s->state_scale[i];
    const double u = actuator_force / s->actuator_force_scale;
    const double excitation = clip(measurement[4], 0.0, 1.0);
    double force = NAN; /* Phi_F [N] */
    const double *arg[4] = {z, &u, &excitation, model};
    double *res[1] = {&force};
    const int status = est_call(next_tendon_force, 4, arg, 1, res);
    if (status != 0) return status;
    state->prediction = force + state->offset * s->sample_time;
    return 0;
}

double force_rate_offset_time_constant(const ForceRateOffsetSettings *s,
                                       const ForceRateOffsetState *state) {
    const double weight = weight_of(s, state->gain);
    if (weight <= 0.0) return INFINITY;
    return weight < 1.0 ? -s->sample_time / log(1.0 - weight) : 0.0;
}
