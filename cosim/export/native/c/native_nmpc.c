/* native_nmpc.c - one NMPC of the native controller FMU (native_nmpc.h). The arithmetic follows
 * controller.nmpc.NmpcController and controller/estimation/nmpc_ops.py line for line (compiled
 * with -ffp-contract=off, as the core), so both FMUs send the same commands. */
#include "native_nmpc.h"

#include <math.h>
#include <string.h>

/* ---- the solver's memory pool (CasADi's checkout/release are not thread-safe) ---- */
#if defined _MSC_VER
#include <intrin.h>
static volatile long pool_lock = 0;
static void lock_pool(void) { while (_InterlockedExchange(&pool_lock, 1)) {} }
static void unlock_pool(void) { _InterlockedExchange(&pool_lock, 0); }
#elif defined __GNUC__
static char pool_lock = 0;
static void lock_pool(void) { while (__atomic_test_and_set(&pool_lock, __ATOMIC_ACQUIRE)) {} }
static void unlock_pool(void) { __atomic_clear(&pool_lock, __ATOMIC_RELEASE); }
#else
static void lock_pool(void) {}
static void unlock_pool(void) {}
#endif

static NmpcCoreFunction core_function(const NativeFunction *f, NativeWork *work) {
    NmpcCoreFunction c;
    c.eval = f->eval;
    c.arg = work->arg;
    c.res = work->res;
    c.iw = work->iw;
    c.w = work->w;
    c.mem = 0;
    return c;
}

EstFunction native_est_function(const NativeFunction *f, NativeWork *work) {
    EstFunction e;
    e.eval = f != NULL ? (est_eval)f->eval : NULL;
    e.arg = work->arg;
    e.res = work->res;
    e.iw = work->iw;
    e.w = work->w;
    return e;
}

/* ---- the ops (controller/estimation/nmpc_ops.py, with NmpcController's arithmetic) ---- */
static double current_slope(const NativeNmpcState *st) {
    return isnan(st->slope) ? st->model_slope : st->slope;
}

static int op_solve(void *context, const double *measurement, int count, double applied_force,
                    int with_applied, double *command, int *status, double *peak) {
    NativeNmpc *n = (NativeNmpc *)context;
    (void)count;
    *command = native_nmpc_step(n, measurement, applied_force, with_applied, status,
                                &n->solve_time);
    *peak = n->st->core.peak;
    return 0;
}

static int op_send(void *context, double command, double measured_force, double *sent,
                   int *status, double *peak) {
    NativeNmpc *n = (NativeNmpc *)context;
    *sent = nmpc_core_send(&n->st->core_settings, &n->st->core, command, measured_force);
    *status = NMPC_CORE_OK;
    *peak = n->st->core.peak;
    return 0;
}

static void observe(NativeNmpc *n, double excitation) {
    if (!n->nlp->periodic) return;
    /* NmpcController.observe_excitation: clipped to [0, 1] if finite */
    if (isfinite(excitation)) excitation = excitation < 0.0 ? 0.0 : excitation > 1.0 ? 1.0 : excitation;
    excitation_forecast_record(&n->st->forecast_settings, &n->st->forecast, excitation);
}

static int op_observe_excitation(void *context, double excitation) {
    observe((NativeNmpc *)context, excitation);
    return 0;
}

/* A model constant changed: the warm start no longer holds (NmpcController.set_runtime). */
static void set_model_constant(NativeNmpc *n, int index, double value) {
    if (index < 0) return;
    if (n->st->p[index] != value) n->st->has_solution = 0;
    n->st->p[index] = value;
}

static int op_calibrate(void *context, double tendon_slack_length, double body_weight) {
    NativeNmpc *n = (NativeNmpc *)context;
    const NativeNlpParameters *ix = &n->nlp->p_index;
    set_model_constant(n, ix->body_weight, body_weight);
    set_model_constant(n, ix->tendon_slack_length, tendon_slack_length);
    return 0;
}

static int op_standing_model(void *context, const double **model, const EstFunction **residual) {
    NativeNmpc *n = (NativeNmpc *)context;
    if (n->standing_residual.eval == NULL) return 1;
    *model = &n->st->p[n->nlp->p_model];
    *residual = &n->standing_residual;
    return 0;
}

