/* The filtered regressor of Middleton & Goodwin (tutorial eq. 72) on the two-link arm, shared by
 * the twins of controllers/middleton_goodwin.py and controllers/composite.py (whose filter is
 * middleton_goodwin.py's):
 *
 *   Y_D(q, x) theta = D(q; theta) x,   Y_Ddot(q, q') theta = D'(q, q'; theta) q'
 *   U = Y(q, q', q', -w q') - Y_Ddot(q, q')          (= Y_2 - w Y_D, the input of the filter Z)
 *   Y_f = w Y_D(q, q') + Z,  Z' = w (U - Z),  eps = Y_f theta_hat - tau_f      (72, 74)
 *
 * Only the two-link model of Slotine & Li (cosim/robots/twolink.py), which is gravity-free and
 * gives Y_Ddot in closed form: the laws' kernel_refusal() sends other models to the Python law. */
#ifndef COSIM_FILTERED_REGRESSOR_H
#define COSIM_FILTERED_REGRESSOR_H

#include <math.h>

#include "law.h"

/* SlotineLi2Link.regressor_Ddot: only cos q2 and sin q2 vary, at the rate q2'. */
static void twolink_regressor_Ddot(const double *q, const double *dq, double *Yd)
{
    const double c2 = cos(q[1]), s2 = sin(q[1]);
    const double k1 = (2.0 * dq[0] + dq[1]) * dq[1], k2 = dq[0] * dq[1];
    Yd[0] = 0.0; Yd[1] = 0.0; Yd[2] = -s2 * k1; Yd[3] = c2 * k1;
    Yd[4] = 0.0; Yd[5] = 0.0; Yd[6] = -s2 * k2; Yd[7] = c2 * k2;
}

/* Y_f, eps and Z' from the states Z (n x p) and tau_f (n), at theta_hat. */
static void filtered_regressor(const law_ctx *c, const law_signals *s, double w, const double *Z,
                               const double *tau_f, const double *theta_hat, double *Yf, double *eps,
                               double *dZ)
{
    const int n = c->n, np_ = c->n * c->p;
    double zero[LAW_MAX_N] = {0.0}, mwdq[LAW_MAX_N];
    double YD[LAW_MAX_N * LAW_MAX_P], U[LAW_MAX_N * LAW_MAX_P], Yd[LAW_MAX_N * LAW_MAX_P];
    lm_regressor(c->model, s->q, zero, zero, s->dq, YD);        /* Y_D(q, q') (g = 0) */
    for (int i = 0; i < n; i++) mwdq[i] = -w * s->dq[i];
    lm_regressor(c->model, s->q, s->dq, s->dq, mwdq, U);
    twolink_regressor_Ddot(s->q, s->dq, Yd);
    for (int k = 0; k < np_; k++) {
        U[k] -= Yd[k];
        Yf[k] = w * YD[k] + Z[k];                               /* (72) */
        dZ[k] = w * (U[k] - Z[k]);
    }
    law_matvec(n, c->p, Yf, theta_hat, eps);
    for (int i = 0; i < n; i++) eps[i] -= tau_f[i];             /* (74) */
}

#endif
