/* mpfc exported controller: the runtime around the generated functions.
 *
 * Each function below mirrors one piece of mpfc's Python controller, operation for
 * operation, so that the C controller's inputs equal the Python controller's (the tests
 * compare them): the projection (8a) is mpfc.paths.projection.Projector, the shift is
 * Transcription.shift, the solves are mpfc's Riccati back-ends (riccati: the Gauss-Newton
 * SQP with its l1-merit line search; rti: one real-time iteration on the Riccati QP), and
 * apply_policy is the controller's failure policy. The cold start (no plan yet: the first
 * step, or after a reset) is the Gauss-Newton SQP from the controller's initial guess with
 * a cold interior point, up to MPFC_FIRST_MAX_ITER iterations (mpfc's first_solve="riccati").
 */
#define _POSIX_C_SOURCE 199309L

#include "mpfc.h"

#include <math.h>
#include <string.h>
#include <time.h>

#include "mpfc_generated.h"

/* ---- small helpers ------------------------------------------------------------------ */

static double now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* Python's max(a, b) and min(a, b): the first argument unless the second is larger/smaller */
static double py_max(double a, double b) { return b > a ? b : a; }
static double py_min(double a, double b) { return b < a ? b : a; }

/* numpy.clip(v, lo, hi) = minimum(maximum(v, lo), hi), NaN propagating */
static double np_clip(double v, double lo, double hi)
{
    double m = (v != v || v >= lo) ? v : lo;
    return (m != m || m <= hi) ? m : hi;
}

static int all_finite(const double *v, int n)
{
    int i;
    for (i = 0; i < n; ++i) {
        if (!isfinite(v[i])) {
            return 0;
        }
    }
    return 1;
}

typedef int (*gen_fn)(const double **arg, double **res, long long int *iw, double *w, int mem);

static int run(mpfc_controller *c, gen_fn f)
{
    return f(c->arg, c->res, c->iw, c->w, 0) == 0 ? MPFC_OK : MPFC_E_GENERATED;
}

/* ---- the transcription's layout ----------------------------------------------------- */

/* Transcription.shift: drop the first stage, repeat the last input, extend the state by F; with
 * a control period of dt / MPFC_TICKS, mpfc.control.controller.fractional_shift: the stages
 * moved by 1/MPFC_TICKS of an interval, x + (shift(x) - x) / MPFC_TICKS */
static int shift(mpfc_controller *c, const double *x, double *out)
{
    static const double q0[MPFC_NQ > 0 ? MPFC_NQ : 1] = {0.0};
    double zN[MPFC_NZ], wl[MPFC_NW], zn[MPFC_NZ];
    int k, i;
    for (k = 0; k < MPFC_N; ++k) {
        for (i = 0; i < MPFC_NZ; ++i) {
            out[mpfc_z_index[k * MPFC_NZ + i]] = x[mpfc_z_index[(k + 1) * MPFC_NZ + i]];
        }
    }
    for (k = 0; k + 1 < MPFC_N; ++k) {
        for (i = 0; i < MPFC_NW; ++i) {
            out[mpfc_w_index[k * MPFC_NW + i]] = x[mpfc_w_index[(k + 1) * MPFC_NW + i]];
        }
    }
    for (i = 0; i < MPFC_NW; ++i) {
        wl[i] = x[mpfc_w_index[(MPFC_N - 1) * MPFC_NW + i]];
        out[mpfc_w_index[(MPFC_N - 1) * MPFC_NW + i]] = wl[i];
    }
    for (i = 0; i < MPFC_NZ; ++i) {
        zN[i] = x[mpfc_z_index[MPFC_N * MPFC_NZ + i]];
    }
    c->arg[0] = zN;
    c->arg[1] = wl;
    c->arg[2] = q0;
    c->arg[3] = c->params + MPFC_D_START; /* the design parameters d (mpfc_set_design) */
    c->res[0] = zn;
    if (run(c, mpfc_gen_shift) != MPFC_OK) {
        return MPFC_E_GENERATED;
    }
    for (i = 0; i < MPFC_NZ; ++i) {
        out[mpfc_z_index[MPFC_N * MPFC_NZ + i]] = all_finite(zn, MPFC_NZ) ? zn[i] : zN[i];
    }
#if MPFC_TICKS > 1
    for (k = 0; k < (MPFC_N + 1) * MPFC_NZ; ++k) {
        int j = mpfc_z_index[k];
        out[j] = x[j] + (out[j] - x[j]) / (double)MPFC_TICKS;
    }
    for (k = 0; k < MPFC_N * MPFC_NW; ++k) {
        int j = mpfc_w_index[k];
        out[j] = x[j] + (out[j] - x[j]) / (double)MPFC_TICKS;
    }
#endif
    return MPFC_OK;
}

/* Transcription.bounds(params): z0 fixed to the parameters' initial state */
static void bounds(mpfc_controller *c)
{
    int i;
    memcpy(c->lbx, c->lbx0, sizeof c->lbx);
    memcpy(c->ubx, c->ubx0, sizeof c->ubx);
    for (i = 0; i < MPFC_NZ; ++i) {
        c->lbx[mpfc_z_index[i]] = c->params[i];
        c->ubx[mpfc_z_index[i]] = c->params[i];
    }
}

/* Controller._initial_guess: (x, theta) at every node, the middle of the input bounds */
static void initial_guess(mpfc_controller *c)
{
    int k, i;
    for (k = 0; k <= MPFC_N; ++k) {
        for (i = 0; i < MPFC_NZ; ++i) {
            c->guess[mpfc_z_index[k * MPFC_NZ + i]] = c->params[i];
        }
    }
    for (k = 0; k < MPFC_N; ++k) {
        for (i = 0; i < MPFC_NW; ++i) {
            c->guess[mpfc_w_index[k * MPFC_NW + i]] = c->w_mid[i];
        }
    }
}

/* ---- the projection (8a): mpfc.paths.projection.Projector._closest -------------------------- */

