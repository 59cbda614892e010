/* The robust NMPC's composition: the order in which a sample runs the mechanisms and the rules
 * that join them (controller/configurations/robust.py is its Python binding; its module
 * docstring lists the order, steps 1-10).
 *
 * The mechanisms are called directly (their settings and states, set once in the composition's
 * settings); the NMPCs (the one it starts with, the actuator-aware one it may hand over to)
 * through an ops table, RobustNmpcOps: function pointers and a context per NMPC. The PythonFMU
 * controller fills the table with ctypes callbacks into its NmpcController objects; the native
 * FMU with the C functions of its own NMPC. An op returns 0, or nonzero when it failed: the
 * composition then stops the sample and commands 0 N (ROBUST_FAILED), never NaN.
 *
 * The rules:
 *   - standing: until the calibration is done the command is 0 N without a solve (a
 *     non-finite measurement goes to the NMPC, which reports it); on the sample that calibrates,
 *     the NMPC takes the calibrated l_Ts and body weight, the identifier the noise and the body
 *     weight, every offset estimator the force noise;
 *   - the probe: its command in place of the solve while it runs (after a calibration);
 *   - the slope-scaled w_P: w_P(s) = w_base min(1, (s / s_library)^n), given to the NMPC when it
 *     differs from the one in use by more than work_weight_step of either (a new run-time
 *     parameter set per sample would cost a validation each); only the NMPC it starts with;
 *   - the cost switch: on the first sample whose plan's peak is within binding_margin of the
 *     threshold, the bound cost weights, for good (NMPCs with the impulse cost only);
 *   - the hand-over: when the identifier concludes (not the told actuator, representable), the
 *     actuator-aware NMPC takes the start NMPC's model with the identified actuator, the
 *     commands in flight and the identified actuator's applied force, the estimated slope and
 *     a fresh offset estimate; afterwards a conclusion that changes its actuator (another delay,
 *     or the lag by more than relative_lag_change) is taken while no command is out;
 *   - the peak feedback (hop_peak_feedback.h): each sample's measured force and excitation to it
 *     (after the calibration), each command sent; when a hop ends and its margin changes, both
 *     NMPCs take the threshold force_threshold - margin; the standing calibration's force
 *     noise to it.
 */
#ifndef ROBUST_COMPOSITION_H
#define ROBUST_COMPOSITION_H

#include "actuator_identification.h"
#include "actuator_probe.h"
#include "estimation.h"
#include "force_rate_offset.h"
#include "force_velocity_slope.h"
#include "hop_peak_feedback.h"
#include "standing_calibration.h"

/* The commands kept for the hand-over (told delay + the longest candidate delay + 1). */
#define ROBUST_MAX_SENT 128
/* The longest measurement [F_T, L_MT, V_MT, a, e, ...]. */
#define ROBUST_MAX_MEASUREMENT 8
/* The run-time cost weights the cost switch sets: weight_u, weight_du, weight_force,
 * weight_impulse. */
#define ROBUST_N_COST_WEIGHTS 4

/* What an NMPC reports of itself (RobustNmpcOps.read). */
typedef struct {
    double acting_force;            /* the force acting over the last sample [N] */
    double applied_at_sample_start; /* the lag model's applied force at its start [N] */
    double previous_force;          /* the last command sent [N] */
    double estimated_slope;         /* the slope an estimator set [1] (NaN: the model's) */
    double positive_work_weight;    /* w_P in use [1] */
    double force_threshold;         /* [N] */
    double actuator_force_max;      /* [N] */
    double actuator_time_constant;  /* its inner model's actuator lag [s] */
    double actuator_delay;          /* and delay [s] */
    const double *model_vector;     /* its model constants as the NLP takes them */
    int impulse_cost;               /* its structure has the impulse cost */
    int reserved;
} RobustNmpcReading;

