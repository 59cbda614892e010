/* The noise estimates of measurement_noise.h (formulas there). */
#include <math.h>

#include "measurement_noise.h"

/* d_k of channel `column` for k = row (row >= 2). */
static double second_difference(const double *samples, int columns, int column, int row) {
    const double x0 = samples[(row - 2) * columns + column];
    const double x1 = samples[(row - 1) * columns + column];
    const double x2 = samples[row * columns + column];
    return x2 - 2.0 * x1 + x0;   /* numpy's x[2:] - 2 x[1:-1] + x[:-2], in its order */
}

/* The median of values[0..n), n >= 1, no NaN: an insertion sort (the calibration's windows
 * are tens of samples), then the middle one or the mean of the middle two. */
static double median(double *values, int n) {
    for (int i = 1; i < n; ++i) {
        const double v = values[i];
        int j = i - 1;
        while (j >= 0 && values[j] > v) {
            values[j + 1] = values[j];
            --j;
        }
        values[j + 1] = v;
    }
    if (n % 2 == 1) return values[n / 2];
    return (values[n / 2 - 1] + values[n / 2]) / 2.0;   /* numpy: the mean of the two */
}

int measurement_noise_sigma(const double *samples, int rows, int columns, double *sigma,
                            double *scratch) {
    if (rows < 3) return -1;
    const int n = rows - 2;
    const double scale = MEASUREMENT_NOISE_PHI_75 * sqrt(6.0);
    for (int c = 0; c < columns; ++c) {
        int has_nan = 0;
        for (int k = 0; k < n; ++k) {
            scratch[k] = fabs(second_difference(samples, columns, c, k + 2));
            if (isnan(scratch[k])) has_nan = 1;
        }
        sigma[c] = has_nan ? NAN : median(scratch, n) / scale;
    }
    return 0;
}

int measurement_noise_still_sigma(const double *samples, int rows, int columns, double *sigma) {
    if (rows < 3) return -1;
    const int n = rows - 2;
    for (int c = 0; c < columns; ++c) {
        double sum = 0.0;
        for (int k = 0; k < n; ++k) {
            const double d = second_difference(samples, columns, c, k + 2);
            sum += d * d;
        }
        sigma[c] = sqrt(sum / n / 6.0);
    }
    return 0;
}
