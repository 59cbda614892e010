/* The standing calibration of standing_calibration.h (the rules and formulas there). */
#include <math.h>
#include <string.h>

#include "measurement_noise.h"
#include "standing_calibration.h"

#define CHANNELS STANDING_CALIBRATION_CHANNELS
enum { TENDON_FORCE, MTU_LENGTH, MTU_VELOCITY, ACTIVATION, EXCITATION };

int standing_calibration_state_size(void) { return (int)sizeof(StandingCalibrationState); }
int standing_calibration_settings_size(void) { return (int)sizeof(StandingCalibrationSettings); }
int standing_calibration_outputs_size(void) { return (int)sizeof(StandingCalibrationOutputs); }
int standing_calibration_max_samples(void) { return STANDING_CALIBRATION_MAX_SAMPLES; }

/* outputs.done from the outcome and the samples waited (once per sample: the host reads it
 * on every sample after the calibration). */
static void update_done(const StandingCalibrationSettings *settings,
                        StandingCalibrationState *state) {
    StandingCalibrationOutputs *out = &state->outputs;
    out->done = out->outcome != STANDING_CALIBRATION_WAITING || out->waited >= settings->max_wait;
}

int standing_calibration_state_check(const void *state) {
    const StandingCalibrationState *st = (const StandingCalibrationState *)state;
    const StandingCalibrationOutputs *out = &st->outputs;
    const int known = out->outcome == STANDING_CALIBRATION_WAITING
                      || out->outcome == STANDING_CALIBRATION_CALIBRATED
                      || out->outcome == STANDING_CALIBRATION_REFUSED;
    const int ok = st->count >= 0 && st->count <= STANDING_CALIBRATION_MAX_SAMPLES
                   && out->waited >= 0 && known && (out->done == 0 || out->done == 1);
    return ok ? 0 : -1;
}

void standing_calibration_reset(const StandingCalibrationSettings *settings,
                                StandingCalibrationState *state) {
    memset(state, 0, sizeof(*state));
    state->outputs.outcome = STANDING_CALIBRATION_WAITING;
    update_done(settings, state);   /* max_wait = 0: done at once */
}

/* The standing residual [1] and the tendon length [m] at a trial l_Ts [m]; 0 on success. */
typedef struct {
    const EstFunction *function;
    const double *model;
    double tendon_force;   /* [N] */
    double mtu_length;     /* [m] */
} Residual;

static int residual_at(const Residual *r, double slack_length, double *residual,
                       double *tendon_length) {
    const double *arg[4] = {&slack_length, &r->tendon_force, &r->mtu_length, r->model};
    double *res[2] = {residual, tendon_length};
    return est_call(r->function, 4, arg, 2, res) == 0 ? 0 : STANDING_CALIBRATION_MODEL_FAILED;
}

static int residual_value(const Residual *r, double slack_length, double *residual) {
    double tendon_length;
    return residual_at(r, slack_length, residual, &tendon_length);
}

/* Brent's method (the variant of scipy.optimize.brentq: inverse quadratic interpolation or
 * secant steps, bisection where they are not short enough) for the root of the residual in
 * [xa, xb], f_a = f(xa) and f_b = f(xb) of opposite signs (or one of them zero). */
