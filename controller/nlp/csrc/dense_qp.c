/*
 * dense_qp.c - dual active-set solver (Goldfarb-Idnani) for small dense strictly convex QPs.
 *
 *     min 1/2 x'Hx + g'x   s.t.   lb <= x <= ub,   lbA <= A x <= ubA      (dense_qp.h)
 *
 * Method. Every constraint in the working set W is written c'x >= beta with its signed normal
 * (c = e_i or a_j for a lower side, -e_i or -a_j for an upper one) and a multiplier lambda >= 0
 * (an equality, lb == ub, has a free-sign multiplier and never leaves W). The iterate is dual
 * feasible throughout: it starts at the minimiser of the QP restricted to W (W empty: the
 * unconstrained minimum), and each iteration adds the most violated constraint p (a bound's
 * violation, a row's divided by its norm): along the direction z = H^-1 (c_p - C_W' r) that keeps
 * W active, with r the change of W's multipliers, the step is the shorter of the one that makes p
 * active (full step: p joins W) and the one that takes a multiplier of W to zero (partial step:
 * that constraint leaves W, p is tried again). If c_p depends on W's normals (z = 0) and no
 * multiplier of W can decrease, no point satisfies W and p: the QP is infeasible. Each full step
 * strictly increases the dual objective, so the iteration terminates; max_iterations bounds the
 * working-set changes (and so the time), with DENSE_QP_ITERATION_LIMIT past it.
 *
 * Linear algebra. The bounds in W fix their variables, so the working set's equality-constrained
 * QP lives in the free variables F: with L L' = H_FF (Cholesky), Y = L^-1 C_RF' (the rows in W,
 * their free part) and S S' = Y'Y (Cholesky), the minimiser, its multipliers and the direction z
 * are triangular solves. Variables without off-diagonal Hessian entries ("separable", such as the
 * slacks of softened constraints) get a diagonal factor; L covers the others ("coupled"), in
 * index order. The factors follow W's changes at the cost of what a change invalidates:
 *   - a row joins W: Y and S gain the column and row that the step's direction already computed;
 *   - a row leaves W: Y loses its column, S's rows from that position are recomputed;
 *   - a bound joins or leaves W (a variable leaves or joins F): L's rows before the first
 *     coupled variable that changed are kept (a row-wise Cholesky row depends only on the rows
 *     before it), the rest of L, Y and S are recomputed.
 * Recomputed factors accumulate no error; rank-one (Givens) updates of L would only shorten
 * cold starts (a warm-started RTI solve changes W at most once in 98 % of the samples). The first
 * factorisation, of H on all coupled variables, is the check that H is positive definite. A row
 * of W whose normal lies in the span of the others (its pivot of Y'Y below dependence_tolerance
 * of its norm) is left out of W. After each full step the iterate is recomputed from W (not only
 * updated by the step), so x and lambda are the exact minimiser of the last working set; a
 * multiplier that the recomputation finds negative beyond dual_tolerance leaves W.
 *
 * Warm start: the signs of a multiplier guess name the initial working set; it is made consistent
 * (dependent rows out) and dual feasible (negative multipliers out, repeatedly), and the
 * iteration continues from there. With the previous solution's multipliers (an RTI shifted by one
 * sample) it usually needs no or one working-set change.
 *
 * References, read for the method only: D. Goldfarb, A. Idnani, "A numerically stable dual method
 * for solving strictly convex quadratic programs", Math. Programming 27 (1983); J. Nocedal,
 * S. Wright, "Numerical Optimization", ch. 16.
 */
#include <math.h>
#include <string.h>

#include "dense_qp.h"

