/* Sanitizer driver of actuator_identification.c (tests/c_sanitized.py): a bank of lags {0,
 * 20 ms} x delays {0, 2} (a hand-written stand-in for the generated lag Function) in a state
 * malloc'd to exactly actuator_identification_state_size bytes (as the binding's), run through a
 * non-finite measurement and a held one (each breaks the window) and a non-finite command:
 *
 *   case 0  window = max_window = 6 (the means fill the tail to its last byte)
 *   case 1  window 3 < max_window 8
 *   case 2  window 3, max_window 8, lengthened to 8 by the measurement noise
 *
 * One line per case: the state's window M; the reconstruction after samples 14 (before the
 * gap), GAP + M (no full window since the gap yet) and GAP + M + 1 (the first one after it) and
 * at the end; the ideal told candidate's and the ideal 2-sample-delayed one's predicted window
 * means at the end. The samples and commands are the closed forms below (the test recomputes
 * them). */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>

#include "actuator_identification.h"

#define SAMPLES 40
#define GAP 15      /* F_T non-finite */
#define HELD 28     /* F_T and V_MT those of sample HELD - 1 */
#define BAD_COMMAND 20   /* a non-finite command: 0 N acts */

/* (tau, T_s) -> (exp(-T_s / tau), (tau / T_s)(1 - exp(-T_s / tau))); 0 and 0 for tau = 0 */
static int lag_sample(const double **arg, double **res, est_int *iw, double *w, int mem) {
    (void)iw; (void)w; (void)mem;
    const double tau = arg[0][0], step = arg[1][0];
    const double decay = tau > 0.0 ? exp(-step / tau) : 0.0;
    res[0][0] = decay;
    res[1][0] = tau > 0.0 ? tau / step * (1.0 - decay) : 0.0;
    return 0;
}

static double tendon_force(int k) { return 800.0 + 13.0 * (k % 7) + 0.5 * k; }
static double mtu_velocity(int k) { return 0.01 * (k % 5) - 0.002 * k; }
static double command(int k) { return 10.0 * (k % 9); }

static int run_case(int window, int max_window, int noisy) {
    const double *args[2];
    double *results[2];
    EstFunction function = {lag_sample, args, results, 0, 0};
    static ActuatorIdentificationSettings s;   /* (large: off the stack) */
    const double lags[2] = {0.0, 0.02};
    const int delays[2] = {0, 2};
    double before = NAN, held = NAN, after = NAN, predicted[4];
    if (actuator_identification_grid(&s, lags, 2, delays, 2, 0.0) != AI_OK) return 10;
    s.window = window;
    s.max_window = max_window;
    s.sample_time = 1e-3;
    s.gravity = 9.81;
    s.told_body_weight = 700.0;
    s.memory = 0.5;
    s.min_squared_error = 1e4;
    s.evidence_ratio = 0.5;
    s.reconstruction_noise = 10.0;
    s.significance = 3.0;
    if (actuator_identification_configure(&s, &function) != AI_OK) return 11;
    if (s.n_candidates != 4 || s.told != 0) return 12;
    /* exactly the bytes the C asks for: a write past the tail is past the allocation */
    ActuatorIdentificationState *state = malloc((size_t)actuator_identification_state_size(&s));
    if (!state) return 13;
    actuator_identification_reset(&s, state);
    if (noisy) actuator_identification_set_measurement_noise(&s, state, 1e3, 0.0);
    const int m = actuator_identification_window(state);
    for (int k = 0; k < SAMPLES; ++k) {
        double force = tendon_force(k), velocity = mtu_velocity(k);
        if (k == GAP) force = NAN;
        if (k == HELD) force = tendon_force(k - 1), velocity = mtu_velocity(k - 1);
        actuator_identification_update(&s, state, force, velocity);
        actuator_identification_record(&s, state, k == BAD_COMMAND ? INFINITY : command(k));
        if (k == 14) before = actuator_identification_reconstructed(state);
        if (k == GAP + m) held = actuator_identification_reconstructed(state);
        if (k == GAP + m + 1) after = actuator_identification_reconstructed(state);
    }
    actuator_identification_predicted(&s, state, predicted);
    printf("%d %.17g %.17g %.17g %.17g %.17g %.17g\n", m, before, held, after,
           actuator_identification_reconstructed(state), predicted[0], predicted[2]);
    int check = actuator_identification_check_state(&s, state);
    free(state);
    return check == AI_OK ? 0 : 14;
}

int main(void) {
    int code = run_case(6, 6, 0);
    if (code == 0) code = run_case(3, 8, 0);
    if (code == 0) code = run_case(3, 8, 1);
    return code;
}
