/* The standing calibration of the inner model's tendon slack length (controller/estimation/
 * calibration.py is its Python binding; estimation.h says how mechanisms are built).
 *
 * The inner model turns the measured tendon force into a tendon length l_T = l_Ts (1 +
 * strain(F_T / F0)) and the MTU length into the fibre length its curves see, so an error in l_Ts
 * moves the inferred fibre by the same amount. While the person stands still and relaxed
 * (activation and excitation ~0, MTU at rest, the tendon loaded) the inner model's passive
 * equilibrium must hold:
 *
 *     f_PE(l_M / l_opt) = F_T / (F0 cos(alpha)),   l_M from L_MT - l_T(F_T; l_Ts),
 *
 * one equation in one unknown, monotone in l_Ts. Its residual (the passive fibre velocity times
 * the damping at a = 0, increasing in l_Ts) is a model equation: a CasADi Function
 * (l_Ts [m], F_T [N], L_MT [m], model constants) -> (residual [1], l_T(F_T; l_Ts) [m]) built
 * from fmu_src's expressions and handed in as an EstFunction. standing_tendon_slack_length
 * brackets its root within max_change of the model's l_Ts (and below the l_Ts that leaves no
 * fibre along the MTU: there the residual grows without bound) and finds it with Brent's
 * method to xtol STANDING_CALIBRATION_XTOL.
 *
 * Online, standing_calibration_update keeps the window of the last `samples` samples
 * [F_T N, L_MT m, V_MT m/s, a 1, e 1] (a non-finite sample empties it) and, when it is full and
 * a standing state, calibrates once from its means:
 *
 *   - noise: sigma of each channel, the robust estimate of measurement_noise.h (0 for a window
 *     of fewer than STANDING_CALIBRATION_MIN_NOISE_DIFFERENCES + 2 samples: the fixed bounds);
 *   - standing: every sample's |V_MT|, a and e within its bound + sample_sigmas sigma, the
 *     window's means (|mean|) within their bounds + mean_sigmas sigma / sqrt(n), and every
 *     F_T >= min_tendon_force;
 *   - l_Ts: the root above for the window's mean F_T and L_MT (no root: refused, the bracket
 *     reported);
 *   - body weight: the mean F_T is the weight the MTU carries (eq. 6 at rest, F_ac = 0); the
 *     calibrated model takes it when it differs from the model's by more than
 *     body_weight_tolerance (a fraction), else the model's stays;
 *   - the noise it reports per channel: the still-window estimate where the robust one is > 0,
 *     else 0.
 *
 * It gives up (done, uncalibrated) after max_wait samples.
 */
#ifndef STANDING_CALIBRATION_H
#define STANDING_CALIBRATION_H

#include "estimation.h"

/* Measured channels per sample: F_T [N], L_MT [m], V_MT [m/s], a [1], e [1]. */
#define STANDING_CALIBRATION_CHANNELS 5
/* The largest window (settings.samples) [samples]. */
#define STANDING_CALIBRATION_MAX_SAMPLES 500
/* Second differences the noise estimate needs [1]: one moving sample touches three of them, and
 * the median of ten ignores up to three such samples (shorter windows: the fixed bounds). */
#define STANDING_CALIBRATION_MIN_NOISE_DIFFERENCES 10
/* The root finder's tolerances: |l_Ts - root| <= xtol + rtol |l_Ts| [m], and its iterations. */
#define STANDING_CALIBRATION_XTOL 1e-14
#define STANDING_CALIBRATION_RTOL (4.0 * 2.220446049250313e-16)
#define STANDING_CALIBRATION_MAX_ITERATIONS 500

/* What standing_calibration_update returned, and StandingCalibrationOutputs.outcome. */
enum {
    STANDING_CALIBRATION_WAITING = 0,      /* nothing yet (or given up after max_wait) */
    STANDING_CALIBRATION_CALIBRATED = 1,   /* tendon_slack_length and body_weight are set */
    STANDING_CALIBRATION_REFUSED = 2,      /* no equilibrium in the bracket: refused_* are set */
    STANDING_CALIBRATION_MODEL_FAILED = -1,     /* the residual Function returned an error */
    STANDING_CALIBRATION_NOT_CONVERGED = -2     /* Brent's method ran out of iterations */
};