typedef struct {
    int n, m, k;                    /* variables, rows, most rows in W */
    const double *g, *A;
    DenseQpSettings set;
    double pivot_threshold;         /* absolute Cholesky pivot floor */
    double dual_threshold;          /* absolute floor for a negative multiplier */
    /* reals */
    double *Hc;         /* H on the coupled variables, full, row-major, ld ncc */
    double *L;          /* Cholesky factor of H on F's coupled variables: row-major lower, ld n */
    double *Y;          /* column t (at Y + t n): L^-1 (signed normal of row t of W), F-part */
    double *S;          /* Cholesky factor of Y'Y: row-major lower, ld k */
    double *hd;         /* diagonal of H */
    double *ds;         /* sqrt(H_ii) of the separable variables */
    double *x, *z;      /* iterate, primal direction (full space) */
    double *v, *zf, *q; /* F-space temporaries (v: the last direction's new column of Y) */
    double *xc;         /* x on the coupled variables */
    double *lo, *hi;    /* bounds, then row bounds (+-inf where absent) */
    double *lam, *r;    /* multipliers (>= 0 convention), their direction; by constraint */
    double *rown;       /* row norms */
    double *ls, *rr, *rhs; /* W-row temporaries (ls: the last direction's new row of S) */
    /* ints */
    int *cpos;          /* position of variable i among the coupled ones (-1: separable) */
    int *cidx;          /* the coupled variables */
    int *fidx;          /* F: coupled variables in index order, then separable ones */
    int *fpos;          /* position of a free variable in fidx */
    int *bidx;          /* the variables whose bound is in W, coupled ones first */
    int *lidx;          /* the coupled variables L's rows belong to */
    int *side;          /* per constraint: 0 not in W, +1 lower side in W, -1 upper side */
    int *eq;            /* per constraint: lb == ub */
    int *rows;          /* W's rows (indices into A), in factorisation order */
    int ncc;            /* coupled variables */
    int nc, nf, nb, nbc, nr, nl;
    int free_changed;   /* F changed since the last factorisation */
    int rows_from;      /* S rows from this position are stale */
} Solver;

void dense_qp_default_settings(DenseQpSettings *settings) {
    settings->max_iterations = 200;
    settings->primal_tolerance = 1e-9;
    settings->dual_tolerance = 1e-12;
    settings->pivot_tolerance = 1e-12;
    settings->dependence_tolerance = 1e-10;
}

int dense_qp_work_reals(int n, int m) { return DENSE_QP_WORK_REALS(n, m); }
int dense_qp_work_ints(int n, int m) { return DENSE_QP_WORK_INTS(n, m); }

static double dot(const double *a, const double *b, int n) {
    double s = 0.0;
    for (int i = 0; i < n; ++i) s += a[i] * b[i];
    return s;
}

static void zero(double *a, int n) {
    for (int i = 0; i < n; ++i) a[i] = 0.0;
}

static void copy(double *to, const double *from, int n) {
    for (int i = 0; i < n; ++i) to[i] = from[i];
}

static void axpy(double alpha, const double *a, double *b, int n) {
    for (int i = 0; i < n; ++i) b[i] += alpha * a[i];
}

/* b <- T^-1 b and b <- T^-T b for a row-major lower triangular T (ld) of order n */
static void forward(const double *T, int n, int ld, double *b) {
    for (int i = 0; i < n; ++i) b[i] = (b[i] - dot(T + i * ld, b, i)) / T[i * ld + i];
}

static void backward(const double *T, int n, int ld, double *b) {
    for (int i = n - 1; i >= 0; --i) {
        const double *Ti = T + i * ld;
        double xi = b[i] / Ti[i];
        b[i] = xi;
        for (int j = 0; j < i; ++j) b[j] -= Ti[j] * xi;
    }
}

/* F-space b <- (factor of H_FF)^-1 b, and the transposed solve */
static void lower_solve(const Solver *s, double *b) {
    forward(s->L, s->nc, s->n, b);
    for (int p = s->nc; p < s->nf; ++p) b[p] /= s->ds[s->fidx[p]];
}

static void upper_solve(const Solver *s, double *b) {
    for (int p = s->nc; p < s->nf; ++p) b[p] /= s->ds[s->fidx[p]];
    backward(s->L, s->nc, s->n, b);
}

/* F and L after bounds joined or left W. DENSE_QP_NOT_CONVEX if a pivot is below the floor. */
static int factor_free(Solver *s) {
    const int n = s->n;
    int nc = 0, nf, nb = 0, common = 0;
    for (int a = 0; a < s->ncc; ++a)
        if (!s->side[s->cidx[a]]) s->fidx[nc++] = s->cidx[a];
        else s->bidx[nb++] = s->cidx[a];
    s->nbc = nb;
    nf = nc;
    for (int i = 0; i < n; ++i)
        if (s->cpos[i] < 0) {
            if (s->side[i]) s->bidx[nb++] = i;
            else s->fidx[nf++] = i;
        }
    for (int p = 0; p < nf; ++p) s->fpos[s->fidx[p]] = p;
    s->nc = nc;
    s->nf = nf;
    s->nb = nb;
    /* L's rows before the first change of the coupled list are still valid (row-wise Cholesky) */
    while (common < nc && common < s->nl && s->lidx[common] == s->fidx[common]) ++common;
    s->nl = common;
    for (int a = common; a < nc; ++a) {
        double *La = s->L + a * n;
        const double *Ha = s->Hc + s->cpos[s->fidx[a]] * s->ncc;
        double d;
        for (int b = 0; b < a; ++b) {
            const double *Lb = s->L + b * n;
            La[b] = (Ha[s->cpos[s->fidx[b]]] - dot(La, Lb, b)) / Lb[b];
        }
        d = Ha[s->cpos[s->fidx[a]]] - dot(La, La, a);
        if (!(d > s->pivot_threshold)) return DENSE_QP_NOT_CONVEX;
        La[a] = sqrt(d);
        s->lidx[a] = s->fidx[a];
        s->nl = a + 1;
    }
    s->free_changed = 0;
    return DENSE_QP_OPTIMAL;
}

