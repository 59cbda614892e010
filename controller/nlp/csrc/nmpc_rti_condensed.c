/*
 * nmpc_rti_condensed.c - the NMPC's real-time iteration with condensing and a dense QP solver.
 *
 * One SQP iteration (or up to RTI_MAX_ITERATIONS) of the Gauss-Newton NLP of
 * controller.nlp.formulation.Formulation, as the generated sqpmethod + qrqp does it, but with the QP
 * condensed: nmpc_condense (CasADi-generated, controller/nlp/condensing.py) linearises along the
 * iterate and eliminates the states, giving the dense QP in the free variables y (actuator forces,
 * slacks)
 *     min 1/2 dy' H dy + f' dy  s.t.  lbx_y - y <= dy <= ubx_y - y,  lbg_in - c <= A dy <= ubg_in - c,
 * which dense_qp.c (dual active set) solves warm-started from the active set of the multipliers
 * passed in (lam_x0, lam_g0: the previous solution shifted by the caller); then w = w + S dy + s
 * (the states from dx = T dy + t).
 *
 * The entry points mirror a CasADi-generated nlpsol named nmpc_solver (nmpc_rti_condensed.h).
 * The QP solver's doubles live in the caller's w (SZ_W), its ints in the memory slot
 * (checkout/release), all sized at build time: a solve allocates nothing. Nothing carries over
 * between solves (the working set is rebuilt from lam_x0/lam_g0 every time), so any slot may serve
 * any controller instance.
 */
#include <math.h>
#include <string.h>

#include "nmpc_rti_condensed.h"
/* the generated constants of one NLP: a build with several NLPs compiles this file once per
 * NLP, each with its own header (and its external names #defined to prefixed ones) */
#ifndef NMPC_RTI_CONSTANTS_HEADER
#define NMPC_RTI_CONSTANTS_HEADER "nmpc_rti_condensed_constants.h"
#endif
#include NMPC_RTI_CONSTANTS_HEADER
#include "dense_qp.h"

#ifndef NMPC_RTI_POOL
#define NMPC_RTI_POOL 64
#endif

#define RTI_N_QP (RTI_N_Y + RTI_N_IN)

/* the generated condensing function (controller/nlp/condensing.py, CONDENSE_NAME) */
int nmpc_condense(const casadi_real **arg, casadi_real **res, casadi_int *iw, casadi_real *w, int mem);

typedef struct {
    int qp_ints[DENSE_QP_WORK_INTS(RTI_N_Y, RTI_N_IN)];
    int in_use;
    int qp_iterations, sqp_iterations, exitflag;
} Slot;

static Slot pool[NMPC_RTI_POOL];
static int ref_count = 0;

/* checkout/release may be called from several threads (ctypes releases the GIL) */
#if defined _MSC_VER
#include <intrin.h>
static volatile long pool_lock = 0;
static void lock(void) { while (_InterlockedExchange(&pool_lock, 1)) {} }
static void unlock(void) { _InterlockedExchange(&pool_lock, 0); }
#elif defined __GNUC__
static char pool_lock = 0;
static void lock(void) { while (__atomic_test_and_set(&pool_lock, __ATOMIC_ACQUIRE)) {} }
static void unlock(void) { __atomic_clear(&pool_lock, __ATOMIC_RELEASE); }
#else
static void lock(void) {}
static void unlock(void) {}
#endif

/* scratch layout in w: condense outputs, QP bounds, QP solution, QP solver, condense's own */
enum {
    OFF_H = 0,
    OFF_F = OFF_H + RTI_N_Y * RTI_N_Y,
    OFF_AT = OFF_F + RTI_N_Y,
    OFF_C = OFF_AT + RTI_N_Y * RTI_N_IN,
    OFF_T = OFF_C + RTI_N_IN,
    OFF_TV = OFF_T + RTI_T_NNZ,
    OFF_BU = OFF_TV + RTI_N_X,
    OFF_BL = OFF_BU + RTI_N_QP,
    OFF_DY = OFF_BL + RTI_N_QP,
    OFF_LAM = OFF_DY + RTI_N_Y,
    OFF_QP = OFF_LAM + RTI_N_QP,
    OFF_CW = OFF_QP + DENSE_QP_WORK_REALS(RTI_N_Y, RTI_N_IN),
    SZ_W = OFF_CW + RTI_CONDENSE_SZ_W
};

/* the size controller/nlp/condensing.py computed (driver_work_size) is this one */
typedef char rti_work_size_check[(SZ_W == RTI_SZ_W_EXPECTED) ? 1 : -1];

