/*
 * native_nlp_harness.c - runs one generated NLP descriptor (cosim/export/native/c/native_nlp.h)
 * on the NMPC core, as a native host would: an NmpcCoreProblem built from the NativeNlp alone,
 * over buffers of the NATIVE_MAX_* sizes of the generated native_nlps.h and one set of work
 * arrays (NATIVE_SZ_*) shared by all its functions. tests/test_native_nlps.py loads it with
 * ctypes, together with the generated C of two NLPs, and compares it with NmpcController.
 *
 * p is packed from the descriptor: entry i from values[p_vrs[i]] (the FMU variables by value
 * reference), the NativeNlpParameters entries from named[] (in that struct's order), the rest
 * by nmpc_core_step.
 */
#include <math.h>
#include <string.h>

#include "native_nlps.h"

/* the sizes of the generated header, for the test to compare with the Formulations' */
enum { N_SIZES = 10 };
static const int sizes[N_SIZES] = {NATIVE_MAX_W, NATIVE_MAX_G, NATIVE_MAX_P, NATIVE_MAX_STATE,
                                   NATIVE_MAX_INTERVALS, NATIVE_MAX_HORIZON, NATIVE_SZ_ARG,
                                   NATIVE_SZ_RES, NATIVE_SZ_IW, NATIVE_SZ_W};

static double x0[NATIVE_MAX_W], p[NATIVE_MAX_P], lbx[NATIVE_MAX_W], ubx[NATIVE_MAX_W];
static double lbg[NATIVE_MAX_G], ubg[NATIVE_MAX_G], lam_x0[NATIVE_MAX_W], lam_g0[NATIVE_MAX_G];
static double x[NATIVE_MAX_W], f[1], g[NATIVE_MAX_G], lam_x[NATIVE_MAX_W], lam_g[NATIVE_MAX_G];
static const double *arg[NATIVE_SZ_ARG];
static double *res[NATIVE_SZ_RES];
static long long iw[NATIVE_SZ_IW];
static double w[NATIVE_SZ_W];

static const NativeNlp *nlp = NULL;
static NmpcCoreSettings settings;
static NmpcCoreState state;
static NmpcCoreProblem problem;
static int has_solution = 0;
static int mem = -1;

int harness_sizes(int *out, int n) {
    if (n != N_SIZES) return -1;
    memcpy(out, sizes, sizeof sizes);
    return 0;
}

static NmpcCoreFunction shared(nmpc_core_eval eval, int solver_mem) {
    NmpcCoreFunction fn;
    fn.eval = eval;
    fn.arg = arg;
    fn.res = res;
    fn.iw = iw;
    fn.w = w;
    fn.mem = solver_mem;
    return fn;
}

static int fits(const NativeFunction *fn) {
    return fn->sz_arg <= NATIVE_SZ_ARG && fn->sz_res <= NATIVE_SZ_RES && fn->sz_iw <= NATIVE_SZ_IW
           && fn->sz_w <= NATIVE_SZ_W;
}

/* Make `descriptor` the harness's NLP: bounds with u_max [N], p packed (see the top), the core's
 * settings (no rate limit) and a reset state, a solver memory checked out. 0 on success. */
