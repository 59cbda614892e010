/* The actuator probe (actuator_probe.h has the rule). */
#include "actuator_probe.h"

long actuator_probe_settings_size(void) { return (long)sizeof(ActuatorProbeSettings); }

long actuator_probe_state_size(void) { return (long)sizeof(ActuatorProbeState); }

void actuator_probe_reset(ActuatorProbeState *state) {
    state->left = -1;
    state->reserved = 0;
}

int actuator_probe_check_state(const ActuatorProbeSettings *settings,
                               const ActuatorProbeState *state) {
    return state->left >= -1 && state->left <= settings->samples && state->reserved == 0 ? 0 : 1;
}

int actuator_probe_command(const ActuatorProbeSettings *settings, ActuatorProbeState *state,
                           int calibrated, double actuator_force_max, double noise,
                           double *force) {
    double push = settings->force;
    if (state->left < 0) {   /* not started: the first calibrated sample starts it */
        if (!calibrated || !(settings->force > 0.0) || settings->samples == 0) return 0;
        state->left = settings->samples;
    }
    if (state->left == 0) return 0;
    state->left -= 1;
    if (noise > 0.0 && push > 0.0) {   /* out of the reconstruction's noise, within max_force */
        double wanted = settings->max_force < settings->noise_ratio * noise
                            ? settings->max_force : settings->noise_ratio * noise;
        if (wanted > push) push = wanted;
    }
    *force = actuator_force_max < push ? actuator_force_max : push;
    return 1;
}
