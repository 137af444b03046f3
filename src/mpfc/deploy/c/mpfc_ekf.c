/* mpfc exported controller: the extended Kalman filter (see mpfc_ekf.h).
 *
 * mpfc_ekf_update is mpfc.estimation.ExtendedKalmanFilter.update, branch for branch: a
 * measurement with a non-finite entry is not used (the prediction, PREDICTED); a correction
 * whose numbers are not finite is dropped for the prediction with the covariance reset to P0
 * (FAILED); a prediction that is itself not finite keeps the last estimate (FAILED).
 */
#include "mpfc_ekf.h"

#include <math.h>
#include <string.h>

#include "mpfc_generated.h"

#if MPFC_HAS_EKF

#define EKF_NN (MPFC_EKF_N * MPFC_EKF_N)

static int finite(const double *v, int n)
{
    int i;
    for (i = 0; i < n; ++i) {
        if (!isfinite(v[i])) {
            return 0;
        }
    }
    return 1;
}

typedef int (*ekf_fn)(const double **arg, double **res, long long int *iw, double *w, int mem);

static int call(mpfc_ekf *e, ekf_fn f)
{
    return f(e->arg, e->res, e->iw, e->w, 0) == 0 ? MPFC_OK : MPFC_E_GENERATED;
}

static void commit(mpfc_ekf *e, const double *xa, const double *P)
{
    if (xa != e->xa) {
        memcpy(e->xa, xa, sizeof e->xa);
    }
    if (P != e->P) {
        memcpy(e->P, P, sizeof e->P);
    }
}

/* predict (xa, P, u, p, Q, U) -> (xa_pred, P_pred) */
static int predict(mpfc_ekf *e, const double *u)
{
    e->arg[0] = e->xa;
    e->arg[1] = e->P;
    e->arg[2] = u;
    e->arg[3] = mpfc_ekf_p;
    e->arg[4] = mpfc_ekf_Q;
    e->arg[5] = mpfc_ekf_U;
    e->res[0] = e->xa_pred;
    e->res[1] = e->P_pred;
    return call(e, mpfc_gen_ekf_predict);
}

/* ExtendedKalmanFilter._predicted: the prediction only (u NULL or the first sample: none) */
static int predicted(mpfc_ekf *e, const double *u)
{
    int first = e->first || u == NULL;
    e->first = 0;
    if (first) {
        return MPFC_EKF_PREDICTED;
    }
    if (predict(e, u) != MPFC_OK) {
        return MPFC_E_GENERATED;
    }
    if (finite(e->xa_pred, MPFC_EKF_N) && finite(e->P_pred, EKF_NN)) {
        commit(e, e->xa_pred, e->P_pred);
        return MPFC_EKF_PREDICTED;
    }
    commit(e, e->xa, mpfc_ekf_P0);
    return MPFC_EKF_FAILED;
}

int mpfc_ekf_predict(mpfc_ekf *e, const double *u)
{
    e->pending = 0;
    if (e->first || u == NULL) {
        return MPFC_OK;
    }
    if (predict(e, u) != MPFC_OK) {
        return MPFC_E_GENERATED;
    }
    memcpy(e->u_pending, u, sizeof e->u_pending);
    e->pending = 1;
    return MPFC_OK;
}

int mpfc_ekf_update(mpfc_ekf *e, const double *y, const double *u)
{
    int first, ahead = e->pending && u != NULL && memcmp(e->u_pending, u, sizeof e->u_pending) == 0;
    e->pending = 0;
    if (!finite(y, MPFC_EKF_NY)) {
        return predicted(e, u);
    }
    first = e->first || u == NULL;
    e->first = 0;
    e->arg[0] = e->xa;
    e->arg[1] = e->P;
    e->res[0] = e->xa_post;
    e->res[1] = e->P_post;
    if (first || ahead) { /* correct (xa, P, y, R) -> (xa_post, P_post); ahead: of mpfc_ekf_predict's prediction */
        if (ahead) {
            e->arg[0] = e->xa_pred;
            e->arg[1] = e->P_pred;
        }
        e->arg[2] = y;
        e->arg[3] = mpfc_ekf_R;
        if (call(e, mpfc_gen_ekf_correct) != MPFC_OK) {
            return MPFC_E_GENERATED;
        }
    } else { /* step (xa, P, u, p, Q, U, y, R) -> (xa_post, P_post, xa_pred, P_pred) */
        e->arg[2] = u;
        e->arg[3] = mpfc_ekf_p;
        e->arg[4] = mpfc_ekf_Q;
        e->arg[5] = mpfc_ekf_U;
        e->arg[6] = y;
        e->arg[7] = mpfc_ekf_R;
        e->res[2] = e->xa_pred;
        e->res[3] = e->P_pred;
        if (call(e, mpfc_gen_ekf_step) != MPFC_OK) {
            return MPFC_E_GENERATED;
        }
    }
    if (finite(e->xa_post, MPFC_EKF_N) && finite(e->P_post, EKF_NN)) {
        commit(e, e->xa_post, e->P_post);
        return MPFC_EKF_CORRECTED;
    }
    if (!first && finite(e->xa_pred, MPFC_EKF_N)) {
        commit(e, e->xa_pred, mpfc_ekf_P0);
        return MPFC_EKF_FAILED;
    }
    commit(e, e->xa, mpfc_ekf_P0);
    return MPFC_EKF_FAILED;
}

