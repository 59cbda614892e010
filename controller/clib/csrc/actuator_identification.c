/* The actuator identification bank (actuator_identification.h has the formulas). */
#include "actuator_identification.h"

#include <math.h>
#include <stddef.h>
#include <string.h>

const int actuator_identification_max_candidates = AI_MAX_CANDIDATES;
const int actuator_identification_max_window = AI_MAX_WINDOW;
const int actuator_identification_max_delay = AI_MAX_DELAY;

/* ---- the state's tail (actuator_identification.h lists its arrays, in this order) ---------- */

/* Where each array starts in the tail [doubles from its start]. */
static size_t squared_at(const ActuatorIdentificationSettings *c) {
    return (size_t)c->n_candidates;   /* after applied[n] */
}

static size_t commands_at(const ActuatorIdentificationSettings *c) {
    return 2 * (size_t)c->n_candidates;
}

static size_t sample_force_at(const ActuatorIdentificationSettings *c) {
    return commands_at(c) + (size_t)c->commands_kept;
}

static size_t sample_velocity_at(const ActuatorIdentificationSettings *c) {
    return sample_force_at(c) + (size_t)c->max_window + 1;
}

static size_t means_at(const ActuatorIdentificationSettings *c) {
    return sample_velocity_at(c) + (size_t)c->max_window + 1;
}

static size_t tail_length(const ActuatorIdentificationSettings *c) {
    return means_at(c) + (size_t)c->max_window * (size_t)c->n_candidates;
}

/* ---- set up ------------------------------------------------------------------------------ */

long actuator_identification_settings_size(void) {
    return (long)sizeof(ActuatorIdentificationSettings);
}

/* values[0..n) sorted ascending into out, each once; the count. */
static int sorted_once(const double *values, int n, double *out) {
    int count = 0;
    for (int i = 0; i < n; ++i) {
        int at = 0, seen = 0;
        while (at < count && out[at] <= values[i]) {
            if (out[at] == values[i]) seen = 1;
            ++at;
        }
        if (seen) continue;
        memmove(out + at + 1, out + at, (size_t)(count - at) * sizeof(double));
        out[at] = values[i];
        ++count;
    }
    return count;
}

int actuator_identification_grid(ActuatorIdentificationSettings *settings,
                                 const double *time_constants, int n_lags, const int *delays,
                                 int n_delays, double told_time_constant) {
    double taus[AI_MAX_CANDIDATES + 1], lags[AI_MAX_CANDIDATES + 1];
    double steps[AI_MAX_DELAY + 1], sorted_steps[AI_MAX_DELAY + 1];
    int n_tau, n_step, n = 0, told = -1;
    if (n_lags < 1 || n_lags > AI_MAX_CANDIDATES || n_delays < 1 || n_delays > AI_MAX_DELAY + 1)
        return AI_BAD_CANDIDATES;
    for (int i = 0; i < n_lags; ++i) {
        if (!(time_constants[i] >= 0.0 && time_constants[i] <= 1.0)) return AI_BAD_NUMBER;
        lags[i] = time_constants[i];
    }
    if (!(told_time_constant >= 0.0 && told_time_constant <= 1.0)) return AI_BAD_NUMBER;
    lags[n_lags] = told_time_constant;
    for (int i = 0; i < n_delays; ++i) {
        if (delays[i] < 0 || delays[i] > AI_MAX_DELAY) return AI_BAD_DELAY;
        steps[i] = (double)delays[i];
    }
    n_tau = sorted_once(lags, n_lags + 1, taus);
    n_step = sorted_once(steps, n_delays, sorted_steps);
    if (n_tau * n_step > AI_MAX_CANDIDATES) return AI_BAD_CANDIDATES;
    if (sorted_steps[0] != 0.0) return AI_BAD_TOLD;   /* the told actuator has no extra delay */
    for (int d = 0; d < n_step; ++d)
        for (int t = 0; t < n_tau; ++t) {
            if (sorted_steps[d] == 0.0 && taus[t] == told_time_constant) told = n;
            settings->time_constant[n] = taus[t];
            settings->delay_steps[n] = (int)sorted_steps[d];
            ++n;
        }
    settings->n_candidates = n;
    settings->told = told;
    return AI_OK;
}

