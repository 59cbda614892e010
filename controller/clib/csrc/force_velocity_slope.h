/* The force-velocity slope estimator: a recursive least-squares estimate of the inner model's
 * slope s = df_V/dv from what an exoskeleton measures (Python binding and description:
 * controller/estimation/slope.py, ForceVelocitySlopeEstimator).
 *
 * The NMPC's inner model (the paper's linearised contraction model) says
 *
 *     F_T / (F0 cos alpha) - f_PE(l_M) = a f_L(l_M) (1 + s v) + beta v,   v = v_M / (v_max l_opt),
 *
 * with s a library constant (2.45). On the midpoint of each pair of measurements ``span``
 * samples apart the generated CasADi Function force_velocity_slope_regressor (the equation:
 * slope_regressor_function in slope.py, handed in as an EstFunction) gives
 *
 *     y   = F_T / (F0 cos alpha) - f_PE - a f_L - beta v      (what the slope has to explain)
 *     phi = a f_L v                                           (its regressor)
 *
 * from the tendon curve (l_T, k_T of the measured force), the fibre length L_MT - l_T and the
 * fibre velocity of the tendon's rate equation dF_T/dt = k_T (dL_MT/dt - v_M / cos alpha) with
 * the force rate over the span. This estimator fits y = s phi + c by recursive least squares
 * with exponential forgetting (lambda = 1 - 1 / forgetting_samples) over the informative pairs:
 * both measurements finite and not held (a held, unchanged measurement has no force rate), both
 * tendon forces >= min_tendon_force and a f_L >= min_active_force (in flight and while standing
 * the relation carries no information on s). With h = [phi, 1], theta = [s, c] and P the 2x2
 * covariance:
 *
 *     g     = P h / (lambda + h' P h)
 *     theta = theta + g (y - h' theta)
 *     P     = (P - g (P h)') / lambda
 *
 * starting from theta = [s_library, 0] and P = diag(1 / (prior_samples 0.01),
 * 1 / prior_samples) (prior_samples regressors of phi = 0.1 on s, a weak prior on c). The slope
 * in use is the library slope until min_samples pairs have been fitted; then the estimate
 * clipped to [min_slope, max_slope], unless it is within deadband x s_library of the library
 * slope (within half of that once it has left the band).
 */
#ifndef FORCE_VELOCITY_SLOPE_H
#define FORCE_VELOCITY_SLOPE_H

#include "estimation.h"

/* The longest span (samples between the two measurements of a pair) the state holds. */
#define FORCE_VELOCITY_SLOPE_MAX_SPAN 64

/* Measured values a sample keeps: tendon force F_T [N], MTU length L_MT [m], MTU velocity
 * V_MT [m/s], activation a [1]. */
#define FORCE_VELOCITY_SLOPE_MEASURED 4

/* The tuning (SlopeEstimatorSettings in slope.py, which checks the ranges) and the constants
 * of the NMPC it estimates for. */
typedef struct {
    int span;                   /* samples between the two measurements of a pair [1], 1..MAX_SPAN */
    double sample_time;         /* the NMPC's sample time [s] */
    double forgetting_samples;  /* memory of the least squares in informative pairs [1], >= 1 */
    double prior_samples;       /* weight of the library slope before any data [1], > 0 */
    double min_tendon_force;    /* both measurements carry at least this tendon force [N] */
    double min_active_force;    /* a f_L at the midpoint at least this [1] */
    long long min_samples;      /* informative pairs before the estimate is used [1] */
    double min_slope;           /* the estimate is clipped to [min_slope, max_slope] [1] */
    double max_slope;
    double deadband;            /* the library slope stays while the estimate is this close [1] */
    double library_slope;       /* the inner model's slope s_library [1] */
} ForceVelocitySlopeSettings;

/* Everything that evolves from sample to sample (plain data: a snapshot is a byte copy). */
typedef struct {
    /* the last ``span`` measurements, a ring: entry ``next`` is the oldest once ``length`` is
     * span (the one ``span`` samples before the sample that comes next) */
    double history[FORCE_VELOCITY_SLOPE_MAX_SPAN][FORCE_VELOCITY_SLOPE_MEASURED];
    int usable[FORCE_VELOCITY_SLOPE_MAX_SPAN];  /* 0: non-finite or held (no measurement) */
    int next;                   /* where the next measurement goes, 0..span-1 */
    int length;                 /* entries held, 0..span */
    int has_regressor;          /* the last sample added a pair (regressor_y, regressor_phi) */
    double regressor_y;         /* that pair's y [1] */
    double regressor_phi;       /* and its regressor phi [1] */
    double theta[2];            /* the fit: slope s [1], intercept c [1] */
    double covariance[2][2];    /* P [1] */
    long long samples;          /* informative pairs fitted so far */
    double slope;               /* the slope in use [1] */
    double estimate;            /* the least-squares estimate theta[0] [1] */
} ForceVelocitySlopeState;

/* sizeof of the structs (the Python binding checks its mirror of the settings and sizes the
 * state buffer) and FORCE_VELOCITY_SLOPE_MAX_SPAN. */
int force_velocity_slope_settings_size(void);
int force_velocity_slope_state_size(void);
int force_velocity_slope_max_span(void);

/* Forget the data: the library slope again. */
void force_velocity_slope_reset(ForceVelocitySlopeState *state,
                                const ForceVelocitySlopeSettings *settings);

/* 1 if ``state`` is one these settings can continue from (ring indices in range, flags 0/1,
 * a non-negative count), else 0: a restored state comes from bytes a host handed in. */
int force_velocity_slope_state_valid(const ForceVelocitySlopeState *state,
                                     const ForceVelocitySlopeSettings *settings);

/* One sample: ``measurement`` = [F_T N, L_MT m, V_MT m/s, a 1], ``model`` the inner model's
 * constants in use (the regressor's last argument). Adds the pair of it and the measurement
 * ``span`` samples before when both are informative, then sets state->slope. 0 on success,
 * else the regressor's nonzero return value (the measurement is in the history then, the fit
 * unchanged). Non-finite inputs add nothing; they never reach the fit. */
int force_velocity_slope_update(ForceVelocitySlopeState *state,
                                const ForceVelocitySlopeSettings *settings,
                                const EstFunction *regressor, const double *measurement,
                                const double *model);

/* Set the fit theta = [slope, intercept] [1] (a snapshot's, or a chosen start; the slope in
 * use and the estimate follow at the next sample). */
void force_velocity_slope_set_fit(ForceVelocitySlopeState *state, double slope, double intercept);

/* The fit theta = [slope, intercept] [1]. */
void force_velocity_slope_fit(const ForceVelocitySlopeState *state, double *slope,
                              double *intercept);

/* Read the state (for the binding's attributes). */
double force_velocity_slope_slope(const ForceVelocitySlopeState *state);
double force_velocity_slope_estimate(const ForceVelocitySlopeState *state);
long long force_velocity_slope_samples(const ForceVelocitySlopeState *state);
/* 1 and the last pair's (y, phi) if the last sample added one, else 0. */
int force_velocity_slope_last_regressor(const ForceVelocitySlopeState *state, double *y,
                                        double *phi);

#endif
