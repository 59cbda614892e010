/* The robust NMPC's composition (robust_composition.h has the order and the rules). */
#include "robust_composition.h"

#include <math.h>
#include <string.h>

long robust_composition_settings_size(void) { return (long)sizeof(RobustCompositionSettings); }
long robust_composition_state_size(void) { return (long)sizeof(RobustCompositionState); }
long robust_adaptation_settings_size(void) { return (long)sizeof(RobustAdaptationSettings); }
long robust_adaptation_state_size(void) { return (long)sizeof(RobustAdaptationState); }
long robust_nmpc_ops_size(void) { return (long)sizeof(RobustNmpcOps); }
long robust_nmpc_reading_size(void) { return (long)sizeof(RobustNmpcReading); }
long robust_step_output_size(void) { return (long)sizeof(RobustStepOutput); }

double robust_work_weight(const RobustWorkWeight *rule, double slope) {
    double scaled = pow(slope / rule->library_slope, rule->exponent);
    return rule->base_weight * (scaled < 1.0 ? scaled : 1.0);
}

/* -- the adaptation ------------------------------------------------------------------------ */

void robust_adaptation_reset(const RobustAdaptationSettings *settings,
                             RobustAdaptationState *state) {
    actuator_identification_reset(settings->identifier_settings, settings->identifier);
    actuator_probe_reset(settings->probe);
    memset(state, 0, sizeof(*state));
    state->switched_at = settings->lag == settings->start ? 0 : -1;
}

int robust_adaptation_state_check(const RobustAdaptationSettings *settings,
                                  const RobustAdaptationState *state) {
    if (state->samples < 0) return -1;
    if (settings->lag == settings->start) return state->switched_at == 0 ? 0 : -1;
    if (state->switched_at < -1 || state->switched_at > state->samples) return -1;
    return 0;
}

const RobustNmpcOps *robust_adaptation_running(const RobustAdaptationSettings *settings,
                                               const RobustAdaptationState *state) {
    return state->switched_at >= 0 ? settings->lag : settings->start;
}

/* The delay [s] of candidate `index`: the told one plus its samples. */
static double candidate_delay(const RobustAdaptationSettings *s, int index) {
    return s->told_delay + s->identifier_settings->delay_steps[index] * s->sample_time;
}

/* Whether the lag NMPC's inner model can take candidate `index` (its actuator's ranges). */
static int representable(const RobustAdaptationSettings *s, int index) {
    double tau = s->identifier_settings->time_constant[index];
    double delay = candidate_delay(s, index);
    return isfinite(tau) && tau >= 0.0 && tau <= s->max_time_constant && isfinite(delay)
           && delay >= 0.0 && delay <= s->max_delay;
}

/* The lag NMPC takes candidate `index` in base's model, the commands in flight and the
 * candidate's applied force. */
static int set_actuator(const RobustAdaptationSettings *s, const RobustAdaptationState *st,
                        int index, const RobustNmpcOps *base) {
    const RobustNmpcOps *lag = s->lag;
    if (lag->take_actuator(lag->context, s->identifier_settings->time_constant[index],
                           candidate_delay(s, index), base->context))
        return ROBUST_OP_FAILED;
    double applied = actuator_identification_applied_force(s->identifier_settings,
                                                           s->identifier, index);
    return lag->continue_from(lag->context, st->sent, s->n_sent, applied) ? ROBUST_OP_FAILED
                                                                          : ROBUST_OK;
}

static int hand_over(const RobustAdaptationSettings *s, RobustAdaptationState *st, int index) {
    const RobustNmpcOps *start = s->start, *lag = s->lag;
    int error = set_actuator(s, st, index, start);   /* the calibrated muscle */
    if (error) return error;
    if (s->lag_has_slope) {
        RobustNmpcReading reading;
        if (start->read(start->context, &reading)
            || lag->set_slope(lag->context, reading.estimated_slope))
            return ROBUST_OP_FAILED;
    }
    if (s->lag_offset != NULL) force_rate_offset_reset(s->lag_offset);
    st->switched_at = st->samples;
    return ROBUST_OK;
}

