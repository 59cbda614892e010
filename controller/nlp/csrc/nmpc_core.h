/* nmpc_core.h - the NMPC's per-sample logic, one source for both controller FMUs.
 *
 * controller.nmpc.NmpcController runs these functions through ctypes (controller/nlp/nmpc_core.py
 * compiles nmpc_core.c into the solver cache) and the native controller FMU compiles the same
 * file (cosim/export/native/nmpc_fmu.py copies it into sources/). nmpc_core_step is the whole
 * sample: the measurement check and sanitising, the prediction over the commands in flight, the
 * contact gate, the measured part of p, the warm or cold start, the solve (the nlpsol ABI
 * through a function pointer), the plan and the deadline; then the rules that turn the outcome
 * into the command sent: the fallback to the previous plan, the rate-limit clamp, [0, u_max],
 * the contact gate's ceiling, the commands in flight of a delay, the "lag" actuator model's
 * applied force and the counters. The rules of controller/clib/csrc/estimation.h hold: a
 * settings struct filled by the host, a state struct of plain data with no pointers (a snapshot
 * is a byte copy), a state check for restored bytes, no allocation; the NLP's arrays stay the
 * host's (NmpcCoreProblem, passed per call), the model equations CasADi Functions generated to C.
 *
 * The arithmetic is Python's (min/max keep the first of equal values, no fused multiply-adds:
 * compile with -ffp-contract=off), so both FMUs send the same command bit for bit.
 */
#ifndef NMPC_CORE_H
#define NMPC_CORE_H

/* Largest horizon N the state holds (FormulationSettings.horizon_steps' upper bound). */
#define NMPC_CORE_MAX_HORIZON 200
/* Largest number of commands in flight (input_delay_steps + the actuator delay's samples). */
#define NMPC_CORE_MAX_DELAY 128
/* Largest inner-model state z and number of shooting intervals nmpc_core_step handles. */
#define NMPC_CORE_MAX_STATE 8
#define NMPC_CORE_MAX_INTERVALS 256

/* StepStatus of controller.nmpc (the FMUs' solver_status). */
enum { NMPC_CORE_OK = 0, NMPC_CORE_SOLVER_FAILURE = 1, NMPC_CORE_DEADLINE_MISS = 2,
       NMPC_CORE_INVALID_INPUT = 3 };

/* Set by the host whenever the run-time values change (then nmpc_core_settings_changed). */
typedef struct {
    double actuator_force_max;  /* u_max [N] */
    double max_command_change;  /* largest change from one command to the next [N] (INFINITY: none) */
    double lag_decay;           /* exp(-T / tau) of the "lag" model over one sample [1] */
    double contact_force;       /* tendon force of full contact [N] (0: no contact gate) */
    int horizon;                /* N, the plan's length, in [1, NMPC_CORE_MAX_HORIZON] */
    int delay;                  /* commands in flight, in [0, NMPC_CORE_MAX_DELAY] */
    int lag;                    /* 1: the "lag" actuator model (the applied force is a state) */
    int padding;                /* keeps the struct free of implicit padding */
} NmpcCoreSettings;

/* What evolves from sample to sample. Plain data: fmi2GetFMUstate copies its bytes. */
typedef struct {
    double plan[NMPC_CORE_MAX_HORIZON];        /* accepted plan u_0..u_{N-1} [N] */
    double plan_force[NMPC_CORE_MAX_HORIZON];  /* its predicted tendon force at nodes 1..N [N] */
    double pending[NMPC_CORE_MAX_DELAY];       /* commands sent, not yet acting, oldest first [N] */
    double previous_force;           /* the last command sent [N] */
    double applied;                  /* the "lag" model's applied force at the next sample start [N] */
    double acting_force;             /* the command acting over the last sample [N] */
    double applied_at_sample_start;  /* the applied force at the last sample's start [N] */
    double contact_limit;            /* the contact gate's limit on the command [N] (INFINITY: none) */
    double peak;                     /* the predicted peak tendon force reported last [N], finite */
    long long steps, solves, failures, deadline_misses, invalid_inputs, fallbacks;
    int plan_age;                    /* samples since the plan was computed, in [0, N] (N: none) */
    int n_pending;                   /* entries of pending in use (the settings' delay) */
} NmpcCoreState;