int actuator_identification_configure(ActuatorIdentificationSettings *settings,
                                      const EstFunction *lag_sample) {
    int n = settings->n_candidates, longest = 0;
    if (n < 1 || n > AI_MAX_CANDIDATES) return AI_BAD_CANDIDATES;
    if (settings->told < 0 || settings->told >= n) return AI_BAD_TOLD;
    if (settings->max_window > AI_MAX_WINDOW || settings->window < 1
        || settings->window > settings->max_window)
        return AI_BAD_WINDOW;
    if (!(settings->sample_time > 0.0 && settings->gravity > 0.0
          && settings->told_body_weight > 0.0 && settings->memory > 0.0))
        return AI_BAD_NUMBER;
    for (int i = 0; i < n; ++i) {
        int d = settings->delay_steps[i];
        if (d < 0 || d > AI_MAX_DELAY) return AI_BAD_DELAY;
        if (d > longest) longest = d;
        if (!(settings->time_constant[i] >= 0.0)) return AI_BAD_NUMBER;
    }
    for (int i = 0; i < n; ++i) {   /* the lag's coefficients: the model equation's Function */
        double decay = NAN, mean_fraction = NAN;
        const double *arg[2] = {&settings->time_constant[i], &settings->sample_time};
        double *res[2] = {&decay, &mean_fraction};
        if (est_call(lag_sample, 2, arg, 2, res) != 0 || !isfinite(decay)
            || !isfinite(mean_fraction))
            return AI_BAD_LAG_FUNCTION;
        settings->decay[i] = decay;
        settings->mean_fraction[i] = mean_fraction;
    }
    settings->commands_kept = longest + 1;
    settings->forget = exp(-settings->sample_time / settings->memory);
    return AI_OK;
}

long actuator_identification_state_size(const ActuatorIdentificationSettings *settings) {
    return (long)(sizeof(ActuatorIdentificationState) + tail_length(settings) * sizeof(double));
}

/* An empty window of the state's M samples and no squared errors (the applied forces, the
 * commands and the identified actuator stay). */
static void restart_evidence(const ActuatorIdentificationSettings *c,
                             ActuatorIdentificationState *s) {
    double *squared = s->tail + squared_at(c), *means = s->tail + means_at(c);
    for (int i = 0; i < c->n_candidates; ++i) squared[i] = 0.0;
    for (size_t i = 0; i < (size_t)c->max_window * (size_t)c->n_candidates; ++i) means[i] = 0.0;
    s->mean_count = s->mean_head = 0;
    s->sample_count = s->sample_start = 0;
    s->weight = 0.0;
    s->reconstructed = NAN;
}

void actuator_identification_reset(const ActuatorIdentificationSettings *settings,
                                   ActuatorIdentificationState *state) {
    /* every byte, the padding and the unused ring entries included: equal states, equal bytes */
    memset(state, 0, (size_t)actuator_identification_state_size(settings));
    state->body_weight = settings->told_body_weight;
    state->noise_variance = 0.0;
    state->window = settings->window;
    state->identified = settings->told;
    state->command_head = 0;
    restart_evidence(settings, state);
}

int actuator_identification_check_state(const ActuatorIdentificationSettings *settings,
                                        const ActuatorIdentificationState *state) {
    const ActuatorIdentificationState *s = state;
    if (s->window < settings->window || s->window > settings->max_window)
        return AI_BAD_STATE_WINDOW;
    if (s->mean_count < 0 || s->mean_count > s->window || s->mean_head < 0
        || s->mean_head >= s->window || s->sample_count < 0 || s->sample_count > s->window + 1
        || s->sample_start < 0 || s->sample_start > s->window || s->command_head < 0
        || s->command_head >= settings->commands_kept)
        return AI_BAD_STATE_COUNTS;
    if (s->identified < 0 || s->identified >= settings->n_candidates)
        return AI_BAD_STATE_IDENTIFIED;
    if (!(s->body_weight > 0.0 && isfinite(s->body_weight) && s->noise_variance >= 0.0
          && isfinite(s->noise_variance) && s->weight >= 0.0 && isfinite(s->weight)))
        return AI_BAD_STATE_NUMBER;
    return AI_OK;
}

/* ---- per sample -------------------------------------------------------------------------- */