int harness_setup(const NativeNlp *descriptor, const double *values, int n_values,
                  const double *named, double actuator_force_max, double lag_decay,
                  double contact_force, int delay) {
    const NativeNlpParameters *pi = &descriptor->p_index;
    const int index[] = {pi->force_threshold, pi->weight_u, pi->weight_du, pi->weight_force,
                         pi->weight_impulse, pi->positive_work_weight, pi->body_weight,
                         pi->tendon_slack_length, pi->actuator_time_constant};
    const int n_named = (int)(sizeof index / sizeof index[0]);
    if (descriptor->n_w > NATIVE_MAX_W || descriptor->n_g > NATIVE_MAX_G
        || descriptor->n_p > NATIVE_MAX_P || descriptor->n_state > NATIVE_MAX_STATE
        || descriptor->n_intervals > NATIVE_MAX_INTERVALS || descriptor->horizon > NATIVE_MAX_HORIZON)
        return 1;
    if (!fits(&descriptor->solver) || !fits(&descriptor->rollout) || !fits(&descriptor->step)
        || !fits(&descriptor->next_tendon_force))
        return 2;
    if (nlp && mem >= 0) nlp->solver_release(mem);
    nlp = descriptor;
    mem = nlp->solver_checkout();
    if (mem < 0) return 3;

    memcpy(lbx, nlp->lbx, (size_t)nlp->n_w * sizeof lbx[0]);
    memcpy(ubx, nlp->ubx, (size_t)nlp->n_w * sizeof ubx[0]);
    for (int k = 0; k < nlp->n_intervals; ++k)   /* Formulation.bounds(u_max) */
        ubx[nlp->control_index[k]] = actuator_force_max / nlp->actuator_force_scale;
    memcpy(lbg, nlp->lbg, (size_t)nlp->n_g * sizeof lbg[0]);
    memcpy(ubg, nlp->ubg, (size_t)nlp->n_g * sizeof ubg[0]);
    memset(p, 0, sizeof p);
    for (int i = 0; i < nlp->n_p; ++i) {
        if (nlp->p_vrs[i] >= n_values) return 4;
        if (nlp->p_vrs[i] >= 0) p[i] = values[nlp->p_vrs[i]];
    }
    for (int j = 0; j < n_named; ++j)
        if (index[j] >= 0) p[index[j]] = named[j];

    memset(&problem, 0, sizeof problem);
    problem.n_w = nlp->n_w;
    problem.n_g = nlp->n_g;
    problem.n_state = nlp->n_state;
    problem.n_decided = nlp->n_decided;
    problem.n_intervals = nlp->n_intervals;
    problem.x0 = x0;
    problem.p = p;
    problem.lbx = lbx;
    problem.ubx = ubx;
    problem.lbg = lbg;
    problem.ubg = ubg;
    problem.lam_x0 = lam_x0;
    problem.lam_g0 = lam_g0;
    problem.x = x;
    problem.f = f;
    problem.g = g;
    problem.lam_x = lam_x;
    problem.lam_g = lam_g;
    problem.shift_w = nlp->shift_w;
    problem.shift_g = nlp->shift_g;
    problem.state_index = nlp->state_index;
    problem.control_index = nlp->control_index;
    problem.slack_index = nlp->slack_index;
    problem.decided = nlp->decided;
    problem.state_scale = nlp->state_scale;
    problem.state_offset = nlp->state_offset;
    problem.actuator_force_scale = nlp->actuator_force_scale;
    problem.variable_force_scale = nlp->variable_force_scale;
    problem.min_tendon_force = nlp->min_tendon_force;
    problem.sample_time = nlp->sample_time;
    problem.p_model = nlp->p_model;
    problem.n_model = nlp->n_model;
    problem.p_forecast = nlp->p_forecast;
    problem.p_applied = nlp->p_applied;
    problem.p_offset = nlp->p_offset;
    problem.p_slope = nlp->p_slope;
    problem.solver = shared(nlp->solver.eval, mem);
    problem.rollout = shared(nlp->rollout.eval, 0);
    problem.step = shared(nlp->step.eval, 0);
    if (nmpc_core_problem_check(&problem) != 0) return 5;

    memset(&settings, 0, sizeof settings);
    settings.actuator_force_max = actuator_force_max;
    settings.max_command_change = INFINITY;
    settings.lag_decay = lag_decay;
    settings.contact_force = contact_force;
    settings.horizon = nlp->horizon;
    settings.delay = delay;
    settings.lag = nlp->lag;
    if (nmpc_core_settings_check(&settings) != 0) return 6;
    nmpc_core_reset(&settings, &state);
    has_solution = 0;
    return 0;
}

/* NmpcController.step: measurement [F_T N, L_MT m, V_MT m/s, a 1, e 1], the excitation forecast
 * (NULL: none), the offset [N/s], the slope [1], the applied force [N] (not finite: none);
 * returns the command [N], out = {status, predicted peak [N]}. */
double harness_step(const double *measurement, const double *forecast, double force_rate_offset,
                    double force_velocity_slope, double applied_force, double *out) {
    NmpcCoreSample sample;
    double force;
    state.steps += 1;   /* (NmpcController.step counts the step, nmpc_core_step does not) */
    if (nlp->lag && isfinite(applied_force)) state.applied = applied_force;
    memset(&sample, 0, sizeof sample);
    sample.measurement = measurement;
    sample.forecast = forecast;
    sample.force_rate_offset = force_rate_offset;
    sample.force_velocity_slope = force_velocity_slope;
    sample.deadline = INFINITY;
    sample.has_solution = has_solution;
    force = nmpc_core_step(&settings, &state, &problem, &sample);
    has_solution = sample.has_solution;
    out[0] = sample.status;
    out[1] = state.peak;
    return force;
}

/* NmpcController.plan: the plan in use and its predicted tendon forces from the current step
 * [N] (horizon entries at most); returns how many. */
int harness_plan(double *plan, double *plan_force) {
    int age = state.plan_age < settings.horizon ? state.plan_age : settings.horizon;
    int n = settings.horizon - age;
    memcpy(plan, &state.plan[age], (size_t)n * sizeof plan[0]);
    memcpy(plan_force, &state.plan_force[age], (size_t)n * sizeof plan_force[0]);
    return n;
}

/* A NativeFunction (an NLP's or an extra one) on in[0..n_in) -> out[0..n_out), with the shared
 * work arrays; its return value (0: success). */
int harness_call(const NativeFunction *fn, int n_in, const double *const *in, int n_out,
                 double *const *out) {
    if (!fits(fn) || n_in > fn->sz_arg || n_out > fn->sz_res) return -1;
    for (int i = 0; i < n_in; ++i) arg[i] = in[i];
    for (int i = 0; i < n_out; ++i) res[i] = out[i];
    return fn->eval(arg, res, iw, w, 0);
}

/* sizeof(NativeNlp) and sizeof(NativeFunction), for the test's ctypes mirror. */
int harness_descriptor_size(void) { return (int)sizeof(NativeNlp); }
int harness_function_size(void) { return (int)sizeof(NativeFunction); }
