/* The white-noise level of measured signals from their own samples (the noise estimate of the
 * standing calibration; controller/estimation/noise.py is its Python binding).
 *
 * For samples x_k = s(t_k) + n_k of a smooth signal s with white noise n of standard deviation
 * sigma, the second difference
 *
 *     d_k = x_k - 2 x_{k-1} + x_{k-2}
 *
 * is the noise's (variance 6 sigma^2) plus s'' T_s^2, which a standing body (or any signal that
 * is locally linear over three samples) makes zero. Two estimates per channel:
 *
 *   - robust to a few samples that move (a step, an outlier): the median absolute second
 *     difference scaled to a standard deviation,
 *         sigma = median_k |d_k| / (PHI_75 sqrt(6)),  PHI_75 the standard normal's 75 % quantile;
 *   - efficient, for a window known to be still (its samples all passed a test built on the
 *     robust one): from the mean square, sigma^2 = mean_k d_k^2 / 6.
 *
 * Samples are row-major: rows consecutive samples, columns channels (a C-ordered numpy array).
 */
#ifndef MEASUREMENT_NOISE_H
#define MEASUREMENT_NOISE_H

/* The standard normal's 75 % quantile: median |N(0, 1)| [1]. */
#define MEASUREMENT_NOISE_PHI_75 0.6744897501960817

/* The robust sigma of each of the `columns` channels of `samples` (`rows` >= 3 rows) into
 * sigma[0..columns), in the channels' units; `scratch` holds rows - 2 doubles (the sorted
 * |d_k|). A channel with a NaN second difference gets NaN (as numpy's median). Returns 0, or
 * -1 when rows < 3 (sigma untouched). */
int measurement_noise_sigma(const double *samples, int rows, int columns, double *sigma,
                            double *scratch);

/* The still-window sigma of each channel (the mean square of the second differences, summed
 * in row order) into sigma[0..columns). Returns 0, or -1 when rows < 3. */
int measurement_noise_still_sigma(const double *samples, int rows, int columns, double *sigma);

#endif
