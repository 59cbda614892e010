/* The robust NMPC's mechanisms in C, one source for both controller FMUs.
 *
 * The PythonFMU controller calls them through ctypes (controller/clib/__init__.py compiles
 * every .c file of this folder into one shared library); the native controller FMU compiles the
 * same files. Each mechanism has
 *
 *   - a settings struct: plain numbers, set once by the host (the Python dataclasses check the
 *     ranges before they fill it);
 *   - a state struct: plain data, no pointers, so a snapshot (fmi2GetFMUstate, serialisation)
 *     is a byte copy of it;
 *   - <name>_reset and the per-sample functions, which never allocate.
 *
 * Model equations are not written here: they are CasADi Functions generated to C (the project's
 * rule: equations live once, as CasADi expressions), handed to a mechanism as an EstFunction.
 */
#ifndef ESTIMATION_H
#define ESTIMATION_H

/* The integer type of the generated code (casadi_int = long long int in every build). */
typedef long long int est_int;

/* The signature of a CasADi-generated function: arg -> res with integer and real work. */
typedef int (*est_eval)(const double **arg, double **res, est_int *iw, double *w, int mem);

/* A generated function with its argument/result pointer arrays (at least sz_arg / sz_res long)
 * and its work arrays (sz_iw / sz_w), all owned by the host. */
typedef struct {
    est_eval eval;
    const double **arg;
    double **res;
    est_int *iw;
    double *w;
} EstFunction;

/* f(arg[0..n_in), res[0..n_out)): copies the pointers into f's arrays and evaluates; 0 on
 * success (the generated code's return value otherwise). */
int est_call(const EstFunction *f, int n_in, const double *const *arg, int n_out,
             double *const *res);

#endif