/* Y's columns (if new_columns) and S's rows from position first; a dependent row leaves W. */
static void factor_rows(Solver *s, int first, int new_columns) {
    const int n = s->n, k = s->k, nf = s->nf;
    int kept = first;
    for (int t = first; t < s->nr; ++t) {
        const int j = s->rows[t], sign = s->side[n + j];
        double *y = s->Y + kept * n, *l = s->S + kept * k, yy, d;
        if (new_columns) {
            const double *a = s->A + j * n;
            for (int p = 0; p < nf; ++p) y[p] = sign * a[s->fidx[p]];
            lower_solve(s, y);
        } else if (kept != t) {
            copy(y, s->Y + t * n, nf);
        }
        yy = dot(y, y, nf);
        for (int c = 0; c < kept; ++c)
            l[c] = (dot(s->Y + c * n, y, nf) - dot(l, s->S + c * k, c)) / s->S[c * k + c];
        d = yy - dot(l, l, kept);
        /* 100x looser than the test that admits a row (iterate()), so an admitted row stays */
        if (!(d > 1e-2 * s->set.dependence_tolerance * yy)) {
            s->side[n + j] = 0;
            s->lam[n + j] = 0.0;
            continue;
        }
        l[kept] = sqrt(d);
        s->rows[kept++] = j;
    }
    s->nr = kept;
    s->rows_from = kept;
}

/* Bring the factors up to date with W. */
static int refactor(Solver *s) {
    if (s->free_changed) {
        if (factor_free(s) != DENSE_QP_OPTIMAL) return DENSE_QP_NOT_CONVEX;
        factor_rows(s, 0, 1);
    } else if (s->rows_from < s->nr) {
        factor_rows(s, s->rows_from, 0);
    }
    return DENSE_QP_OPTIMAL;
}

/* H_ij x_j summed over the coupled j: (H x)_i for a coupled variable i (xc up to date) */
static double coupled_product(const Solver *s, int i, const double *xc) {
    return dot(s->Hc + s->cpos[i] * s->ncc, xc, s->ncc);
}

/* A bound's multiplier from its variable's stationarity: side lam = (Hx + g - C_R' mu)_i */
static void bound_multipliers(Solver *s) {
    const int n = s->n, nr = s->nr;
    for (int a = 0; a < s->ncc; ++a) s->xc[a] = s->x[s->cidx[a]];
    for (int c = 0; c < s->nb; ++c) {
        const int i = s->bidx[c];
        double gi = s->g[i] + (c < s->nbc ? coupled_product(s, i, s->xc) : s->hd[i] * s->x[i]);
        for (int t = 0; t < nr; ++t) {
            const int j = s->rows[t];
            gi -= s->lam[n + j] * s->side[n + j] * s->A[j * n + i];
        }
        s->lam[i] = s->side[i] * gi;
    }
}