static int project(mpfc_controller *c, const double *y, int has_min, double theta_min, double *theta)
{
    const double a = MPFC_THETA_START, b = MPFC_THETA_END;
    double lo = has_min ? py_min(py_max(theta_min, a), b) : a;
    /* Projector._upper: theta_min + reach, or the first lap without theta_min */
    double hi = has_min ? (MPFC_HAS_REACH ? py_min(lo + MPFC_REACH, b) : b) : (MPFC_HAS_LAP ? py_min(a + MPFC_LAP, b) : b);
    double best = 0.0, left, right, t0, lo_l, lo_r, out[3];
    long start, first, last, cand, i;
    int j;
    /* numpy.searchsorted(theta, lo, side="left"): the first index with theta[i] >= lo */
    first = 0;
    last = MPFC_GRID;
    while (first < last) {
        long mid = first + (last - first) / 2;
        if (mpfc_grid_theta[mid] < lo) {
            first = mid + 1;
        } else {
            last = mid;
        }
    }
    start = first;
    cand = MPFC_GRID - 1;
    for (i = start; i < MPFC_GRID && mpfc_grid_theta[i] <= hi; ++i) { /* numpy.argmin: the first smallest distance */
        double d = 0.0;
        for (j = 0; j < MPFC_NPROJ; ++j) {
            double e = mpfc_grid_points[i * MPFC_NPROJ + j] - y[j];
            d = j == 0 ? e * e : d + e * e;
        }
        if (i == start || d < best) {
            best = d;
            cand = i;
        }
    }
    left = cand > 0 ? py_max(lo, mpfc_grid_theta[cand - 1]) : lo;
    right = cand + 1 < MPFC_GRID ? mpfc_grid_theta[cand + 1] : b;
    t0 = mpfc_grid_theta[cand];
    lo_l = py_max(left, lo);
    lo_r = py_min(py_max(right, lo), py_max(hi, lo_l));
    c->arg[0] = &t0;
    c->arg[1] = &lo_l;
    c->arg[2] = &lo_r;
    c->arg[3] = y;
    c->arg[4] = &lo;
    c->res[0] = &out[0];
    c->res[1] = &out[1];
    c->res[2] = &out[2];
    if (run(c, mpfc_gen_project) != MPFC_OK) {
        return MPFC_E_GENERATED;
    }
    /* with a lower limit, the constraint point itself may be closer than the cell's minimum */
    *theta = (has_min && out[2] <= out[1]) ? lo : out[0];
    /* Projector.keep_lap: on a closed path, a lap on its first stretch does not jump onto the
     * last (the constants are -inf and inf on an open path) */
    if (lo <= MPFC_LAP_HEAD && *theta > MPFC_LAP_TAIL) {
        *theta = lo;
    }
    return MPFC_OK;
}

/* Controller.initial_theta */
static int initial_theta(mpfc_controller *c, const double *x, double *theta)
{
    double y[MPFC_NY > 0 ? MPFC_NY : 1], yp[MPFC_NPROJ];
    int j;
    if (MPFC_PROJECTION_CARRY && c->has_theta) {
        *theta = np_clip(c->theta_carry, MPFC_THETA_START, MPFC_THETA_END);
        return MPFC_OK;
    }
#if MPFC_HAS_OUTPUT
    c->arg[0] = x;
    c->res[0] = y;
    if (run(c, mpfc_gen_output) != MPFC_OK) {
        return MPFC_E_GENERATED;
    }
#else
    memcpy(y, x, sizeof(double) * MPFC_NX);
#endif
    for (j = 0; j < MPFC_NPROJ; ++j) {
        yp[j] = y[mpfc_proj_index[j]];
    }
    return project(c, yp, c->has_theta, c->theta_prev, theta);
}

/* ---- the generated solver functions ------------------------------------------------- */

/* linearize(x, p, m) -> data, f, infeas, pr, du (riccati_qp.LinearizeOut); the scalars go to
 * info = (f, infeas, pr, du) */
static int linearize(mpfc_controller *c, const double *x, const double *p, const double *m, double *data)
{
    c->arg[0] = x;
    c->arg[1] = p;
    c->arg[2] = m;
    c->res[0] = data;
    c->res[1] = &c->info[0];
    c->res[2] = &c->info[1];
    c->res[3] = &c->info[2];
    c->res[4] = &c->info[3];
    return run(c, mpfc_gen_first);
}

/* linearize_shifted(x, p, data_prev) -> data, f, infeas (riccati_qp.ShiftedOut): linearize's
 * outputs, bit for bit, at x the shift of the point data_prev was made at; into c->data */
static int linearize_shifted(mpfc_controller *c, const double *x)
{
    memcpy(c->data_next, c->data, sizeof c->data_next); /* the input: the outputs overwrite c->data */
    c->arg[0] = x;
    c->arg[1] = c->params;
    c->arg[2] = c->data_next;
    c->res[0] = c->data;
    c->res[1] = &c->info[0];
    c->res[2] = &c->info[1];
    return run(c, mpfc_gen_shifted);
}

static int same_double(double a, double b) { return memcmp(&a, &b, sizeof a) == 0; }

/* RiccatiBackend._is_shift: whether x's stages 1 .. N-2 (and z_{N-1}) are, bit for bit,
 * stages 2 .. N-1 (and z_N) of c->x_lin, the point c->data was made at (the design
 * parameters never change in C, and an exported problem has no per-interval ones) */
static int is_shift(const mpfc_controller *c, const double *x)
{
    int k, i;
    if (!c->lin_valid || MPFC_N < 3) {
        return 0;
    }
    for (k = 1; k < MPFC_N; ++k) {
        for (i = 0; i < MPFC_NZ; ++i) {
            if (!same_double(x[mpfc_z_index[k * MPFC_NZ + i]], c->x_lin[mpfc_z_index[(k + 1) * MPFC_NZ + i]])) {
                return 0;
            }
        }
    }
    for (k = 1; k + 1 < MPFC_N; ++k) {
        for (i = 0; i < MPFC_NW; ++i) {
            if (!same_double(x[mpfc_w_index[k * MPFC_NW + i]], c->x_lin[mpfc_w_index[(k + 1) * MPFC_NW + i]])) {
                return 0;
            }
        }
    }
    return 1;
}

#if MPFC_BACKEND == MPFC_BACKEND_RTI
/* rti_preparation(x, p) -> data (riccati_qp.PreparationOut): the QP data alone */
static int rti_preparation(mpfc_controller *c, const double *x, const double *p)
{
    c->lin_valid = 0; /* c->data is no longer the SQP's */
    c->arg[0] = x;
    c->arg[1] = p;
    c->res[0] = c->data;
    return run(c, mpfc_gen_preparation);
}
#endif

/* iterate(x, p, data, ipm_start, warm) -> x_next, m, lam_x, lam_g, ipm_state, mu, slope,
 * lam_max, step, rho, ipm_iterations, f, infeas, pr, du, data_next (riccati_qp.IterateOut);
 * the scalars go to info = (mu, slope, lam_max, step, rho, f, infeas, pr, du, ipm_iterations).
 * Called again cold where a warm start leaves the QP unsolved (_warm_or_cold) */