static int op_set_slope(void *context, double slope) {
    NativeNmpc *n = (NativeNmpc *)context;
    if (n->nlp->p_slope < 0) return 1;   /* no slope parameter in this NLP */
    if (!isnan(slope) && !(slope > 0.0 && slope <= 100.0)) return 1;   /* FORCE_VELOCITY_SLOPES */
    n->st->slope = slope;
    n->st->p[n->nlp->p_slope] = current_slope(n->st);
    return 0;
}

static int op_set_offset(void *context, double offset) {
    ((NativeNmpc *)context)->st->offset = offset;
    return 0;
}

static int op_set_threshold(void *context, double force_threshold) {
    NativeNmpc *n = (NativeNmpc *)context;
    /* the FMU's force_threshold range (controller.fmu.parameters) */
    if (!(isfinite(force_threshold) && force_threshold > 0.0)) return 1;
    native_nmpc_set_parameter(n, n->nlp->p_index.force_threshold, force_threshold);
    return 0;
}

static int weight_in_range(double w) { return w >= 0.0 && w <= 1e9; }   /* formulation._WEIGHT */

static int op_set_work_weight(void *context, double weight) {
    NativeNmpc *n = (NativeNmpc *)context;
    if (!weight_in_range(weight)) return 1;
    native_nmpc_set_parameter(n, n->nlp->p_index.positive_work_weight, weight);
    return 0;
}

static int op_set_cost_weights(void *context, const double *weights) {
    NativeNmpc *n = (NativeNmpc *)context;
    const NativeNlpParameters *ix = &n->nlp->p_index;
    for (int i = 0; i < ROBUST_N_COST_WEIGHTS; ++i)
        if (!weight_in_range(weights[i])) return 1;
    /* the condensed QP solver needs a strictly convex QP (condensing.convexity_problem) */
    if (n->nlp->condensed && !(weights[0] > 0.0 || weights[1] > 0.0)) return 1;
    native_nmpc_set_parameter(n, ix->weight_u, weights[0]);
    native_nmpc_set_parameter(n, ix->weight_du, weights[1]);
    native_nmpc_set_parameter(n, ix->weight_force, weights[2]);
    native_nmpc_set_parameter(n, ix->weight_impulse, weights[3]);
    return 0;
}

static int op_read(void *context, RobustNmpcReading *r) {
    NativeNmpc *n = (NativeNmpc *)context;
    const NativeNmpcState *st = n->st;
    const NativeNlpParameters *ix = &n->nlp->p_index;
    r->acting_force = st->core.acting_force;
    r->applied_at_sample_start = st->core.applied_at_sample_start;
    r->previous_force = st->core.previous_force;
    r->estimated_slope = st->slope;
    r->positive_work_weight = ix->positive_work_weight >= 0 ? st->p[ix->positive_work_weight] : 0.0;
    r->force_threshold = st->p[ix->force_threshold];
    r->actuator_force_max = st->core_settings.actuator_force_max;
    r->actuator_time_constant = st->actuator_time_constant;
    r->actuator_delay = st->actuator_delay;
    r->model_vector = &st->p[n->nlp->p_model];
    r->impulse_cost = n->nlp->impulse_cost;
    r->reserved = 0;
    return 0;
}

static int op_continue_from(void *context, const double *sent, int count, double applied_force) {
    NativeNmpc *n = (NativeNmpc *)context;
    return nmpc_core_continue_from(&n->st->core_settings, &n->st->core, sent, count,
                                   applied_force) != 0;
}

/* fmu_src.actuator.delay_steps: a whole number of samples (-1 otherwise, or too long). */
static int delay_steps(double delay, double sample_time) {
    double steps = nearbyint(delay / sample_time);
    if (!(delay >= 0.0) || fabs(steps * sample_time - delay) > 1e-6 * sample_time) return -1;
    if (steps > (double)NMPC_CORE_MAX_DELAY) return -1;
    return (int)steps;
}

/* The actuator's lag and delay: the core's decay and commands in flight (NmpcController.
 * set_runtime: fmu_src.actuator.lag_decay, input_delay_steps + the delay's samples). */
