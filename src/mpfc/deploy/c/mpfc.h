/* mpfc exported controller: the C API (one header).
 *
 * A model predictive path-following controller exported by `mpfc export`: the problem's
 * functions generated as C by CasADi, and this runtime around them (the projection (8a),
 * the shift and warm start, the solver loop, the failure policy). It needs libc and libm
 * only. All memory is inside `mpfc_controller` (declare it static); nothing is allocated,
 * ever.
 *
 *     static mpfc_controller ctl;
 *     mpfc_init(&ctl);
 *     loop:  mpfc_feedback(&ctl, x, t, u, &info);   measurement -> input
 *            apply u;
 *            mpfc_prepare(&ctl);                     before the next measurement
 */
#ifndef MPFC_H
#define MPFC_H

#include <stddef.h>

#include "mpfc_config.h"

#ifdef __cplusplus
extern "C" {
#endif

/* Outcome of one solve: the values of mpfc.SolverStatus, in its order. */
enum mpfc_status {
    MPFC_STATUS_SUCCESS = 0,
    MPFC_STATUS_ACCEPTABLE = 1,
    MPFC_STATUS_MAX_ITER = 2,
    MPFC_STATUS_TIME_LIMIT = 3,
    MPFC_STATUS_INFEASIBLE = 4,
    MPFC_STATUS_NUMERICAL_ERROR = 5,
    MPFC_STATUS_FAILED = 6
};

/* Return codes of the API calls (the solver's outcome is in mpfc_info.status). */
enum mpfc_error {
    MPFC_OK = 0,
    MPFC_E_INPUT = -1,     /* a measurement or the resulting parameters are not finite */
    MPFC_E_GENERATED = -2  /* a generated function returned an error */
};

/* What the input of a step came from. */
enum mpfc_source {
    MPFC_FROM_SOLVER = 0,       /* the solve converged: its first input */
    MPFC_FROM_SHIFTED_PLAN = 1, /* the solve failed: the previous plan, shifted */
    MPFC_FROM_SAFE_STOP = 2     /* the solve failed with no plan left: the safe input (the admissible input
                                 * nearest zero, or with MPFC_SAFE_BRAKE the braking stop) */
};

typedef struct {
    int status;            /* enum mpfc_status of the solve */
    int fallback;          /* 1 when the input is not the solve's (see source) */
    int source;            /* enum mpfc_source */
    int cold;              /* 1 when this step was a cold start (no plan to warm-start from) */
    int iterations;        /* SQP iterations (or real-time iterations) of the solve */
    int ipm_iterations;    /* interior-point iterations, summed over the step's QPs */
    int shifted;           /* 1 when the SQP's first linearization took over the last step's (its shift) */
    int budget;            /* 1 when the step's iteration budget stopped the SQP (status max_iter) */
    double theta;          /* theta(t_k) of the projection (8a) */
    double v;              /* the virtual input of the first interval */
    double cost;           /* the OCP's value (NaN on failure and for rti) */
    double feedback_time;  /* s: mpfc_feedback, entry to return (measurement to input) */
    double prepare_time;   /* s: the mpfc_prepare before this step (0 if none) */
    double solve_time;     /* s: the solver part of this step (its preparation included) */
    /* per soft group (MPFC_SOFT_NAMES, MPFC_NSOFT of them): the largest slack of the plan, the
     * violation its L1 penalty allowed (as mpfc.ControlStep.slack; NaN when the step failed) */
    double slack[MPFC_NSOFT > 0 ? MPFC_NSOFT : 1];
} mpfc_info;

/* The whole state of one controller: every array it uses. */
typedef struct {
    /* the plan of the last converged solve (decision vector), and the applied plan */
    double x_opt[MPFC_NV];
    int has_opt;
    double plan[MPFC_N * MPFC_NW];  /* inputs w of the last converged solve, clipped */
    int plan_age;                   /* steps since that solve (fallbacks in between) */
    int failures;                   /* consecutive failed steps (mpfc.control.policy's failure count) */
    int has_plan;
    double applied[MPFC_N * MPFC_NW]; /* the input plan this step applied (solve or fallback) */
    double x_out[MPFC_NV];            /* the decision vector this step reports (prediction) */
    /* projection (8a) */
    double theta_prev, theta_carry;
    int has_theta;
    long step;
    /* warm start */
    double guess[MPFC_NV];   /* the shifted plan (x0) */
    double xg[MPFC_NV];      /* the point the QP is linearized at */
    double data[MPFC_NDATA];
    double data_next[MPFC_NDATA];
    double x_lin[MPFC_NV];       /* SQP: the point c->data was made at, if lin_valid */
    int lin_valid;
    double ipm[MPFC_NIPM];       /* interior-point state carried to the next step's QP */
    double ipm_new[MPFC_NIPM];
    double ipm_work[MPFC_NIPM];
    int ipm_valid;               /* SQP: the last interior point may warm-start the next QP */
    int ipm_near;                /* SQP: ... and with the small push (WarmStart.SHIFTED_NEAR) */
    double ipm_warm;             /* RTI: 0 cold, 2 shifted (mpfc's RiccatiRtiBackend._warm) */
    int prepared;
    double prepare_time;
    /* rti with the sensitivity feedback or the forward pass: the QP solved in mpfc_prepare
     * for the predicted parameters, its solution, status and interior-point iterations, and
     * its gains */
    double p_pred[MPFC_NP];
    double x_qp[MPFC_NV];
    double gains[MPFC_NW * MPFC_NZ * MPFC_N];
    double prep_cost;
    int prep_status, prep_ipm;
    /* scratch of the solver loop */
    double x_next[MPFC_NV], x_try[MPFC_NV];
    double lam_x[MPFC_NV], lam_g[MPFC_NLAMG], m[MPFC_NM], m_zero[MPFC_NM];
    double info[16];
    double params[MPFC_NP];
    double lbx[MPFC_NV], ubx[MPFC_NV];
    /* the bounds the design parameters hold (mpfc_set_design; Transcription.apply): the
     * decision vector's (z0's are the measurement's), the stage input's, its middle, u's */
    double lbx0[MPFC_NV], ubx0[MPFC_NV];
    double w_lb[MPFC_NW], w_ub[MPFC_NW], w_mid[MPFC_NW];
    double u_lb[MPFC_NU], u_ub[MPFC_NU];
    /* the inputs sent that the plant has not applied yet, oldest first (MPFC_INPUT_DELAY > 0) */
    double in_flight[MPFC_INPUT_DELAY > 0 ? MPFC_INPUT_DELAY * MPFC_NU : 1];
    /* failure injection (tests): the next solve reports this status (-1: none) */
    int inject;
    /* the generated functions' work arrays */
    const double *arg[MPFC_SZ_ARG];
    double *res[MPFC_SZ_RES];
    long long int iw[MPFC_SZ_IW > 0 ? MPFC_SZ_IW : 1];
    double w[MPFC_SZ_W];
} mpfc_controller;

/* Set up a controller (constants, no plan). Returns MPFC_OK. */
int mpfc_init(mpfc_controller *c);

/* Forget the plan, theta and the warm start: the next feedback is a cold start. */
void mpfc_reset(mpfc_controller *c);

/* The work that needs no measurement (after the previous input was applied): the shift of
 * the plan and, for rti, the linearization at it; for rti with the sensitivity feedback
 * (MPFC_RTI_SENSITIVITY) or the QP feedback's forward pass (MPFC_RTI_FAST, the default)
 * also the QP for the predicted state and its gains. Optional:
 * mpfc_feedback prepares itself if this was not called. Returns MPFC_OK or MPFC_E_GENERATED. */
int mpfc_prepare(mpfc_controller *c);

/* The run-time parameters: the design parameters d (MPFC_ND entries, in the order of
 * mpfc's Transcription.design, as Controller.update writes them: weights, references, the
 * state, input and timing bounds, constraint limits, the corridor, the path's data), with the
 * bounds they hold. Between steps; the plan and warm start are kept. The structure (which
 * bounds are finite, the path's kind and size) is the exported one; the projection's grid
 * is the exported path's. Returns MPFC_OK or MPFC_E_INPUT (a non-finite entry: nothing changed). */
int mpfc_set_design(mpfc_controller *c, const double *d);

/* With an input delay (MPFC_INPUT_DELAY > 0 steps): the inputs already sent that the plant has
 * not applied yet, oldest first (MPFC_INPUT_DELAY rows of MPFC_NU; mpfc_reset makes them the
 * admissible input nearest zero). Returns MPFC_OK or MPFC_E_INPUT (non-finite, or any inputs
 * without a delay). */
int mpfc_set_in_flight(mpfc_controller *c, const double *u);

/* Measurement x (MPFC_NX entries) at time t (s) -> input u (MPFC_NU entries).
 * With MPFC_INPUT_DELAY > 0, the input is for the state the model predicts over the inputs in
 * flight (mpfc.control.delay), and it is added to them.
 * info may be NULL. Returns MPFC_OK (the solve's own outcome is info->status; a failed solve
 * still gives an input, by the failure policy), MPFC_E_INPUT (non-finite x: u untouched, the
 * controller unchanged) or MPFC_E_GENERATED. */
int mpfc_feedback(mpfc_controller *c, const double *x, double t, double *u, mpfc_info *info);

/* The prediction of the last step: z (MPFC_N+1 rows of MPFC_NZ: x then theta) and the
 * applied input plan w (MPFC_N rows of MPFC_NW: u then v). Either may be NULL. */
void mpfc_prediction(const mpfc_controller *c, double *z, double *w);

/* The name of an enum mpfc_status value ("success", "max_iter", ...). */
const char *mpfc_status_name(int status);

/* Bytes of static memory: sizeof(mpfc_controller) and the constant tables. */
size_t mpfc_state_bytes(void);
size_t mpfc_table_bytes(void);

/* Tests: make the next solve report `status` (enum mpfc_status) after it ran. */
void mpfc_inject_failure(mpfc_controller *c, int status);

#ifdef __cplusplus
}
#endif

#endif /* MPFC_H */