/* x, lambda <- the minimiser of the QP with W's constraints as equalities, and its multipliers */
static void eqp_solve(Solver *s) {
    const int n = s->n, nf = s->nf, nr = s->nr, nb = s->nb, nc = s->nc;
    double *x = s->x, *q = s->q, *v = s->v, *mu = s->rhs;
    for (int c = 0; c < nb; ++c) {
        const int i = s->bidx[c];
        x[i] = s->side[i] > 0 ? s->lo[i] : s->hi[i];
    }
    /* q = L^-1 (g_F + H_FB x_B): only coupled variables have an H_FB */
    for (int p = 0; p < nf; ++p) q[p] = s->g[s->fidx[p]];
    for (int c = 0; c < s->nbc; ++c) {
        const int j = s->bidx[c];
        const double *Hj = s->Hc + s->cpos[j] * s->ncc;
        for (int p = 0; p < nc; ++p) q[p] += Hj[s->cpos[s->fidx[p]]] * x[j];
    }
    lower_solve(s, q);
    /* S S' mu = beta - C_RB x_B + Y'q, then x_F = L^-T (Y mu - q) */
    for (int t = 0; t < nr; ++t) {
        const int j = s->rows[t], sign = s->side[n + j];
        const double *a = s->A + j * n;
        double fixed = 0.0;
        for (int c = 0; c < nb; ++c) fixed += a[s->bidx[c]] * x[s->bidx[c]];
        mu[t] = sign * ((sign > 0 ? s->lo[n + j] : s->hi[n + j]) - fixed)
                + dot(s->Y + t * n, q, nf);
    }
    forward(s->S, nr, s->k, mu);
    backward(s->S, nr, s->k, mu);
    for (int p = 0; p < nf; ++p) v[p] = -q[p];
    for (int t = 0; t < nr; ++t) axpy(mu[t], s->Y + t * n, v, nf);
    upper_solve(s, v);
    for (int p = 0; p < nf; ++p) x[s->fidx[p]] = v[p];
    for (int t = 0; t < nr; ++t) s->lam[n + s->rows[t]] = mu[t];
    bound_multipliers(s);
}

/* One step of iterative refinement of the working set's minimiser: the normal equations of S
 * square the conditioning of Y, so with an ill-conditioned H the active rows hold only to about
 * eps |Y|^2 |mu|; the correction solves the same system for the residuals. */
static void refine(Solver *s) {
    const int n = s->n, nf = s->nf, nr = s->nr;
    double *x = s->x, *r1 = s->q, *dx = s->v, *r2 = s->rhs;
    /* r1 = (C_R' mu - H x - g)_F */
    for (int a = 0; a < s->ncc; ++a) s->xc[a] = x[s->cidx[a]];
    for (int p = 0; p < nf; ++p) {
        const int i = s->fidx[p];
        r1[p] = -s->g[i] - (p < s->nc ? coupled_product(s, i, s->xc) : s->hd[i] * x[i]);
    }
    for (int t = 0; t < nr; ++t) {
        const int j = s->rows[t], sign = s->side[n + j];
        const double *a = s->A + j * n, mu = s->lam[n + j] * sign;
        for (int p = 0; p < nf; ++p) r1[p] += mu * a[s->fidx[p]];
        r2[t] = sign * ((sign > 0 ? s->lo[n + j] : s->hi[n + j]) - dot(a, x, n));
    }
    /* S S' dmu = r2 - Y' L^-1 r1, dx_F = L^-T (L^-1 r1 + Y dmu) */
    lower_solve(s, r1);
    for (int t = 0; t < nr; ++t) r2[t] -= dot(s->Y + t * n, r1, nf);
    forward(s->S, nr, s->k, r2);
    backward(s->S, nr, s->k, r2);
    copy(dx, r1, nf);
    for (int t = 0; t < nr; ++t) axpy(r2[t], s->Y + t * n, dx, nf);
    upper_solve(s, dx);
    for (int p = 0; p < nf; ++p) x[s->fidx[p]] += dx[p];
    for (int t = 0; t < nr; ++t) s->lam[n + s->rows[t]] += r2[t];
    bound_multipliers(s);
}

/* The direction of adding constraint p with side sigma: z (full space), r (W's multipliers);
 * returns z'c_p, and in *vv the squared H^-1 norm of c_p's free part. Leaves in v and ls the
 * column of Y and the row of S that p would add. */
static double direction(Solver *s, int p, int sigma, double *vv) {
    const int n = s->n, nf = s->nf, nr = s->nr, nc = s->nc;
    const double *a = p >= n ? s->A + (p - n) * n : NULL;
    double *v = s->v, *zf = s->zf, ztn = 0.0;
    if (a) {
        for (int i = 0; i < nf; ++i) v[i] = sigma * a[s->fidx[i]];
    } else {
        zero(v, nf);
        v[s->fpos[p]] = sigma;
    }
    lower_solve(s, v);
    *vv = dot(v, v, nf);
    for (int t = 0; t < nr; ++t) s->ls[t] = dot(s->Y + t * n, v, nf);
    forward(s->S, nr, s->k, s->ls);
    copy(s->rr, s->ls, nr);
    backward(s->S, nr, s->k, s->rr);
    copy(zf, v, nf);
    for (int t = 0; t < nr; ++t) axpy(-s->rr[t], s->Y + t * n, zf, nf);
    upper_solve(s, zf);
    if (a) {
        for (int i = 0; i < nf; ++i) ztn += a[s->fidx[i]] * zf[i];
        ztn *= sigma;
    } else {
        ztn = sigma * zf[s->fpos[p]];
    }
    zero(s->z, n);
    for (int i = 0; i < nf; ++i) s->z[s->fidx[i]] = zf[i];
    for (int t = 0; t < nr; ++t) s->r[n + s->rows[t]] = s->rr[t];
    /* a bound in W: side r_i = (c_p)_i - (C_R' r_R)_i - (H z)_i, z's support is F */
    for (int c = 0; c < s->nb; ++c) {
        const int i = s->bidx[c];
        double value = a ? sigma * a[i] : 0.0;
        for (int t = 0; t < nr; ++t)
            value -= s->rr[t] * s->side[n + s->rows[t]] * s->A[s->rows[t] * n + i];
        if (c < s->nbc) {
            const double *Hi = s->Hc + s->cpos[i] * s->ncc;
            for (int f = 0; f < nc; ++f) value -= Hi[s->cpos[s->fidx[f]]] * zf[f];
        }
        s->r[i] = s->side[i] * value;
    }
    return ztn;
}