typedef struct {
    int samples;                    /* window length [samples], 1..MAX_SAMPLES */
    int max_wait;                   /* samples before giving up [samples] */
    double max_activation;          /* a and e at most this [1] */
    double max_mtu_velocity;        /* |V_MT| at most this [m/s] */
    double min_tendon_force;        /* F_T at least this [N] */
    double max_change;              /* l_Ts within this fraction of the model's [1] */
    double sample_sigmas;           /* each sample's allowance in noise sigmas [1] */
    double mean_sigmas;             /* the means' allowance in standard errors [1] */
    double body_weight_tolerance;   /* the model's body weight stays within this fraction [1] */
    int body_weight_index;          /* W [N] in the model constants vector */
    int tendon_slack_length_index;  /* l_Ts [m] in the model constants vector */
} StandingCalibrationSettings;

/* What the host reads (the first member of the state). */
typedef struct {
    int outcome;                    /* WAITING, CALIBRATED or REFUSED */
    int waited;                     /* samples seen while not done [samples] */
    int done;                       /* calibrated, refused or waited max_wait samples */
    double tendon_slack_length;     /* the calibrated l_Ts [m] */
    double body_weight;             /* the window's mean F_T [N] */
    double calibrated_body_weight;  /* the calibrated model's W [N] (the rule above) */
    double noise[STANDING_CALIBRATION_CHANNELS];  /* [N, m, m/s, 1, 1] */
    double refused_tendon_force;    /* a refusal's mean F_T [N] */
    double refused_mtu_length;      /* a refusal's mean L_MT [m] */
    double refused_low;             /* a refusal's bracket of l_Ts [m] */
    double refused_high;
} StandingCalibrationOutputs;

typedef struct {
    StandingCalibrationOutputs outputs;
    int count;                      /* samples in the window */
    /* the window, oldest first */
    double window[STANDING_CALIBRATION_MAX_SAMPLES][STANDING_CALIBRATION_CHANNELS];
} StandingCalibrationState;

/* The structs' sizes (the host's buffers, its check of its mirrors of the structs) and
 * STANDING_CALIBRATION_MAX_SAMPLES (its settings check). */
int standing_calibration_state_size(void);
int standing_calibration_settings_size(void);
int standing_calibration_outputs_size(void);
int standing_calibration_max_samples(void);

/* 0 if a state handed back by a host (fmi2SetFMUstate, a deserialised snapshot: untrusted) is
 * one this code can run on: 0 <= count <= MAX_SAMPLES, waited >= 0, a known outcome, done 0 or
 * 1; else -1. */
int standing_calibration_state_check(const void *state);

/* The state before the first sample (done at once for max_wait = 0). */
void standing_calibration_reset(const StandingCalibrationSettings *settings,
                                StandingCalibrationState *state);

/* One sample measurement[0..5) with the model constants in use (`model`, the vector the residual
 * takes): WAITING, CALIBRATED (on the sample that calibrates), REFUSED (on the sample that is
 * refused), or a negative error (the state then stays uncalibrated). */
int standing_calibration_update(const StandingCalibrationSettings *settings,
                                StandingCalibrationState *state, const double *measurement,
                                const double *model, const EstFunction *residual);

/* The l_Ts [m] at which a passive standing state (F_T [N], L_MT [m]) is the equilibrium of the
 * model `model` (its l_Ts at model[tendon_slack_length_index]) within max_change of that l_Ts,
 * into *tendon_slack_length; the bracket [*low, *high] [m] it searched. Returns CALIBRATED,
 * REFUSED (no root in the bracket) or a negative error. */
int standing_tendon_slack_length(const EstFunction *residual, const double *model,
                                 int tendon_slack_length_index, double tendon_force,
                                 double mtu_length, double max_change,
                                 double *tendon_slack_length, double *low, double *high);

#endif
