/* mpfc exported controller: an example closing the loop on the nominal model.
 *
 *   ./mpfc_example [steps] [out.csv]
 *
 * The plant is the controller's own model, integrated by RK4 (10 steps per sampling
 * interval). Each step: measure, mpfc_feedback (measurement to input), apply, mpfc_prepare
 * (before the next measurement). Writes one CSV row per step (t, the states and inputs by
 * the model's names, theta and v, as the Python CSVs begin; then the C controller's status,
 * fallback, iterations, ipm_iterations, feedback_us and prepare_us) and prints the median, p99
 * and max of the feedback and preparation times (clock_gettime, CLOCK_MONOTONIC), step 0
 * (the cold start) reported on its own. A package with the EKF (MPFC_HAS_EKF) measures the
 * plant's outputs y = m(x) instead and closes the loop through mpfc_ekf_feedback and
 * mpfc_ekf_prepare (the filter started at the initial state); feedback_us then covers the
 * filter's correction too, prepare_us its prediction.
 */
#define _POSIX_C_SOURCE 199309L

#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "mpfc.h"
#include "mpfc_ekf.h"
#include "mpfc_generated.h"

int mpfc_gen_plant(const double **arg, double **res, long long int *iw, double *w, int mem);

#define MAX_STEPS 100000

static mpfc_controller ctl;
static double feedback_us[MAX_STEPS], prepare_us[MAX_STEPS], sorted[MAX_STEPS];
static double plant_w[MPFC_SZ_W];
static long long int plant_iw[MPFC_SZ_IW];
static const double *plant_arg[MPFC_SZ_ARG];
static double *plant_res[MPFC_SZ_RES];
static const char *const state_names[MPFC_NX] = MPFC_STATE_NAMES;
static const char *const input_names[MPFC_NU] = MPFC_INPUT_NAMES;

static double now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

#if MPFC_HAS_EKF
static mpfc_ekf ekf;

/* the plant's measured outputs y = m(x), then the filter and the controller */
static int estimated_feedback(const double *x, double t, double *u, mpfc_info *info)
{
    double y[MPFC_EKF_NY], t0 = now();
    int rc;
    plant_arg[0] = x;
    plant_res[0] = y;
    if (mpfc_gen_measure(plant_arg, plant_res, plant_iw, plant_w, 0) != 0) {
        return MPFC_E_GENERATED;
    }
    rc = mpfc_ekf_feedback(&ekf, &ctl, y, t, u, info, NULL);
    info->feedback_time = now() - t0;
    return rc;
}
#endif

static int by_value(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

/* median, p99 and max of v[0..n) */
static void stats(const char *what, const double *v, long n)
{
    long i99;
    if (n <= 0) {
        return;
    }
    memcpy(sorted, v, sizeof(double) * (size_t)n);
    qsort(sorted, (size_t)n, sizeof(double), by_value);
    i99 = (long)(0.99 * (double)(n - 1) + 0.5);
    printf("%-9s us  median %8.2f  p99 %8.2f  max %8.2f  (%ld steps)\n", what,
           n % 2 ? sorted[n / 2] : 0.5 * (sorted[n / 2 - 1] + sorted[n / 2]), sorted[i99], sorted[n - 1], n);
}

int main(int argc, char **argv)
{
    long steps = MPFC_EXAMPLE_STEPS, k;
    const char *csv = argc > 2 ? argv[2] : "closed_loop.csv";
    double x[MPFC_NX], u[MPFC_NU], xn[MPFC_NX], cold_us = 0.0;
    mpfc_info info;
    FILE *out;
    int i, failures = 0;
    if (argc > 1) {
        steps = strtol(argv[1], NULL, 10);
    }
    if (steps < 1 || steps > MAX_STEPS) {
        fprintf(stderr, "steps: expected 1..%d, got %ld\n", MAX_STEPS, steps);
        return 2;
    }
    out = fopen(csv, "w");
    if (out == NULL) {
        fprintf(stderr, "cannot write %s\n", csv);
        return 2;
    }
    fprintf(out, "t");
    for (i = 0; i < MPFC_NX; ++i) {
        fprintf(out, ",%s", state_names[i]);
    }
    for (i = 0; i < MPFC_NU; ++i) {
        fprintf(out, ",%s", input_names[i]);
    }
    fprintf(out, ",theta,v,status,fallback,iterations,ipm_iterations,feedback_us,prepare_us\n");
    memcpy(x, mpfc_example_x0, sizeof x);
    mpfc_init(&ctl);
#if MPFC_HAS_EKF
    mpfc_ekf_init(&ekf);
    mpfc_ekf_reset(&ekf, x, NULL);
#endif
    for (k = 0; k < steps; ++k) {
        double t = (double)k * MPFC_CONTROL_PERIOD, t0;
#if MPFC_HAS_EKF
        int rc = estimated_feedback(x, t, u, &info);
#else
        int rc = mpfc_feedback(&ctl, x, t, u, &info);
#endif
        if (rc != MPFC_OK) {
            fprintf(stderr, "step %ld: mpfc_feedback returned %d\n", k, rc);
            fclose(out);
            return 1;
        }
        failures += info.fallback;
        feedback_us[k] = 1e6 * info.feedback_time;
        plant_arg[0] = x;
        plant_arg[1] = u;
        plant_res[0] = xn;
        if (mpfc_gen_plant(plant_arg, plant_res, plant_iw, plant_w, 0) != 0) {
            fprintf(stderr, "step %ld: the plant failed\n", k);
            fclose(out);
            return 1;
        }
        fprintf(out, "%.17g", t);
        for (i = 0; i < MPFC_NX; ++i) {
            fprintf(out, ",%.17g", x[i]);
        }
        for (i = 0; i < MPFC_NU; ++i) {
            fprintf(out, ",%.17g", u[i]);
        }
        t0 = now();
#if MPFC_HAS_EKF
        mpfc_ekf_prepare(&ekf, &ctl); /* the input is applied: d_hat to the controller, predict, prepare */
#else
        mpfc_prepare(&ctl); /* the input is applied: prepare the next step */
#endif
        prepare_us[k] = 1e6 * (now() - t0);
        fprintf(out, ",%.17g,%.17g,%s,%d,%d,%d,%.3f,%.3f\n", info.theta, info.v, mpfc_status_name(info.status),
                info.fallback, info.iterations, info.ipm_iterations, feedback_us[k], prepare_us[k]);
        if (k == 0) {
            cold_us = feedback_us[0];
        }
        memcpy(x, xn, sizeof x);
    }
    fclose(out);
    printf("mpfc %s, N = %d: %ld steps, %d fallbacks, wrote %s\n", MPFC_BACKEND_NAME, MPFC_N, steps, failures, csv);
    printf("cold start (step 0): %.1f us\n", cold_us);
    stats("feedback", feedback_us + 1, steps - 1);
    stats("prepare", prepare_us, steps - 1);
    printf("static memory: controller %lu bytes, tables %lu bytes\n", (unsigned long)mpfc_state_bytes(),
           (unsigned long)mpfc_table_bytes());
    return 0;
}
