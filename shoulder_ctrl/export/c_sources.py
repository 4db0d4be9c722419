"""C99 sources of an exported controller: header, step/init/reset, Makefile and README.

:func:`render_sources` fills the templates below from a :class:`~.spec.CSpec` and returns
{file name: text}; it computes nothing. The CasADi-generated file (``<prefix>_casadi.c``) and,
for the QP law, OSQP's generated sources are written beside these by :mod:`shoulder_ctrl.export`.
All symbols of the library start with the prefix (default ``shc``).
"""

from __future__ import annotations

from string import Template

import numpy as np

# ----------------------------------------------------------------------------- header
_HEADER = Template(r'''/* ${P}.h: controller exported by shoulder_ctrl from scenario "${scenario}".
 *
 * Law: ${law_text}.
 * Reference: ${ref_text}.
 * Estimator: ${est_text}.
 * Control period ${P_UP}_DT = ${dt} s (${rate} Hz); torque limits ${tau_max} N*m (${sat_text}).
 *
 * Units SI, angles in rad. Every array is double[3] in joint order 1, 2, 3 (theta, tau) or
 * (alpha, beta, gamma) for the platform's ZYX Euler angles psi: R = Rz(alpha) Ry(beta) Rx(gamma).
 *
 * Call pattern at ${rate} Hz (one thread; no heap allocation, no I/O, only libm):
 *     ${P}_ctx ctx;                          // static or on the stack: sizeof = ${P}_ctx_size()
 *     ${P}_init(&ctx);                        // once
 *     ${P}_reset(&ctx, psi_guess, NULL, NULL); // before the loop (NULLs: see ${P}_reset)
 *     every tick k: t = k * ${P_UP}_DT;
 *         status = ${P}_step(&ctx, t, theta_measured, tau_out);
 *         if (status & ${P_UP}_FAULT_MASK) { ... tau_out is ${fault_text}, never NaN ... }
 *
 * Not reentrant across contexts for the QP law: OSQP's generated workspace is one static
 * object, so a process runs one QP controller context at a time.
 */
#ifndef ${P_UP}_H
#define ${P_UP}_H

#include <stddef.h>

#ifdef __cplusplus
extern "C" {
#endif

#define ${P_UP}_DT ${dt_c}                /* control period, s */
#define ${P_UP}_DURATION ${duration_c}    /* reference duration, s (${after_text}) */

/* status bits returned by ${P}_step / ${P}_step_state (0: all well) */
#define ${P_UP}_STATUS_OK          0
#define ${P_UP}_STATUS_BAD_INPUT   1   /* t, theta, psi or dpsi not finite: fault torque, state kept */
#define ${P_UP}_STATUS_FK_FAILED   2   /* forward kinematics residual > ${P_UP}_FK_TOL: fault torque */
#define ${P_UP}_STATUS_SINGULAR    4   /* estimated posture near a singularity: fault torque */
#define ${P_UP}_STATUS_NONFINITE   8   /* the law gave a non-finite torque: fault torque */
#define ${P_UP}_STATUS_QP_FAILED  16   /* OSQP did not solve: saturated computed torque (no fault) */
#define ${P_UP}_STATUS_SATURATED  32   /* information: a command exceeded its limit and was clipped */
#define ${P_UP}_STATUS_IMPLAUSIBLE 64  /* reading outside the joint range or moved too far since the last
                                          accepted one (see ${P}_step): rejected, fault torque */
#define ${P_UP}_STATUS_LATCHED   128   /* information: a fault bit is latched in ctx.latched (until
                                          ${P_UP}_FAULT_CLEAR_TICKS good ticks in a row, or ${P}_reset) */
#define ${P_UP}_FAULT_MASK (${P_UP}_STATUS_BAD_INPUT | ${P_UP}_STATUS_FK_FAILED | ${P_UP}_STATUS_SINGULAR | ${P_UP}_STATUS_NONFINITE | ${P_UP}_STATUS_IMPLAUSIBLE)
#define ${P_UP}_FAULT_CLEAR_TICKS ${fault_clear_ticks}   /* good ticks in a row that clear a latched fault */
#define ${P_UP}_FK_TOL ${fk_tol}          /* largest accepted FK residual, rad */

/* work arrays of the CasADi-generated functions (largest sz_arg, sz_res, sz_iw, sz_w) */
#define ${P_UP}_SZ_ARG ${sz_arg}
#define ${P_UP}_SZ_RES ${sz_res}
#define ${P_UP}_SZ_IW ${sz_iw}
#define ${P_UP}_SZ_W ${sz_w}

/* All state of one controller. Read the fields freely; write them only through the API. */
typedef struct {
    double psi_est[3];     /* last good posture estimate, rad (the next FK warm start) */
    double dpsi_est[3];    /* its rates, rad/s */
    double theta_prev[3];  /* previous reading, rad */
    double dtheta_f[3];    /* filtered joint rates, rad/s */
    double tau_cmd[3];     /* last command before saturation, N*m */
    double tau_out[3];     /* last torque handed out, N*m */
    double psi_ref[9];     /* last reference point: psi (rad), dpsi (rad/s), ddpsi (rad/s^2) */
    double fk_residual;    /* last FK residual, rad */
    double psi_good[3];    /* estimate from the last accepted reading, rad (the FK warm start) */
    double dpsi_good[3];   /* its rates, rad/s */
    int primed;            /* 0: the next ${P}_step takes its reading as the previous one */
    int qp_fresh;          /* 1: the next QP starts cold (as after OSQP's setup) */
    int status;            /* status of the last step */
    int qp_iterations;     /* OSQP iterations of the last step (QP law; 0: no solve, the computed torque was within the limits) */
    int since_good;        /* readings rejected since the last accepted one (theta_prev) */
    int latched;           /* fault bits latched since the last clear (0: none) */
    int good_run;          /* good ticks in a row since the last fault (while latched) */
    long long ticks;       /* steps since reset */
    long long faults;      /* steps since reset with a fault bit */
    long long qp_failures; /* steps since reset where OSQP did not solve */
    long long rejected;    /* readings rejected since reset (not finite, implausible, FK failed) */
    const double *arg[${P_UP}_SZ_ARG];
    double *res[${P_UP}_SZ_RES];
    long long iw[${P_UP}_SZ_IW];
    double w[${P_UP}_SZ_W];
} ${P}_ctx;

/* sizeof(${P}_ctx), bytes (for bindings that allocate the context themselves) */
size_t ${P}_ctx_size(void);

/* Prepare ctx (zeroes it, resets it at the home posture); returns 0. */
int ${P}_init(${P}_ctx *ctx);

/* Reset the estimator and the solver state; returns 0.
 *   psi_guess[3]   FK warm start, rad (NULL: home posture 0, 0, 0); picks the assembly mode
 *   theta_prev[3]  the reading before the first step, rad (NULL: the first step's own reading,
 *                  so the first rate estimate is dtheta_prev)
 *   dtheta_prev[3] the filtered joint rates before the first step, rad/s (NULL: zero) */
int ${P}_reset(${P}_ctx *ctx, const double psi_guess[3], const double theta_prev[3],
               const double dtheta_prev[3]);

/* One control tick from encoder angles.
 *   t                  time since the start of the reference, s (t = k * ${P_UP}_DT)
 *   theta_measured[3]  actuated joint angles at the joints (motor angle / gear ratio), rad, in
 *                      [-pi, pi] (the encoder's wrapped angles)
 *   tau_out[3]         joint torque to apply, N*m, saturated at the limits
 * Runs: plausibility, rate estimate, FK warm-started at the last good estimate, reference at t,
 * law, saturation. A reading is rejected (never enters the estimator) when not finite
 * (BAD_INPUT), outside [${theta_min}, ${theta_max}] rad or more than ${jump_text} from the last
 * accepted reading (IMPLAUSIBLE), or when the FK fails (FK_FAILED); the estimate is then the last
 * good one propagated at its rates and tau_out the fault torque (${fault_text}). The next
 * accepted reading's rate divides by the ticks elapsed since the last accepted one.
 * Returns the status bits (LATCHED while a fault is latched: torque is the law's again). */
int ${P}_step(${P}_ctx *ctx, double t, const double theta_measured[3], double tau_out[3]);

/* One control tick on a known state (an external estimator, or a simulation with exact state):
 *   psi[3] rad, dpsi[3] rad/s; the law sees theta = ik(psi), dtheta = K(psi) dpsi.
 * The encoder estimator's state is not touched. Returns the status bits. */
int ${P}_step_state(${P}_ctx *ctx, double t, const double psi[3], const double dpsi[3], double tau_out[3]);

/* The reference at t: psi_ref rad, dpsi_ref rad/s, ddpsi_ref rad/s^2 (any may be NULL). */
void ${P}_reference(${P}_ctx *ctx, double t, double psi_ref[3], double dpsi_ref[3], double ddpsi_ref[3]);

/* A short English text for the lowest set status bit. */
const char *${P}_status_text(int status);

${plant_decl}
#ifdef __cplusplus
}
#endif
#endif /* ${P_UP}_H */
''')

