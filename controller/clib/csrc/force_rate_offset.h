/* Offset-free MPC: the estimate of an integrating disturbance d [N/s] on the inner model's
 * tendon-force rate dF_T/dt (controller/estimation/offset.py is its Python binding).
 *
 * The NMPC's inner model is not the person: its dF_T/dt is wrong by an amount that depends on
 * the state. Offset-free MPC lumps that error into a disturbance d on dF_T/dt,
 *
 *     F_T,k+1 = Phi_F(x_k, u_k, e_k) + d_k T_s,        d_k+1 = d_k + w_k,
 *
 * with Phi_F the inner model's one-interval prediction (the NLP's own step, a CasADi Function
 * generated to C and handed in as an EstFunction: "next_tendon_force"), and estimates d from
 * the measured one-step error y_k = F_T,k - Phi_F(x_k-1, u_k-1, e_k-1) = d T_s + v_k with a
 * scalar Kalman filter of the random walk (process noise q [(N/s)^2 per sample], measurement
 * noise r [N^2]). Its steady-state gain K (force_rate_offset_steady_state_gain) makes it a
 * first-order filter of the error rate y / T_s with the weight w = K T_s per sample, the time
 * constant -T_s / ln(1 - w). Two rules keep it from doing harm: the estimate is clipped to
 * [min_offset, max_offset], and it decays by `decay` per sample while the tendon is unloaded
 * (F_T < active_force: flight, where the force rates are those of a slack tendon).
 *
 * With a noisy force measurement (white, sigma_F [N]) the measured force is filtered too: with
 * the one-step prediction's own error variance q_F (prediction_noise), the steady-state scalar
 * Kalman filter of F_T has the prior variance P = (q_F + sqrt(q_F^2 + 4 q_F sigma_F^2)) / 2 and
 * the gain G = P / (P + sigma_F^2), and the NMPC starts from
 *
 *     F_hat_k = F_pred,k + G (F_T,k - F_pred,k)                         (filtered_force);
 *
 * the offset's measurement noise becomes r_y = r + P + sigma_F^2 (the innovation's variance),
 * so its gain falls with the noise, and the noise left in the estimate,
 * sigma_d = sqrt(w / (2 - w) r_y) / T_s (the estimate an exponential average of y / T_s), is
 * not handed to the NMPC: it gets the estimate shrunk towards 0 by noise_sigmas sigma_d
 * (force_rate_offset_nmpc_offset). Without noise G = 1 and sigma_d = 0.
 */
#ifndef FORCE_RATE_OFFSET_H
#define FORCE_RATE_OFFSET_H

#include "estimation.h"

/* The inner model's largest state: F_T, L_MT, V_MT, a, the commanded force, and the applied
 * force with the "lag" actuator model. */
#define FORCE_RATE_OFFSET_MAX_STATE 6
/* The measurement: F_T [N], L_MT [m], V_MT [m/s], a [1], e [1]. */
#define FORCE_RATE_OFFSET_N_MEASUREMENT 5

/* Tuning and the inner model's constants, set once by the host. */
typedef struct {
    double sample_time;          /* T_s [s] */
    double process_noise;        /* q: variance of d's random walk per sample [(N/s)^2] */
    double measurement_noise;    /* r: variance of the one-step force error [N^2] */
    double min_offset;           /* lower clip of d [N/s] */
    double max_offset;           /* upper clip of d [N/s] */
    double active_force;         /* below this measured F_T [N] d decays (flight) */
    double decay;                /* factor per sample of that decay [1] */
    double prediction_noise;     /* q_F: variance of the one-step force prediction [N^2] */
    double noise_sigmas;         /* the NMPC's offset is d shrunk by this many sigma_d [1] */
    /* the NLP's scaling of the inner model's state: z_i = (x_i - state_offset_i) / state_scale_i */
    double state_offset[FORCE_RATE_OFFSET_MAX_STATE];
    double state_scale[FORCE_RATE_OFFSET_MAX_STATE];
    double actuator_force_scale; /* [N] per unit of the scaled command u */
    double min_tendon_force;     /* the inner model's lower bound of F_T [N] */
    int n_state;                 /* 5, or 6 with the "lag" actuator model */
} ForceRateOffsetSettings;

/* Everything that evolves (plain data: a snapshot is a byte copy). */
typedef struct {
    double offset;               /* d, the estimate [N/s] */
    double prediction;           /* the pending prediction of the next F_T [N] (NaN: none) */
    double last_error;           /* the last one-step error F_T - F_pred used [N] */
    double filtered_force;       /* F_hat of the last update [N] */
    double force_sigma;          /* sigma_F the filters are set for [N] */
    double force_gain;           /* G [1] */
    double gain;                 /* K [1/s] */
    double offset_noise;         /* sigma_d [N/s] */
} ForceRateOffsetState;

/* sizeof of the two structs, and FORCE_RATE_OFFSET_MAX_STATE, for the host's check of its
 * copy of the layout [bytes, 1]. */
int force_rate_offset_settings_size(void);
int force_rate_offset_state_size(void);
int force_rate_offset_max_state(void);

/* The steady-state Kalman gain K [1/s] of d_k+1 = d_k + w (variance q), y = T_s d + v
 * (variance r): the update is d <- d + K (y - T_s d). */
double force_rate_offset_steady_state_gain(double process_noise, double measurement_noise,
                                           double sample_time);

/* The force measurement's white noise sigma_F [N] (0: exact): G, K and sigma_d from it.
 * Returns 0, or -1 (state unchanged) for a sigma_F that is not finite in [0, 1e5] N. */
int force_rate_offset_set_measurement_noise(const ForceRateOffsetSettings *settings,
                                            ForceRateOffsetState *state, double force_sigma);

/* Forget the estimate and the pending prediction (the noise it is set for stays). */
void force_rate_offset_reset(ForceRateOffsetState *state);

/* A new measured F_T [N]: correct d with the error of the pending prediction, filter F_T
 * (filtered_force) and drop the prediction; returns force_rate_offset_nmpc_offset [N/s].
 * A non-finite F_T leaves d as it is. */
double force_rate_offset_update(const ForceRateOffsetSettings *settings,
                                ForceRateOffsetState *state, double tendon_force);

/* The offset handed to the NMPC [N/s]: d shrunk towards 0 by noise_sigmas sigma_d. */
double force_rate_offset_nmpc_offset(const ForceRateOffsetSettings *settings,
                                     const ForceRateOffsetState *state);

/* Store the prediction of the next measured F_T: next_tendon_force(z, u, e, model) [N] over
 * one interval from `measurement` (F_T clamped to min_tendon_force, a and e to [0, 1]) with
 * `actuator_force` [N] acting, `applied_force` [N] the lag state (n_state 6 only), plus d T_s.
 * Non-finite inputs: no prediction (NaN). Returns 0, or the generated code's error. */
int force_rate_offset_predict(const ForceRateOffsetSettings *settings,
                              ForceRateOffsetState *state, const EstFunction *next_tendon_force,
                              const double *measurement, double actuator_force,
                              const double *model, double applied_force);

/* The time constant [s] of the equivalent first-order filter of the error rate (infinite for
 * K = 0, 0 for a weight K T_s >= 1). */
double force_rate_offset_time_constant(const ForceRateOffsetSettings *settings,
                                       const ForceRateOffsetState *state);

#endif