int nmpc_solver_work(casadi_int *sz_arg, casadi_int *sz_res, casadi_int *sz_iw, casadi_int *sz_w) {
    if (sz_arg) *sz_arg = RTI_CONDENSE_SZ_ARG > 8 ? RTI_CONDENSE_SZ_ARG : 8;
    if (sz_res) *sz_res = RTI_CONDENSE_SZ_RES > 6 ? RTI_CONDENSE_SZ_RES : 6;
    if (sz_iw) *sz_iw = RTI_CONDENSE_SZ_IW > 1 ? RTI_CONDENSE_SZ_IW : 1;
    if (sz_w) *sz_w = SZ_W;
    return 0;
}

int nmpc_solver_casadi_int_size(void) { return (int)sizeof(casadi_int); }
int nmpc_solver_casadi_real_size(void) { return (int)sizeof(casadi_real); }

int nmpc_solver_checkout(void) {
    int mem = -1;
    lock();
    for (int i = 0; i < NMPC_RTI_POOL; ++i)
        if (!pool[i].in_use) {
            pool[i].in_use = 1;
            mem = i;
            break;
        }
    unlock();
    return mem;
}

void nmpc_solver_release(int mem) {
    if (mem < 0 || mem >= NMPC_RTI_POOL) return;
    lock();
    pool[mem].in_use = 0;
    unlock();
}

/* (the slots hold no resources: the reference count is kept for the nlpsol ABI) */
void nmpc_solver_incref(void) {
    lock();
    ref_count++;
    unlock();
}

void nmpc_solver_decref(void) {
    lock();
    if (ref_count > 0) ref_count--;
    unlock();
}

int nmpc_solver_stats(int mem, int *qp_iterations, int *sqp_iterations, int *exitflag) {
    if (mem < 0 || mem >= NMPC_RTI_POOL) return 1;
    if (qp_iterations) *qp_iterations = pool[mem].qp_iterations;
    if (sqp_iterations) *sqp_iterations = pool[mem].sqp_iterations;
    if (exitflag) *exitflag = pool[mem].exitflag;
    return 0;
}

static double finite_bound(double b) {
    if (b >= DENSE_QP_INF) return DENSE_QP_INF;
    if (b <= -DENSE_QP_INF) return -DENSE_QP_INF;
    return b;
}

static int all_finite(const double *v, int n) {
    double acc = 0.0;
    for (int i = 0; i < n; ++i) acc += v[i] * 0.0; /* NaN or inf makes it NaN */
    return acc == 0.0;
}

