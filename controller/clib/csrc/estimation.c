/* Shared helpers of the mechanisms (estimation.h). */
#include "estimation.h"

int est_call(const EstFunction *f, int n_in, const double *const *arg, int n_out,
             double *const *res) {
    for (int i = 0; i < n_in; ++i) f->arg[i] = arg[i];
    for (int i = 0; i < n_out; ++i) f->res[i] = res[i];
    return f->eval(f->arg, f->res, f->iw, f->w, 0);
}