static int set_actuator(NativeNmpc *n, double time_constant, double delay) {
    NativeNmpcState *st = n->st;
    double sample = n->nlp->sample_time;
    int steps = delay_steps(delay, sample);
    if (steps < 0 || !(time_constant >= 0.0) || !isfinite(time_constant)) return 2;
    if (st->input_delay_steps + steps > NMPC_CORE_MAX_DELAY) return 2;
    if (time_constant != 0.0 && !n->nlp->lag) return 2;   /* Formulation.check_model */
    st->actuator_time_constant = time_constant;
    st->actuator_delay = delay;
    set_model_constant(n, n->nlp->p_index.actuator_time_constant, time_constant);
    st->core_settings.lag_decay = time_constant == 0.0 ? 0.0 : exp(-sample / time_constant);
    st->core_settings.delay = st->input_delay_steps + steps;
    return nmpc_core_settings_changed(&st->core_settings, &st->core) != 0 ? 1 : 0;
}

static int op_take_actuator(void *context, double time_constant, double delay,
                            void *base_context) {
    NativeNmpc *n = (NativeNmpc *)context, *base = (NativeNmpc *)base_context;
    /* base's inner model (its calibrated muscle and weight) with this actuator */
    for (int i = 0; i < n->n_base_model && i < base->n_base_model; ++i)
        set_model_constant(n, n->nlp->p_model + i, base->st->p[base->nlp->p_model + i]);
    if (set_actuator(n, time_constant, delay)) return 1;
    if (n->nlp->p_slope >= 0) n->st->p[n->nlp->p_slope] = current_slope(n->st);
    return 0;
}

/* ---- the NMPC ---- */
void native_nmpc_bind(NativeNmpc *n, const NativeNlp *nlp, NativeNmpcState *st, NativeWork *work,
                      const NativeFunction *residual) {
    NmpcCoreProblem *pr = &n->problem;
    memset(n, 0, sizeof *n);
    n->nlp = nlp;
    n->st = st;
    n->work = work;
    n->n_base_model = nlp->n_model - (nlp->lag ? 1 : 0)
                      - (nlp->force_velocity_slope_parameter ? 1 : 0);
    pr->n_w = nlp->n_w;
    pr->n_g = nlp->n_g;
    pr->n_state = nlp->n_state;
    pr->n_decided = nlp->n_decided;
    pr->n_intervals = nlp->n_intervals;
    pr->x0 = st->x0, pr->p = st->p, pr->lbx = st->lbx, pr->ubx = st->ubx;
    pr->lbg = st->lbg, pr->ubg = st->ubg;
    pr->lam_x0 = st->lam_x0, pr->lam_g0 = st->lam_g0;
    pr->x = st->x, pr->f = &st->f, pr->g = st->g, pr->lam_x = st->lam_x, pr->lam_g = st->lam_g;
    pr->shift_w = nlp->shift_w, pr->shift_g = nlp->shift_g;
    pr->state_index = nlp->state_index, pr->control_index = nlp->control_index;
    pr->slack_index = nlp->slack_index, pr->decided = nlp->decided;
    pr->state_scale = nlp->state_scale, pr->state_offset = nlp->state_offset;
    pr->actuator_force_scale = nlp->actuator_force_scale;
    pr->variable_force_scale = nlp->variable_force_scale;
    pr->min_tendon_force = nlp->min_tendon_force;
    pr->sample_time = nlp->sample_time;
    pr->p_model = nlp->p_model, pr->n_model = nlp->n_model;
    pr->p_forecast = nlp->p_forecast, pr->p_applied = nlp->p_applied;
    pr->p_offset = nlp->p_offset, pr->p_slope = nlp->p_slope;
    pr->solver = core_function(&nlp->solver, work);
    pr->rollout = core_function(&nlp->rollout, work);
    pr->step = core_function(&nlp->step, work);
    n->next_tendon_force = native_est_function(&nlp->next_tendon_force, work);
    n->standing_residual = native_est_function(residual, work);
    n->ops.context = n;
    n->ops.solve = op_solve;
    n->ops.send = op_send;
    n->ops.observe_excitation = op_observe_excitation;
    n->ops.calibrate = op_calibrate;
    n->ops.standing_model = op_standing_model;
    n->ops.set_slope = op_set_slope;
    n->ops.set_offset = op_set_offset;
    n->ops.set_work_weight = op_set_work_weight;
    n->ops.set_cost_weights = op_set_cost_weights;
    n->ops.set_threshold = op_set_threshold;
    n->ops.read = op_read;
    n->ops.continue_from = op_continue_from;
    n->ops.take_actuator = op_take_actuator;
}

