/* nmpc_core.c - the NMPC's per-sample logic (nmpc_core.h says what and why). */
#define _POSIX_C_SOURCE 200809L
#include "nmpc_core.h"

#include <math.h>
#include <string.h>
#include <time.h>

/* Sizes of the step's stack arrays (nmpc_core_problem_check refuses larger problems). */
#define MAX_STATE NMPC_CORE_MAX_STATE
#define MAX_INTERVALS NMPC_CORE_MAX_INTERVALS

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

/* ------------------------------------------------------------------------ the whole sample */

#if defined _WIN32
#include <windows.h>
double nmpc_core_now(void) {
    LARGE_INTEGER count, frequency;
    QueryPerformanceCounter(&count);
    QueryPerformanceFrequency(&frequency);
    return (double)count.QuadPart / (double)frequency.QuadPart;
}
#else
double nmpc_core_now(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}
#endif

int nmpc_core_problem_check(const NmpcCoreProblem *pr) {
    if (pr->n_state < 5 || pr->n_state > MAX_STATE) return 1;
    if (pr->n_decided < 1 || pr->n_decided > pr->n_state) return 2;
    if (pr->n_intervals < 1 || pr->n_intervals > MAX_INTERVALS) return 3;
    if (!pr->solver.eval || !pr->rollout.eval || !pr->step.eval) return 4;
    return 0;
}

/* A finite measurement clipped to the inner model's domain: F_T >= min_tendon_force (the inverse
 * tendon curve's guard), activation and excitation in [0, 1]. */
static void sanitize(double *m, double min_tendon_force) {
    m[0] = py_max(m[0], min_tendon_force);
    m[3] = py_min(py_max(m[3], 0.0), 1.0);
    m[4] = py_min(py_max(m[4], 0.0), 1.0);
}

static int call(const NmpcCoreFunction *fn, int n_in, const double *const *in, int n_out,
                double *const *out) {
    for (int i = 0; i < n_in; ++i) fn->arg[i] = in[i];
    for (int i = 0; i < n_out; ++i) fn->res[i] = out[i];
    return fn->eval(fn->arg, fn->res, fn->iw, fn->w, fn->mem);
}

void nmpc_core_initial_state(const NmpcCoreProblem *pr, double *z0) {
    for (int i = 0; i < 5; ++i) z0[i] = pr->p[i];
    if (pr->n_state > 5) z0[5] = pr->p[pr->p_applied];
    for (int i = 0; i < pr->n_state; ++i)
        z0[i] = (z0[i] - pr->state_offset[i]) / pr->state_scale[i];
}

void nmpc_core_cold_start(const NmpcCoreProblem *pr) {
    int n = pr->n_intervals, ns = pr->n_state, nd = pr->n_decided, finite = 1;
    double z0[MAX_STATE], u[MAX_INTERVALS], zs[MAX_STATE * MAX_INTERVALS];
    double u_held = pr->p[4] / pr->actuator_force_scale;
    double threshold = pr->p[6] / pr->variable_force_scale;
    const double *excitation = pr->p_forecast >= 0 ? &pr->p[pr->p_forecast] : &pr->p[5];
    nmpc_core_initial_state(pr, z0);
    for (int k = 0; k < n; ++k) u[k] = u_held;
    {
        const double *in[4] = {z0, u, excitation, &pr->p[pr->p_model]};
        double *out[1] = {zs};
        if (call(&pr->rollout, 4, in, 1, out) != 0) finite = 0;
    }
    for (int i = 0; i < ns * n && finite; ++i) finite = isfinite(zs[i]);
    if (!finite)   /* the model does not hold there: every node at z0 */
        for (int k = 0; k < n; ++k) memcpy(&zs[k * ns], z0, (size_t)ns * sizeof z0[0]);
    memset(pr->x0, 0, (size_t)pr->n_w * sizeof pr->x0[0]);
    for (int i = 0; i < nd; ++i) pr->x0[pr->state_index[i]] = z0[pr->decided[i]];
    for (int k = 0; k < n; ++k) {
        for (int i = 0; i < nd; ++i)
            pr->x0[pr->state_index[(k + 1) * nd + i]] = zs[k * ns + pr->decided[i]];
        pr->x0[pr->control_index[k]] = u[k];
        pr->x0[pr->slack_index[k]] = py_max(zs[k * ns] - threshold, 0.0);
    }
    memset(pr->lam_x0, 0, (size_t)pr->n_w * sizeof pr->lam_x0[0]);
    memset(pr->lam_g0, 0, (size_t)pr->n_g * sizeof pr->lam_g0[0]);
}

void nmpc_core_warm_start(const NmpcCoreProblem *pr) {
    for (int i = 0; i < pr->n_w; ++i) {
        pr->x0[i] = pr->x[pr->shift_w[i]];
        pr->lam_x0[i] = pr->lam_x[pr->shift_w[i]];
    }
    for (int i = 0; i < pr->n_g; ++i) pr->lam_g0[i] = pr->lam_g[pr->shift_g[i]];
}

/* The prediction over the delay: advance m's [F_T, L_MT, V_MT, a] over the commands in flight
 * with the inner model's one-interval step (z kept scaled between the steps), the excitation
 * held or forecast per sample; returns the applied force then [N]. */