/* No reconstruction across a gap: the measurements and the candidates' means start again. */
static void break_window(const ActuatorIdentificationSettings *c,
                         ActuatorIdentificationState *s) {
    double *means = s->tail + means_at(c);
    for (size_t i = 0; i < (size_t)s->window * (size_t)c->n_candidates; ++i) means[i] = 0.0;
    s->sample_count = s->sample_start = 0;
    s->mean_count = s->mean_head = 0;
}

/* The first candidate with the least squared-error sum (a NaN sum, if any, wins: it is
 * no evidence for anything, and the decision then refuses every comparison with it). */
static int least_squared(const ActuatorIdentificationSettings *c, const double *squared) {
    int best = 0;
    for (int i = 0; i < c->n_candidates; ++i) {
        if (isnan(squared[i])) return i;
        if (squared[i] < squared[best]) best = i;
    }
    return best;
}

/* The decision rules (actuator_identification.h, "The evidence" and "The noise"). */
static void decide(const ActuatorIdentificationSettings *c, ActuatorIdentificationState *s) {
    const double *squared = s->tail + squared_at(c);
    /* the sums less their expected noise part (0 with exact measurements) */
    double floor_ = s->noise_variance * s->weight;
    double told = squared[c->told] - floor_;
    int best, current = s->identified;
    double signal;
    if (told < c->min_squared_error) return;
    best = least_squared(c, squared);
    if (best == current) return;
    signal = squared[best] - floor_;
    if (signal < 0.0) signal = 0.0;
    if (squared[c->told] - squared[best]
        < c->significance * (double)s->window * s->noise_variance)
        return;   /* within what the noise makes of the difference */
    /* a new candidate needs the evidence against the told actuator and against the current one */
    if (signal <= c->evidence_ratio * told
        && signal <= (1.0 - 0.25 * (1.0 - c->evidence_ratio)) * (squared[current] - floor_))
        s->identified = best;
}

/* Candidate i's mean applied force over the window [N]: its sample means summed row by row
 * (the rows in ring order, as the Python bank summed them: the order fixes the rounding). */
static double window_mean(const ActuatorIdentificationSettings *c, const double *means,
                          int window, int i) {
    double sum = means[i];
    for (int row = 1; row < window; ++row) sum += means[(size_t)row * c->n_candidates + i];
    return sum / window;
}

int actuator_identification_update(const ActuatorIdentificationSettings *settings,
                                   ActuatorIdentificationState *state, double tendon_force,
                                   double mtu_velocity) {
    const ActuatorIdentificationSettings *c = settings;
    ActuatorIdentificationState *s = state;
    double *forces = s->tail + sample_force_at(c), *velocities = s->tail + sample_velocity_at(c);
    int capacity = s->window + 1, window = s->window;
    if (!(isfinite(tendon_force) && isfinite(mtu_velocity))) {
        break_window(c, s);
        return s->identified;
    }
    if (s->sample_count > 0) {   /* a held measurement: the sensor did not update */
        int last = (s->sample_start + s->sample_count - 1) % capacity;
        if (forces[last] == tendon_force && velocities[last] == mtu_velocity) {
            break_window(c, s);
            return s->identified;
        }
    }
    if (s->sample_count == capacity) {   /* the ring is full: the oldest goes */
        forces[s->sample_start] = tendon_force;
        velocities[s->sample_start] = mtu_velocity;
        s->sample_start = (s->sample_start + 1) % capacity;
    } else {
        int at = (s->sample_start + s->sample_count) % capacity;
        forces[at] = tendon_force;
        velocities[at] = mtu_velocity;
        s->sample_count += 1;
    }
    if (s->sample_count == capacity && s->mean_count == window) {
        const double *means = s->tail + means_at(c);
        double *squared = s->tail + squared_at(c);
        int oldest = s->sample_start, newest = (s->sample_start + window) % capacity;
        double sum = 0.0, mean_tendon, rate, w = s->body_weight;
        /* the trapezoidal mean of F_T over the window (oldest first: the order fixes rounding) */
        for (int k = 0; k < capacity; ++k) sum += forces[(oldest + k) % capacity];
        mean_tendon = (sum - 0.5 * (forces[oldest] + forces[newest])) / window;
        rate = (velocities[newest] - velocities[oldest]) / (window * c->sample_time);
        s->reconstructed = w - mean_tendon - (w / c->gravity) * rate;
        for (int i = 0; i < c->n_candidates; ++i) {
            double error = s->reconstructed - window_mean(c, means, window, i);
            squared[i] = squared[i] * c->forget + error * error;
        }
        s->weight = c->forget * s->weight + 1.0;
        decide(c, s);
    }
    return s->identified;
}

