/* The actuator probe: one short push while the person stands, right after the standing
 * calibration, so that the actuator is identified (actuator_identification.h) before the first
 * hop needs it (controller/estimation/actuator_identification.py binds it as ActuatorProbe).
 *
 * It starts on the first sample on which the standing calibration has succeeded (never without
 * one: standing is what makes a push harmless and its response clear) and sends, for `samples`
 * samples,
 *
 *     F_probe = min(max(force, min(noise_ratio sigma_r, max_force)), F_max)   (sigma_r > 0)
 *     F_probe = min(force, F_max)                                               (sigma_r = 0)
 *
 * with sigma_r [N] the identifier's reconstruction noise (the push must stand out of it) and
 * F_max [N] the actuator limit; then nothing, until reset.
 */
#ifndef ACTUATOR_PROBE_H
#define ACTUATOR_PROBE_H

/* Set once by the host. */
typedef struct {
    double force;        /* the probe's command [N] (0: no probe) */
    double noise_ratio;  /* the probe is at least this x sigma_r [1] */
    double max_force;    /* ... and at most this [N] */
    int samples;         /* its length [samples] (0: no probe) */
    int reserved;        /* (always 0) */
} ActuatorProbeSettings;

/* What evolves: plain data (a snapshot is a byte copy). */
typedef struct {
    int left;            /* samples still to send (-1: not started) */
    int reserved;        /* (always 0) */
} ActuatorProbeState;

long actuator_probe_settings_size(void);
long actuator_probe_state_size(void);

/* Not sent yet. */
void actuator_probe_reset(ActuatorProbeState *state);

/* 0 if a state (e.g. restored from a host's bytes) fits the settings: left in [-1, samples]. */
int actuator_probe_check_state(const ActuatorProbeSettings *settings,
                               const ActuatorProbeState *state);

/* This sample's probe: 1 and *force [N] if there is one now, else 0 (*force untouched).
 * calibrated: the standing calibration has succeeded; actuator_force_max: F_max [N];
 * noise: sigma_r [N] (0: exact measurements). */
int actuator_probe_command(const ActuatorProbeSettings *settings, ActuatorProbeState *state,
                           int calibrated, double actuator_force_max, double noise,
                           double *force);

#endif