/* Row p - n joins W with the column of Y and row of S its direction computed (v, ls, vv). */
static int append_row(Solver *s, int p, double vv) {
    const int t = s->nr;
    double d = vv - dot(s->ls, s->ls, t);
    if (t >= s->k || !(d > 1e-2 * s->set.dependence_tolerance * vv)) return 0;
    copy(s->Y + t * s->n, s->v, s->nf);
    copy(s->S + t * s->k, s->ls, t);
    s->S[t * s->k + t] = sqrt(d);
    s->rows[s->nr++] = p - s->n;
    s->rows_from = s->nr;
    return 1;
}

/* Remove constraint j from W (its multiplier 0), marking what the factors lost. */
static void leave(Solver *s, int j) {
    s->side[j] = 0;
    s->lam[j] = 0.0;
    if (j < s->n) {
        s->free_changed = 1;
        return;
    }
    for (int t = 0; t < s->nr; ++t)
        if (s->rows[t] == j - s->n) {
            for (int u = t; u + 1 < s->nr; ++u) {
                s->rows[u] = s->rows[u + 1];
                copy(s->Y + u * s->n, s->Y + (u + 1) * s->n, s->nf);
            }
            --s->nr;
            if (t < s->rows_from) s->rows_from = t;
            break;
        }
    if (s->rows_from > s->nr) s->rows_from = s->nr;
}

/* Make the iterate dual feasible: multipliers below -dual_threshold leave W (all at once, then
 * again from the new minimiser), smaller negative ones become 0. */
static int drop_negative(Solver *s, int *iterations) {
    for (;;) {
        int dropped = 0;
        for (int c = 0; c < s->nb; ++c) {
            const int i = s->bidx[c];
            if (s->eq[i] || !s->side[i]) continue;
            if (s->lam[i] < -s->dual_threshold) {
                leave(s, i);
                ++dropped;
            } else if (s->lam[i] < 0.0) {
                s->lam[i] = 0.0;
            }
        }
        for (int t = s->nr - 1; t >= 0; --t) {
            const int j = s->n + s->rows[t];
            if (s->eq[j]) continue;
            if (s->lam[j] < -s->dual_threshold) {
                leave(s, j);
                ++dropped;
            } else if (s->lam[j] < 0.0) {
                s->lam[j] = 0.0;
            }
        }
        if (!dropped) return DENSE_QP_OPTIMAL;
        if (++*iterations > s->set.max_iterations) return DENSE_QP_ITERATION_LIMIT;
        if (refactor(s) != DENSE_QP_OPTIMAL) return DENSE_QP_NOT_CONVEX;
        eqp_solve(s);
    }
}

/* Multipliers of W's inequalities that the recomputation made negative become 0. */
static void clamp_negative(Solver *s) {
    for (int c = 0; c < s->nb; ++c)
        if (!s->eq[s->bidx[c]] && s->lam[s->bidx[c]] < 0.0) s->lam[s->bidx[c]] = 0.0;
    for (int t = 0; t < s->nr; ++t)
        if (!s->eq[s->n + s->rows[t]] && s->lam[s->n + s->rows[t]] < 0.0)
            s->lam[s->n + s->rows[t]] = 0.0;
}

static double row_value(const Solver *s, int j) {
    return dot(s->A + j * s->n, s->x, s->n);
}