/* sizeof of the two structs (the Python binding checks its mirror of them). */
int nmpc_core_settings_size(void);
int nmpc_core_state_size(void);

/* 0 if the settings are within their limits (finite u_max >= 0, change >= 0, decay in [0, 1],
 * horizon and delay within the struct's), else the number of the first failed check (1..). */
int nmpc_core_settings_check(const NmpcCoreSettings *s);

/* 0 if a (restored) state may be run with these settings: every count and index within its
 * limits (plan_age in [0, horizon], n_pending = the settings' delay, counters >= 0), every force
 * finite (the contact limit finite or INFINITY); else the number of the first failed check. */
int nmpc_core_state_check(const NmpcCoreSettings *s, const NmpcCoreState *st);

/* Forget the plan, the previous force, the commands in flight (the queue keeps the settings'
 * length), the applied force, the contact limit and the counters. */
void nmpc_core_reset(const NmpcCoreSettings *s, NmpcCoreState *st);

/* After the host changed the settings: no contact gate -> no contact limit; another delay ->
 * the queue restarts with that many zeros. -1 (nothing changed) if the settings are refused. */
int nmpc_core_settings_changed(const NmpcCoreSettings *s, NmpcCoreState *st);

/* Take over from another controller: sent[0..count) the commands sent so far, oldest first [N];
 * the newest `delay` of them are in flight, the newest the previous command, applied_force the
 * lag model's state [N]. -1 (nothing changed) with fewer than max(delay, 1) commands. */
int nmpc_core_continue_from(const NmpcCoreSettings *s, NmpcCoreState *st, const double *sent,
                            int count, double applied_force);

/* The contact gate's limit on the next command [N], never below what the rate limit lets the
 * command fall to (the device cannot drop faster: the gate waits for it). */
double nmpc_core_command_ceiling(const NmpcCoreSettings *s, const NmpcCoreState *st);

/* The contact gate at a sample whose (predicted) tendon force is tendon_force [N]: the contact
 * limit u_max min(1, F_T / contact_force) is stored; returns the bound of u_0 [N],
 * min(ceiling, u_max). Only with contact_force > 0 (else u_max, nothing stored). */
double nmpc_core_contact_gate(const NmpcCoreSettings *s, NmpcCoreState *st, double tendon_force);

/* The command from `force` [N]: non-finite -> 0, then the rate-limit clamp around the previous
 * command, then [0, u_max], then the contact ceiling; it becomes the previous command, enters
 * the queue of a delay (the oldest queued one then acts), and the lag model decays toward the
 * acting command. peak [N] is stored as the reported peak (0 if not finite). */
double nmpc_core_finish(const NmpcCoreSettings *s, NmpcCoreState *st, double force, double peak);

/* A sample without a usable solution: the previous plan shifted by one step (0 N once it is
 * used up; the reported peak is then measured_force, or 0 if that is not finite). */
double nmpc_core_fallback(const NmpcCoreSettings *s, NmpcCoreState *st, double measured_force);

/* A sample whose command was decided elsewhere (the actuator probe): counted, then finished. */
double nmpc_core_send(const NmpcCoreSettings *s, NmpcCoreState *st, double force, double peak);

/* A non-finite measurement: counted, then the fallback. */
double nmpc_core_invalid_input(const NmpcCoreSettings *s, NmpcCoreState *st);

/* A failed solve: counted (a solve and a failure), then the fallback. */
double nmpc_core_solve_failed(const NmpcCoreSettings *s, NmpcCoreState *st, double measured_force);

/* A successful solve with plan[0..N) [N] and its predicted forces forces[0..N) [N]: counted; if
 * late (a deadline miss) the previous plan's fallback is sent, else u0 [N] is finished with peak
 * [N]. The new plan is kept in both cases (the freshest for later fallbacks). */
double nmpc_core_solved(const NmpcCoreSettings *s, NmpcCoreState *st, const double *plan,
                        const double *forces, double u0, double peak, int late,
                        double measured_force);

/* ---- the whole sample: measurement check, prediction over the delay, contact gate, parameter
 * packing, warm or cold start, the solve, the plan read-out and the deadline ---- */

/* The signature of a CasADi-generated function (and of the nlpsol's ABI: x0 p lbx ubx lbg ubg
 * lam_x0 lam_g0 -> x f g lam_x lam_g lam_p). */