static int sqp_iterate(mpfc_controller *c, const double *x, double warm)
{
    int pass;
    for (pass = 0; pass < 2; ++pass) {
        double use = pass == 0 ? warm : 0.0;
        c->arg[0] = x;
        c->arg[1] = c->params;
        c->arg[2] = c->data;
        c->arg[3] = c->ipm_work;
        c->arg[4] = &use;
        c->res[0] = c->x_next;
        c->res[1] = c->m;
        c->res[2] = c->lam_x;
        c->res[3] = c->lam_g;
        c->res[4] = c->ipm_new;
        c->res[5] = &c->info[0];  /* mu */
        c->res[6] = &c->info[1];  /* slope */
        c->res[7] = &c->info[2];  /* lam_max */
        c->res[8] = &c->info[3];  /* step */
        c->res[9] = &c->info[4];  /* rho */
        c->res[10] = &c->info[9]; /* ipm_iterations */
        c->res[11] = &c->info[5]; /* f, infeas, pr, du at x_next */
        c->res[12] = &c->info[6];
        c->res[13] = &c->info[7];
        c->res[14] = &c->info[8];
        c->res[15] = c->data_next;
        if (run(c, mpfc_gen_iterate) != MPFC_OK) {
            return MPFC_E_GENERATED;
        }
        if (!(use != 0.0) || (isfinite(c->info[0]) && c->info[0] <= MPFC_QP_MU_TOL)) {
            break;
        }
    }
    return MPFC_OK;
}

static int merit(mpfc_controller *c, const double *x, double *f, double *infeas)
{
    c->arg[0] = x;
    c->arg[1] = c->params;
    c->res[0] = f;
    c->res[1] = infeas;
    return run(c, mpfc_gen_merit);
}

typedef struct {
    int status;
    int iterations;
    int ipm_iterations;
    int shifted; /* the first linearization was linearize_shifted */
    int budget;  /* the step's iteration budget stopped it (RiccatiSettings.sqp_budget / ipm_budget) */
    double cost;
} solve_out;

/* RiccatiBackend.solve: the Gauss-Newton SQP from c->guess (cold interior point unless
 * c->ipm_valid); the result in c->x_next */
/* numpy.max(numpy.abs(v), initial=0.0) of v = a - b (b = NULL: of a), NaN propagating */
static double np_max_abs(const double *a, const double *b, long n)
{
    double m = 0.0;
    long i;
    for (i = 0; i < n; ++i) {
        double v = fabs(b ? a[i] - b[i] : a[i]);
        if (isnan(v) || v > m) {
            m = isnan(m) ? m : v;
        }
    }
    return m;
}

/* RiccatiBackend._at_round_off, its first half: whether the QP's step (x_next - x) is below
 * round-off (STEP_ROUND_OFF relative), so that it cannot move x any more */
static int step_at_round_off(const mpfc_controller *c, const double *x)
{
    return !(np_max_abs(c->x_next, x, MPFC_NV) > MPFC_STEP_ROUND_OFF * (1.0 + np_max_abs(x, NULL, MPFC_NV)));
}

/* ... and its second: the stationarity error passes tol_du scaled as IPOPT scales its dual
 * infeasibility, s_d = max(S_MAX, mean |multiplier|) / S_MAX, and ACCEPTABLE_DUAL_INF */
static int du_at_round_off(const mpfc_controller *c, double du)
{
    double sum = 0.0, s_d;
    long i;
    for (i = 0; i < MPFC_NV; ++i) {
        sum += fabs(c->lam_x[i]);
    }
    for (i = 0; i < MPFC_NLAMG; ++i) {
        sum += fabs(c->lam_g[i]);
    }
    s_d = py_max(MPFC_S_MAX, sum / (double)(MPFC_NV + MPFC_NLAMG)) / MPFC_S_MAX;
    return du <= MPFC_TOL_DU * s_d && du <= MPFC_ACCEPTABLE_DUAL_INF;
}

/* ... with at most max_iter SQP iterations (budget: the step's SQP budget, not max_iter), none
 * once the QPs took ipm_budget interior-point iterations (< 0: no such budget), and, when
 * capped, MPFC_MAX_TIME seconds */
/* RiccatiBackend.cold_du_scale: a cold start's stationarity test on the cost scaled as IPOPT
 * scales it (the largest gradient at the first point to MAX_GRADIENT) */
static double cold_du_scale(double gradient)
{
    if (!(isfinite(gradient) && gradient > MPFC_MAX_GRADIENT)) {
        return 1.0;
    }
    return MPFC_MAX_GRADIENT / gradient;
}

