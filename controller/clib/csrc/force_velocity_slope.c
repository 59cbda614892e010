/* The force-velocity slope estimator (force_velocity_slope.h says what it estimates and how).
 *
 * The arithmetic keeps the order of the Python code it replaced (numpy's 2x2 products written
 * out term by term). */
#include "force_velocity_slope.h"

#include <math.h>
#include <string.h>

/* Arguments of the generated regressor: F_T,0, F_T,1 [N], L_MT,0, L_MT,1 [m], V_MT,0, V_MT,1
 * [m/s], a_0, a_1 [1], h [s], then the model constants; results y, phi, a f_L, v. */
#define REGRESSOR_SCALARS 9
#define REGRESSOR_RESULTS 4

int force_velocity_slope_settings_size(void) { return (int)sizeof(ForceVelocitySlopeSettings); }

int force_velocity_slope_state_size(void) { return (int)sizeof(ForceVelocitySlopeState); }

int force_velocity_slope_max_span(void) { return FORCE_VELOCITY_SLOPE_MAX_SPAN; }

void force_velocity_slope_reset(ForceVelocitySlopeState *state,
                                const ForceVelocitySlopeSettings *settings) {
    const double prior = settings->prior_samples;
    memset(state, 0, sizeof *state);   /* padding too: equal states are equal bytes */
    state->theta[0] = settings->library_slope;
    state->theta[1] = 0.0;
    /* prior information: prior_samples regressors of phi = 0.1 on s, a weak one on c */
    state->covariance[0][0] = 1.0 / (prior * 0.01);
    state->covariance[1][1] = 1.0 / (1e-9 > prior ? 1e-9 : prior);
    state->slope = settings->library_slope;
    state->estimate = settings->library_slope;
}

int force_velocity_slope_state_valid(const ForceVelocitySlopeState *state,
                                     const ForceVelocitySlopeSettings *settings) {
    int i;
    if (state->next < 0 || state->next >= settings->span || state->length < 0
        || state->length > settings->span || state->samples < 0
        || (state->has_regressor != 0 && state->has_regressor != 1))
        return 0;
    for (i = 0; i < FORCE_VELOCITY_SLOPE_MAX_SPAN; ++i)
        if (state->usable[i] != 0 && state->usable[i] != 1) return 0;
    return 1;
}

/* One least-squares step on y = [phi 1] theta with forgetting (the header's equations). */
static void add_pair(ForceVelocitySlopeState *state, const ForceVelocitySlopeSettings *settings,
                     double y, double phi) {
    const double forgetting = 1.0 - 1.0 / settings->forgetting_samples;   /* lambda [1] */
    const double h[2] = {phi, 1.0};
    double (*p)[2] = state->covariance;
    double *theta = state->theta;
    double ph[2], gain[2], innovation;
    int i, j;
    /* every product and sum rounded on its own (no fma: mingw's is not correctly rounded), so
     * all platforms give the same numbers; the numpy code it replaced fused P h in OpenBLAS's
     * x86_64 dgemv kernel (at most 1.3e-15 apart in the slope) */
    for (i = 0; i < 2; ++i) ph[i] = p[i][0] * h[0] + p[i][1] * h[1];
    for (i = 0; i < 2; ++i) gain[i] = ph[i] / (forgetting + (h[0] * ph[0] + h[1] * ph[1]));
    innovation = y - (h[0] * theta[0] + h[1] * theta[1]);
    for (i = 0; i < 2; ++i) theta[i] = theta[i] + gain[i] * innovation;
    for (i = 0; i < 2; ++i)
        for (j = 0; j < 2; ++j) p[i][j] = (p[i][j] - gain[i] * ph[j]) / forgetting;
    state->samples += 1;
}

/* The slope to use [1]: the library slope until min_samples pairs, and in the deadband. */
static double slope_in_use(const ForceVelocitySlopeState *state,
                           const ForceVelocitySlopeSettings *settings) {
    const double library = settings->library_slope;
    double estimate, band;
    if (state->samples < settings->min_samples) return library;
    /* clipped as Python's min(max(s, low), high): a NaN fit stays NaN and keeps the library's */
    estimate = settings->min_slope > state->theta[0] ? settings->min_slope : state->theta[0];
    estimate = settings->max_slope < estimate ? settings->max_slope : estimate;
    /* once the slope has left the band it returns within half of it */
    band = settings->deadband * library * (state->slope != library ? 0.5 : 1.0);
    return fabs(estimate - library) > band ? estimate : library;
}

