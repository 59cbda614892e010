/* Hop-to-hop peak feedback: a margin [N] taken off the NMPC's force threshold, learned from the
 * measured peak of each hop (run-to-run control; controller/estimation/peak_feedback.py is its
 * Python binding, the robust composition runs it, robust_composition.h).
 *
 * Whatever the NMPC's inner model gets wrong the same way every hop (a faster muscle, a lag it
 * has not identified, the force filter's lag with a noisy sensor) shows as a hop peak above the
 * threshold F_max by about the same excess every hop. The NMPC keeps its predicted peak at the
 * threshold it is given, so a margin m taken off that threshold moves the next hop's peak down
 * by about m. After each hop k (cut at the next excitation pulse's onset, as the figures cut
 * hops), with P_k the largest moving average (window samples) of the measured tendon force in
 * the hop and the excess E_k = P_k - F_max,
 *
 *     m <- clip(m + rise_gain (E_k - D), 0, max_margin F_max)    if E_k > D,
 *     m <- clip(m + fall_gain (E_k + D), 0, max_margin F_max)    if E_k < -D and the hop was
 *                                                                 assisted (commanded impulse
 *                                                                 >= assisted_impulse),
 *
 * else m is kept. A hop that needed no assistance says nothing about the bias, so it never
 * lowers m. The dead band D = dead_band F_max + noise_sigmas sigma_F / sqrt(window) keeps the
 * noise of a peak of averaged noisy forces (sigma_F [N], the force noise the standing
 * calibration measured) from moving m. rise_gain > fall_gain: a peak above the threshold is
 * what the controller is for; a margin a little too large costs some impulse.
 *
 * The margin's start. With exact measurements it is 0. A noisy sensor makes the estimators
 * that correct the inner model (the force-rate offset, the slope, the lag's identification)
 * slower and smaller than the model's error, so the first assisted hops of a muscle unlike the
 * model peak above the threshold before any hop has taught the margin. When the standing
 * calibration has measured the force noise sigma_F, the margin starts at
 *
 *     m_0 = min(noise_margin sigma_F, max_noise_margin F_max)
 *
 * (a back-off from the constraint in proportion to the measurement's uncertainty, as robust
 * MPC tightens a constraint by its error bound), and the fall above releases what the hops show
 * is not needed.
 *
 * m >= 0: the NMPC's threshold is never above the user's. The margin changes only at a hop
 * onset (the excitation crossing onset_excitation upwards, re-armed below rest_excitation). The
 * first ignored_hops hops teach nothing: the first starts from standing, and its peak is not
 * what the later hops repeat (the figures leave it out of the goal for the same reason).
 */
#ifndef HOP_PEAK_FEEDBACK_H
#define HOP_PEAK_FEEDBACK_H

/* The longest moving average [samples]. */
#define HOP_PEAK_MAX_WINDOW 16

/* Set once by the host. */
typedef struct {
    double rise_gain;          /* [1], in (0, 1] */
    double fall_gain;          /* [1], in [0, 1] */
    double max_margin;         /* the largest margin, a fraction of F_max [1] */
    double dead_band;          /* D's fraction of F_max [1] */
    double noise_sigmas;       /* D's multiple of the averaged force noise [1] */
    double onset_excitation;   /* a hop starts when e rises above this [1], in (0, 1] */
    double rest_excitation;    /* and the onset re-arms when e falls below this [1],
                                * in [0, onset_excitation] */
    double assisted_impulse;   /* a hop with at least this commanded impulse was assisted [N s] */
    double sample_time;        /* T_s [s], in [1e-6, 1] */
    double noise_margin;       /* m_0's multiple of sigma_F [1], in [0, 100] */
    double max_noise_margin;   /* m_0's largest fraction of F_max [1], in [0, max_margin] */
    int window;                /* the moving average's length [samples], 1..HOP_PEAK_MAX_WINDOW */
    int ignored_hops;          /* the first hops that teach nothing, >= 0 */
} HopPeakFeedbackSettings;

/* What evolves: plain data (a snapshot is a byte copy). */
typedef struct {
    double recent[HOP_PEAK_MAX_WINDOW];  /* the last measured forces, a ring [N] */
    double peak;               /* the hop's largest moving average so far [N] (-inf: no hop) */
    double impulse;            /* the commands' impulse in the hop so far [N s] */
    double margin;             /* m [N] */
    double force_noise;        /* sigma_F [N] (0: exact measurements) */
    int count;                 /* forces in the ring, <= window */
    int next;                  /* the ring's next slot */
    int in_pulse;              /* the excitation is in a pulse (the onset is armed when 0) */
    int hops;                  /* hops that ended, counted up to ignored_hops */
} HopPeakFeedbackState;

long hop_peak_feedback_settings_size(void);
long hop_peak_feedback_state_size(void);

/* 0 if the settings are usable (the ranges above), else nonzero. */
int hop_peak_feedback_check_settings(const HopPeakFeedbackSettings *settings);

/* No hop seen, no margin, exact measurements. */
void hop_peak_feedback_reset(HopPeakFeedbackState *state);

/* 0 if a state (e.g. restored from a host's bytes) fits the settings and the threshold
 * force_threshold [N]. */
int hop_peak_feedback_check_state(const HopPeakFeedbackSettings *settings,
                                  const HopPeakFeedbackState *state, double force_threshold);

/* The standing calibration's force noise sigma_F [N] (>= 0, finite), with the threshold F_max
 * [N]: the dead band's noise from now on, and the margin raised to its start m_0 if it is below.
 * 0, or nonzero (nothing changed). */
int hop_peak_feedback_calibrate(const HopPeakFeedbackSettings *settings,
                                HopPeakFeedbackState *state, double force_threshold,
                                double force_noise);

/* One sample's measurement: tendon force [N] and excitation [1] (a non-finite one is skipped),
 * with the threshold F_max [N]. Returns 1 when a hop ended and the margin changed (the new one
 * is state->margin), else 0. */
int hop_peak_feedback_update(const HopPeakFeedbackSettings *settings, HopPeakFeedbackState *state,
                             double force_threshold, double tendon_force, double excitation);

/* The command sent this sample [N] (its impulse counts for the hop). */
void hop_peak_feedback_record(const HopPeakFeedbackSettings *settings, HopPeakFeedbackState *state,
                              double command);

#endif
