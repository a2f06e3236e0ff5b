/* The control of Slotine & Li (tutorial eqs. 91-96), shared by the twins of the laws that use it
 * (slotine_li.c, composite.c):
 *
 *   v = q_d' - Lambda e,  a = q_d'' - Lambda e',  r = q' - v          (91, 92, 100)
 *   tau = Y(q, q', v, a) theta_hat - K_D r                             (94, 96)
 */
#ifndef COSIM_SLOTINE_LI_H
#define COSIM_SLOTINE_LI_H

#include "law.h"

/* r, Y (n x p) and tau at theta_hat, with the gains Lambda and K_D (n x n). */
static void slotine_li_control(const law_ctx *c, const law_signals *s, const double *Lambda,
                               const double *K_D, const double *theta_hat, double *r, double *Y,
                               double *tau)
{
    const int n = c->n, p = c->p;
    double v[LAW_MAX_N], a[LAW_MAX_N], Kr[LAW_MAX_N];
    law_matvec(n, n, Lambda, s->e, v);
    law_matvec(n, n, Lambda, s->de, a);
    for (int i = 0; i < n; i++) {
        v[i] = s->dq_d[i] - v[i];                      /* (92) */
        a[i] = s->ddq_d[i] - a[i];
        r[i] = s->dq[i] - v[i];                        /* (91) */
    }
    lm_regressor(c->model, s->q, s->dq, v, a, Y);      /* (96) */
    law_matvec(n, p, Y, theta_hat, tau);
    law_matvec(n, n, K_D, r, Kr);
    for (int i = 0; i < n; i++) tau[i] -= Kr[i];       /* (94) */
}

#endif