static double predict_over_delay(const NmpcCoreSettings *s, const NmpcCoreState *st,
                                 const NmpcCoreProblem *pr, const NmpcCoreSample *sample,
                                 double *m) {
    int d = st->n_pending, ns = pr->n_state;
    double z[MAX_STATE], z_next[MAX_STATE];
    for (int i = 0; i < 4; ++i) z[i] = m[i];
    z[4] = st->pending[0];
    if (s->lag) z[5] = st->applied;
    for (int i = 0; i < ns; ++i) z[i] = (z[i] - pr->state_offset[i]) / pr->state_scale[i];
    for (int j = 0; j < d; ++j) {
        double u = st->pending[j] / pr->actuator_force_scale;
        const double *e = sample->forecast ? &sample->forecast[j] : &m[4];
        const double *in[4] = {z, &u, e, &pr->p[pr->p_model]};
        double *out[1] = {z_next};
        if (call(&pr->step, 4, in, 1, out) != 0)
            for (int i = 0; i < ns; ++i) z_next[i] = NAN;   /* the solve then fails */
        memcpy(z, z_next, (size_t)ns * sizeof z[0]);
    }
    for (int i = 0; i < ns; ++i) z[i] = z[i] * pr->state_scale[i] + pr->state_offset[i];
    for (int i = 0; i < 4; ++i) m[i] = z[i];
    if (pr->p_offset >= 0)   /* the offset acts over the delay too (additive in F_T) */
        m[0] += sample->force_rate_offset * (double)d * pr->sample_time;
    sanitize(m, pr->min_tendon_force);
    return s->lag ? z[5] : st->pending[d - 1];
}

static int solve(const NmpcCoreProblem *pr) {
    const double *in[8] = {pr->x0, pr->p, pr->lbx, pr->ubx, pr->lbg, pr->ubg, pr->lam_x0,
                           pr->lam_g0};
    double *out[6] = {pr->x, pr->f, pr->g, pr->lam_x, pr->lam_g, NULL};   /* no lam_p */
    if (call(&pr->solver, 8, in, 6, out) != 0) return 0;
    for (int i = 0; i < pr->n_w; ++i)
        if (!isfinite(pr->x[i])) return 0;
    return 1;
}

double nmpc_core_step(const NmpcCoreSettings *s, NmpcCoreState *st, const NmpcCoreProblem *pr,
                      NmpcCoreSample *sample) {
    double m[5], applied, start, u0, peak, force, z0[MAX_STATE];
    double plan[NMPC_CORE_MAX_HORIZON], forces[NMPC_CORE_MAX_HORIZON];
    int finite = 1, n = s->horizon, nd = pr->n_decided, d = st->n_pending, late;
    for (int i = 0; i < 5; ++i) {
        m[i] = sample->measurement[i];
        finite = finite && isfinite(m[i]);
    }
    sample->solve_time = 0.0;
    if (!finite) {
        sample->has_solution = 0;   /* the warm start no longer matches the state */
        sample->status = NMPC_CORE_INVALID_INPUT;
        return nmpc_core_invalid_input(s, st);
    }
    sanitize(m, pr->min_tendon_force);
    start = nmpc_core_now();
    applied = st->applied;
    if (pr->p_slope >= 0) pr->p[pr->p_slope] = sample->force_velocity_slope;
    if (d > 0) applied = predict_over_delay(s, st, pr, sample, m);
    if (s->contact_force > 0.0)   /* m[0]: the tendon force when u_0 acts */
        pr->ubx[pr->control_index[0]] = nmpc_core_contact_gate(s, st, m[0])
                                        / pr->actuator_force_scale;
    /* Formulation.parameter_vector's entries that change from sample to sample */
    if (pr->p_forecast >= 0)
        for (int k = 0; k < pr->n_intervals; ++k)
            pr->p[pr->p_forecast + k] = sample->forecast ? sample->forecast[d + k] : m[4];
    if (pr->p_applied >= 0) pr->p[pr->p_applied] = applied;
    if (pr->p_offset >= 0) pr->p[pr->p_offset] = sample->force_rate_offset;
    for (int i = 0; i < 4; ++i) pr->p[i] = m[i];
    pr->p[4] = st->previous_force;
    pr->p[5] = m[4];
    if (sample->has_solution) nmpc_core_warm_start(pr);
    else nmpc_core_cold_start(pr);
    nmpc_core_initial_state(pr, z0);
    for (int i = 0; i < nd; ++i) pr->x0[pr->state_index[i]] = z0[pr->decided[i]];
    sample->has_solution = solve(pr);
    u0 = pr->x[pr->control_index[0]] * pr->actuator_force_scale;
    sample->solve_time = nmpc_core_now() - start;
    if (!sample->has_solution) {
        sample->status = NMPC_CORE_SOLVER_FAILURE;
        return nmpc_core_solve_failed(s, st, m[0]);
    }
    /* the plan and its predicted tendon force (all nodes 1.. for the peak: coarse ones too) */
    peak = 0.0;
    for (int k = 0; k < pr->n_intervals; ++k) {
        double force_k = pr->x[pr->state_index[(k + 1) * nd]] * pr->state_scale[pr->decided[0]]
                         + pr->state_offset[pr->decided[0]];
        if (k < n) {
            plan[k] = pr->x[pr->control_index[k]] * pr->actuator_force_scale;
            forces[k] = force_k;
        }
        peak = k == 0 ? force_k : py_max(peak, force_k);
    }
    late = sample->solve_time > sample->deadline;
    sample->status = late ? NMPC_CORE_DEADLINE_MISS : NMPC_CORE_OK;
    force = nmpc_core_solved(s, st, plan, forces, u0, peak, late, m[0]);
    return force;
}