void native_nmpc_set_parameter(NativeNmpc *n, int index, double value) {
    if (index >= 0) n->st->p[index] = value;
}

static void set_bounds(NativeNmpc *n, double actuator_force_max) {
    const NativeNlp *nlp = n->nlp;
    NativeNmpcState *st = n->st;
    memcpy(st->lbx, nlp->lbx, (size_t)nlp->n_w * sizeof st->lbx[0]);
    memcpy(st->ubx, nlp->ubx, (size_t)nlp->n_w * sizeof st->ubx[0]);
    memcpy(st->lbg, nlp->lbg, (size_t)nlp->n_g * sizeof st->lbg[0]);
    memcpy(st->ubg, nlp->ubg, (size_t)nlp->n_g * sizeof st->ubg[0]);
    /* Formulation.bounds: 0 <= u <= u_max, scaled */
    for (int k = 0; k < nlp->n_intervals; ++k)
        st->ubx[nlp->control_index[k]] = actuator_force_max / nlp->actuator_force_scale;
    /* and each command change within +-R T, scaled (R = 0: the rows stay unbounded) */
    if (st->actuator_force_rate_limit > 0.0)
        for (int i = 0; i < nlp->n_rate_rows; ++i) {
            double change = st->actuator_force_rate_limit * nlp->command_spacing[i]
                            / nlp->actuator_force_scale;
            st->lbg[nlp->rate_rows[i]] = -change;
            st->ubg[nlp->rate_rows[i]] = change;
        }
}

int native_nmpc_configure(NativeNmpc *n, const double *values, double actuator_force_max,
                          double actuator_force_rate_limit, double contact_force, double actuator_time_constant,
                          double actuator_delay, int input_delay_steps, double deadline,
                          double model_slope, const ExcitationForecastSettings *forecast,
                          double expected_period) {
    const NativeNlp *nlp = n->nlp;
    NativeNmpcState *st = n->st;
    memset(st, 0, sizeof *st);
    for (int i = 0; i < nlp->n_p; ++i)
        st->p[i] = nlp->p_vrs[i] >= 0 ? values[nlp->p_vrs[i]] : 0.0;
    st->slope = NAN;
    st->model_slope = model_slope;
    if (nlp->p_slope >= 0) st->p[nlp->p_slope] = model_slope;
    st->input_delay_steps = input_delay_steps;
    st->deadline = deadline > 0.0 ? deadline : INFINITY;
    /* Formulation.bounds: R > 0 needs the NLP's command-change rows (it would ignore it) */
    if (!(actuator_force_rate_limit >= 0.0) || !isfinite(actuator_force_rate_limit)
        || (actuator_force_rate_limit > 0.0 && nlp->n_rate_rows == 0))
        return 3;
    st->actuator_force_rate_limit = actuator_force_rate_limit;
    st->core_settings.actuator_force_max = actuator_force_max;
    /* NmpcController.set_runtime: the largest change from one command to the next [N] */
    st->core_settings.max_command_change = actuator_force_rate_limit > 0.0
        ? actuator_force_rate_limit * nlp->sample_time : INFINITY;
    st->core_settings.contact_force = contact_force;
    st->core_settings.horizon = nlp->horizon;
    st->core_settings.lag = nlp->lag;
    st->core_settings.delay = 0;
    if (nmpc_core_settings_check(&st->core_settings) != 0) return 1;
    nmpc_core_reset(&st->core_settings, &st->core);
    set_bounds(n, actuator_force_max);
    if (set_actuator(n, actuator_time_constant, actuator_delay)) return 2;
    nmpc_core_reset(&st->core_settings, &st->core);
    st->has_solution = 0;
    if (nlp->periodic && forecast != NULL) {
        /* controller.excitation.PeriodicExcitationForecast: the expected period in samples,
         * none outside [min, max] */
        double expected = nearbyint(expected_period / nlp->sample_time);
        st->forecast_settings = *forecast;
        st->forecast_settings.expected_period =
            expected >= (double)forecast->min_period && expected <= (double)forecast->max_period
                ? (est_int)expected : 0;
        excitation_forecast_reset(&st->forecast_settings, &st->forecast);
    }
    return 0;
}

