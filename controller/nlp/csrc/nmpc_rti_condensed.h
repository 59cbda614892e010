/*
 * nmpc_rti_condensed.h - the condensed real-time iteration (nmpc_rti_condensed.c: generated
 * condensing + the dense QP solver dense_qp.c) behind the ABI of a CasADi-generated nlpsol named
 * nmpc_solver:
 *   arg: x0 p lbx ubx lbg ubg lam_x0 lam_g0      res: x f g lam_x lam_g lam_p
 * so that controller/nlp/solvers.py (ctypes) and the native NMPC FMU call it like the generated
 * sqpmethod. Generated from controller/nlp/condensing.py; see there for the method.
 */
#ifndef NMPC_RTI_CONDENSED_H
#define NMPC_RTI_CONDENSED_H

#ifndef casadi_real
#define casadi_real double
#endif
#ifndef casadi_int
#define casadi_int long long int
#endif

#ifdef __cplusplus
extern "C" {
#endif

#if defined _WIN32 && defined NMPC_RTI_CONDENSED_EXPORT
#define NMPC_RTI_API __declspec(dllexport)
#elif defined __GNUC__ && defined NMPC_RTI_CONDENSED_EXPORT
#define NMPC_RTI_API __attribute__((visibility("default")))
#else
#define NMPC_RTI_API
#endif

/* Return codes of nmpc_solver (0: a finite step was taken). */
enum {
    NMPC_RTI_OK = 0,
    NMPC_RTI_QP_FAILED = 1,     /* the QP solver found no solution (infeasible, iteration limit) */
    NMPC_RTI_NOT_FINITE = 2,    /* non-finite QP data or step */
    NMPC_RTI_NO_MEMORY = 3,     /* the memory slot is invalid */
    NMPC_RTI_NOT_CONVEX = 4     /* the condensed QP's Hessian is not positive definite: a cost
                                   weight that must be > 0 (controller/nlp/condensing.py) is 0 */
};

NMPC_RTI_API int nmpc_solver(const casadi_real **arg, casadi_real **res, casadi_int *iw,
                             casadi_real *w, int mem);
NMPC_RTI_API int nmpc_solver_work(casadi_int *sz_arg, casadi_int *sz_res, casadi_int *sz_iw,
                                  casadi_int *sz_w);
NMPC_RTI_API int nmpc_solver_checkout(void);
NMPC_RTI_API void nmpc_solver_release(int mem);
NMPC_RTI_API void nmpc_solver_incref(void);
NMPC_RTI_API void nmpc_solver_decref(void);
NMPC_RTI_API int nmpc_solver_casadi_int_size(void);
NMPC_RTI_API int nmpc_solver_casadi_real_size(void);
/* Statistics of the last solve on memory slot mem: QP working-set changes (summed over the SQP
 * iterations), SQP iterations taken, dense_qp_solve's status of the last QP (dense_qp.h). */
NMPC_RTI_API int nmpc_solver_stats(int mem, int *qp_iterations, int *sqp_iterations, int *exitflag);

#ifdef __cplusplus
}
#endif

#endif /* NMPC_RTI_CONDENSED_H */