static int solve_sqp(mpfc_controller *c, int max_iter, int budget, int ipm_budget, int capped, int cold,
                     double t_start, solve_out *out)
{
    double *x = c->x_try; /* the current iterate */
    double f0, th0, nu = 0.0, warm, du_scale = 1.0;
    double hist_f[MPFC_MEMORY], hist_t[MPFC_MEMORY];
    long n_hist = 0;
    int it, i, status = MPFC_STATUS_MAX_ITER, iterations = 0;
    out->ipm_iterations = 0;
    out->budget = budget;
    bounds(c);
    for (i = 0; i < MPFC_NV; ++i) {
        x[i] = np_clip(c->guess[i], c->lbx[i], c->ubx[i]);
    }
    for (i = 0; i < MPFC_NZ; ++i) { /* _fix_initial, then clip: z0 = the parameters' */
        x[mpfc_z_index[i]] = np_clip(c->params[i], c->lbx[mpfc_z_index[i]], c->ubx[mpfc_z_index[i]]);
    }
    out->shifted = is_shift(c, x);
    c->lin_valid = 0;
    if (out->shifted ? linearize_shifted(c, x) != MPFC_OK : linearize(c, x, c->params, c->m_zero, c->data) != MPFC_OK) {
        return MPFC_E_GENERATED;
    }
    f0 = c->info[0];
    th0 = c->info[1];
    if (cold && !out->shifted) {
        du_scale = cold_du_scale(c->info[3]); /* linearize's du with zero multipliers: the gradient */
    }
    if (c->ipm_valid) {
        memcpy(c->ipm_work, c->ipm, sizeof c->ipm_work);
        warm = c->ipm_near ? MPFC_WARM_SHIFTED_NEAR : MPFC_WARM_NEXT_STEP;
    } else {
        memset(c->ipm_work, 0, sizeof c->ipm_work);
        warm = 0.0;
    }
    for (it = 1; it <= max_iter; ++it) {
        double mu, slope, lam_max, f1, th1, pr, du, phi0, dphi;
        int round_off;
        long h;
        iterations = it;
        if (sqp_iterate(c, x, warm) != MPFC_OK) {
            return MPFC_E_GENERATED;
        }
        mu = c->info[0];
        slope = c->info[1];
        lam_max = c->info[2];
        f1 = c->info[5];
        th1 = c->info[6];
        pr = c->info[7];
        du = c->info[8];
        out->ipm_iterations += (int)c->info[9];
        if (!(isfinite(mu) && isfinite(f1) && isfinite(du))) {
            status = MPFC_STATUS_NUMERICAL_ERROR;
            break;
        }
        memcpy(c->ipm_work, c->ipm_new, sizeof c->ipm_work);
        /* RiccatiBackend._next_warm: near the solution, the small push */
        warm = (c->info[3] <= MPFC_NEAR_STEP && lam_max <= MPFC_NEAR_LAM) ? MPFC_WARM_NEAR : MPFC_WARM_SQP;
        memcpy(c->ipm, c->ipm_new, sizeof c->ipm);
        c->ipm_valid = 1;
        nu = py_max(nu, 1.1 * lam_max);
        round_off = step_at_round_off(c, x); /* the QP's step from x, before x moves */
        /* non-monotone Armijo test on the l1 merit, against the largest of the last MEMORY */
        hist_f[n_hist % MPFC_MEMORY] = f0;
        hist_t[n_hist % MPFC_MEMORY] = th0;
        ++n_hist;
        phi0 = 0.0;
        for (h = n_hist > MPFC_MEMORY ? n_hist - MPFC_MEMORY : 0; h < n_hist; ++h) {
            double v = hist_f[h % MPFC_MEMORY] + nu * hist_t[h % MPFC_MEMORY];
            phi0 = (h == (n_hist > MPFC_MEMORY ? n_hist - MPFC_MEMORY : 0)) ? v : py_max(phi0, v);
        }
        dphi = py_min(slope - nu * th0, 0.0);
        if (f1 + nu * th1 <= phi0 + MPFC_ARMIJO * dphi + 1e-12 * fabs(phi0)) {
            memcpy(x, c->x_next, sizeof(double) * MPFC_NV);
            memcpy(c->data, c->data_next, sizeof c->data);
            f0 = f1;
            th0 = th1;
        } else { /* backtrack along the QP's step */
            double alpha = 1.0, d[MPFC_NV], xa[MPFC_NV];
            int b;
            for (i = 0; i < MPFC_NV; ++i) {
                d[i] = c->x_next[i] - x[i];
            }
            for (b = 0; b < MPFC_MAX_BACKTRACK; ++b) {
                double fa, tha;
                alpha *= MPFC_BACKTRACK;
                for (i = 0; i < MPFC_NV; ++i) {
                    xa[i] = x[i] + alpha * d[i];
                }
                if (merit(c, xa, &fa, &tha) != MPFC_OK) {
                    return MPFC_E_GENERATED;
                }
                if (fa + nu * tha <= phi0 + MPFC_ARMIJO * alpha * dphi) {
                    break;
                }
            }
            for (i = 0; i < MPFC_NV; ++i) {
                x[i] = x[i] + alpha * d[i];
            }
            if (linearize(c, x, c->params, c->m, c->data) != MPFC_OK) {
                return MPFC_E_GENERATED;
            }
            f0 = c->info[0];
            th0 = c->info[1];
            pr = c->info[2];
            du = c->info[3];
        }
        if (pr <= MPFC_TOL && du * du_scale <= MPFC_TOL_DU && mu <= MPFC_QP_MU_TOL) {
            status = MPFC_STATUS_SUCCESS;
            break;
        }
        if (pr <= MPFC_TOL && mu <= MPFC_QP_MU_TOL && round_off && du_at_round_off(c, du)) {
            status = MPFC_STATUS_ACCEPTABLE; /* converged to round-off */
            break;
        }
        if (ipm_budget >= 0 && out->ipm_iterations >= ipm_budget) {
            status = MPFC_STATUS_MAX_ITER; /* the step's iteration budget */
            out->budget = 1;
            break;
        }
        if (capped && MPFC_MAX_TIME > 0 && now() - t_start > MPFC_MAX_TIME) {
            status = MPFC_STATUS_TIME_LIMIT;
            break;
        }
    }
    if (status != MPFC_STATUS_MAX_ITER) {
        out->budget = 0;
    }
    c->ipm_near = warm == MPFC_WARM_NEAR; /* the last QP's step and multipliers were small */
    if (status != MPFC_STATUS_SUCCESS && status != MPFC_STATUS_ACCEPTABLE) {
        c->ipm_valid = 0; /* the next step starts its interior point cold */
    }
    memcpy(c->x_next, x, sizeof(double) * MPFC_NV);
    memcpy(c->x_lin, x, sizeof c->x_lin); /* c->data is the linearization at x */
    c->lin_valid = 1;
    out->status = status;
    out->iterations = iterations;
    out->cost = f0;
    return MPFC_OK;
}

#if MPFC_BACKEND == MPFC_BACKEND_RTI
/* the point the real-time iteration linearizes at: the shifted plan, inside the bounds where
 * they are finite (z0 stays the prediction) */
static void rti_point(mpfc_controller *c)
{
    int i;
    for (i = 0; i < MPFC_NV; ++i) {
        int is_free = isfinite(c->lbx0[i]) && c->lbx0[i] < c->ubx0[i];
        c->xg[i] = is_free ? np_clip(c->guess[i], c->lbx0[i], c->ubx0[i]) : c->guess[i];
    }
}

/* rti_feedback(x, p, data, ipm_start, warm) -> x_next, lam_x, lam_g, ipm_state, f, mu, step, rho,
 * ipm_iterations (riccati_qp.FeedbackOut); the scalars go to info = (mu, step, rho, n, f).
 * Called again cold where a warm start leaves the QP unsolved */
static int rti_feedback(mpfc_controller *c, const double *x, const double *p)
{
    int pass;
    for (pass = 0; pass < 2; ++pass) {
        double use = pass == 0 ? c->ipm_warm : 0.0;
        c->arg[0] = x;
        c->arg[1] = p;
        c->arg[2] = c->data;
        c->arg[3] = c->ipm;
        c->arg[4] = &use;
        c->res[0] = c->x_next;
        c->res[1] = c->lam_x;
        c->res[2] = c->lam_g;
        c->res[3] = c->ipm_new;
        c->res[4] = &c->info[4]; /* f: the cost of the returned plan */
        c->res[5] = &c->info[0]; /* mu */
        c->res[6] = &c->info[1]; /* step */
        c->res[7] = &c->info[2]; /* rho */
        c->res[8] = &c->info[3]; /* ipm_iterations */
        if (run(c, mpfc_gen_feedback) != MPFC_OK) {
            return MPFC_E_GENERATED;
        }
        if (!(use != 0.0) || (isfinite(c->info[0]) && c->info[0] <= MPFC_QP_MU_TOL)) {
            break;
        }
    }
    return MPFC_OK;
}

