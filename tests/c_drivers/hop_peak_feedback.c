/* Sanitizer driver of hop_peak_feedback.c (tests/c_sanitized.py): the longest window
 * (HOP_PEAK_MAX_WINDOW, so a loop one past the ring reads the next member), standing samples,
 * then hops of the raised-cosine forces of tests/test_peak_feedback.py's hop_signals (period 400,
 * pulse 40, rest 300 N) with one 800 N command per hop; the state checked after every sample
 * and two calibrations refused, then one with exact measurements (no margin's start); prints
 * the margin [N] after the last hop. */
#include <math.h>
#include <stdio.h>

#include "hop_peak_feedback.h"

#define PERIOD 400
#define PULSE 40
#define REST_FORCE 300.0
#define THRESHOLD 1500.0

int main(void) {
    HopPeakFeedbackSettings s = {0};
    s.rise_gain = 1.0;
    s.fall_gain = 0.3;
    s.max_margin = 0.2;
    s.dead_band = 0.005;
    s.noise_sigmas = 3.0;
    s.onset_excitation = 0.2;
    s.rest_excitation = 0.05;
    s.assisted_impulse = 0.5;
    s.sample_time = 1e-3;
    s.noise_margin = 12.0;
    s.max_noise_margin = 0.05;
    s.window = HOP_PEAK_MAX_WINDOW;
    s.ignored_hops = 1;
    if (hop_peak_feedback_check_settings(&s)) return 2;
    HopPeakFeedbackState state;
    hop_peak_feedback_reset(&state);
    if (!hop_peak_feedback_calibrate(&s, &state, THRESHOLD, -1.0)) return 4;
    if (!hop_peak_feedback_calibrate(&s, &state, NAN, 1.0)) return 4;
    if (hop_peak_feedback_calibrate(&s, &state, THRESHOLD, 0.0) || state.margin != 0.0) return 5;
    const double peaks[] = {2100.0, 1600.0, 1560.0, 1480.0, 1400.0, 1530.0, REST_FORCE};
    const int hops = (int)(sizeof(peaks) / sizeof(peaks[0]));
    const double pi = acos(-1.0);
    for (int k = 0; k < 2 * HOP_PEAK_MAX_WINDOW; ++k) {   /* standing: no hop yet */
        hop_peak_feedback_update(&s, &state, THRESHOLD, REST_FORCE, 0.0);
        hop_peak_feedback_record(&s, &state, 800.0);
        if (hop_peak_feedback_check_state(&s, &state, THRESHOLD)) return 3;
    }
    for (int hop = 0; hop < hops; ++hop) {
        for (int k = 0; k < PERIOD; ++k) {
            double bump = 0.5 * (1.0 - cos(2.0 * pi * k / PERIOD));
            double force = REST_FORCE + (peaks[hop] - REST_FORCE) * bump;
            hop_peak_feedback_update(&s, &state, THRESHOLD, force, k < PULSE ? 0.9 : 0.0);
            hop_peak_feedback_record(&s, &state, k == 150 ? 800.0 : 0.0);
            if (hop_peak_feedback_check_state(&s, &state, THRESHOLD)) return 3;
        }
    }
    printf("%.17g\n", state.margin);
    return 0;
}