# ----------------------------------------------------------------------------- source
_SOURCE = Template(r'''/* ${P}.c: step, init and reset of the controller exported from scenario "${scenario}".
 * Generated by shoulder_ctrl; the numerics are in ${P}_casadi.c (CasADi) ${qp_note}. */
#include <math.h>
#include <string.h>
#include "${P}.h"
#include "${P}_casadi.h"
${qp_include}
static const double TAU_MAX[3] = {${tau_max_c}};
static const int SATURATE = ${saturate};
static const int FAULT_HOLD = ${fault_hold};
static const double SERIAL_TOL = ${serial_tol};
static const double PARALLEL_TOL = ${parallel_tol};
static const double EULER_TOL = ${euler_tol};
/* the estimator's plausibility rules (see ${P}_step) */
static const double ALPHA = ${alpha};            /* velocity filter factor per tick (1: raw differences) */
static const double THETA_MIN = ${theta_min_c}, THETA_MAX = ${theta_max_c};   /* accepted readings, rad */
static const double JUMP_SPEED[3] = {${jump_speed_c}};   /* rad/s: ${speed_margin} x max_speed */
static const double JUMP_SLACK[3] = {${jump_slack_c}};   /* rad: ${jump_counts} encoder counts + 1e-9 */
static const double TWO_PI = 6.283185307179586;
${ref_tables}
size_t ${P}_ctx_size(void) { return sizeof(${P}_ctx); }

static int finite3(const double *v) { return isfinite(v[0]) && isfinite(v[1]) && isfinite(v[2]); }

#define CALL(fn, c) fn((c)->arg, (c)->res, (casadi_int *)(c)->iw, (c)->w, 0)

${ref_eval}
void ${P}_reference(${P}_ctx *c, double t, double psi_ref[3], double dpsi_ref[3], double ddpsi_ref[3]) {
    double r[9];
    ref_eval(c, t, r);
    if (psi_ref) memcpy(psi_ref, r, 3 * sizeof(double));
    if (dpsi_ref) memcpy(dpsi_ref, r + 3, 3 * sizeof(double));
    if (ddpsi_ref) memcpy(ddpsi_ref, r + 6, 3 * sizeof(double));
}

/* inverse condition number of a 3x3 matrix (column-major): sqrt(lmin / lmax) of A^T A */
static double inverse_condition(const double *A) {
    double B[3][3], q, p1, p2, p, r, phi, e1, e3, C[3][3], det;
    int i, j, k;
    for (i = 0; i < 3; i++)
        for (j = 0; j < 3; j++) {
            B[i][j] = 0.0;
            for (k = 0; k < 3; k++) B[i][j] += A[k + 3 * i] * A[k + 3 * j];
        }
    p1 = B[0][1] * B[0][1] + B[0][2] * B[0][2] + B[1][2] * B[1][2];
    q = (B[0][0] + B[1][1] + B[2][2]) / 3.0;
    if (p1 == 0.0) {
        e1 = fmax(B[0][0], fmax(B[1][1], B[2][2]));
        e3 = fmin(B[0][0], fmin(B[1][1], B[2][2]));
    } else {
        p2 = (B[0][0] - q) * (B[0][0] - q) + (B[1][1] - q) * (B[1][1] - q) + (B[2][2] - q) * (B[2][2] - q) + 2.0 * p1;
        p = sqrt(p2 / 6.0);
        for (i = 0; i < 3; i++)
            for (j = 0; j < 3; j++) C[i][j] = (B[i][j] - (i == j ? q : 0.0)) / p;
        det = C[0][0] * (C[1][1] * C[2][2] - C[1][2] * C[2][1]) - C[0][1] * (C[1][0] * C[2][2] - C[1][2] * C[2][0])
            + C[0][2] * (C[1][0] * C[2][1] - C[1][1] * C[2][0]);
        r = fmin(1.0, fmax(-1.0, 0.5 * det));
        phi = acos(r) / 3.0;
        e1 = q + 2.0 * p * cos(phi);
        e3 = q + 2.0 * p * cos(phi + 2.0943951023931954923);
    }
    if (!(e1 > 0.0)) return 0.0;
    return sqrt(fmax(e3, 0.0) / e1);
}

/* 1 when psi is near a singular posture by the model's measures (or not finite) */
static int singular(${P}_ctx *c, const double *psi) {
    double serial[3], A[9], euler;
    c->arg[0] = psi;
    c->res[0] = serial; c->res[1] = A; c->res[2] = &euler;
    CALL(${P}_cg_posture, c);
    if (!(serial[0] >= SERIAL_TOL && serial[1] >= SERIAL_TOL && serial[2] >= SERIAL_TOL)) return 1;
    if (!(euler >= EULER_TOL)) return 1;
    return !(inverse_condition(A) >= PARALLEL_TOL);
}

/* a tick's status with the latch: fault bits stay in c->latched until FAULT_CLEAR_TICKS good ticks
 * in a row (or reset); while they do, the status carries STATUS_LATCHED */
static int finish(${P}_ctx *c, int status) {
    if (status & ${P_UP}_FAULT_MASK) {
        c->latched |= status & ${P_UP}_FAULT_MASK;
        c->good_run = 0;
    } else if (c->latched && ++c->good_run >= ${P_UP}_FAULT_CLEAR_TICKS) {
        c->latched = 0;
        c->good_run = 0;
    }
    if (c->latched) status |= ${P_UP}_STATUS_LATCHED;
    c->status = status;
    return status;
}

static int fault(${P}_ctx *c, int status, double tau_out[3]) {
    int i;
    for (i = 0; i < 3; i++) {
        double v = FAULT_HOLD ? c->tau_out[i] : 0.0;
        tau_out[i] = isfinite(v) ? v : 0.0;
        c->tau_out[i] = tau_out[i];
    }
    c->faults++;
    return finish(c, status);
}

/* a rejected reading: it never enters the estimator (theta_prev, dtheta_f and the FK warm start
 * keep the last accepted reading's); the estimate is the last good one propagated at its rates */
static int reject(${P}_ctx *c, int status, double tau_out[3]) {
    int i;
    double h;
    c->since_good++;
    c->rejected++;
    h = (double)c->since_good * ${P_UP}_DT;
    for (i = 0; i < 3; i++) {
        c->psi_est[i] = c->psi_good[i] + c->dpsi_good[i] * h;
        c->dpsi_est[i] = c->dpsi_good[i];
    }
    return fault(c, status, tau_out);
}

/* 1 when a finite reading is implausible: outside [THETA_MIN, THETA_MAX], or farther than
 * JUMP_SPEED * h + JUMP_SLACK from the last accepted reading (h: the time since it, s) */
static int implausible(const ${P}_ctx *c, const double *theta, double h) {
    int i;
    for (i = 0; i < 3; i++) {
        if (!(theta[i] >= THETA_MIN && theta[i] <= THETA_MAX)) return 1;
        if (c->primed && !(fabs(remainder(theta[i] - c->theta_prev[i], TWO_PI)) <= JUMP_SPEED[i] * h + JUMP_SLACK[i]))
            return 1;
    }
    return 0;
}

${qp_code}
/* law (or QP), saturation and bookkeeping; theta == NULL: exact state (law_state) */
static int command(${P}_ctx *c, double t, const double *psi, const double *dpsi, const double *theta,
                   const double *dtheta, double tau_out[3]) {
    double tau[3];
    int i, status = 0;
    ref_eval(c, t, c->psi_ref);
    if (singular(c, psi)) return fault(c, ${P_UP}_STATUS_SINGULAR, tau_out);
${law_call}
    if (!finite3(tau)) return fault(c, status | ${P_UP}_STATUS_NONFINITE, tau_out);
    for (i = 0; i < 3; i++) {
        double v = tau[i];
        c->tau_cmd[i] = v;
        if (SATURATE) {
            if (fabs(v) > TAU_MAX[i]) status |= ${P_UP}_STATUS_SATURATED;
            v = fmin(fmax(v, -TAU_MAX[i]), TAU_MAX[i]);
        }
        tau_out[i] = v;
        c->tau_out[i] = v;
    }
    return finish(c, status);
}

int ${P}_reset(${P}_ctx *c, const double psi_guess[3], const double theta_prev[3], const double dtheta_prev[3]) {
    int i;
    for (i = 0; i < 3; i++) {
        c->psi_est[i] = psi_guess ? psi_guess[i] : 0.0;
        c->dpsi_est[i] = 0.0;
        c->psi_good[i] = c->psi_est[i];
        c->dpsi_good[i] = 0.0;
        c->theta_prev[i] = theta_prev ? theta_prev[i] : 0.0;
        c->dtheta_f[i] = dtheta_prev ? dtheta_prev[i] : 0.0;
        c->tau_cmd[i] = 0.0;
        c->tau_out[i] = 0.0;
    }
    memset(c->psi_ref, 0, sizeof(c->psi_ref));
    c->primed = theta_prev != NULL;
    c->qp_fresh = 1;
    c->status = 0;
    c->qp_iterations = 0;
    c->fk_residual = 0.0;
    c->since_good = c->latched = c->good_run = 0;
    c->ticks = c->faults = c->qp_failures = c->rejected = 0;
    return 0;
}

int ${P}_init(${P}_ctx *c) {
    memset(c, 0, sizeof(*c));
    return ${P}_reset(c, NULL, NULL, NULL);
}

int ${P}_step(${P}_ctx *c, double t, const double theta_measured[3], double tau_out[3]) {
    double psi[3], dpsi[3], dth[3], resid, elapsed, h, alpha;
    c->ticks++;
    if (!isfinite(t) || !finite3(theta_measured)) return reject(c, ${P_UP}_STATUS_BAD_INPUT, tau_out);
    elapsed = (double)(c->since_good + 1);            /* ticks since the last accepted reading */
    h = elapsed * ${P_UP}_DT;
    if (implausible(c, theta_measured, h)) return reject(c, ${P_UP}_STATUS_IMPLAUSIBLE, tau_out);
    if (!c->primed) {
        memcpy(c->theta_prev, theta_measured, sizeof(c->theta_prev));
        c->primed = 1;
    }
    /* the filter over the elapsed ticks: 1 - (1 - ALPHA)^elapsed (ALPHA itself after one tick) */
    alpha = c->since_good == 0 ? ALPHA : 1.0 - pow(1.0 - ALPHA, elapsed);
    c->arg[0] = theta_measured; c->arg[1] = c->theta_prev; c->arg[2] = c->dtheta_f; c->arg[3] = c->psi_good;
    c->arg[4] = &h; c->arg[5] = &alpha;
    c->res[0] = psi; c->res[1] = dpsi; c->res[2] = dth; c->res[3] = &resid;
    CALL(${P}_cg_estimate, c);
    c->fk_residual = resid;
    if (!(resid <= ${P_UP}_FK_TOL) || !finite3(psi) || !finite3(dpsi) || !finite3(dth))
        return reject(c, ${P_UP}_STATUS_FK_FAILED, tau_out);
    /* accepted: the reading enters the estimator */
    memcpy(c->theta_prev, theta_measured, sizeof(c->theta_prev));
    memcpy(c->dtheta_f, dth, sizeof(dth));
    memcpy(c->psi_est, psi, sizeof(psi));
    memcpy(c->dpsi_est, dpsi, sizeof(dpsi));
    memcpy(c->psi_good, psi, sizeof(psi));
    memcpy(c->dpsi_good, dpsi, sizeof(dpsi));
    c->since_good = 0;
    return command(c, t, psi, dpsi, theta_measured, dth, tau_out);
}

int ${P}_step_state(${P}_ctx *c, double t, const double psi[3], const double dpsi[3], double tau_out[3]) {
    c->ticks++;
    if (!isfinite(t) || !finite3(psi) || !finite3(dpsi)) return fault(c, ${P_UP}_STATUS_BAD_INPUT, tau_out);
    return command(c, t, psi, dpsi, NULL, NULL, tau_out);
}

const char *${P}_status_text(int status) {
    if (status & ${P_UP}_STATUS_BAD_INPUT) return "input not finite";
    if (status & ${P_UP}_STATUS_FK_FAILED) return "forward kinematics did not converge";
    if (status & ${P_UP}_STATUS_SINGULAR) return "posture near a singularity";
    if (status & ${P_UP}_STATUS_NONFINITE) return "law gave a non-finite torque";
    if (status & ${P_UP}_STATUS_IMPLAUSIBLE) return "reading implausible (out of range or moved too far): rejected";
    if (status & ${P_UP}_STATUS_QP_FAILED) return "QP not solved: saturated computed torque";
    if (status & ${P_UP}_STATUS_SATURATED) return "command saturated";
    if (status & ${P_UP}_STATUS_LATCHED) return "a fault is latched (ctx.latched)";
    return "ok";
}
${plant_code}''')