#if !MPFC_RTI_SENSITIVITY
/* RiccatiRtiBackend.solve after its first linearization (done by mpfc_prepare) */
static int solve_rti(mpfc_controller *c, solve_out *out)
{
    double *xd = c->xg;
    int r, status = MPFC_STATUS_SUCCESS, iterations = 0;
    out->ipm_iterations = 0;
    out->shifted = 0;
    out->budget = 0;
    out->cost = NAN;
    for (r = 1; r <= MPFC_RTI_ITERATIONS; ++r) {
        double mu, step;
        int ok;
        iterations = r;
        if (r > 1 && rti_preparation(c, xd, c->params) != MPFC_OK) {
            return MPFC_E_GENERATED;
        }
        if (rti_feedback(c, xd, c->params) != MPFC_OK) {
            return MPFC_E_GENERATED;
        }
        mu = c->info[0];
        step = c->info[1];
        out->cost = c->info[4];
        out->ipm_iterations += (int)c->info[3];
        ok = isfinite(mu) && isfinite(step) && mu <= MPFC_QP_MU_TOL;
        if (ok) {
            memcpy(c->ipm, c->ipm_new, sizeof c->ipm);
            c->ipm_warm = MPFC_WARM_NEXT_STEP;
        } else {
            c->ipm_warm = 0.0;
        }
        if (!(isfinite(mu) && isfinite(step))) {
            status = MPFC_STATUS_NUMERICAL_ERROR;
            break;
        }
        memcpy(xd, c->x_next, sizeof(double) * MPFC_NV);
        if (mu > MPFC_QP_MU_TOL) {
            status = MPFC_STATUS_MAX_ITER;
            break;
        }
        if (step <= MPFC_RTI_TOLERANCE) {
            break;
        }
    }
    memcpy(c->x_next, xd, sizeof(double) * MPFC_NV);
    out->status = status;
    out->iterations = iterations;
    return MPFC_OK;
}
#endif

#if MPFC_RTI_SENSITIVITY || MPFC_RTI_FAST
/* RiccatiRtiBackend.prepare with rti_feedback="sensitivity", or "qp" with its forward pass
 * (in mpfc_prepare, after rti_point): the predicted parameters (the plan's initial state;
 * theta as the feedback will project it, as Controller.prepare passes them), the QP data,
 * the QP for them, its gains */
static int prepare_sensitivity(mpfc_controller *c)
{
    double theta, mu, step;
    int i, rc;
    memcpy(c->p_pred, c->params, sizeof c->p_pred); /* the design parameters d */
    for (i = 0; i < MPFC_NZ; ++i) {
        c->p_pred[i] = c->xg[mpfc_z_index[i]];
    }
    rc = initial_theta(c, c->p_pred, &theta);
    if (rc != MPFC_OK) {
        return rc;
    }
    c->p_pred[MPFC_NX] = isfinite(theta) ? theta : c->xg[mpfc_z_index[MPFC_NX]];
    if (rti_preparation(c, c->xg, c->p_pred) != MPFC_OK) {
        return MPFC_E_GENERATED;
    }
    if (rti_feedback(c, c->xg, c->p_pred) != MPFC_OK) {
        return MPFC_E_GENERATED;
    }
    mu = c->info[0];
    step = c->info[1];
    c->prep_ipm = (int)c->info[3];
    if (isfinite(mu) && isfinite(step) && mu <= MPFC_QP_MU_TOL) {
        memcpy(c->ipm, c->ipm_new, sizeof c->ipm);
        /* the next QP: the next step's (shifted); with the forward pass, this step's for the
         * measured state where the pass does not solve it (as given) */
        c->ipm_warm = MPFC_RTI_FAST ? MPFC_WARM_SQP : MPFC_WARM_NEXT_STEP;
    } else {
        c->ipm_warm = 0.0;
    }
    if (!(isfinite(mu) && isfinite(step))) {
        c->prep_status = MPFC_STATUS_NUMERICAL_ERROR;
        c->prep_cost = NAN;
        memcpy(c->x_qp, c->xg, sizeof c->x_qp);
        return MPFC_OK;
    }
    c->prep_status = mu > MPFC_QP_MU_TOL ? MPFC_STATUS_MAX_ITER : MPFC_STATUS_SUCCESS;
    c->prep_cost = c->info[4]; /* the cost of the prepared plan (the moved one's is not evaluated) */
    memcpy(c->x_qp, c->x_next, sizeof c->x_qp);
    c->arg[0] = c->data;
    c->arg[1] = c->ipm_new;
    c->res[0] = c->gains;
    return run(c, mpfc_gen_gains);
}

#endif

#if MPFC_RTI_FAST
/* RiccatiRtiBackend._fast_feedback: the prepared QP's solution moved to the measured state
 * along its gains (fast(x, p, data, ipm_state, K, plan, dz0) -> x_next, ipm_next, f, mu,
 * ratio; riccati_qp.FastOut), kept where it solves the QP (no row changes activity); else
 * (and where the prepared QP was not solved) the QP by the interior point, as solve_rti */
static int solve_fast(mpfc_controller *c, solve_out *out)
{
    double dz0[MPFC_NZ];
    int i, same = c->prep_status == MPFC_STATUS_SUCCESS, rc;
    for (i = MPFC_NZ; i < MPFC_NP && same; ++i) {
        same = same_double(c->params[i], c->p_pred[i]);
    }
    if (same) {
        for (i = 0; i < MPFC_NZ; ++i) {
            dz0[i] = c->params[i] - c->p_pred[i];
        }
        c->arg[0] = c->xg;
        c->arg[1] = c->params;
        c->arg[2] = c->data;
        c->arg[3] = c->ipm;
        c->arg[4] = c->gains;
        c->arg[5] = c->x_qp;
        c->arg[6] = dz0;
        c->res[0] = c->x_next;
        c->res[1] = c->ipm_new;
        c->res[2] = &c->info[4]; /* f */
        c->res[3] = &c->info[0]; /* mu */
        c->res[4] = &c->info[1]; /* ratio */
        if (run(c, mpfc_gen_fast) != MPFC_OK) {
            return MPFC_E_GENERATED;
        }
        if (isfinite(c->info[0]) && c->info[0] <= MPFC_QP_MU_TOL && c->info[1] <= MPFC_TAU) {
            memcpy(c->ipm, c->ipm_new, sizeof c->ipm);
            c->ipm_warm = MPFC_WARM_NEXT_STEP;
            out->status = MPFC_STATUS_SUCCESS;
            out->shifted = 0;
            out->budget = 0;
            out->iterations = 1;
            out->ipm_iterations = c->prep_ipm;
            out->cost = c->info[4];
            return MPFC_OK;
        }
    }
    rc = solve_rti(c, out);
    out->ipm_iterations += c->prep_ipm;
    return rc;
}
#endif