/* One NMPC for the composition. */
typedef struct {
    void *context;
    /* solve one sample: measurement[0..n) (with_applied: the force sensor's applied_force [N])
     * -> *command [N], *status (StepStatus), *peak (the plan's predicted peak [N]) */
    int (*solve)(void *context, const double *measurement, int n, double applied_force,
                 int with_applied, double *command, int *status, double *peak);
    /* send `command` [N] without solving (the probe; measured_force [N] the peak reported) */
    int (*send)(void *context, double command, double measured_force, double *sent,
                int *status, double *peak);
    /* record a measured excitation [1] in its forecast without solving */
    int (*observe_excitation)(void *context, double excitation);
    /* the model with the calibrated tendon slack length [m] and body weight [N] */
    int (*calibrate)(void *context, double tendon_slack_length, double body_weight);
    /* the standing calibration's view of its model: the constants vector and the residual */
    int (*standing_model)(void *context, const double **model, const EstFunction **residual);
    /* the force-velocity slope [1] the next solves use (NaN: the model's) */
    int (*set_slope)(void *context, double slope);
    /* the dF_T/dt offset [N/s] the next solves use */
    int (*set_offset)(void *context, double offset);
    /* w_P [1] */
    int (*set_work_weight)(void *context, double weight);
    /* the cost weights (weight_u, weight_du, weight_force, weight_impulse) */
    int (*set_cost_weights)(void *context, const double *weights);
    int (*read)(void *context, RobustNmpcReading *reading);
    /* the hand-over: sent[0..n) the commands sent, oldest first [N], and the applied force [N] */
    int (*continue_from)(void *context, const double *sent, int n, double applied_force);
    /* base_context's model (the calibrated muscle) with this actuator: lag [s], delay [s] */
    int (*take_actuator)(void *context, double time_constant, double delay, void *base_context);
    /* the force threshold [N] the next solves keep the plan under */
    int (*set_threshold)(void *context, double force_threshold);
} RobustNmpcOps;

/* w_P(s) = base_weight min(1, (s / library_slope)^exponent) [1]. */
typedef struct {
    double base_weight;
    double library_slope;
    double exponent;
} RobustWorkWeight;

double robust_work_weight(const RobustWorkWeight *rule, double slope);

/* The actuator adaptation: the identifier, the probe and the hand-over (set once). */
typedef struct {
    const ActuatorIdentificationSettings *identifier_settings;
    ActuatorIdentificationState *identifier;
    const ActuatorProbeSettings *probe_settings;
    ActuatorProbeState *probe;
    const RobustNmpcOps *start;     /* the NMPC it starts with */
    const RobustNmpcOps *lag;       /* the actuator-aware one (start itself if that models a lag) */
    const ForceRateOffsetSettings *lag_offset_settings;  /* NULL: no offset estimator */
    ForceRateOffsetState *lag_offset;
    double told_delay;              /* the lag NMPC's told transport delay [s] */
    double sample_time;             /* the lag NMPC's T_s [s] */
    double max_time_constant;       /* the largest representable lag [s] */
    double max_delay;               /* the largest representable delay [s] */
    double relative_lag_change;     /* [1] */
    int told_delay_steps;           /* input delay + told delay [samples] */
    int n_sent;                     /* commands kept, <= ROBUST_MAX_SENT */
    int lag_has_slope;              /* the lag NMPC takes the estimated slope */
    int reserved;
} RobustAdaptationSettings;

typedef struct {
    double sent[ROBUST_MAX_SENT];   /* the commands sent, oldest first (n_sent of them) [N] */
    long long samples;              /* samples seen */
    long long switched_at;          /* the sample of the hand-over (-1: none; 0: from the start) */
} RobustAdaptationState;

/* The composition (set once; NULL: that mechanism is not there). */
typedef struct {
    const RobustNmpcOps *start;
    const RobustAdaptationSettings *adaptation;
    RobustAdaptationState *adaptation_state;
    const StandingCalibrationSettings *calibration_settings;
    StandingCalibrationState *calibration;
    const ForceVelocitySlopeSettings *slope_settings;
    ForceVelocitySlopeState *slope;
    const EstFunction *slope_regressor;
    const ForceRateOffsetSettings *offset_settings;
    ForceRateOffsetState *offset;
    const EstFunction *offset_next_force;
    const EstFunction *lag_offset_next_force;
    RobustWorkWeight work_weight;
    double base_work_weight;        /* the w_P the start NMPC was built with [1] */
    double work_weight_step;        /* [1] */
    double binding_margin;          /* [N] */
    double bound_cost[ROBUST_N_COST_WEIGHTS];
    double unbound_cost[ROBUST_N_COST_WEIGHTS];
    int has_work_weight;
    int has_cost_switch;
    const HopPeakFeedbackSettings *peak_feedback_settings;   /* NULL: no peak feedback */
    HopPeakFeedbackState *peak_feedback;
    double force_threshold;         /* the user's threshold [N] (the NMPCs get it - the margin) */
} RobustCompositionSettings;