static int brent(const Residual *r, double xa, double xb, double fa, double fb, double *root) {
    const double xtol = STANDING_CALIBRATION_XTOL, rtol = STANDING_CALIBRATION_RTOL;
    double xpre = xa, xcur = xb, fpre = fa, fcur = fb;
    double xblk = 0.0, fblk = 0.0, spre = 0.0, scur = 0.0;
    if (fpre == 0.0) { *root = xpre; return 0; }
    if (fcur == 0.0) { *root = xcur; return 0; }
    for (int i = 0; i < STANDING_CALIBRATION_MAX_ITERATIONS; ++i) {
        if (fpre != 0.0 && fcur != 0.0 && (fpre < 0.0) != (fcur < 0.0)) {
            xblk = xpre;   /* the bracket's other end */
            fblk = fpre;
            spre = scur = xcur - xpre;
        }
        if (fabs(fblk) < fabs(fcur)) {   /* xcur: the end with the smaller residual */
            xpre = xcur; xcur = xblk; xblk = xpre;
            fpre = fcur; fcur = fblk; fblk = fpre;
        }
        const double delta = (xtol + rtol * fabs(xcur)) / 2.0;
        const double sbis = (xblk - xcur) / 2.0;
        if (fcur == 0.0 || fabs(sbis) < delta) { *root = xcur; return 0; }
        if (fabs(spre) > delta && fabs(fcur) < fabs(fpre)) {
            double stry;
            if (xpre == xblk) {   /* secant */
                stry = -fcur * (xcur - xpre) / (fcur - fpre);
            } else {              /* inverse quadratic interpolation */
                const double dpre = (fpre - fcur) / (xpre - xcur);
                const double dblk = (fblk - fcur) / (xblk - xcur);
                stry = -fcur * (fblk * dblk - fpre * dpre) / (dblk * dpre * (fblk - fpre));
            }
            const double limit = fmin(fabs(spre), 3.0 * fabs(sbis) - delta);
            if (2.0 * fabs(stry) < limit) {   /* a short step: take it */
                spre = scur;
                scur = stry;
            } else {
                spre = sbis;
                scur = sbis;
            }
        } else {
            spre = sbis;
            scur = sbis;
        }
        xpre = xcur;
        fpre = fcur;
        if (fabs(scur) > delta) xcur += scur;
        else xcur += (sbis > 0.0 ? delta : -delta);
        const int status = residual_value(r, xcur, &fcur);
        if (status != 0) return status;
    }
    *root = xcur;
    return STANDING_CALIBRATION_NOT_CONVERGED;
}

int standing_tendon_slack_length(const EstFunction *residual, const double *model,
                                 int tendon_slack_length_index, double tendon_force,
                                 double mtu_length, double max_change,
                                 double *tendon_slack_length, double *low, double *high) {
    const Residual r = {residual, model, tendon_force, mtu_length};
    const double nominal = model[tendon_slack_length_index];
    double r_nominal, tendon_length;
    int status = residual_at(&r, nominal, &r_nominal, &tendon_length);
    if (status != 0) return status;
    const double strain = tendon_length / nominal;   /* l_T / l_Ts at F_T [1] */
    /* longer tendons leave no fibre along the MTU: the residual grows without bound there */
    const double longest = (1.0 - 1e-9) * mtu_length / strain;
    *low = (1.0 - max_change) * nominal;
    *high = (1.0 + max_change) * nominal;
    if (longest < *high) *high = longest;
    double r_low = NAN, r_high = NAN;
    if (*low < *high) {
        if ((status = residual_value(&r, *low, &r_low)) != 0) return status;
        if ((status = residual_value(&r, *high, &r_high)) != 0) return status;
    }
    if (!(isfinite(r_low) && isfinite(r_high) && r_low <= 0.0 && 0.0 <= r_high)) {
        return STANDING_CALIBRATION_REFUSED;
    }
    status = brent(&r, *low, *high, r_low, r_high, tendon_slack_length);
    return status == 0 ? STANDING_CALIBRATION_CALIBRATED : status;
}

/* Whether the full window (n samples) is a standing state; the robust noise of each channel
 * into sigma (zeros for a short window). */
static int standing(const StandingCalibrationSettings *s, const StandingCalibrationState *state,
                    double sigma[CHANNELS]) {
    const int n = state->count;
    double scratch[STANDING_CALIBRATION_MAX_SAMPLES];
    if (n - 2 >= STANDING_CALIBRATION_MIN_NOISE_DIFFERENCES) {
        measurement_noise_sigma(&state->window[0][0], n, CHANNELS, sigma, scratch);
    } else {
        for (int c = 0; c < CHANNELS; ++c) sigma[c] = 0.0;
    }
    /* the tested values |V_MT|, a, e and their bounds */
    const int channel[3] = {MTU_VELOCITY, ACTIVATION, EXCITATION};
    const double bound[3] = {s->max_mtu_velocity, s->max_activation, s->max_activation};
    for (int j = 0; j < 3; ++j) {
        const double spread = sigma[channel[j]];
        const double sample_bound = bound[j] + s->sample_sigmas * spread;
        double sum = 0.0;
        for (int k = 0; k < n; ++k) {
            double v = state->window[k][channel[j]];
            if (j == 0) v = fabs(v);
            if (!(v <= sample_bound)) return 0;
            sum += v;
        }
        if (!(fabs(sum / n) <= bound[j] + s->mean_sigmas * spread / sqrt((double)n))) return 0;
    }
    for (int k = 0; k < n; ++k) {
        if (!(state->window[k][TENDON_FORCE] >= s->min_tendon_force)) return 0;
    }
    return 1;
}