#if MPFC_RTI_SENSITIVITY
/* ... and after it: the prepared solution moved along the gains by dz0 = measured - predicted */
static int solve_sensitivity(mpfc_controller *c, solve_out *out)
{
    double dz0[MPFC_NZ];
    int i;
    out->status = c->prep_status;
    out->shifted = 0;
    out->budget = 0;
    out->iterations = 1;
    out->ipm_iterations = c->prep_ipm;
    out->cost = c->prep_cost;
    if (c->prep_status == MPFC_STATUS_NUMERICAL_ERROR) {
        memcpy(c->x_next, c->x_qp, sizeof c->x_qp);
        return MPFC_OK;
    }
    for (i = 0; i < MPFC_NZ; ++i) {
        dz0[i] = c->params[i] - c->p_pred[i];
    }
    c->arg[0] = c->x_qp;
    c->arg[1] = c->data;
    c->arg[2] = c->gains;
    c->arg[3] = dz0;
    c->res[0] = c->x_next;
    return run(c, mpfc_gen_correct);
}
#endif
#endif

/* ---- the failure policy --------------------------------------------------------------- */

#if MPFC_SAFE_BRAKE
/* mpfc.problem.viability.BrakingStop(x): every chain of integrators to rest (its bounds and
 * chains are the exported BrakingStop's), the other inputs nearest zero */
static void braking_stop(const double *x, double *u)
{
    const double T = MPFC_BRAKE_DT;
    int j;
    for (j = 0; j < MPFC_NU; ++j) {
        u[j] = np_clip(0.0, mpfc_brake_u_lb[j], mpfc_brake_u_ub[j]);
    }
    for (j = 0; j < MPFC_NCHAINS; ++j) {
        int k = mpfc_chain_input[j];
        double lo = mpfc_brake_u_lb[k], hi = mpfc_brake_u_ub[k], want;
        if (mpfc_chain_length[j] == 2) {
            want = -x[mpfc_chain_last[j]] / T;
        } else {
            int sa = mpfc_chain_last[j];
            double v = x[mpfc_chain_before[j]], a = x[sa], brake, a_max, a_ref, j0, j1, a1;
            brake = v < 0 ? hi : -lo;
            a_max = py_min(fabs(mpfc_brake_x_lb[sa]), fabs(mpfc_brake_x_ub[sa]));
            a_ref = isfinite(brake) ? -copysign(py_min(a_max, sqrt(2.0 * brake * fabs(v))), v) : 0.0;
            want = (a_ref - a) / T;
            /* near rest: the two-step deadbeat law where its inputs and acceleration are admissible */
            j0 = -(v / pow(T, 2.0) + 1.5 * a / T);
            j1 = v / pow(T, 2.0) + 0.5 * a / T;
            a1 = -v / T - 0.5 * a;
            if (lo <= py_min(j0, j1) && py_max(j0, j1) <= hi && fabs(a1) <= a_max) {
                want = j0;
            }
        }
        u[k] = py_min(py_max(want, lo), hi);
    }
}
#endif

/* PolicyState.safe: the admissible stage input nearest zero, clip(0, lb, ub); with the braking
 * stop (MPFC_SAFE_BRAKE) its inputs u instead, clipped to the stage bounds (where finite) */
static void safe_input(const mpfc_controller *c, const double *x, double *w)
{
    int i;
    for (i = 0; i < MPFC_NW; ++i) {
        w[i] = np_clip(0.0, c->w_lb[i], c->w_ub[i]);
    }
#if MPFC_SAFE_BRAKE
    {
        double u[MPFC_NU];
        braking_stop(x, u);
        if (all_finite(u, MPFC_NU)) {
            for (i = 0; i < MPFC_NU; ++i) {
                w[i] = np_clip(u[i], c->w_lb[i], c->w_ub[i]);
            }
        }
    }
#else
    (void)x;
#endif
}

/* mpfc.control.policy's rules after the solve: keep a converged plan; after a failure apply the
 * previous plan shifted by its age while age <= MPFC_PLAN_STEPS, else the admissible input
 * nearest zero (safe stop); count consecutive failures (MPFC_COLD_START_AFTER of them make
 * the next solve a cold start, see mpfc_feedback). `xo` is the solve's decision
 * vector; fills c->x_out (the reported prediction) and c->applied (the input plan). */
static int apply_policy(mpfc_controller *c, int status, const double *xo, const double *x, mpfc_info *info)
{
    int ok = status == MPFC_STATUS_SUCCESS || status == MPFC_STATUS_ACCEPTABLE;
    int i, k;
    for (i = 0; i < MPFC_NV; ++i) {
        c->x_out[i] = isfinite(xo[i]) ? xo[i] : c->guess[i];
    }
    info->fallback = 0;
    info->source = MPFC_FROM_SOLVER;
    if (ok) {
        memcpy(c->x_opt, c->x_out, sizeof c->x_opt);
        c->has_opt = 1;
        for (k = 0; k < MPFC_N; ++k) { /* interior-point iterates may sit ~tol outside */
            for (i = 0; i < MPFC_NW; ++i) {
                double wv = c->x_out[mpfc_w_index[k * MPFC_NW + i]];
                c->plan[k * MPFC_NW + i] = np_clip(wv, c->w_lb[i], c->w_ub[i]);
            }
        }
        c->plan_age = 0;
        c->has_plan = 1;
        c->failures = 0;
        memcpy(c->applied, c->plan, sizeof c->applied);
        return MPFC_OK;
    }
    info->fallback = 1;
    c->failures += 1;
    if (c->has_plan) {
        c->plan_age += 1;
    }
    if (c->has_plan && c->plan_age <= MPFC_PLAN_STEPS * MPFC_TICKS) {
        int from = c->plan_age / MPFC_TICKS; /* the plan's row: its age counts control periods */
        for (k = 0; k < MPFC_N; ++k) {
            int src = from + k < MPFC_N ? from + k : MPFC_N - 1;
            memcpy(&c->applied[k * MPFC_NW], &c->plan[src * MPFC_NW], sizeof(double) * MPFC_NW);
        }
        info->source = MPFC_FROM_SHIFTED_PLAN;
        if (c->has_opt) { /* the shifted plan stays the next warm start */
            double tmp[MPFC_NV];
            if (shift(c, c->x_opt, tmp) != MPFC_OK) {
                return MPFC_E_GENERATED;
            }
            memcpy(c->x_opt, tmp, sizeof tmp);
        }
    } else {
        double w[MPFC_NW];
        safe_input(c, x, w);
        for (k = 0; k < MPFC_N; ++k) {
            memcpy(&c->applied[k * MPFC_NW], w, sizeof w);
        }
        info->source = MPFC_FROM_SAFE_STOP;
    }
    return MPFC_OK;
}