int robust_adaptation_update(const RobustAdaptationSettings *s, RobustAdaptationState *st,
                             const double *measurement, int n) {
    st->samples += 1;
    int identified = actuator_identification_update(s->identifier_settings, s->identifier,
                                                    measurement[0], measurement[2]);
    int told = s->identifier_settings->told;
    const RobustNmpcOps *lag = s->lag;
    if (st->switched_at < 0) {
        /* the lag NMPC's forecast learns the hop pattern before it takes over */
        if (lag->observe_excitation(lag->context, n > 4 ? measurement[4] : NAN))
            return ROBUST_OP_FAILED;
        if (identified != told && representable(s, identified))
            return hand_over(s, st, identified);
        return ROBUST_OK;
    }
    RobustNmpcReading r;
    if (lag->read(lag->context, &r)) return ROBUST_OP_FAILED;
    double delay = nearbyint((r.actuator_delay - s->told_delay) / s->sample_time);
    double tau = s->identifier_settings->time_constant[identified];
    double larger = tau > r.actuator_time_constant ? tau : r.actuator_time_constant;
    int changed = (double)s->identifier_settings->delay_steps[identified] != delay
                  || fabs(tau - r.actuator_time_constant) > s->relative_lag_change * larger;
    /* a new inner model is a cold start of the solver: not in the middle of a push */
    if (changed && identified != told && representable(s, identified) && r.previous_force == 0.0)
        return set_actuator(s, st, identified, lag);
    return ROBUST_OK;
}

int robust_adaptation_probe_command(const RobustAdaptationSettings *s,
                                    RobustAdaptationState *st, int calibrated,
                                    double actuator_force_max, double *force) {
    (void)st;
    double noise = sqrt(actuator_identification_noise_variance(s->identifier));
    return actuator_probe_command(s->probe_settings, s->probe, calibrated, actuator_force_max,
                                  noise, force);
}

void robust_adaptation_record(const RobustAdaptationSettings *s, RobustAdaptationState *st,
                              double sent_force) {
    memmove(st->sent, st->sent + 1, (size_t)(s->n_sent - 1) * sizeof(double));
    st->sent[s->n_sent - 1] = sent_force;
    actuator_identification_record(s->identifier_settings, s->identifier,
                                   st->sent[s->n_sent - 1 - s->told_delay_steps]);
}

/* -- the composition ----------------------------------------------------------------------- */

/* Both NMPCs (the start one, the actuator-aware one) take the threshold [N]; nonzero if one
 * failed. */
static int set_thresholds(const RobustCompositionSettings *s, double force_threshold) {
    const RobustNmpcOps *start = s->start;
    int failed = start->set_threshold(start->context, force_threshold) != 0;
    const RobustAdaptationSettings *a = s->adaptation;
    if (a != NULL && a->lag != start)
        failed |= a->lag->set_threshold(a->lag->context, force_threshold) != 0;
    return failed;
}

int robust_composition_reset(const RobustCompositionSettings *s, RobustCompositionState *st) {
    const RobustNmpcOps *start = s->start;
    if (s->adaptation != NULL) robust_adaptation_reset(s->adaptation, s->adaptation_state);
    if (s->offset != NULL) force_rate_offset_reset(s->offset);
    if (s->calibration != NULL) standing_calibration_reset(s->calibration_settings, s->calibration);
    int failed = 0;
    if (s->slope != NULL) {
        force_velocity_slope_reset(s->slope, s->slope_settings);
        failed |= start->set_slope(start->context, NAN);   /* the model's until an estimate */
    }
    RobustNmpcReading r;
    if (s->has_work_weight || (s->has_cost_switch && st->bound)) {
        if (start->read(start->context, &r)) return ROBUST_OP_FAILED;
        if (s->has_work_weight && r.positive_work_weight != s->base_work_weight)
            failed |= start->set_work_weight(start->context, s->base_work_weight);
        if (s->has_cost_switch && st->bound && r.impulse_cost)
            failed |= start->set_cost_weights(start->context, s->unbound_cost);
    }
    if (s->peak_feedback != NULL) {   /* no margin: the user's threshold again */
        hop_peak_feedback_reset(s->peak_feedback);
        failed |= set_thresholds(s, s->force_threshold);
    }
    st->bound = 0;
    st->reserved = 0;
    return failed ? ROBUST_OP_FAILED : ROBUST_OK;
}

int robust_composition_state_check(const RobustCompositionSettings *s,
                                   const RobustCompositionState *st) {
    if (st->bound != 0 && st->bound != 1) return -1;
    if (st->bound && !s->has_cost_switch) return -1;
    if (s->peak_feedback != NULL
        && hop_peak_feedback_check_state(s->peak_feedback_settings, s->peak_feedback,
                                         s->force_threshold))
        return -1;
    return st->reserved == 0 ? 0 : -1;
}

/* The offset estimator of the running NMPC, with its inner model's function. */
static ForceRateOffsetState *running_offset(const RobustCompositionSettings *s,
                                            const ForceRateOffsetSettings **settings,
                                            const EstFunction **next_force) {
    if (s->adaptation != NULL && s->adaptation_state->switched_at >= 0) {
        *settings = s->adaptation->lag_offset_settings;
        *next_force = s->lag_offset_next_force;
        return s->adaptation->lag_offset;
    }
    *settings = s->offset_settings;
    *next_force = s->offset_next_force;
    return s->offset;
}