int force_velocity_slope_update(ForceVelocitySlopeState *state,
                                const ForceVelocitySlopeSettings *settings,
                                const EstFunction *regressor, const double *measurement,
                                const double *model) {
    const int span = settings->span;
    double old[FORCE_VELOCITY_SLOPE_MEASURED];
    int usable = 1, has_old, i;
    for (i = 0; i < FORCE_VELOCITY_SLOPE_MEASURED; ++i)
        if (!isfinite(measurement[i])) usable = 0;
    if (usable && state->length > 0) {
        /* the newest's values whatever its flag: a sensor that holds one value repeats it
         * over many samples, and each repeat after the first is held too */
        const int newest = (state->next + span - 1) % span;
        int held = 1;
        for (i = 0; i < FORCE_VELOCITY_SLOPE_MEASURED; ++i)
            held = held && state->history[newest][i] == measurement[i];
        if (held) usable = 0;   /* a held (stale) measurement: its force rate is no force rate */
    }
    has_old = state->length == span && state->usable[state->next];
    for (i = 0; i < FORCE_VELOCITY_SLOPE_MEASURED; ++i) {
        old[i] = state->history[state->next][i];
        state->history[state->next][i] = measurement[i];
    }
    state->usable[state->next] = usable;
    state->next = (state->next + 1) % span;
    if (state->length < span) state->length += 1;
    state->has_regressor = 0;
    if (has_old && usable
        && (measurement[0] < old[0] ? measurement[0] : old[0]) >= settings->min_tendon_force) {
        double scalars[REGRESSOR_SCALARS], results[REGRESSOR_RESULTS];
        const double *arg[REGRESSOR_SCALARS + 1];
        double *res[REGRESSOR_RESULTS];
        int status;
        for (i = 0; i < REGRESSOR_SCALARS - 1; ++i)   /* old, new of F_T, L_MT, V_MT, a */
            scalars[i] = i % 2 == 0 ? old[i / 2] : measurement[i / 2];
        scalars[REGRESSOR_SCALARS - 1] = (double)span * settings->sample_time;   /* h [s] */
        for (i = 0; i < REGRESSOR_SCALARS; ++i) arg[i] = &scalars[i];
        arg[REGRESSOR_SCALARS] = model;
        for (i = 0; i < REGRESSOR_RESULTS; ++i) res[i] = &results[i];
        status = est_call(regressor, REGRESSOR_SCALARS + 1, arg, REGRESSOR_RESULTS, res);
        if (status != 0) return status;
        /* results: y, phi, a f_L, v */
        if (results[2] >= settings->min_active_force && isfinite(results[0])
            && isfinite(results[1])) {
            add_pair(state, settings, results[0], results[1]);
            state->has_regressor = 1;
            state->regressor_y = results[0];
            state->regressor_phi = results[1];
        }
    }
    state->slope = slope_in_use(state, settings);
    state->estimate = state->theta[0];
    return 0;
}

void force_velocity_slope_set_fit(ForceVelocitySlopeState *state, double slope, double intercept) {
    state->theta[0] = slope;
    state->theta[1] = intercept;
}

double force_velocity_slope_slope(const ForceVelocitySlopeState *state) { return state->slope; }

double force_velocity_slope_estimate(const ForceVelocitySlopeState *state) {
    return state->estimate;
}

void force_velocity_slope_fit(const ForceVelocitySlopeState *state, double *slope,
                              double *intercept) {
    *slope = state->theta[0];
    *intercept = state->theta[1];
}

long long force_velocity_slope_samples(const ForceVelocitySlopeState *state) {
    return state->samples;
}

int force_velocity_slope_last_regressor(const ForceVelocitySlopeState *state, double *y,
                                        double *phi) {
    *y = state->regressor_y;
    *phi = state->regressor_phi;
    return state->has_regressor;
}