/* The most violated constraint outside W beyond primal_tolerance (-1: none) and its side. */
static int most_violated(const Solver *s, int *sigma) {
    double worst = s->set.primal_tolerance;
    int p = -1;
    for (int i = 0; i < s->n; ++i) {
        if (s->side[i]) continue;
        if (s->lo[i] - s->x[i] > worst) {
            worst = s->lo[i] - s->x[i];
            p = i;
            *sigma = 1;
        }
        if (s->x[i] - s->hi[i] > worst) {
            worst = s->x[i] - s->hi[i];
            p = i;
            *sigma = -1;
        }
    }
    for (int j = 0; j < s->m; ++j) {
        const int c = s->n + j;
        double ax;
        if (s->side[c] || !(s->rown[j] > 0.0)) continue;
        ax = row_value(s, j);
        if ((s->lo[c] - ax) / s->rown[j] > worst) {
            worst = (s->lo[c] - ax) / s->rown[j];
            p = c;
            *sigma = 1;
        }
        if ((ax - s->hi[c]) / s->rown[j] > worst) {
            worst = (ax - s->hi[c]) / s->rown[j];
            p = c;
            *sigma = -1;
        }
    }
    return p;
}

/* The Goldfarb-Idnani iterations from a dual feasible minimiser of W. */
static int iterate(Solver *s, int *iterations) {
    const int n = s->n;
    for (;;) {
        int sigma = 0, p = most_violated(s, &sigma);
        double added = 0.0; /* p's multiplier while it is being added */
        if (p < 0) return DENSE_QP_OPTIMAL;
        for (;;) {
            double vv, ztn, slack, t1 = INFINITY, t2 = INFINITY, t, rmax = 0.0;
            int dependent, drop = -1;
            if (++*iterations > s->set.max_iterations) return DENSE_QP_ITERATION_LIMIT;
            ztn = direction(s, p, sigma, &vv);
            slack = sigma * ((p < n ? s->x[p] : row_value(s, p - n))
                             - (sigma > 0 ? s->lo[p] : s->hi[p]));
            dependent = !(ztn > s->set.dependence_tolerance * vv);
            if (!dependent) t2 = -slack / ztn;
            for (int c = 0; c < s->nb; ++c) rmax = fmax(rmax, fabs(s->r[s->bidx[c]]));
            for (int c = 0; c < s->nr; ++c) rmax = fmax(rmax, fabs(s->r[n + s->rows[c]]));
            /* the ratio test over W's inequalities: the first multiplier to reach 0 */
            for (int c = 0; c < s->nb + s->nr; ++c) {
                const int j = c < s->nb ? s->bidx[c] : n + s->rows[c - s->nb];
                if (s->eq[j] || !(s->r[j] > 1e-12 * rmax)) continue;
                if (s->lam[j] / s->r[j] < t1) {
                    t1 = s->lam[j] / s->r[j];
                    drop = j;
                }
            }
            if (dependent && drop < 0) return DENSE_QP_INFEASIBLE;
            t = t2 <= t1 ? t2 : t1;
            if (!dependent) axpy(t, s->z, s->x, n);
            for (int c = 0; c < s->nb; ++c) s->lam[s->bidx[c]] -= t * s->r[s->bidx[c]];
            for (int c = 0; c < s->nr; ++c) s->lam[n + s->rows[c]] -= t * s->r[n + s->rows[c]];
            added += t;
            if (t2 <= t1) { /* full step: p joins W; the iterate is recomputed from W */
                s->side[p] = sigma;
                s->lam[p] = added;
                if (p < n) s->free_changed = 1;
                else if (!append_row(s, p, vv)) return DENSE_QP_NUMERICAL; /* admitted: fits */
                if (refactor(s) != DENSE_QP_OPTIMAL) return DENSE_QP_NOT_CONVEX;
                eqp_solve(s);
                clamp_negative(s); /* the step kept them >= 0: a negative one is rounding */
                break;
            }
            /* partial step: the blocking constraint leaves W, p stays violated */
            leave(s, drop);
            if (refactor(s) != DENSE_QP_OPTIMAL) return DENSE_QP_NOT_CONVEX;
        }
    }
}

static int all_finite(const double *v, int n) {
    double acc = 0.0;
    for (int i = 0; i < n; ++i) acc += v[i] * 0.0; /* NaN or inf makes it NaN */
    return acc == 0.0;
}