/* The mean of one channel over the window [its unit]. */
static double window_mean(const StandingCalibrationState *state, int channel) {
    double sum = 0.0;
    for (int k = 0; k < state->count; ++k) sum += state->window[k][channel];
    return sum / state->count;
}

static int update(const StandingCalibrationSettings *s, StandingCalibrationState *state,
                  const double *measurement, const double *model, const EstFunction *residual) {
    StandingCalibrationOutputs *out = &state->outputs;
    out->waited += 1;
    for (int c = 0; c < CHANNELS; ++c) {
        if (!isfinite(measurement[c])) {   /* no standing window across a lost sample */
            state->count = 0;
            return STANDING_CALIBRATION_WAITING;
        }
    }
    if (state->count >= s->samples) {   /* keep the newest samples - 1 (a restored state of a
                                         * longer window too) */
        const int drop = state->count - (s->samples - 1);
        memmove(&state->window[0][0], &state->window[drop][0],
                sizeof(state->window[0]) * (size_t)(s->samples - 1));
        state->count = s->samples - 1;
    }
    memcpy(state->window[state->count], measurement, sizeof(state->window[0]));
    state->count += 1;
    if (state->count < s->samples) return STANDING_CALIBRATION_WAITING;
    double sigma[CHANNELS];
    if (!standing(s, state, sigma)) return STANDING_CALIBRATION_WAITING;
    const double force = window_mean(state, TENDON_FORCE);
    const double length = window_mean(state, MTU_LENGTH);
    double slack = 0.0, low = 0.0, high = 0.0;
    const int status = standing_tendon_slack_length(residual, model, s->tendon_slack_length_index,
                                                    force, length, s->max_change, &slack, &low,
                                                    &high);
    if (status == STANDING_CALIBRATION_REFUSED) {
        out->outcome = STANDING_CALIBRATION_REFUSED;
        out->refused_tendon_force = force;
        out->refused_mtu_length = length;
        out->refused_low = low;
        out->refused_high = high;
        return STANDING_CALIBRATION_REFUSED;
    }
    if (status != STANDING_CALIBRATION_CALIBRATED) return status;
    const double weight = model[s->body_weight_index];
    out->outcome = STANDING_CALIBRATION_CALIBRATED;
    out->tendon_slack_length = slack;
    out->body_weight = force;
    out->calibrated_body_weight =
        fabs(force - weight) > s->body_weight_tolerance * weight ? force : weight;
    /* a standing window: the efficient estimate (zero where the robust one was zero) */
    double still[CHANNELS];
    if (state->count >= 3) {
        measurement_noise_still_sigma(&state->window[0][0], state->count, CHANNELS, still);
    } else {
        for (int c = 0; c < CHANNELS; ++c) still[c] = sigma[c];
    }
    for (int c = 0; c < CHANNELS; ++c) out->noise[c] = sigma[c] > 0.0 ? still[c] : 0.0;
    return STANDING_CALIBRATION_CALIBRATED;
}

int standing_calibration_update(const StandingCalibrationSettings *settings,
                                StandingCalibrationState *state, const double *measurement,
                                const double *model, const EstFunction *residual) {
    if (state->outputs.done) return STANDING_CALIBRATION_WAITING;
    const int status = update(settings, state, measurement, model, residual);
    update_done(settings, state);
    return status;
}