_LAW_CALL = Template(r'''    c->res[0] = tau;
    if (theta) {
        c->arg[0] = psi; c->arg[1] = dpsi; c->arg[2] = theta; c->arg[3] = dtheta; c->arg[4] = c->psi_ref;
        CALL(${P}_cg_law, c);
    } else {
        c->arg[0] = psi; c->arg[1] = dpsi; c->arg[2] = c->psi_ref;
        CALL(${P}_cg_law_state, c);
    }''')

_QP_CALL = Template(r'''    (void)theta; (void)dtheta;
    status |= qp_command(c, psi, dpsi, tau);''')

_QP_CODE = Template(r'''/* the QP of QPComputedTorque: data from ${P}_cg_qp_pre; the computed torque when it is within
 * the limits, else solved by OSQP's generated solver (warm-started from the previous solve; the
 * first solve after reset is cold, as after OSQP's setup) */
static int qp_command(${P}_ctx *c, const double *psi, const double *dpsi, double tau[3]) {
    double Px[6], q[3], l[3], u[3], Ax[9], A[9], b[3], tau_ct[3], dp[3], dn[3];
    const OSQPFloat *x;
    int i, j, ok;
    c->arg[0] = psi; c->arg[1] = dpsi; c->arg[2] = c->psi_ref;
    c->res[0] = Px; c->res[1] = q; c->res[2] = l; c->res[3] = u; c->res[4] = Ax; c->res[5] = A;
    c->res[6] = b; c->res[7] = tau_ct; c->res[8] = dp; c->res[9] = dn;
    CALL(${P}_cg_qp_pre, c);
    /* the computed torque within the limits is the QP's optimum (W > 0): no solve */
    for (i = 0, j = 1; i < 3; i++)
        if (!(fabs(tau_ct[i]) <= TAU_MAX[i])) j = 0;
    if (j) {
        c->qp_iterations = 0;
        for (i = 0; i < 3; i++) tau[i] = fmin(fmax(tau_ct[i], -TAU_MAX[i]), TAU_MAX[i]);
        return 0;
    }
    osqp_update_data_vec(&${P}_solver, q, l, u);
    osqp_update_data_mat(&${P}_solver, Px, OSQP_NULL, 6, Ax, OSQP_NULL, 9);
    if (c->qp_fresh) {
        osqp_update_rho(&${P}_solver, ${rho});
        osqp_cold_start(&${P}_solver);
        c->qp_fresh = 0;
    }
    osqp_solve(&${P}_solver);
    c->qp_iterations = (int)${P}_solver.info->iter;
    x = ${P}_solver.solution->x;
    ok = ${P}_solver.info->status_val == OSQP_SOLVED && isfinite(x[0]) && isfinite(x[1]) && isfinite(x[2]);
    if (!ok) {
        c->qp_failures++;
        for (i = 0; i < 3; i++) tau[i] = fmin(fmax(tau_ct[i], -TAU_MAX[i]), TAU_MAX[i]);
        return ${P_UP}_STATUS_QP_FAILED;
    }
    for (i = 0; i < 3; i++) {
        double v = b[i];
        for (j = 0; j < 3; j++) v += A[i + 3 * j] * x[j];
        if (v > 0.0) v /= dp[i]; else if (v < 0.0) v /= dn[i];      /* the command, through the drive */
        tau[i] = fmin(fmax(v, -TAU_MAX[i]), TAU_MAX[i]);
    }
    return 0;
}
''')

