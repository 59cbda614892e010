/*
 * dense_qp.h - a small dense QP solver for strictly convex QPs (dual active set, Goldfarb-Idnani),
 * written for the condensed real-time iteration of the NMPC (nmpc_rti_condensed.c):
 *
 *     min 1/2 x'Hx + g'x   s.t.   lb <= x <= ub,   lbA <= A x <= ubA,
 *
 * H symmetric positive definite (checked: a Cholesky pivot below pivot_tolerance times the
 * largest diagonal entry refuses the QP), x in R^n, A m x n. A bound of magnitude >= DENSE_QP_INF
 * (or an infinity) is absent; lb == ub is an equality. Method and numerics: dense_qp.c.
 *
 * No allocation: the caller passes the workspace, DENSE_QP_WORK_REALS(n, m) doubles and
 * DENSE_QP_WORK_INTS(n, m) ints (constant expressions, so a workspace can be sized at build time).
 * The solver keeps no state between calls: a warm start is a multiplier guess (the previous
 * solution's multipliers), whose signs name the constraints to start from.
 */
#ifndef DENSE_QP_H
#define DENSE_QP_H

#ifdef __cplusplus
extern "C" {
#endif

#if defined _WIN32 && defined DENSE_QP_EXPORT
#define DENSE_QP_API __declspec(dllexport)
#elif defined __GNUC__ && defined DENSE_QP_EXPORT
#define DENSE_QP_API __attribute__((visibility("default")))
#else
#define DENSE_QP_API
#endif

/* a bound at or beyond +-DENSE_QP_INF is no bound */
#define DENSE_QP_INF 1e20

#define DENSE_QP_MIN(a, b) ((a) < (b) ? (a) : (b))
/* the most general rows a working set holds */
#define DENSE_QP_MAX_ROWS(n, m) DENSE_QP_MIN((n), (m))
/* workspace sizes (doubles, ints) for n variables and m general constraints */
#define DENSE_QP_WORK_REALS(n, m) \
    (2 * (n) * (n) + ((n) + DENSE_QP_MAX_ROWS(n, m)) * DENSE_QP_MAX_ROWS(n, m) \
     + 8 * (n) + 4 * ((n) + (m)) + (m) + 3 * DENSE_QP_MAX_ROWS(n, m))
#define DENSE_QP_WORK_INTS(n, m) (6 * (n) + 2 * ((n) + (m)) + DENSE_QP_MAX_ROWS(n, m))

/* Return codes of dense_qp_solve. */
enum {
    DENSE_QP_OPTIMAL = 0,          /* x and lambda satisfy the KKT conditions (tolerances below) */
    DENSE_QP_INFEASIBLE = 1,       /* the constraints have no common point (or lb > ub) */
    DENSE_QP_ITERATION_LIMIT = 2,  /* max_iterations working-set changes were not enough */
    DENSE_QP_NOT_CONVEX = 3,       /* H is not (numerically) positive definite */
    DENSE_QP_BAD_DATA = 4,         /* a non-finite entry in H, g or A, a NaN bound, or n < 1 */
    DENSE_QP_NUMERICAL = 5         /* the iterate left the finite numbers (nothing written) */
};

typedef struct {
    int n;                  /* variables (>= 1) */
    int m;                  /* general constraints, rows of A (>= 0) */
    const double *H;        /* n x n symmetric; the lower triangle is read, column-major */
    const double *g;        /* n */
    const double *A;        /* m x n, row-major (row i at A + i n); may be NULL if m == 0 */
    const double *lb, *ub;  /* n */
    const double *lbA, *ubA; /* m */
} DenseQp;

typedef struct {
    int max_iterations;          /* working-set changes (adds + drops) allowed per solve */
    double primal_tolerance;     /* accepted violation of a bound, or of a row divided by its norm */
    double dual_tolerance;       /* accepted negative multiplier, times 1 + max |g_i| */
    double pivot_tolerance;      /* Cholesky pivot of H below this times max H_ii: not convex */
    double dependence_tolerance; /* a constraint whose normal has less than this share of its
                                    H^-1 norm^2 outside the working set's span is dependent */
} DenseQpSettings;

typedef struct {
    int iterations;   /* working-set changes made */
    int active;       /* constraints in the final working set */
} DenseQpInfo;

DENSE_QP_API void dense_qp_default_settings(DenseQpSettings *settings);

/*
 * Solve qp. guess: NULL (cold start) or n + m multipliers in CasADi's sign convention (> 0: the
 * upper side active, < 0: the lower side), whose nonzero entries name the initial working set;
 * it is read before anything is written, so it may be the lambda array itself.
 * On return x (n) and lambda (n + m, the bounds' then the rows', same sign convention, so that
 * H x + g + lambda_x + A' lambda_A = 0 at the optimum) hold the solution; on a failure the last
 * iterate, always finite (zeros for DENSE_QP_BAD_DATA and DENSE_QP_NUMERICAL). settings and info
 * may be NULL. Returns one of the codes above.
 */
DENSE_QP_API int dense_qp_solve(const DenseQp *qp, const DenseQpSettings *settings,
                                const double *guess, double *x, double *lambda, double *work_reals,
                                int *work_ints, DenseQpInfo *info);

/* The same with plain arrays (for bindings); max_iterations <= 0: the default. */
DENSE_QP_API int dense_qp_solve_arrays(int n, int m, const double *H, const double *g,
                                       const double *A, const double *lb, const double *ub,
                                       const double *lbA, const double *ubA, const double *guess,
                                       int max_iterations, double *x, double *lambda,
                                       double *work_reals, int *work_ints, int *iterations);

DENSE_QP_API int dense_qp_work_reals(int n, int m);
DENSE_QP_API int dense_qp_work_ints(int n, int m);

#ifdef __cplusplus
}
#endif

#endif /* DENSE_QP_H */