int native_nmpc_set_limits(NativeNmpc *n, double actuator_force_max, double deadline) {
    NativeNmpcState *st = n->st;
    NmpcCoreSettings previous = st->core_settings;
    st->core_settings.actuator_force_max = actuator_force_max;
    if (nmpc_core_settings_changed(&st->core_settings, &st->core) != 0) {
        st->core_settings = previous;
        return -1;
    }
    set_bounds(n, actuator_force_max);
    st->deadline = deadline > 0.0 ? deadline : INFINITY;
    return 0;
}

double native_nmpc_step(NativeNmpc *n, const double *measurement, double applied_force,
                        int with_applied, int *status, double *solve_time) {
    const NativeNlp *nlp = n->nlp;
    NativeNmpcState *st = n->st;
    NmpcCoreSample sample;
    double force;
    int mem;
    st->core.steps++;
    if (with_applied && nlp->lag && isfinite(applied_force)) st->core.applied = applied_force;
    observe(n, measurement[4]);
    memset(&sample, 0, sizeof sample);
    sample.measurement = measurement;
    if (nlp->periodic) {   /* the delay's samples, then the shooting intervals */
        est_int lengths[NATIVE_MAX_FORECAST];
        int count = 0;
        for (int j = 0; j < st->core.n_pending; ++j) lengths[count++] = 1;
        for (int k = 0; k < nlp->n_intervals; ++k) lengths[count++] = nlp->interval_samples[k];
        excitation_forecast_interval_means(&st->forecast_settings, &st->forecast, 0, lengths,
                                           count, st->forecast_means);
        sample.forecast = st->forecast_means;
    }
    sample.force_rate_offset = st->offset;
    sample.force_velocity_slope = current_slope(st);
    sample.deadline = st->deadline;
    sample.has_solution = st->has_solution;
    lock_pool();
    mem = nlp->solver_checkout();
    unlock_pool();
    if (mem < 0) {   /* no memory object free: a failed solve (the shifted plan) */
        st->has_solution = 0;
        *status = NMPC_CORE_SOLVER_FAILURE;
        *solve_time = 0.0;
        return nmpc_core_solve_failed(&st->core_settings, &st->core, measurement[0]);
    }
    n->problem.solver.mem = mem;
    force = nmpc_core_step(&st->core_settings, &st->core, &n->problem, &sample);
    lock_pool();
    nlp->solver_release(mem);
    unlock_pool();
    st->has_solution = sample.has_solution;
    *status = sample.status;
    *solve_time = sample.solve_time;
    return force;
}

double native_nmpc_tendon_slack_length(const NativeNmpc *n) {
    return n->st->p[n->nlp->p_index.tendon_slack_length];
}

const char *native_nmpc_check_name(int code) {
    switch (code) {
    case 1: return "its horizon or actuator model";
    case 2: return "nmpc_core_settings_check";
    case 3: return "nmpc_core_state_check";
    case 4: return "excitation_forecast_state_check";
    case 5: return "has_solution";
    case 6: return "input_delay_steps";
    default: return "a check";
    }
}

int native_nmpc_state_check(const NativeNmpc *n) {
    const NativeNmpcState *st = n->st;
    if (st->core_settings.horizon != n->nlp->horizon || st->core_settings.lag != n->nlp->lag)
        return 1;
    if (nmpc_core_settings_check(&st->core_settings) != 0) return 2;
    if (nmpc_core_state_check(&st->core_settings, &st->core) != 0) return 3;
    if (n->nlp->periodic && excitation_forecast_state_check(&st->forecast_settings, &st->forecast))
        return 4;
    if (st->has_solution != 0 && st->has_solution != 1) return 5;
    if (st->input_delay_steps < 0 || st->input_delay_steps > NMPC_CORE_MAX_DELAY) return 6;
    if (!(st->actuator_force_rate_limit >= 0.0) || !isfinite(st->actuator_force_rate_limit)
        || (st->actuator_force_rate_limit > 0.0 && n->nlp->n_rate_rows == 0))
        return 7;
    return 0;
}