_REF_EXPRESSION = Template(r'''/* expression motion: sampled as it is for every t (as the simulator samples analytic references) */
static void ref_eval(${P}_ctx *c, double t, double r[9]) {
    c->arg[0] = &t;
    c->res[0] = r; c->res[1] = r + 3; c->res[2] = r + 6;
    CALL(${P}_cg_reference, c);
}
''')

_REF_PATH = Template(r'''/* planned path trajectory: s(t) piecewise quadratic (constant sddot per interval), psi(s) from
 * path_eval; t clipped to [0, DURATION]; after the end the final posture is held at rest */
static void ref_eval(${P}_ctx *c, double t, double r[9]) {
    double tc = fmin(fmax(t, 0.0), ${P_UP}_DURATION), tau, u, s, sd, p[9];
    size_t lo = 0, hi = N_KNOTS, mid, i;
    int j;
    while (lo < hi) {                      /* number of knots <= tc */
        mid = (lo + hi) / 2;
        if (T_KNOTS[mid] <= tc) lo = mid + 1; else hi = mid;
    }
    i = lo == 0 ? 0 : lo - 1;
    if (i > N_KNOTS - 2) i = N_KNOTS - 2;
    tau = tc - T_KNOTS[i];
    u = SDDOT[i];
    s = S_KNOTS[i] + SDOT[i] * tau + 0.5 * u * (tau * tau);
    s = fmin(fmax(s, S_KNOTS[i]), S_KNOTS[i + 1]);
    sd = fmax(SDOT[i] + u * tau, 0.0);
    path_eval(c, s, p);
    for (j = 0; j < 3; j++) {
        r[j] = p[j];
        r[3 + j] = p[3 + j] * sd;
        r[6 + j] = p[3 + j] * u + p[6 + j] * (sd * sd);
        if (t > ${P_UP}_DURATION) r[3 + j] = r[6 + j] = 0.0;
    }
}
''')

