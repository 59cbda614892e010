/* Sanitizer driver of force_velocity_slope.c (tests/c_sanitized.py): pairs on an exact line
 * y = 2 phi + 0.1 (a hand-written regressor standing in for the generated one) through the
 * ring, the held test and the least squares; prints the fit and the pairs taken. */
#include <stdio.h>

#include "force_velocity_slope.h"

/* y, phi, a f_L, v of a pair: phi from the newer tendon force (arg[1]) [1] */
static int regressor(const double **arg, double **res, est_int *iw, double *w, int mem) {
    (void)iw; (void)w; (void)mem;
    const double phi = 1e-3 * arg[1][0];
    res[0][0] = 2.0 * phi + 0.1;
    res[1][0] = phi;
    res[2][0] = 1.0;
    res[3][0] = 0.0;
    return 0;
}

int main(void) {
    const double *args[16];
    double *results[8];
    EstFunction function = {regressor, args, results, 0, 0};
    ForceVelocitySlopeSettings s = {0};
    s.span = 3;
    s.sample_time = 1e-3;
    s.forgetting_samples = 1e6;
    s.prior_samples = 1e-6;
    s.min_tendon_force = 100.0;
    s.min_active_force = 0.1;
    s.min_samples = 1;
    s.min_slope = 0.05;
    s.max_slope = 10.0;
    s.deadband = 0.0;
    s.library_slope = 2.45;
    static ForceVelocitySlopeState state;
    force_velocity_slope_reset(&state, &s);
    double model[8] = {0};
    for (int k = 0; k < 200; ++k) {
        double measurement[FORCE_VELOCITY_SLOPE_MEASURED] = {
            500.0 + 7.0 * (k % 50), 0.3, 0.01 * (k % 13), 0.5};
        if (force_velocity_slope_update(&state, &s, &function, measurement, model) != 0) return 2;
    }
    double slope, intercept;
    force_velocity_slope_fit(&state, &slope, &intercept);
    printf("%.17g %.17g %lld\n", slope, intercept, force_velocity_slope_samples(&state));
    return 0;
}