/* The largest slack of each soft group in the reported plan (0 without any; NaN after a
 * failed solve), as Controller's ControlStep.slack. */
static void soft_slacks(const mpfc_controller *c, mpfc_info *info)
{
    int g, i;
    for (g = 0; g < MPFC_NSOFT; ++g) {
        double s = 0.0;
        for (i = mpfc_slack_start[g]; i < mpfc_slack_start[g + 1]; ++i) {
            double v = c->x_out[mpfc_slack_index[i]];
            s = v > s ? v : s;
        }
        info->slack[g] = info->fallback ? NAN : s;
    }
    if (MPFC_NSOFT == 0) {
        info->slack[0] = 0.0;
    }
}

/* ---- the API -------------------------------------------------------------------------- */

int mpfc_init(mpfc_controller *c)
{
    memset(c, 0, sizeof *c);
    memcpy(c->lbx0, mpfc_lbx, sizeof c->lbx0);
    memcpy(c->ubx0, mpfc_ubx, sizeof c->ubx0);
    memcpy(c->w_lb, mpfc_w_lb, sizeof c->w_lb);
    memcpy(c->w_ub, mpfc_w_ub, sizeof c->w_ub);
    memcpy(c->w_mid, mpfc_w_mid, sizeof c->w_mid);
    memcpy(c->u_lb, mpfc_u_lb, sizeof c->u_lb);
    memcpy(c->u_ub, mpfc_u_ub, sizeof c->u_ub);
    memcpy(c->params + MPFC_D_START, mpfc_design, sizeof(double) * (MPFC_NP - MPFC_D_START));
    mpfc_reset(c);
    return MPFC_OK;
}

/* Transcription.apply: the bounds held in d, where the exported ones are finite (which are
 * finite is structure), on stages 1..N of z and 0..N-1 of w */
static void apply_bounds(double *base, const double *table, const int *at, const int *index, int n, int first,
                         int last, const double *d, double *stage)
{
    int k, i;
    for (i = 0; i < n; ++i) {
        if (at[i] < 0 || !isfinite(table[i])) {
            continue;
        }
        if (stage != NULL) {
            stage[i] = d[at[i]];
        }
        for (k = first; k <= last; ++k) {
            base[index[k * n + i]] = d[at[i]];
        }
    }
}

int mpfc_set_design(mpfc_controller *c, const double *d)
{
    int i;
    if (!all_finite(d, MPFC_ND)) {
        return MPFC_E_INPUT;
    }
    memcpy(c->params + MPFC_D_START, d, sizeof(double) * (MPFC_NP - MPFC_D_START));
    apply_bounds(c->lbx0, mpfc_z_lb, mpfc_design_z_lb, mpfc_z_index, MPFC_NZ, 1, MPFC_N, d, NULL);
    apply_bounds(c->ubx0, mpfc_z_ub, mpfc_design_z_ub, mpfc_z_index, MPFC_NZ, 1, MPFC_N, d, NULL);
    apply_bounds(c->lbx0, mpfc_w_lb, mpfc_design_w_lb, mpfc_w_index, MPFC_NW, 0, MPFC_N - 1, d, c->w_lb);
    apply_bounds(c->ubx0, mpfc_w_ub, mpfc_design_w_ub, mpfc_w_index, MPFC_NW, 0, MPFC_N - 1, d, c->w_ub);
    for (i = 0; i < MPFC_NW; ++i) { /* Controller._initial_guess: the middle of the stage bounds */
        double lo = isfinite(c->w_lb[i]) ? c->w_lb[i] : 0.0, hi = isfinite(c->w_ub[i]) ? c->w_ub[i] : 0.0;
        c->w_mid[i] = 0.5 * (lo + hi);
    }
    for (i = 0; i < MPFC_NU; ++i) { /* the model's input bounds are the stage's */
        c->u_lb[i] = c->w_lb[i];
        c->u_ub[i] = c->w_ub[i];
    }
    return MPFC_OK;
}

int mpfc_set_in_flight(mpfc_controller *c, const double *u)
{
#if MPFC_INPUT_DELAY > 0
    if (!all_finite(u, MPFC_INPUT_DELAY * MPFC_NU)) {
        return MPFC_E_INPUT;
    }
    memcpy(c->in_flight, u, sizeof c->in_flight);
    return MPFC_OK;
#else
    (void)c;
    return u == NULL ? MPFC_OK : MPFC_E_INPUT;
#endif
}

void mpfc_reset(mpfc_controller *c)
{
    c->has_opt = 0;
    c->has_plan = 0;
    c->plan_age = 0;
    c->failures = 0;
    c->has_theta = 0;
    c->theta_prev = 0.0;
    c->theta_carry = 0.0;
    c->step = 0;
    c->ipm_valid = 0;
    c->ipm_warm = 0.0;
    c->lin_valid = 0;
    memset(c->ipm, 0, sizeof c->ipm);
    c->prepared = 0;
    c->prepare_time = 0.0;
    c->inject = -1;
#if MPFC_INPUT_DELAY > 0
    { /* DelayPredictor.reset: the inputs in flight are the admissible input nearest zero */
        int k, i;
        for (k = 0; k < MPFC_INPUT_DELAY; ++k) {
            for (i = 0; i < MPFC_NU; ++i) {
                c->in_flight[k * MPFC_NU + i] = np_clip(0.0, c->u_lb[i], c->u_ub[i]);
            }
        }
    }
#endif
}

int mpfc_prepare(mpfc_controller *c)
{
    double t0 = now();
    c->prepared = 0;
    if (!c->has_opt || c->failures >= MPFC_COLD_START_AFTER) { /* nothing to prepare: a cold start */
        c->prepare_time = now() - t0;
        return MPFC_OK;
    }
    if (shift(c, c->x_opt, c->guess) != MPFC_OK) {
        return MPFC_E_GENERATED;
    }
#if MPFC_BACKEND == MPFC_BACKEND_RTI
#if MPFC_RTI_SENSITIVITY || MPFC_RTI_FAST
    rti_point(c);
    if (prepare_sensitivity(c) != MPFC_OK) {
        return MPFC_E_GENERATED;
    }
#else
    {
        double p[MPFC_NP];
        int i;
        rti_point(c);
        /* the linearization does not depend on the measured initial state (only the QP's
         * dz_0 does): pass the predicted one */
        memcpy(p, c->params, sizeof p);
        for (i = 0; i < MPFC_NZ; ++i) {
            p[i] = c->xg[mpfc_z_index[i]];
        }
        if (rti_preparation(c, c->xg, p) != MPFC_OK) {
            return MPFC_E_GENERATED;
        }
    }
#endif
#endif
    c->prepared = 1;
    c->prepare_time = now() - t0;
    return MPFC_OK;
}