int mpfc_ekf_init(mpfc_ekf *e)
{
    memset(e, 0, sizeof *e);
    mpfc_ekf_reset(e, NULL, NULL);
    return MPFC_OK;
}

void mpfc_ekf_reset(mpfc_ekf *e, const double *x0_hat, const double *d0_hat)
{
    int i;
    for (i = 0; i < MPFC_NX; ++i) {
        e->xa[i] = x0_hat != NULL ? x0_hat[i] : 0.0;
    }
    for (i = 0; i < MPFC_EKF_ND; ++i) {
        e->xa[MPFC_NX + i] = d0_hat != NULL ? d0_hat[i] : 0.0;
    }
    memcpy(e->P, mpfc_ekf_P0, sizeof e->P);
    e->first = 1;
    e->has_u = 0;
    e->pending = 0;
}

void mpfc_ekf_estimate(const mpfc_ekf *e, double *x_hat, double *d_hat, double *P)
{
    if (x_hat != NULL) {
        memcpy(x_hat, e->xa, sizeof(double) * MPFC_NX);
    }
    if (d_hat != NULL && MPFC_EKF_ND > 0) {
        memcpy(d_hat, e->xa + MPFC_NX, sizeof(double) * MPFC_EKF_ND);
    }
    if (P != NULL) {
        memcpy(P, e->P, sizeof e->P);
    }
}

int mpfc_ekf_to_controller(const mpfc_ekf *e, mpfc_controller *c)
{
#if MPFC_EKF_D_IN_DYNAMICS
    int i, changed = 0;
    for (i = 0; i < MPFC_EKF_ND; ++i) { /* Controller.set_parameters: d_<target> in the design parameters */
        double *d = &c->params[MPFC_D_START + mpfc_ekf_d_index[i]], v = e->xa[MPFC_NX + i];
        if (memcmp(d, &v, sizeof v) != 0) {
            *d = v;
            changed = 1;
        }
    }
    if (changed) {
        /* RiccatiBackend._is_shift compares the design parameters too: the last linearization
         * was made for other ones, and the next SQP linearizes anew */
        c->lin_valid = 0;
#if MPFC_BACKEND == MPFC_BACKEND_RTI
        if (c->prepared) {
            /* RiccatiRtiBackend.feedback: parameters other than the prepared ones are linearized
             * for at the prepared point (rti_preparation) before the QP */
            c->arg[0] = c->xg;
            c->arg[1] = c->params;
            c->res[0] = c->data;
            if (mpfc_gen_preparation(c->arg, c->res, c->iw, c->w, 0) != 0) {
                return MPFC_E_GENERATED;
            }
        }
#endif
    }
#else
    (void)e;
    (void)c;
#endif
    return MPFC_OK;
}

int mpfc_ekf_prepare(mpfc_ekf *e, mpfc_controller *c)
{
    if (mpfc_ekf_to_controller(e, c) != MPFC_OK) {
        return MPFC_E_GENERATED;
    }
    if (mpfc_ekf_predict(e, e->has_u ? e->u_last : NULL) != MPFC_OK) {
        return MPFC_E_GENERATED;
    }
    return mpfc_prepare(c);
}

int mpfc_ekf_feedback(mpfc_ekf *e, mpfc_controller *c, const double *y, double t, double *u, mpfc_info *info,
                      int *ekf_status)
{
    int status = mpfc_ekf_update(e, y, e->has_u ? e->u_last : NULL), rc;
    if (status == MPFC_E_GENERATED) {
        return MPFC_E_GENERATED;
    }
    if (ekf_status != NULL) {
        *ekf_status = status;
    }
    rc = mpfc_feedback(c, e->xa, t, u, info);
    if (rc == MPFC_OK) {
        memcpy(e->u_last, u, sizeof e->u_last);
        e->has_u = 1;
    }
    return rc;
}

size_t mpfc_ekf_state_bytes(void) { return sizeof(mpfc_ekf); }

#else
typedef int mpfc_ekf_absent; /* a package without the filter: ISO C has no empty translation unit */
#endif /* MPFC_HAS_EKF */