_MAKEFILE = Template('''# Builds lib${P}.a and lib${P}.so (C99, libm only${qp_make_note}).
# `make strict` builds with -Werror: our own code (${P}.c, ${P}.h) is warning-free; the generated
# code (CasADi's ${P}_casadi.c${qp_make_note}) keeps its output as generated, its known warnings
# silenced by GEN_FLAGS on those files only.
CC ?= cc
CFLAGS ?= -O2 -fno-math-errno
WARNINGS ?= -Wall -Wextra -pedantic
ALL_CFLAGS = -std=c99 -fPIC ${includes} $$(WARNINGS) $$(CFLAGS)
SRCS = ${sources}
GEN_SRCS = ${gen_sources}
GEN_FLAGS = ${gen_flags}
OBJS = $$(SRCS:.c=.o)

all: lib${P}.a lib${P}.so

strict:
\t$$(MAKE) clean
\t$$(MAKE) all WARNINGS="-Wall -Wextra -pedantic -Werror"
${check_rules}
lib${P}.a: $$(OBJS)
\tar rcs $$@ $$^

lib${P}.so: $$(OBJS)
\t$$(CC) -shared -o $$@ $$^ -lm

$$(GEN_SRCS:.c=.o): EXTRA_FLAGS = $$(GEN_FLAGS)

%.o: %.c
\t$$(CC) $$(ALL_CFLAGS) $$(EXTRA_FLAGS) -c $$< -o $$@

clean:
\trm -f $$(OBJS) lib${P}.a lib${P}.so${check_clean}

.PHONY: all strict clean${check_phony}
''')

