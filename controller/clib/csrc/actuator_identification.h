/* The actuator identification bank: the exoskeleton actuator's lag and transport delay found
 * from the measured tendon force and MTU velocity, without a force sensor
 * (controller/estimation/actuator_identification.py binds it; estimation.h says how the
 * mechanisms are built).
 *
 * The reconstruction. The hopping leg's equation of motion (paper eq. 6,
 * fmu_src.leg.mtu_acceleration) involves no muscle model:
 *
 *     d2L_MT/dt2 = -(g / W) (F_T + F_ac - W),
 *
 * so over a window of M samples of T_s the mean applied force is, from the measured tendon force
 * and MTU velocity alone (the trapezoidal rule on F_T),
 *
 *     mean F_ac = W - mean F_T - (W / g) (V_k - V_k-M) / (M T_s).
 *
 * It holds for every contraction model and muscle parameter of the plant (the muscle only decides
 * F_T, which is measured); it needs the body weight W [N] and gravity g [m/s^2]. A window of
 * several samples keeps a noisy velocity's derivative in check.
 *
 * The bank. Each candidate is a first-order lag tau [s] behind the commands that acted on the
 * plant, delayed by d more samples. Over a sample with the (delayed) command c held, a candidate
 * whose applied force starts at x ends at
 *
 *     x' = c + (x - c) exp(-T_s / tau)                      (fmu_src.actuator.lag_response)
 *
 * and its exact mean over the sample is
 *
 *     mean = c + (x - c) (tau / T_s) (1 - exp(-T_s / tau))  (the integral of lag_response / T_s)
 *
 * (tau = 0: x' = mean = c). The two coefficients exp(-T_s / tau) and (tau / T_s)(1 - exp(-T_s /
 * tau)) are a CasADi Function (the model equation, built in the Python module from
 * fmu_src.actuator.lag_decay), evaluated once per candidate by actuator_identification_configure;
 * the per-sample blends above are that Function's numbers applied, as lag_response applies a
 * precomputed decay (tests/test_actuator_identification_c.py pins them against it).
 *
 * The evidence. Each candidate predicts the window's mean applied force (the mean of its sample
 * means); the squared differences between the reconstruction and each prediction are summed with
 * exponential forgetting, S_i <- f S_i + e_i^2 with f = exp(-T_s / memory), and the forgetting
 * weight w <- f w + 1 counts them. A candidate replaces the told actuator only on evidence: the
 * told actuator's sum above min_squared_error (a push has to have been seen) and the candidate's at
 * most evidence_ratio of the told one's (noise adds to every candidate alike, so it cannot pass
 * that test), and at most 1 - (1 - evidence_ratio) / 4 of the current one's. While the commands
 * stay constant every candidate predicts the same and nothing is learnt, which is right.
 *
 * The noise. With white measurement noise sigma_F [N] on F_T and sigma_V [m/s] on V_MT the
 * reconstruction's own noise is
 *
 *     sigma_r^2(M) = sigma_F^2 (M - 1/2) / M^2 + 2 (W / g)^2 sigma_V^2 / (M T_s)^2
 *
 * (the trapezoidal mean of F_T, the velocity difference over M samples): the window becomes the
 * shortest M from window up to max_window with sigma_r <= reconstruction_noise, and the decision
 * sees each sum less its expected noise part sigma_r^2 w, and takes a candidate only if the told
 * actuator's sum exceeds its sum by at least significance M sigma_r^2 (M overlapping windows share
 * their noise). Exact measurements: sigma_r = 0 and the tests above unchanged.
 */
#ifndef ACTUATOR_IDENTIFICATION_H
#define ACTUATOR_IDENTIFICATION_H

#include "estimation.h"

/* The largest bank: lag x delay candidates (the told lag included). */
#define AI_MAX_CANDIDATES 1024
/* The longest reconstruction window M [samples]. */
#define AI_MAX_WINDOW 1000
/* The longest candidate delay beyond the told one [samples]; AI_MAX_DELAY + 1 commands kept. */
#define AI_MAX_DELAY 100

/* The limits above, for the Python side's checks. */
extern const int actuator_identification_max_candidates;
extern const int actuator_identification_max_window;
extern const int actuator_identification_max_delay;