static void layout(Solver *s, double *wr, int *wi) {
    const int n = s->n, m = s->m, k = s->k;
    s->Hc = wr;
    wr += n * n;
    s->L = wr;
    wr += n * n;
    s->Y = wr;
    wr += n * k;
    s->S = wr;
    wr += k * k;
    s->hd = wr; wr += n;
    s->ds = wr; wr += n;
    s->x = wr; wr += n;
    s->z = wr; wr += n;
    s->v = wr; wr += n;
    s->zf = wr; wr += n;
    s->q = wr; wr += n;
    s->xc = wr; wr += n;
    s->lo = wr; wr += n + m;
    s->hi = wr; wr += n + m;
    s->lam = wr; wr += n + m;
    s->r = wr; wr += n + m;
    s->rown = wr; wr += m;
    s->ls = wr; wr += k;
    s->rr = wr; wr += k;
    s->rhs = wr;
    s->cpos = wi; wi += n;
    s->cidx = wi; wi += n;
    s->fidx = wi; wi += n;
    s->fpos = wi; wi += n;
    s->bidx = wi; wi += n;
    s->lidx = wi; wi += n;
    s->side = wi; wi += n + m;
    s->eq = wi; wi += n + m;
    s->rows = wi;
}

static int finish(Solver *s, int status, int iterations, double *x, double *lambda,
                  DenseQpInfo *info) {
    const int n = s->n, total = s->n + s->m;
    if (status != DENSE_QP_BAD_DATA && !all_finite(s->x, n)) status = DENSE_QP_NUMERICAL;
    if (status == DENSE_QP_BAD_DATA || status == DENSE_QP_NUMERICAL) {
        zero(x, n);
        if (lambda) zero(lambda, total);
    } else {
        copy(x, s->x, n);
        if (lambda)
            for (int j = 0; j < total; ++j) {
                double value = s->side[j] ? -s->side[j] * s->lam[j] : 0.0;
                lambda[j] = value - value == 0.0 ? value : 0.0; /* finite */
            }
    }
    if (info) {
        info->iterations = iterations;
        info->active = status == DENSE_QP_BAD_DATA ? 0 : s->nb + s->nr;
    }
    return status;
}

/* Data checks, the separable and coupled variables, H's coupled block and its factor (the
 * positive-definiteness check). */
static int set_up(Solver *s, const DenseQp *qp) {
    const int n = s->n, m = s->m, total = n + m;
    const double *H = qp->H;
    double hmax = 0.0, gmax = 0.0;
    for (int i = 0; i < n; ++i) s->cpos[i] = 0; /* 0: separable so far */
    /* one pass over the lower triangle: finite entries; an off-diagonal nonzero couples both */
    for (int j = 0; j < n; ++j) {
        const double *column = H + j * n;
        if (!all_finite(column + j, n - j)) return DENSE_QP_BAD_DATA;
        for (int i = j + 1; i < n; ++i)
            if (column[i] != 0.0) s->cpos[i] = s->cpos[j] = 1;
        s->hd[j] = column[j];
        hmax = fmax(hmax, column[j]);
    }
    if (!all_finite(s->g, n)) return DENSE_QP_BAD_DATA;
    for (int i = 0; i < n; ++i) gmax = fmax(gmax, fabs(s->g[i]));
    for (int j = 0; j < total; ++j) {
        double l = j < n ? qp->lb[j] : qp->lbA[j - n], u = j < n ? qp->ub[j] : qp->ubA[j - n];
        if (l != l || u != u) return DENSE_QP_BAD_DATA; /* NaN */
        s->lo[j] = l <= -DENSE_QP_INF ? -INFINITY : l;
        s->hi[j] = u >= DENSE_QP_INF ? INFINITY : u;
        s->eq[j] = s->lo[j] == s->hi[j];
        s->side[j] = 0;
        s->lam[j] = 0.0;
    }
    for (int j = 0; j < m; ++j) {
        /* the norm is finite iff the row is (entries beyond 1e150 count as not finite) */
        s->rown[j] = sqrt(dot(s->A + j * n, s->A + j * n, n));
        if (!(s->rown[j] < INFINITY)) return DENSE_QP_BAD_DATA;
    }
    for (int j = 0; j < total; ++j) /* lo > hi, and a lower bound +inf or an upper one -inf */
        if (s->lo[j] > s->hi[j] || s->lo[j] >= DENSE_QP_INF || s->hi[j] <= -DENSE_QP_INF)
            return DENSE_QP_INFEASIBLE;
    for (int j = 0; j < m; ++j) /* a zero row is a constant 0: satisfied, or infeasible */
        if (!(s->rown[j] > 0.0) && (s->lo[n + j] > 0.0 || s->hi[n + j] < 0.0))
            return DENSE_QP_INFEASIBLE;
    s->pivot_threshold = s->set.pivot_tolerance * hmax;
    s->dual_threshold = s->set.dual_tolerance * (1.0 + gmax);
    if (!(hmax > 0.0)) return DENSE_QP_NOT_CONVEX;
    s->ncc = 0;
    for (int i = 0; i < n; ++i) {
        if (s->cpos[i]) {
            s->cidx[s->ncc] = i;
            s->cpos[i] = s->ncc++;
        } else {
            if (!(s->hd[i] > s->pivot_threshold)) return DENSE_QP_NOT_CONVEX;
            s->ds[i] = sqrt(s->hd[i]);
            s->cpos[i] = -1;
        }
    }
    for (int a = 0; a < s->ncc; ++a)
        for (int b = 0; b <= a; ++b) {
            const int i = s->cidx[a], j = s->cidx[b]; /* i >= j: the lower triangle */
            s->Hc[a * s->ncc + b] = s->Hc[b * s->ncc + a] = H[i + j * n];
        }
    s->nl = 0;
    s->nr = 0;
    s->free_changed = 1;
    return factor_free(s);
}