_README = Template('''# ${P}: exported controller of scenario `${scenario}`

Generated by `shoulder-ctrl export`. Dependency-free C99 (libm${qp_readme}); no heap
allocation, no I/O. See `${P}.h` for every unit and array layout.

- Law: ${law_text}
- Reference: ${ref_text}
- Estimator: ${est_text}
- Period ${dt} s (${rate} Hz), torque limits ${tau_max} N*m (${sat_text})

Build: `make` (gives `lib${P}.a` and `lib${P}.so`), or compile the sources
`${sources}` with any C99 compiler${qp_build}and link with `-lm`.

```c
#include "${P}.h"

/* the firmware's own I/O (declared here, defined by you) */
void read_encoders(double theta[3]);       /* joint angles, rad, in [-pi, pi] */
void write_torques(const double tau[3]);   /* N*m at the joints */
void report(const char *text);

static ${P}_ctx ctx;

void control_loop(void) {
    static const double psi_home[3] = {0.0, 0.0, 0.0};   /* FK warm start, rad */
    double theta[3], tau[3];
    long k;
    ${P}_init(&ctx);
    ${P}_reset(&ctx, psi_home, NULL, NULL);
    for (k = 0; ; k++) {                   /* every ${dt} s */
        int st;
        read_encoders(theta);
        st = ${P}_step(&ctx, (double)k * ${P_UP}_DT, theta, tau);
        if (st & ${P_UP}_FAULT_MASK) report(${P}_status_text(st));   /* tau is ${fault_text} */
        write_torques(tau);
    }
}
```

A reading is rejected, and never enters the estimator, when it is not finite, outside
[-pi, pi] rad, or farther from the last accepted reading than ${jump_text}
(`${P_UP}_STATUS_IMPLAUSIBLE`); so is one whose forward kinematics fails (residual above
${P_UP}_FK_TOL). On a rejected reading, a posture near a singularity or a non-finite law output,
`${P}_step` returns the status bit and writes ${fault_text} torque; it never writes NaN. The
estimate is then the last good one propagated at its rates, and the next accepted reading's rate
divides by the ticks elapsed since the last accepted one. A fault stays latched
(`${P_UP}_STATUS_LATCHED`, `ctx.latched`) until ${P_UP}_FAULT_CLEAR_TICKS (${fault_clear_ticks})
good ticks in a row or `${P}_reset`; torque is the law's again from the first good tick.
''')