/* Step 2's hand-off on the sample that calibrates: the model, the noise and the weight. */
static int calibrated(const RobustCompositionSettings *s, const RobustNmpcOps *nmpc) {
    const StandingCalibrationOutputs *out = &s->calibration->outputs;
    if (nmpc->calibrate(nmpc->context, out->tendon_slack_length, out->calibrated_body_weight))
        return ROBUST_OP_FAILED;
    const RobustAdaptationSettings *a = s->adaptation;
    if (a != NULL)   /* the noise first: its variance takes the body weight in the state */
        actuator_identification_set_measurement_noise(a->identifier_settings, a->identifier,
                                                      out->noise[0], out->noise[2]);
    if (s->offset != NULL
        && force_rate_offset_set_measurement_noise(s->offset_settings, s->offset, out->noise[0]))
        return ROBUST_MECHANISM_FAILED;
    if (a != NULL && a->lag_offset != NULL && a->lag_offset != s->offset
        && force_rate_offset_set_measurement_noise(a->lag_offset_settings, a->lag_offset,
                                                   out->noise[0]))
        return ROBUST_MECHANISM_FAILED;
    if (a != NULL)   /* the weight standing showed (a carried load) */
        actuator_identification_set_body_weight(a->identifier, out->calibrated_body_weight);
    if (s->peak_feedback != NULL) {   /* the noise, and the margin's start from it */
        if (hop_peak_feedback_calibrate(s->peak_feedback_settings, s->peak_feedback,
                                        s->force_threshold, out->noise[0]))
            return ROBUST_MECHANISM_FAILED;
        if (s->peak_feedback->margin > 0.0
            && set_thresholds(s, s->force_threshold - s->peak_feedback->margin))
            return ROBUST_OP_FAILED;
    }
    return ROBUST_OK;
}

static int finite_measurement(const double *m) {
    for (int i = 0; i < 5; ++i)
        if (!isfinite(m[i])) return 0;
    return 1;
}

/* Steps 3-9 on the NMPC that runs now. */
static int assist(const RobustCompositionSettings *s, RobustCompositionState *st,
                  const RobustNmpcOps *nmpc, const double *measurement, int n,
                  double applied_force, int with_applied, RobustStepOutput *out) {
    if (s->peak_feedback != NULL                                   /* the peak feedback */
        && hop_peak_feedback_update(s->peak_feedback_settings, s->peak_feedback,
                                    s->force_threshold, measurement[0], measurement[4])
        && set_thresholds(s, s->force_threshold - s->peak_feedback->margin))
        return ROBUST_OP_FAILED;
    RobustNmpcReading r;   /* nothing changes the NMPC before the slope's step */
    if ((s->adaptation != NULL || s->slope != NULL) && nmpc->read(nmpc->context, &r))
        return ROBUST_OP_FAILED;
    double probe = 0.0;                                            /* 3. the probe */
    int with_probe = 0;
    if (s->adaptation != NULL) {
        int done = s->calibration != NULL && s->calibration->outputs.outcome == 1;
        with_probe = robust_adaptation_probe_command(s->adaptation, s->adaptation_state, done,
                                                     r.actuator_force_max, &probe);
    }
    if (s->slope != NULL) {                                        /* 4. the slope */
        if (force_velocity_slope_update(s->slope, s->slope_settings, s->slope_regressor,
                                        measurement, r.model_vector))
            return ROBUST_MECHANISM_FAILED;
        double slope = force_velocity_slope_slope(s->slope);
        if (slope != r.estimated_slope && nmpc->set_slope(nmpc->context, slope))
            return ROBUST_OP_FAILED;
        if (s->has_work_weight && nmpc == s->start) {              /* 5. w_P of the slope */
            double weight = robust_work_weight(&s->work_weight, slope);
            double current = r.positive_work_weight;
            double larger = weight > current ? weight : current;
            if (fabs(weight - current) > s->work_weight_step * larger
                && nmpc->set_work_weight(nmpc->context, weight))
                return ROBUST_OP_FAILED;
        }
    }
    const ForceRateOffsetSettings *offset_settings = NULL;
    const EstFunction *next_force = NULL;
    ForceRateOffsetState *offset = running_offset(s, &offset_settings, &next_force);
    double filtered[ROBUST_MAX_MEASUREMENT];
    const double *m = measurement;
    if (offset != NULL) {                                          /* 6. the offset */
        double d = force_rate_offset_update(offset_settings, offset, measurement[0]);
        if (nmpc->set_offset(nmpc->context, d)) return ROBUST_OP_FAILED;
        out->offset = d;
        out->offset_given = 1;
        if (offset->force_gain < 1.0) {   /* a noisy force: the NMPC starts from the filtered */
            memcpy(filtered, measurement, (size_t)n * sizeof(double));
            filtered[0] = offset->filtered_force;
            m = filtered;
        }
    }
    if (!with_probe) {                                             /* 7. the solve */
        if (nmpc->solve(nmpc->context, m, n, applied_force, with_applied, &out->command,
                        &out->status, &out->peak))
            return ROBUST_OP_FAILED;
        out->kind = ROBUST_SOLVED;
    } else {   /* the probe: its command, the NMPC's bookkeeping */
        if (nmpc->observe_excitation(nmpc->context, m[4])
            || nmpc->send(nmpc->context, probe, isfinite(m[0]) ? m[0] : 0.0, &out->command,
                          &out->status, &out->peak))
            return ROBUST_OP_FAILED;
        out->kind = ROBUST_PROBE;
    }
    int read = 0;
    if (offset != NULL) {                                          /* 8. the next force */
        if (nmpc->read(nmpc->context, &r)) return ROBUST_OP_FAILED;
        read = 1;
        if (force_rate_offset_predict(offset_settings, offset, next_force, m, r.acting_force,
                                      r.model_vector, r.applied_at_sample_start))
            return ROBUST_MECHANISM_FAILED;
    }
    if (s->has_cost_switch && !st->bound) {                        /* 9. the cost switch */
        if (!read && nmpc->read(nmpc->context, &r)) return ROBUST_OP_FAILED;
        if (out->peak >= r.force_threshold - s->binding_margin) {
            st->bound = 1;
            if (r.impulse_cost && nmpc->set_cost_weights(nmpc->context, s->bound_cost))
                return ROBUST_OP_FAILED;
        }
    }
    return ROBUST_OK;
}