void actuator_identification_record(const ActuatorIdentificationSettings *settings,
                                    ActuatorIdentificationState *state, double acting_force) {
    const ActuatorIdentificationSettings *c = settings;
    ActuatorIdentificationState *s = state;
    double *applied = s->tail, *commands = s->tail + commands_at(c);
    double *row = s->tail + means_at(c) + (size_t)s->mean_head * c->n_candidates;
    int kept = c->commands_kept, head = (s->command_head + 1) % kept;
    commands[head] = isfinite(acting_force) ? acting_force : 0.0;
    s->command_head = head;
    for (int i = 0; i < c->n_candidates; ++i) {
        /* the candidate's (delayed) command held over the sample */
        double command = commands[(head - c->delay_steps[i] + kept) % kept];
        double difference = applied[i] - command;
        row[i] = difference * c->mean_fraction[i] + command;   /* its exact sample mean */
        applied[i] = difference * c->decay[i] + command;        /* lag_response at T_s */
    }
    s->mean_head = (s->mean_head + 1) % s->window;
    if (s->mean_count < s->window) s->mean_count += 1;
}

/* ---- the noise and the weight ------------------------------------------------------------ */

double actuator_identification_reconstruction_variance(
    const ActuatorIdentificationSettings *settings, const ActuatorIdentificationState *state,
    int window, double force_sigma, double velocity_sigma) {
    double mass = state->body_weight / settings->gravity;   /* W / g [kg] */
    double velocity_term = mass * velocity_sigma / (window * settings->sample_time);
    return force_sigma * force_sigma * (window - 0.5) / ((double)window * window)
           + 2.0 * (velocity_term * velocity_term);
}

void actuator_identification_set_measurement_noise(
    const ActuatorIdentificationSettings *settings, ActuatorIdentificationState *state,
    double force_sigma, double velocity_sigma) {
    double allowed = settings->reconstruction_noise * settings->reconstruction_noise;
    int window = settings->window;
    while (window < settings->max_window
           && actuator_identification_reconstruction_variance(settings, state, window,
                                                              force_sigma, velocity_sigma)
                  > allowed)
        window += 1;
    state->noise_variance = actuator_identification_reconstruction_variance(
        settings, state, window, force_sigma, velocity_sigma);
    if (window != state->window) {   /* (exact measurements: nothing changes) */
        state->window = window;
        restart_evidence(settings, state);
    }
}

void actuator_identification_set_body_weight(ActuatorIdentificationState *state,
                                             double body_weight) {
    state->body_weight = body_weight;
}

/* ---- readings ---------------------------------------------------------------------------- */

int actuator_identification_identified(const ActuatorIdentificationState *state) {
    return state->identified;
}

int actuator_identification_window(const ActuatorIdentificationState *state) {
    return state->window;
}

double actuator_identification_noise_variance(const ActuatorIdentificationState *state) {
    return state->noise_variance;
}

double actuator_identification_reconstructed(const ActuatorIdentificationState *state) {
    return state->reconstructed;
}

double actuator_identification_body_weight(const ActuatorIdentificationState *state) {
    return state->body_weight;
}

double actuator_identification_applied_force(const ActuatorIdentificationSettings *settings,
                                             const ActuatorIdentificationState *state, int index) {
    if (index < 0 || index >= settings->n_candidates) return NAN;
    return state->tail[index];   /* applied[]: the tail's first array */
}

void actuator_identification_predicted(const ActuatorIdentificationSettings *settings,
                                       const ActuatorIdentificationState *state,
                                       double *predicted) {
    const double *means = state->tail + means_at(settings);
    for (int i = 0; i < settings->n_candidates; ++i)
        predicted[i] = state->mean_count == state->window
                           ? window_mean(settings, means, state->window, i) : NAN;
}

void actuator_identification_rms_errors(const ActuatorIdentificationSettings *settings,
                                        const ActuatorIdentificationState *state, double *rms) {
    const double *squared = state->tail + squared_at(settings);
    for (int i = 0; i < settings->n_candidates; ++i)
        rms[i] = state->weight > 0.0 ? sqrt(squared[i] / state->weight) : squared[i];
}
