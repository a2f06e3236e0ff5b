/* The filtered regressor of Middleton & Goodwin (tutorial eq. 72), shared by the twins of
 * controllers/middleton_goodwin.py and controllers/composite.py (whose filter is
 * middleton_goodwin.py's), in the same steps as MiddletonGoodwin.Y_D, Y_Ddot and filter_input:
 *
 *   Y_D(q, x) theta = D(q; theta) x = (Y(q, 0, 0, x) - Y(q, 0, 0, 0)) theta
 *   Y_Ddot(q, q') theta = D'(q, q'; theta) q': the two-link arm's closed form
 *       (SlotineLi2Link.regressor_Ddot), else (Y_D(q + h q', q') - Y_D(q - h q', q')) / (2 h), h = 1e-6
 *   U = Y(q, q', q', -w q') - Y_Ddot(q, q')          (= Y_2 - w Y_D, the input of the filter Z)
 *   Y_f = w Y_D(q, q') + Z,  Z' = w (U - Z),  eps = Y_f theta_hat - tau_f      (72, 74)
 *
 * The two-link arm is gravity-free (no Y(q, 0, 0, 0) term); a serial arm in base parameters has
 * gravity and no closed-form Y_Ddot: the laws' filter_refusal() checks that the Python model is
 * one of these two. */
#ifndef COSIM_FILTERED_REGRESSOR_H
#define COSIM_FILTERED_REGRESSOR_H

#include <math.h>

#include "law.h"

static void regressor_D(const law_model *m, const double *q, const double *x, double *YD)
{
    const double zero[LAW_MAX_N] = {0.0};
    lm_regressor(m, q, zero, zero, x, YD);
    if (m->kind == LAW_MODEL_TWOLINK) return;
    double G[LAW_MAX_N * LAW_MAX_P];
    lm_regressor(m, q, zero, zero, zero, G);
    for (int k = 0; k < m->n * m->p; k++) YD[k] -= G[k];
}

static void regressor_Ddot(const law_model *m, const double *q, const double *dq, double *Yd)
{
    if (m->kind == LAW_MODEL_TWOLINK) {   /* only cos q2 and sin q2 vary, at the rate q2' */
        const double c2 = cos(q[1]), s2 = sin(q[1]);
        const double k1 = (2.0 * dq[0] + dq[1]) * dq[1], k2 = dq[0] * dq[1];
        Yd[0] = 0.0; Yd[1] = 0.0; Yd[2] = -s2 * k1; Yd[3] = c2 * k1;
        Yd[4] = 0.0; Yd[5] = 0.0; Yd[6] = -s2 * k2; Yd[7] = c2 * k2;
        return;
    }
    const double h = 1e-6;
    double qp[LAW_MAX_N], qm[LAW_MAX_N], Ym[LAW_MAX_N * LAW_MAX_P];
    for (int i = 0; i < m->n; i++) {
        const double hdq = h * dq[i];
        qp[i] = q[i] + hdq;
        qm[i] = q[i] - hdq;
    }
    regressor_D(m, qp, dq, Yd);
    regressor_D(m, qm, dq, Ym);
    for (int k = 0; k < m->n * m->p; k++) Yd[k] = (Yd[k] - Ym[k]) / (2 * h);
}

/* Y_f, eps and Z' from the states Z (n x p) and tau_f (n), at theta_hat. */
static void filtered_regressor(const law_ctx *c, const law_signals *s, double w, const double *Z,
                               const double *tau_f, const double *theta_hat, double *Yf, double *eps,
                               double *dZ)
{
    const int n = c->n, np_ = c->n * c->p;
    double mwdq[LAW_MAX_N];
    double YD[LAW_MAX_N * LAW_MAX_P], U[LAW_MAX_N * LAW_MAX_P], Yd[LAW_MAX_N * LAW_MAX_P];
    regressor_D(c->model, s->q, s->dq, YD);
    for (int i = 0; i < n; i++) mwdq[i] = -w * s->dq[i];
    lm_regressor(c->model, s->q, s->dq, s->dq, mwdq, U);
    regressor_Ddot(c->model, s->q, s->dq, Yd);
    for (int k = 0; k < np_; k++) {
        U[k] -= Yd[k];
        Yf[k] = w * YD[k] + Z[k];                               /* (72) */
        dZ[k] = w * (U[k] - Z[k]);
    }
    law_matvec(n, c->p, Yf, theta_hat, eps);
    for (int i = 0; i < n; i++) eps[i] -= tau_f[i];             /* (74) */
}

#endif