int robust_composition_step(const RobustCompositionSettings *s, RobustCompositionState *st,
                            const double *measurement, int n, double applied_force,
                            int with_applied, RobustStepOutput *out) {
    memset(out, 0, sizeof(*out));
    out->kind = ROBUST_FAILED;
    int error = ROBUST_OK;
    const RobustNmpcOps *nmpc = s->start;
    if (n < 5 || n > ROBUST_MAX_MEASUREMENT) {
        error = ROBUST_BAD_INPUT;
        goto done;
    }
    if (s->adaptation != NULL) {                                   /* 1. identification */
        error = robust_adaptation_update(s->adaptation, s->adaptation_state, measurement, n);
        if (error) goto done;
        nmpc = robust_adaptation_running(s->adaptation, s->adaptation_state);
    }
    out->nmpc = nmpc != s->start;
    if (s->calibration != NULL && !s->calibration->outputs.done) { /* 2. standing */
        const double *model = NULL;
        const EstFunction *residual = NULL;
        if (nmpc->standing_model(nmpc->context, &model, &residual)) {
            error = ROBUST_OP_FAILED;
            goto done;
        }
        int status = standing_calibration_update(s->calibration_settings, s->calibration,
                                                 measurement, model, residual);
        if (status == 1) {
            error = calibrated(s, nmpc);
        } else if (status < 0) {
            error = ROBUST_MECHANISM_FAILED;
        } else if (!s->calibration->outputs.done) {
            if (finite_measurement(measurement)) {   /* 0 N while it waits, no solve */
                out->kind = ROBUST_STANDING;
                out->peak = measurement[0];
            } else if (nmpc->solve(nmpc->context, measurement, n, applied_force, with_applied,
                                   &out->command, &out->status, &out->peak)) {
                error = ROBUST_OP_FAILED;   /* (the NMPC's own handling of a bad sample) */
            } else {
                out->kind = ROBUST_SOLVED;
            }
            goto done;
        }
        if (error) goto done;
    }
    error = assist(s, st, nmpc, measurement, n, applied_force, with_applied, out);   /* 3.-9. */
done:
    if (error || !isfinite(out->command)) {   /* the safe command */
        out->kind = ROBUST_FAILED;
        out->command = 0.0;
        out->peak = 0.0;
        out->status = 1;
        if (!error) error = ROBUST_MECHANISM_FAILED;
    }
    out->error = error;
    if (s->peak_feedback != NULL)
        hop_peak_feedback_record(s->peak_feedback_settings, s->peak_feedback, out->command);
    if (s->adaptation != NULL && n >= 5)                           /* 10. the command sent */
        robust_adaptation_record(s->adaptation, s->adaptation_state, out->command);
    return error;
}