#: the characters a text from an input file may keep inside a generated comment (printable ASCII
#: without the backslash, whose line splicing and trigraphs C and make interpret)
_COMMENT_CHARS = frozenset(chr(c) for c in range(0x20, 0x7f)) - {"\\"}
#: the longest text written into one generated comment, characters
MAX_COMMENT_CHARS = 400


def comment_text(text: object) -> str:
    """``text`` made inert inside a generated ``/* ... */`` comment, a Makefile ``#`` line or the README.

    Every text that reaches generated code from an input (the scenario's name, the motion's
    expressions, descriptions) passes here: one line of printable ASCII (any other character,
    a newline, NUL or backslash becomes ``?``), ``*/`` and ``/*`` broken apart (``* /``, ``/ *``)
    so a comment can neither end nor nest, ``??`` too (no trigraph), at most :data:`MAX_COMMENT_CHARS` characters.
    """
    out = "".join(ch if ch in _COMMENT_CHARS else "?" for ch in str(text))
    while "*/" in out or "/*" in out or "??" in out:     # "??/" is a backslash to a C99 compiler (a trigraph)
        out = out.replace("*/", "* /").replace("/*", "/ *").replace("??", "? ?")
    if len(out) > MAX_COMMENT_CHARS:
        out = out[:MAX_COMMENT_CHARS - 3] + "..."
    return out


#: flags that silence the known warnings of the generated code under -Wall -Wextra -pedantic (CasADi:
#: unused work-array parameters; OSQP's embedded sources: unused parameters and functions, a missing
#: parenthesis, empty if bodies, partly initialised structs), on those files only
GEN_FLAGS = ("-Wno-unused-parameter",)
GEN_FLAGS_OSQP = ("-Wno-unused-function", "-Wno-parentheses", "-Wno-empty-body", "-Wno-missing-field-initializers")


def _c_bound(v: float) -> str:
    """A C initialiser for a bound that may be infinite (HUGE_VAL, from math.h)."""
    return "HUGE_VAL" if float(v) == np.inf else c_double(v)


def c_double(v: float) -> str:
    """A C literal that reads back as exactly ``v`` (17 significant digits)."""
    v = float(v)
    if not np.isfinite(v):
        raise ValueError(f"c_double: {v} is not finite")
    text = repr(v)
    return text if ("." in text or "e" in text) else text + ".0"


def _array(name: str, values) -> str:
    vals = ", ".join(c_double(v) for v in np.asarray(values, float).reshape(-1))
    return f"static const double {name}[{len(np.asarray(values).reshape(-1))}] = {{{vals}}};"


def _plant_decl(common) -> str:
    from .check_loop import HIL_DECL, PLANT_DECL
    return PLANT_DECL.substitute(common) + HIL_DECL.substitute(common)


def _plant_code(common) -> str:
    from .check_loop import HIL_CODE, PLANT_CODE
    return PLANT_CODE.substitute(common) + HIL_CODE.substitute(common)