int dense_qp_solve(const DenseQp *qp, const DenseQpSettings *settings, const double *guess,
                   double *x, double *lambda, double *work_reals, int *work_ints,
                   DenseQpInfo *info) {
    Solver solver, *s = &solver;
    int n, m, total, iterations = 0, status;
    if (!qp || !x || !work_reals || !work_ints || qp->n < 1 || qp->m < 0 || !qp->H || !qp->g
        || !qp->lb || !qp->ub || (qp->m > 0 && (!qp->A || !qp->lbA || !qp->ubA))) {
        if (info) info->iterations = info->active = 0;
        if (x && qp && qp->n > 0) zero(x, qp->n);
        return DENSE_QP_BAD_DATA;
    }
    memset(s, 0, sizeof *s);
    n = s->n = qp->n;
    m = s->m = qp->m;
    total = n + m;
    s->k = DENSE_QP_MAX_ROWS(n, m);
    s->g = qp->g;
    s->A = qp->A;
    if (settings) s->set = *settings;
    else dense_qp_default_settings(&s->set);
    layout(s, work_reals, work_ints);
    zero(s->x, n);
    status = set_up(s, qp);
    if (status != DENSE_QP_OPTIMAL) return finish(s, status, 0, x, lambda, info);

    /* the initial working set: the equalities, and the sides the guess names */
    for (int j = 0; j < total; ++j) {
        int sign = 0;
        if (s->eq[j]) sign = 1;
        else if (guess && guess[j] > 0.0 && s->hi[j] < INFINITY) sign = -1;
        else if (guess && guess[j] < 0.0 && s->lo[j] > -INFINITY) sign = 1;
        if (!sign || (j >= n && (!(s->rown[j - n] > 0.0) || s->nr >= s->k))) continue;
        s->side[j] = sign;
        if (j < n) s->free_changed = 1;
        else s->rows[s->nr++] = j - n;
    }
    if (s->free_changed && factor_free(s) != DENSE_QP_OPTIMAL)
        return finish(s, DENSE_QP_NOT_CONVEX, 0, x, lambda, info);
    factor_rows(s, 0, 1);
    eqp_solve(s);
    status = drop_negative(s, &iterations);
    if (status == DENSE_QP_OPTIMAL) status = iterate(s, &iterations);
    if (status == DENSE_QP_OPTIMAL) {
        int sigma;
        refine(s);
        clamp_negative(s);
        /* the correction is tiny; should it uncover a violation, the iteration goes on */
        if (most_violated(s, &sigma) >= 0) status = iterate(s, &iterations);
    }
    return finish(s, status, iterations, x, lambda, info);
}

int dense_qp_solve_arrays(int n, int m, const double *H, const double *g, const double *A,
                          const double *lb, const double *ub, const double *lbA, const double *ubA,
                          const double *guess, int max_iterations, double *x, double *lambda,
                          double *work_reals, int *work_ints, int *iterations) {
    DenseQp qp;
    DenseQpSettings settings;
    DenseQpInfo info;
    int status;
    qp.n = n;
    qp.m = m;
    qp.H = H;
    qp.g = g;
    qp.A = A;
    qp.lb = lb;
    qp.ub = ub;
    qp.lbA = lbA;
    qp.ubA = ubA;
    dense_qp_default_settings(&settings);
    if (max_iterations > 0) settings.max_iterations = max_iterations;
    status = dense_qp_solve(&qp, &settings, guess, x, lambda, work_reals, work_ints, &info);
    if (iterations) *iterations = info.iterations;
    return status;
}
