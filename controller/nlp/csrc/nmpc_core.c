/* nmpc_core.c - the NMPC's per-sample command rules (nmpc_core.h says what and why). */
#include "nmpc_core.h"

#include <math.h>
#include <string.h>

/* Python's max(a, b) and min(a, b): the first argument unless the second is strictly beyond it
 * (so signed zeros and ties come out as in controller.nmpc's Python). */
static double py_max(double a, double b) { return b > a ? b : a; }
static double py_min(double a, double b) { return b < a ? b : a; }

int nmpc_core_settings_size(void) { return (int)sizeof(NmpcCoreSettings); }
int nmpc_core_state_size(void) { return (int)sizeof(NmpcCoreState); }

int nmpc_core_settings_check(const NmpcCoreSettings *s) {
    if (!(isfinite(s->actuator_force_max) && s->actuator_force_max >= 0.0)) return 1;
    if (!(s->max_command_change >= 0.0)) return 2;   /* INFINITY allowed, NaN not */
    if (!(s->lag_decay >= 0.0 && s->lag_decay <= 1.0)) return 3;
    if (!(isfinite(s->contact_force) && s->contact_force >= 0.0)) return 4;
    if (s->horizon < 1 || s->horizon > NMPC_CORE_MAX_HORIZON) return 5;
    if (s->delay < 0 || s->delay > NMPC_CORE_MAX_DELAY) return 6;
    if (s->lag != 0 && s->lag != 1) return 7;
    return 0;
}

int nmpc_core_state_check(const NmpcCoreSettings *s, const NmpcCoreState *st) {
    int problem = nmpc_core_settings_check(s);
    if (problem) return problem;
    if (st->plan_age < 0 || st->plan_age > s->horizon) return 10;
    if (st->n_pending != s->delay) return 11;
    if (st->steps < 0 || st->solves < 0 || st->failures < 0 || st->deadline_misses < 0
        || st->invalid_inputs < 0 || st->fallbacks < 0) return 12;
    for (int k = 0; k < s->horizon; ++k)
        if (!isfinite(st->plan[k]) || !isfinite(st->plan_force[k])) return 13;
    for (int k = 0; k < st->n_pending; ++k)
        if (!isfinite(st->pending[k])) return 14;
    if (!isfinite(st->previous_force) || !isfinite(st->applied) || !isfinite(st->acting_force)
        || !isfinite(st->applied_at_sample_start) || !isfinite(st->peak)) return 15;
    if (!(isfinite(st->contact_limit) || st->contact_limit == INFINITY)) return 16;
    return 0;
}

void nmpc_core_reset(const NmpcCoreSettings *s, NmpcCoreState *st) {
    int n_pending = st->n_pending;
    memset(st, 0, sizeof *st);
    st->n_pending = n_pending;   /* the queue keeps its length, its commands are 0 N */
    st->plan_age = s->horizon;
    st->contact_limit = INFINITY;
}

int nmpc_core_settings_changed(const NmpcCoreSettings *s, NmpcCoreState *st) {
    if (nmpc_core_settings_check(s) != 0) return -1;
    if (s->contact_force == 0.0) st->contact_limit = INFINITY;
    if (st->n_pending != s->delay) {   /* another delay: the queue restarts empty */
        memset(st->pending, 0, sizeof st->pending);
        st->n_pending = s->delay;
    }
    if (st->plan_age > s->horizon) st->plan_age = s->horizon;
    return 0;
}

int nmpc_core_continue_from(const NmpcCoreSettings *s, NmpcCoreState *st, const double *sent,
                            int count, double applied_force) {
    int n = st->n_pending;
    (void)s;
    if (count < (n > 1 ? n : 1)) return -1;
    for (int k = 0; k < n; ++k) st->pending[k] = sent[count - n + k];
    st->previous_force = sent[count - 1];
    st->applied = applied_force;
    return 0;
}

double nmpc_core_command_ceiling(const NmpcCoreSettings *s, const NmpcCoreState *st) {
    return py_max(st->contact_limit, st->previous_force - s->max_command_change);
}

double nmpc_core_contact_gate(const NmpcCoreSettings *s, NmpcCoreState *st, double tendon_force) {
    if (!(s->contact_force > 0.0)) return s->actuator_force_max;
    st->contact_limit = s->actuator_force_max * py_min(1.0, tendon_force / s->contact_force);
    return py_min(nmpc_core_command_ceiling(s, st), s->actuator_force_max);
}

double nmpc_core_finish(const NmpcCoreSettings *s, NmpcCoreState *st, double force, double peak) {
    double change = s->max_command_change, acting;
    if (!isfinite(force)) force = 0.0;
    if (change < INFINITY) {   /* a hard limit of the device: every path keeps it, exactly */
        double before = st->previous_force;
        force = py_min(py_max(force, before - change), before + change);
    }
    /* [0, u_max] wins over the rate limit (only a lowered u_max can make them disagree) */
    force = py_min(py_min(py_max(force, 0.0), s->actuator_force_max),
                   nmpc_core_command_ceiling(s, st));
    st->previous_force = force;
    acting = force;
    if (st->n_pending > 0) {   /* the oldest command in flight acts now; this one waits */
        acting = st->pending[0];
        memmove(st->pending, st->pending + 1, (size_t)(st->n_pending - 1) * sizeof st->pending[0]);
        st->pending[st->n_pending - 1] = force;
    }
    st->acting_force = acting;
    st->applied_at_sample_start = st->applied;
    if (s->lag)   /* the inner model's lag over this sample: the next estimate */
        st->applied = acting + (st->applied - acting) * s->lag_decay;
    st->peak = isfinite(peak) ? peak : 0.0;
    return force;
}

double nmpc_core_fallback(const NmpcCoreSettings *s, NmpcCoreState *st, double measured_force) {
    double force, peak;
    st->fallbacks++;
    if (st->plan_age < s->horizon) st->plan_age++;   /* saturates at N: no plan left */
    if (st->plan_age < s->horizon) {
        force = st->plan[st->plan_age];
        peak = st->plan_force[st->plan_age];
        for (int k = st->plan_age + 1; k < s->horizon; ++k) peak = py_max(peak, st->plan_force[k]);
    } else {
        force = 0.0;
        peak = isfinite(measured_force) ? measured_force : 0.0;
    }
    return nmpc_core_finish(s, st, force, peak);
}

double nmpc_core_send(const NmpcCoreSettings *s, NmpcCoreState *st, double force, double peak) {
    st->steps++;
    return nmpc_core_finish(s, st, force, peak);
}

double nmpc_core_invalid_input(const NmpcCoreSettings *s, NmpcCoreState *st) {
    st->invalid_inputs++;
    return nmpc_core_fallback(s, st, NAN);
}

double nmpc_core_solve_failed(const NmpcCoreSettings *s, NmpcCoreState *st, double measured_force) {
    st->solves++;
    st->failures++;
    return nmpc_core_fallback(s, st, measured_force);
}

double nmpc_core_solved(const NmpcCoreSettings *s, NmpcCoreState *st, const double *plan,
                        const double *forces, double u0, double peak, int late,
                        double measured_force) {
    double force = 0.0;
    st->solves++;
    if (late) {   /* apply the old plan, but keep the new one for later fallbacks */
        st->deadline_misses++;
        force = nmpc_core_fallback(s, st, measured_force);
    }
    memcpy(st->plan, plan, (size_t)s->horizon * sizeof st->plan[0]);
    memcpy(st->plan_force, forces, (size_t)s->horizon * sizeof st->plan_force[0]);
    st->plan_age = 0;
    return late ? force : nmpc_core_finish(s, st, u0, peak);
}