def _check_make(spec, common) -> dict:
    """The Makefile's check target, its clean files and phony name (with the check program only)."""
    if not getattr(spec, "check", False):
        return {"check_rules": "", "check_clean": "", "check_phony": ""}
    from .check_loop import CHECK_RULES
    P = common["P"]
    return {"check_rules": CHECK_RULES.substitute(common), "check_clean": f" {P}_check.o {P}_check",
            "check_phony": " check"}


def render_sources(spec) -> dict[str, str]:
    """{file name: text} of the header, the step source, the Makefile and the README.

    Parameters
    ----------
    spec : shoulder_ctrl.export.spec.CSpec
        Everything the templates need (names, constants, tables, which law).
    """
    from .check_loop import MOTOR_SIDE_TEXT
    P = spec.prefix
    up = P.upper()
    qp = spec.law == "qp_computed_torque"
    fault_text = "the last torque (held)" if spec.fault_hold else "zero"
    common = dict(P=P, P_UP=up, scenario=comment_text(spec.scenario), law_text=comment_text(spec.law_text),
                  ref_text=comment_text(spec.ref_text), est_text=comment_text(spec.est_text),
                  dt=f"{float(spec.dt):g}", rate=f"{1.0 / float(spec.dt):g}",
                  tau_max=", ".join(f"{float(v):g}" for v in spec.tau_max),
                  sat_text="saturated" if spec.saturate else "not saturated", fault_text=fault_text,
                  plant_nx=int(spec.plant_nx), plant_substeps=int(spec.plant_substeps),
                  plant_motor_text=MOTOR_SIDE_TEXT if spec.plant_nx == 15 else "")
    from .exporter import JUMP_COUNTS, SPEED_MARGIN
    common.update(fault_clear_ticks=int(spec.fault_clear_ticks),
                  jump_text=(f"{SPEED_MARGIN:g} x max_speed x the time since it + {JUMP_COUNTS:g} encoder counts"
                             if np.isfinite(spec.jump_speed).all() else
                             "the joint's JUMP_SPEED x the time since it + 2 encoder counts (no limit where max_speed is infinite)"))
    header = _HEADER.substitute(
        common, dt_c=c_double(spec.dt), duration_c=c_double(spec.duration), fk_tol=c_double(spec.fk_tol),
        theta_min=f"{spec.theta_range[0]:.10g}", theta_max=f"{spec.theta_range[1]:.10g}",
        after_text=("sampled beyond it" if spec.ref_kind == "expression" else "then the final posture at rest"),
        sz_arg=spec.sizes.arg, sz_res=spec.sizes.res, sz_iw=spec.sizes.iw, sz_w=spec.sizes.w,
        plant_decl=_plant_decl(common) if spec.with_plant else "")
    from .reference_c import reference_code
    tables, ref_eval = reference_code(spec, common)
    source = _SOURCE.substitute(
        common, qp_note="and OSQP's generated solver (osqp/)" if qp else "",
        qp_include=(f'#include "osqp.h"\n#include "{P}_workspace.h"\n' if qp else ""),
        tau_max_c=", ".join(c_double(v) for v in spec.tau_max), saturate=int(spec.saturate),
        fault_hold=int(spec.fault_hold), serial_tol=c_double(spec.serial_tol), alpha=c_double(spec.alpha),
        theta_min_c=c_double(spec.theta_range[0]), theta_max_c=c_double(spec.theta_range[1]),
        jump_speed_c=", ".join(_c_bound(v) for v in spec.jump_speed),
        jump_slack_c=", ".join(c_double(v) for v in spec.jump_slack), speed_margin=f"{SPEED_MARGIN:g}",
        jump_counts=f"{JUMP_COUNTS:g}",
        parallel_tol=c_double(spec.parallel_tol), euler_tol=c_double(spec.euler_tol), ref_tables=tables,
        ref_eval=ref_eval, qp_code=_QP_CODE.substitute(common, rho=c_double(spec.rho)) if qp else "",
        law_call=(_QP_CALL if qp else _LAW_CALL).substitute(common),
        plant_code=_plant_code(common) if spec.with_plant else "")
    includes = " ".join(f"-I{d}" for d in spec.include_dirs)
    sources = " ".join(spec.sources)
    gen = [f for f in spec.sources if f != f"{P}.c"]
    makefile = _MAKEFILE.substitute(common, includes=includes, sources=sources, gen_sources=" ".join(gen),
                                    gen_flags=" ".join(GEN_FLAGS + (GEN_FLAGS_OSQP if qp else ())),
                                    qp_make_note=", plus OSQP's generated sources" if qp else "",
                                    **_check_make(spec, common))
    readme = _README.substitute(common, sources=sources,
                                qp_readme=" and OSQP's generated sources in `osqp/`" if qp else "",
                                qp_build=f" (include paths {includes}) " if qp else " ")
    return {f"{P}.h": header, f"{P}.c": source, "Makefile": makefile, "README.md": readme}