int mpfc_feedback(mpfc_controller *c, const double *x_measured, double t, double *u, mpfc_info *info)
{
    double t0 = now(), theta, t_solve, prep = 0.0;
    const double *x = x_measured;
    mpfc_info local;
    solve_out out;
    int i, rc, cold;
#if MPFC_INPUT_DELAY > 0
    double x_ahead[MPFC_NX];
#endif
    (void)t; /* path following: the time does not enter the OCP */
    if (info == NULL) {
        info = &local;
    }
    if (!all_finite(x, MPFC_NX)) {
        return MPFC_E_INPUT;
    }
#if MPFC_INPUT_DELAY > 0
    /* DelayPredictor.ahead: the state when this input acts, the model run over the inputs in flight */
    c->arg[0] = x_measured;
    c->arg[1] = c->in_flight;
    c->res[0] = x_ahead;
    if (run(c, mpfc_gen_delay) != MPFC_OK) {
        return MPFC_E_GENERATED;
    }
    x = x_ahead;
    if (!all_finite(x, MPFC_NX)) {
        return MPFC_E_INPUT;
    }
#endif
    cold = !c->has_opt || c->failures >= MPFC_COLD_START_AFTER;
    if (cold) { /* a fresh controller's solve from this state: forget the solution and theta */
        c->has_opt = 0;
        c->has_theta = 0;
    }
    rc = initial_theta(c, x, &theta);
    if (rc != MPFC_OK) {
        return rc;
    }
    for (i = 0; i < MPFC_NX; ++i) {
        c->params[i] = x[i];
    }
    c->params[MPFC_NX] = theta;
    if (!all_finite(c->params, MPFC_NP)) {
        return MPFC_E_INPUT;
    }
    if (!cold && !c->prepared) {
        rc = mpfc_prepare(c);
        if (rc != MPFC_OK) {
            return rc;
        }
        prep = c->prepare_time; /* prepared after the measurement: part of this feedback */
    }
    t_solve = now();
    if (cold) {
        int keep = c->ipm_valid;
        initial_guess(c);
        c->ipm_valid = 0;
        rc = solve_sqp(c, MPFC_FIRST_MAX_ITER, 0, -1, c->step > 0, 1, t_solve, &out);
#if MPFC_BACKEND == MPFC_BACKEND_RTI
        c->ipm_warm = 0.0; /* the next real-time iteration starts its interior point cold */
        c->ipm_valid = keep;
#else
        (void)keep;
#endif
    } else {
#if MPFC_BACKEND == MPFC_BACKEND_RTI && MPFC_RTI_SENSITIVITY
        rc = solve_sensitivity(c, &out);
#elif MPFC_BACKEND == MPFC_BACKEND_RTI && MPFC_RTI_FAST
        rc = solve_fast(c, &out);
#elif MPFC_BACKEND == MPFC_BACKEND_RTI
        rc = solve_rti(c, &out);
#else
        rc = solve_sqp(c, MPFC_STEP_MAX_ITER, MPFC_STEP_MAX_ITER < MPFC_MAX_ITER, MPFC_IPM_BUDGET, 1, 0, t_solve, &out);
#endif
    }
    if (rc != MPFC_OK) {
        return rc;
    }
    c->prepared = 0;
    info->solve_time = now() - t_solve + (cold ? 0.0 : c->prepare_time);
    if (c->inject >= 0) {
        out.status = c->inject;
        c->inject = -1;
    }
    if ((out.status == MPFC_STATUS_SUCCESS || out.status == MPFC_STATUS_ACCEPTABLE) && !all_finite(c->x_next, MPFC_NV)) {
        out.status = MPFC_STATUS_NUMERICAL_ERROR;
    }
    /* the real-time cap, as Controller._solve: not on the first step (the cold solve before the loop) */
    if ((out.status == MPFC_STATUS_SUCCESS || out.status == MPFC_STATUS_ACCEPTABLE) && MPFC_MAX_TIME > 0 &&
        c->step > 0 && info->solve_time > MPFC_MAX_TIME) {
        out.status = MPFC_STATUS_TIME_LIMIT;
    }
    rc = apply_policy(c, out.status, c->x_next, x, info);
    if (rc != MPFC_OK) {
        return rc;
    }
    for (i = 0; i < MPFC_NU; ++i) {
        u[i] = np_clip(c->applied[i], c->u_lb[i], c->u_ub[i]);
    }
#if MPFC_INPUT_DELAY > 0
    /* DelayPredictor.sent: the oldest input in flight is the plant's now, this one the newest */
    memmove(c->in_flight, c->in_flight + MPFC_NU, sizeof(double) * (MPFC_INPUT_DELAY - 1) * MPFC_NU);
    memcpy(c->in_flight + (MPFC_INPUT_DELAY - 1) * MPFC_NU, u, sizeof(double) * MPFC_NU);
#endif
    info->status = out.status;
    info->cold = cold;
    info->iterations = out.iterations;
    info->ipm_iterations = out.ipm_iterations;
    info->shifted = out.shifted;
    info->budget = out.budget;
    info->theta = theta;
    info->v = c->applied[MPFC_NU];
    info->cost = (out.status == MPFC_STATUS_SUCCESS || out.status == MPFC_STATUS_ACCEPTABLE) ? out.cost : NAN;
    info->prepare_time = cold ? 0.0 : c->prepare_time;
    soft_slacks(c, info);
    (void)prep;
    c->theta_prev = theta;
    c->theta_carry = info->fallback ? theta : c->x_out[mpfc_z_index[MPFC_NZ + MPFC_NX]];
    c->has_theta = 1;
    c->step += 1;
    info->feedback_time = now() - t0;
    return MPFC_OK;
}

void mpfc_prediction(const mpfc_controller *c, double *z, double *w)
{
    int k, i;
    if (z != NULL) {
        for (k = 0; k <= MPFC_N; ++k) {
            for (i = 0; i < MPFC_NZ; ++i) {
                z[k * MPFC_NZ + i] = c->x_out[mpfc_z_index[k * MPFC_NZ + i]];
            }
        }
    }
    if (w != NULL) {
        memcpy(w, c->applied, sizeof c->applied);
    }
}

const char *mpfc_status_name(int status)
{
    static const char *names[] = {"success", "acceptable", "max_iter", "time_limit",
                                  "infeasible", "numerical_error", "failed"};
    return (status >= 0 && status <= MPFC_STATUS_FAILED) ? names[status] : "unknown";
}

size_t mpfc_state_bytes(void) { return sizeof(mpfc_controller); }

void mpfc_inject_failure(mpfc_controller *c, int status) { c->inject = status; }