typedef int (*nmpc_core_eval)(const double **arg, double **res, long long *iw, double *w, int mem);

/* A generated function with its pointer tables (at least sz_arg / sz_res long: the core writes
 * the pointers it passes) and its work arrays, all the host's. */
typedef struct {
    nmpc_core_eval eval;
    const double **arg;
    double **res;
    long long *iw;
    double *w;
    int mem;
} NmpcCoreFunction;

/* The NLP's arrays and layout (controller.nlp.formulation.Formulation), the host's, passed per
 * call (no pointer is kept in the state). */
typedef struct {
    int n_w, n_g;          /* primal and constraint sizes */
    int n_state;           /* components of the inner model's scaled state z */
    int n_decided;         /* of them decision variables at each node (F_T first) */
    int n_intervals;       /* shooting intervals (the N fine ones, then the coarse ones) */
    double *x0, *p, *lbx, *ubx;                  /* the solver's inputs (ubx: the contact gate) */
    const double *lbg, *ubg;
    double *lam_x0, *lam_g0;
    double *x, *f, *g, *lam_x, *lam_g;                        /* and outputs */
    const int *shift_w, *shift_g;   /* warm start: x0[i] = x[shift_w[i]] (Formulation.shift_indices) */
    const int *state_index;         /* (n_intervals + 1) x n_decided, node-major (layout.state) */
    const int *control_index;       /* n_intervals (layout.control) */
    const int *slack_index;         /* n_intervals (layout.slack) */
    const int *decided;             /* n_decided components of z */
    const double *state_scale, *state_offset;   /* physical z = scaled z * scale + offset */
    double actuator_force_scale, variable_force_scale, min_tendon_force, sample_time;
    /* p: measured F_T, L_MT, V_MT, a at 0..3, the previous command at 4, the excitation at 5,
     * the threshold at 6, the model constants from p_model (n_model); the others -1 if absent */
    int p_model, n_model, p_forecast, p_applied, p_offset, p_slope;
    NmpcCoreFunction solver;   /* the nlpsol */
    NmpcCoreFunction rollout;  /* (z0, u (n_intervals), e (n_intervals or 1), model) -> z_1..z_N */
    NmpcCoreFunction step;     /* (z, u, e, model) -> z after one fine interval */
} NmpcCoreProblem;

/* One sample's inputs and outputs. */
typedef struct {
    const double *measurement; /* [F_T N, L_MT m, V_MT m/s, a 1, e 1] (read, not changed) */
    const double *forecast;    /* excitation means of the delay's samples then of each interval
                                * (delay + n_intervals), or NULL: the measured one held */
    double force_rate_offset;  /* d [N/s] (where p_offset >= 0) */
    double force_velocity_slope;  /* s [1] (where p_slope >= 0) */
    double deadline;           /* solve-time budget [s] (INFINITY: none) */
    int has_solution;          /* in: a last solution to shift; out: this one's */
    int status;                /* out: NMPC_CORE_OK, ... */
    double solve_time;         /* out: packing, solve and read-out [s] */
} NmpcCoreSample;

/* The scaled z0 (n_state) of p: the measured state, the previous command, the applied force of
 * the lag model (Formulation.state_vector, scale_state). */
void nmpc_core_initial_state(const NmpcCoreProblem *pr, double *z0);

/* Formulation.initial_guess into x0 (the model rolled out with the previous command held; the
 * slacks at their least feasible value), zero multipliers. */
void nmpc_core_cold_start(const NmpcCoreProblem *pr);

/* x0, lam_x0, lam_g0 = the last solution shifted by one interval. */
void nmpc_core_warm_start(const NmpcCoreProblem *pr);

/* 0 if the problem fits the step's arrays (n_state <= 8, n_intervals <= 256) and has its functions. */
int nmpc_core_problem_check(const NmpcCoreProblem *pr);

/* NmpcController.step: the command [N] of one sample (see NmpcCoreSample). */
double nmpc_core_step(const NmpcCoreSettings *s, NmpcCoreState *st, const NmpcCoreProblem *pr,
                      NmpcCoreSample *sample);

/* The monotonic clock [s] the step times with. */
double nmpc_core_now(void);

#endif
