/* Sanitizer driver of excitation_forecast.c (tests/c_sanitized.py): the largest ring reset,
 * a pulse train of period 150 recorded over several rings' worth, forecasts and interval means
 * read; prints the period found. */
#include <stdio.h>

#include "excitation_forecast.h"

int main(void) {
    ExcitationForecastSettings s = {0};
    s.max_period = EXCITATION_FORECAST_MAX_PERIOD_SAMPLES;
    s.min_period = 50;
    s.expected_period = 0;
    s.periods_kept = EXCITATION_FORECAST_MAX_PERIODS_KEPT;
    s.timing_sigmas = 1.0;
    s.prior_period_variability = 0.1;
    s.scale_to_current_pulse = 1;
    static ExcitationForecastState state;
    excitation_forecast_reset(&s, &state);
    est_int offsets[300], lengths[17];
    double out[300];
    for (int i = 0; i < 300; ++i) offsets[i] = i - 2;
    for (int i = 0; i < 17; ++i) lengths[i] = i < 8 ? 1 : 5 + 11 * (i - 8);
    for (long k = 0; k < 3 * EXCITATION_FORECAST_HISTORY_SIZE; ++k) {
        excitation_forecast_record(&s, &state, k % 150 < 40 ? 0.7 : 0.1);
        if (k % 997 == 0) {
            excitation_forecast_samples(&s, &state, offsets, 300, out);
            excitation_forecast_interval_means(&s, &state, 1, lengths, 17, out);
        }
    }
    printf("%lld\n", (long long)excitation_forecast_period_samples(&s, &state));
    return excitation_forecast_state_check(&s, &state) == 0 ? 0 : 3;
}