/* Error codes of actuator_identification_configure and actuator_identification_check_state. */
enum {
    AI_OK = 0,
    AI_BAD_CANDIDATES = 1,     /* n_candidates outside [1, AI_MAX_CANDIDATES] */
    AI_BAD_TOLD = 2,           /* told outside [0, n_candidates) */
    AI_BAD_DELAY = 3,          /* a delay_steps outside [0, AI_MAX_DELAY] */
    AI_BAD_WINDOW = 4,         /* window outside [1, max_window] or max_window > AI_MAX_WINDOW */
    AI_BAD_NUMBER = 5,         /* a sample time, gravity, body weight or memory not > 0 */
    AI_BAD_LAG_FUNCTION = 6,   /* the lag's Function failed or gave a non-finite coefficient */
    AI_BAD_STATE_WINDOW = 10,  /* a state's window outside [window, max_window] */
    AI_BAD_STATE_COUNTS = 11,  /* a state's ring heads or counts outside their rings */
    AI_BAD_STATE_IDENTIFIED = 12, /* a state's identified index outside the bank */
    AI_BAD_STATE_NUMBER = 13   /* a state's body weight, noise variance or weight out of range */
};

/* Set once by the host (the Python binding fills the fields above the line, then calls
 * actuator_identification_configure for the ones below it). */
typedef struct {
    int n_candidates;          /* lag x delay candidates in the bank */
    int told;                  /* the told actuator's index (tau told, no extra delay) */
    int window;                /* M with exact measurements [samples] */
    int max_window;            /* the longest M noisy measurements may need [samples] */
    double sample_time;        /* T_s [s] */
    double gravity;            /* g [m/s^2] of the inner model */
    double told_body_weight;   /* W [N] of the inner model (the reset's) */
    double memory;             /* time constant of the forgetting [s] */
    double min_squared_error;  /* the told actuator's sum [N^2] below which nothing is concluded */
    double evidence_ratio;     /* the largest candidate / told sum ratio for a candidate [1] */
    double reconstruction_noise; /* sigma_r [N] the window is lengthened to */
    double significance;       /* with noise: told sum - candidate sum >= this x M sigma_r^2 */
    double time_constant[AI_MAX_CANDIDATES]; /* each candidate's lag tau [s] (0: ideal) */
    int delay_steps[AI_MAX_CANDIDATES];      /* each candidate's delay beyond the told [samples] */
    /* ---- derived by actuator_identification_configure ---- */
    int commands_kept;         /* the longest delay + 1 */
    double forget;             /* f = exp(-T_s / memory) [1] */
    double decay[AI_MAX_CANDIDATES];          /* exp(-T_s / tau) [1] */
    double mean_fraction[AI_MAX_CANDIDATES];  /* (tau / T_s)(1 - exp(-T_s / tau)) [1] */
} ActuatorIdentificationSettings;

/* What evolves from sample to sample: plain data, no pointers (a snapshot is a byte copy of
 * actuator_identification_state_size bytes). The arrays sit in the tail, sized by the settings:
 *
 *     applied[n]               each candidate's applied force at the coming sample's start [N]
 *     squared[n]               each candidate's forgetting-weighted squared-error sum [N^2]
 *     commands[commands_kept]  the acting commands, a ring (head: the newest) [N]
 *     sample_force[max_window + 1], sample_velocity[max_window + 1]
 *                              the window's measurements F_T [N], V_MT [m/s], a ring
 *     means[max_window][n]     each candidate's mean applied force over each of the last M
 *                              samples, a ring of rows [N]
 */
typedef struct {
    double body_weight;        /* W [N] of the reconstruction (a carried load: the calibration's) */
    double noise_variance;     /* sigma_r^2 [N^2] (0: exact measurements) */
    double reconstructed;      /* the last full window's mean applied force [N] (NaN: none yet) */
    double weight;             /* w, the forgetting-weighted number of errors summed [1] */
    int window;                /* M now [samples] */
    int identified;            /* the identified candidate's index */
    int mean_count;            /* rows of means written since the window (re)started */
    int mean_head;             /* the row the next sample's means go to */
    int sample_count;          /* measurements in the sample ring (at most M + 1) */
    int sample_start;          /* the oldest one's position */
    int command_head;          /* the newest acting command's position */
    int reserved;              /* (keeps the tail 8-byte aligned on every ABI; always 0) */
    double tail[];
} ActuatorIdentificationState;

/* sizeof(ActuatorIdentificationSettings), for the binding's check of its mirror. */
long actuator_identification_settings_size(void);

