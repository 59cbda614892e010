/* Hop-to-hop peak feedback (hop_peak_feedback.h has the rule). */
#include "hop_peak_feedback.h"

#include <math.h>
#include <string.h>

long hop_peak_feedback_settings_size(void) { return (long)sizeof(HopPeakFeedbackSettings); }

long hop_peak_feedback_state_size(void) { return (long)sizeof(HopPeakFeedbackState); }

static int in_range(double value, double low, double high) {
    return isfinite(value) && value >= low && value <= high;
}

int hop_peak_feedback_check_settings(const HopPeakFeedbackSettings *s) {
    int ok = in_range(s->rise_gain, 0.0, 1.0) && s->rise_gain > 0.0
             && in_range(s->fall_gain, 0.0, 1.0) && in_range(s->max_margin, 0.0, 0.5)
             && in_range(s->dead_band, 0.0, 0.5) && in_range(s->noise_sigmas, 0.0, 100.0)
             && in_range(s->onset_excitation, 0.0, 1.0) && s->onset_excitation > 0.0
             && in_range(s->rest_excitation, 0.0, s->onset_excitation)
             && in_range(s->assisted_impulse, 0.0, 1e6) && in_range(s->sample_time, 1e-6, 1.0)
             && in_range(s->noise_margin, 0.0, 100.0)
             && in_range(s->max_noise_margin, 0.0, s->max_margin)
             && s->window >= 1 && s->window <= HOP_PEAK_MAX_WINDOW && s->ignored_hops >= 0
             && s->ignored_hops <= 1000;
    return ok ? 0 : 1;
}

void hop_peak_feedback_reset(HopPeakFeedbackState *state) {
    memset(state, 0, sizeof(*state));
    state->peak = -INFINITY;
}

int hop_peak_feedback_check_state(const HopPeakFeedbackSettings *s,
                                  const HopPeakFeedbackState *st, double force_threshold) {
    if (!(st->count >= 0 && st->count <= s->window && st->next >= 0 && st->next < s->window))
        return 1;
    for (int i = 0; i < st->count; ++i)
        if (!isfinite(st->recent[i])) return 1;
    if (!(st->peak == -INFINITY || isfinite(st->peak))) return 1;
    if (!in_range(st->impulse, 0.0, 1e9) || !in_range(st->force_noise, 0.0, 1e9)) return 1;
    if (!in_range(st->margin, 0.0, s->max_margin * force_threshold)) return 1;
    return (st->in_pulse == 0 || st->in_pulse == 1) && st->hops >= 0
                   && st->hops <= s->ignored_hops ? 0 : 1;
}

int hop_peak_feedback_calibrate(const HopPeakFeedbackSettings *s, HopPeakFeedbackState *st,
                                double force_threshold, double force_noise) {
    if (!in_range(force_noise, 0.0, 1e9) || !in_range(force_threshold, 0.0, 1e9)) return 1;
    st->force_noise = force_noise;
    double start = s->noise_margin * force_noise;
    double largest = s->max_noise_margin * force_threshold;
    if (start > largest) start = largest;
    if (start > st->margin) st->margin = start;
    return 0;
}

/* The end of a hop: the margin from its peak; 1 if it changed. */
static int learn(const HopPeakFeedbackSettings *s, HopPeakFeedbackState *st,
                 double force_threshold) {
    double excess = st->peak - force_threshold;
    double band = s->dead_band * force_threshold
                  + s->noise_sigmas * st->force_noise / sqrt((double)s->window);
    double margin = st->margin;
    if (excess > band)
        margin += s->rise_gain * (excess - band);
    else if (excess < -band && st->impulse >= s->assisted_impulse)
        margin += s->fall_gain * (excess + band);
    double largest = s->max_margin * force_threshold;
    margin = margin < 0.0 ? 0.0 : (margin > largest ? largest : margin);
    if (margin == st->margin) return 0;
    st->margin = margin;
    return 1;
}

int hop_peak_feedback_update(const HopPeakFeedbackSettings *s, HopPeakFeedbackState *st,
                             double force_threshold, double tendon_force, double excitation) {
    if (!isfinite(tendon_force) || !isfinite(excitation)) return 0;
    st->recent[st->next] = tendon_force;
    st->next = (st->next + 1) % s->window;
    if (st->count < s->window) st->count += 1;
    double sum = 0.0;
    for (int i = 0; i < st->count; ++i) sum += st->recent[i];
    double average = sum / st->count;
    int changed = 0;
    if (!st->in_pulse && excitation > s->onset_excitation) {   /* a hop starts */
        if (st->peak > -INFINITY) {   /* a hop ended */
            if (st->hops >= s->ignored_hops) changed = learn(s, st, force_threshold);
            else st->hops += 1;
        }
        st->in_pulse = 1;
        st->peak = average;
        st->impulse = 0.0;
    } else if (st->in_pulse && excitation < s->rest_excitation) {
        st->in_pulse = 0;
    }
    if (st->peak > -INFINITY && average > st->peak) st->peak = average;
    return changed;
}

void hop_peak_feedback_record(const HopPeakFeedbackSettings *s, HopPeakFeedbackState *st,
                              double command) {
    if (st->peak > -INFINITY && isfinite(command) && command > 0.0)
        st->impulse += command * s->sample_time;
}