int nmpc_solver(const casadi_real **arg, casadi_real **res, casadi_int *iw, casadi_real *w, int mem) {
    const double *x0 = arg[0], *p = arg[1], *lbx = arg[2], *ubx = arg[3], *lbg = arg[4],
                 *ubg = arg[5], *lam_x0 = arg[6], *lam_g0 = arg[7];
    double *x = res[0], *f = res[1], *g = res[2], *lam_x = res[3], *lam_g = res[4];
    double *H = w + OFF_H, *fq = w + OFF_F, *At = w + OFF_AT, *c = w + OFF_C, *Tnz = w + OFF_T,
           *tv = w + OFF_TV, *bu = w + OFF_BU, *bl = w + OFF_BL, *dy = w + OFF_DY,
           *lam = w + OFF_LAM;
    double wbar[RTI_N_W];
    Slot *s;
    int flag = 0, status = NMPC_RTI_OK;
    if (mem < 0 || mem >= NMPC_RTI_POOL || !x0 || !p || !lbx || !ubx || !lbg || !ubg)
        return NMPC_RTI_NO_MEMORY;
    s = &pool[mem];
    s->qp_iterations = 0;
    s->sqp_iterations = 0;
    s->exitflag = 0;
    memcpy(wbar, x0, sizeof wbar);
    /* the multipliers of the QP's constraints: the free variables' bounds, then the inequalities */
    for (int i = 0; i < RTI_N_Y; ++i) lam[i] = lam_x0 ? lam_x0[RTI_FREE[i]] : 0.0;
    for (int j = 0; j < RTI_N_IN; ++j) lam[RTI_N_Y + j] = lam_g0 ? lam_g0[RTI_INEQUALITY[j]] : 0.0;

    for (int it = 0; it < RTI_MAX_ITERATIONS; ++it) {
        const casadi_real *carg[RTI_CONDENSE_SZ_ARG > 2 ? RTI_CONDENSE_SZ_ARG : 2];
        casadi_real *cres[RTI_CONDENSE_SZ_RES > 6 ? RTI_CONDENSE_SZ_RES : 6];
        double step = 0.0;
        carg[0] = wbar;
        carg[1] = p;
        cres[0] = H;
        cres[1] = fq;
        cres[2] = At;
        cres[3] = c;
        cres[4] = Tnz;
        cres[5] = tv;
        if (nmpc_condense(carg, cres, iw, w + OFF_CW, 0) != 0) { status = NMPC_RTI_NOT_FINITE; break; }
        /* (H, f and A the QP solver checks: DENSE_QP_BAD_DATA) */
        if (!all_finite(c, RTI_N_IN) || !all_finite(Tnz, RTI_T_NNZ) || !all_finite(tv, RTI_N_X)) {
            status = NMPC_RTI_NOT_FINITE;
            break;
        }
        for (int i = 0; i < RTI_N_Y; ++i) {
            double y = wbar[RTI_FREE[i]];
            bl[i] = finite_bound(lbx[RTI_FREE[i]] - y);
            bu[i] = finite_bound(ubx[RTI_FREE[i]] - y);
        }
        for (int j = 0; j < RTI_N_IN; ++j) {
            bl[RTI_N_Y + j] = finite_bound(lbg[RTI_INEQUALITY[j]] - c[j]);
            bu[RTI_N_Y + j] = finite_bound(ubg[RTI_INEQUALITY[j]] - c[j]);
        }
        {
            DenseQp qp;
            DenseQpSettings settings;
            DenseQpInfo info;
            qp.n = RTI_N_Y;
            qp.m = RTI_N_IN;
            qp.H = H;
            qp.g = fq;
            qp.A = At; /* A (RTI_N_IN x RTI_N_Y) row-major = A' column-major */
            qp.lb = bl;
            qp.ub = bu;
            qp.lbA = bl + RTI_N_Y;
            qp.ubA = bu + RTI_N_Y;
            dense_qp_default_settings(&settings);
            settings.max_iterations = RTI_QP_MAX_ITERATIONS;
            /* warm: the working set the multipliers name (lam is read before it is written) */
            flag = dense_qp_solve(&qp, &settings, lam, dy, lam, w + OFF_QP, s->qp_ints, &info);
            s->qp_iterations += info.iterations;
            if (flag == DENSE_QP_ITERATION_LIMIT) { /* a poor guess: once more from W empty */
                flag = dense_qp_solve(&qp, &settings, NULL, dy, lam, w + OFF_QP, s->qp_ints, &info);
                s->qp_iterations += info.iterations;
            }
        }
        s->exitflag = flag;
        s->sqp_iterations = it + 1;
        if (flag != DENSE_QP_OPTIMAL || !all_finite(dy, RTI_N_Y) || !all_finite(lam, RTI_N_QP)) {
            status = flag == DENSE_QP_NOT_CONVEX ? NMPC_RTI_NOT_CONVEX
                     : flag == DENSE_QP_BAD_DATA || flag == DENSE_QP_OPTIMAL ? NMPC_RTI_NOT_FINITE
                     : NMPC_RTI_QP_FAILED;
            break;
        }
        if (f) { /* the QP's model value 1/2 dy'H dy + f'dy */
            double value = 0.0;
            for (int col = 0; col < RTI_N_Y; ++col) {
                double hd = 0.0;
                for (int row = 0; row < RTI_N_Y; ++row) hd += H[row + col * RTI_N_Y] * dy[row];
                value += dy[col] * (0.5 * hd + fq[col]);
            }
            *f = value;
        }
        /* w = w + S dy + s: the free variables by dy, the states by T dy + t */
        for (int i = 0; i < RTI_N_Y; ++i) {
            wbar[RTI_FREE[i]] += dy[i];
            step = fmax(step, fabs(dy[i]));
        }
        {
            double dx[RTI_N_X];
            memcpy(dx, tv, sizeof dx);
            for (int col = 0; col < RTI_N_Y; ++col)
                for (int k = RTI_T_COLIND[col]; k < RTI_T_COLIND[col + 1]; ++k)
                    dx[RTI_T_ROW[k]] += Tnz[k] * dy[col];
            for (int i = 0; i < RTI_N_X; ++i) {
                wbar[RTI_DEPENDENT[i]] += dx[i];
                step = fmax(step, fabs(dx[i]));
            }
        }
        if (step <= RTI_TOLERANCE) break;
    }
    if (status != NMPC_RTI_OK) return status;
    if (x) memcpy(x, wbar, sizeof wbar);
    if (g) { /* not g(x): the last QP's linearised constraints at its step (the gaps are 0) */
        memset(g, 0, RTI_N_G * sizeof *g);
        for (int j = 0; j < RTI_N_IN; ++j) {
            double value = c[j];
            for (int i = 0; i < RTI_N_Y; ++i) value += At[i + j * RTI_N_Y] * dy[i];
            g[RTI_INEQUALITY[j]] = value;
        }
    }
    if (lam_x) {
        memset(lam_x, 0, RTI_N_W * sizeof *lam_x);
        for (int i = 0; i < RTI_N_Y; ++i) lam_x[RTI_FREE[i]] = lam[i];
    }
    if (lam_g) { /* the equality multipliers (costates) are not formed: 0 */
        memset(lam_g, 0, RTI_N_G * sizeof *lam_g);
        for (int j = 0; j < RTI_N_IN; ++j) lam_g[RTI_INEQUALITY[j]] = lam[RTI_N_Y + j];
    }
    return NMPC_RTI_OK;
}