/* The bank's candidates from the grids: the lags time_constants[0..n_lags) [s] with the told
 * lag told_time_constant [s] (the prior; it joins them if it is not one), each sorted and once,
 * times the delays delays[0..n_delays) beyond the told one [samples], sorted and once, delay
 * by delay (n_candidates, time_constant, delay_steps); told: the told lag with no extra delay
 * (0 must be a delay). AI_OK, or AI_BAD_CANDIDATES / AI_BAD_DELAY / AI_BAD_TOLD /
 * AI_BAD_NUMBER (nothing is changed then). */
int actuator_identification_grid(ActuatorIdentificationSettings *settings,
                                 const double *time_constants, int n_lags, const int *delays,
                                 int n_delays, double told_time_constant);

/* Derive the fields below the line from those above; lag_sample: (tau [s], T_s [s]) ->
 * (exp(-T_s / tau), (tau / T_s)(1 - exp(-T_s / tau))), 0 and 0 for tau = 0. AI_OK or an error
 * code (nothing is derived then). */
int actuator_identification_configure(ActuatorIdentificationSettings *settings,
                                      const EstFunction *lag_sample);

/* The state's size [bytes] for these settings. */
long actuator_identification_state_size(const ActuatorIdentificationSettings *settings);

/* Forget everything: the told actuator, the told body weight, exact measurements, no evidence,
 * every candidate at 0 N. */
void actuator_identification_reset(const ActuatorIdentificationSettings *settings,
                                   ActuatorIdentificationState *state);

/* AI_OK if a state (e.g. restored from a host's bytes) fits these settings: every index inside
 * its ring, the window in range; an error code naming the first field that does not. */
int actuator_identification_check_state(const ActuatorIdentificationSettings *settings,
                                        const ActuatorIdentificationState *state);

/* A new sample, F_T [N] and V_MT [m/s]: compare the last window's reconstruction with every
 * candidate, decide, and return the identified candidate's index. A non-finite or held
 * (unchanged) measurement breaks the window (no reconstruction across it). */
int actuator_identification_update(const ActuatorIdentificationSettings *settings,
                                   ActuatorIdentificationState *state, double tendon_force,
                                   double mtu_velocity);

/* The command [N] that acts on the plant over the coming sample (after the controller's known
 * delays; non-finite: 0 N): advance every candidate over that sample. */
void actuator_identification_record(const ActuatorIdentificationSettings *settings,
                                    ActuatorIdentificationState *state, double acting_force);

/* sigma_r^2 [N^2] over a window of M samples with white noise sigma_F [N] on F_T and sigma_V
 * [m/s] on V_MT, with the state's body weight. */
double actuator_identification_reconstruction_variance(
    const ActuatorIdentificationSettings *settings, const ActuatorIdentificationState *state,
    int window, double force_sigma, double velocity_sigma);

/* The measurement noise sigma_F [N], sigma_V [m/s]: the window and the decision's allowance from
 * it; with a new window the evidence so far is dropped (the identified actuator and the
 * candidates' applied forces stay). */
void actuator_identification_set_measurement_noise(
    const ActuatorIdentificationSettings *settings, ActuatorIdentificationState *state,
    double force_sigma, double velocity_sigma);

/* The weight the MTU carries [N] (the standing calibration's): the reconstruction's W. */
void actuator_identification_set_body_weight(ActuatorIdentificationState *state,
                                             double body_weight);

/* Readings of the state. */
int actuator_identification_identified(const ActuatorIdentificationState *state);
int actuator_identification_window(const ActuatorIdentificationState *state);
double actuator_identification_noise_variance(const ActuatorIdentificationState *state);
double actuator_identification_reconstructed(const ActuatorIdentificationState *state);
double actuator_identification_body_weight(const ActuatorIdentificationState *state);
/* Candidate ``index``'s applied force at the coming sample's start [N] (NaN: no such index). */
double actuator_identification_applied_force(const ActuatorIdentificationSettings *settings,
                                             const ActuatorIdentificationState *state, int index);
/* Each candidate's predicted mean applied force over the window [N] into predicted[n] (its
 * sample means summed row by row, / M; NaN until M samples were recorded since the window
 * started). */
void actuator_identification_predicted(const ActuatorIdentificationSettings *settings,
                                       const ActuatorIdentificationState *state,
                                       double *predicted);
/* Each candidate's forgetting-weighted RMS error [N] into rms[n] (the sums before any window). */
void actuator_identification_rms_errors(const ActuatorIdentificationSettings *settings,
                                        const ActuatorIdentificationState *state, double *rms);

#endif