typedef struct {
    int bound;                      /* a plan has bound the threshold */
    int reserved;
} RobustCompositionState;

/* What made the sample's command. */
enum { ROBUST_STANDING = 0, ROBUST_SOLVED = 1, ROBUST_PROBE = 2, ROBUST_FAILED = 3 };
/* Why a sample failed (RobustStepOutput.error). */
enum { ROBUST_OK = 0, ROBUST_OP_FAILED = 1, ROBUST_MECHANISM_FAILED = 2, ROBUST_BAD_INPUT = 3 };

typedef struct {
    double command;                 /* [N], finite */
    double peak;                    /* [N] */
    double offset;                  /* the offset given to the NMPC this sample [N/s] */
    int status;                     /* the NMPC's StepStatus (SOLVER_FAILURE = 1 when failed) */
    int kind;                       /* ROBUST_STANDING ... ROBUST_FAILED */
    int error;                      /* ROBUST_OK ... */
    int offset_given;               /* offset holds this sample's offset */
    int nmpc;                       /* 0: the start NMPC ran, 1: the lag one */
    int reserved;
} RobustStepOutput;

long robust_composition_settings_size(void);
long robust_composition_state_size(void);
long robust_adaptation_settings_size(void);
long robust_adaptation_state_size(void);
long robust_nmpc_ops_size(void);
long robust_nmpc_reading_size(void);
long robust_step_output_size(void);

/* The adaptation: not switched (or from the start when lag == start), nothing sent. */
void robust_adaptation_reset(const RobustAdaptationSettings *settings,
                             RobustAdaptationState *state);
/* 0 if a restored state fits the settings (samples >= 0, switched_at in [-1, samples]). */
int robust_adaptation_state_check(const RobustAdaptationSettings *settings,
                                  const RobustAdaptationState *state);
/* The NMPC that runs now (the lag one once switched). */
const RobustNmpcOps *robust_adaptation_running(const RobustAdaptationSettings *settings,
                                               const RobustAdaptationState *state);
/* Step 1: the new measurement to the identifier, the hand-over or the actuator update.
 * 0, or ROBUST_OP_FAILED. */
int robust_adaptation_update(const RobustAdaptationSettings *settings,
                             RobustAdaptationState *state, const double *measurement, int n);
/* The probe's command for this sample (1 and *force [N], else 0), within the running NMPC's
 * actuator limit actuator_force_max [N]; calibrated: the standing calibration has succeeded. */
int robust_adaptation_probe_command(const RobustAdaptationSettings *settings,
                                    RobustAdaptationState *state, int calibrated,
                                    double actuator_force_max, double *force);
/* Step 10: the command sent [N]; the identifier gets the one that acts after the told delays. */
void robust_adaptation_record(const RobustAdaptationSettings *settings,
                              RobustAdaptationState *state, double sent_force);

/* Back to the start: every mechanism's state reset, unbound; the start NMPC with the model's
 * slope, the base w_P and (if bound) the unbound cost weights (its own reset, and the lag
 * NMPC's return to its run-time values, are the host's). 0, or ROBUST_OP_FAILED. */
int robust_composition_reset(const RobustCompositionSettings *settings,
                             RobustCompositionState *state);
int robust_composition_state_check(const RobustCompositionSettings *settings,
                                   const RobustCompositionState *state);
/* One sample, steps 1-10: measurement[0..n) [F_T N, L_MT m, V_MT m/s, a 1, e 1] (n >= 5),
 * with_applied: applied_force [N] the force sensor's. Fills *out; returns out->error. */
int robust_composition_step(const RobustCompositionSettings *settings,
                            RobustCompositionState *state, const double *measurement, int n,
                            double applied_force, int with_applied, RobustStepOutput *out);

#endif
