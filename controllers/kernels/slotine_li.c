/* Slotine-Li adaptive control, the twin of controllers/slotine_li.py (tutorial eqs. 91-97):
 *
 *   v = q_d' - Lambda e,  a = q_d'' - Lambda e',  r = q' - v          (91, 92, 100)
 *   tau = Y(q, q', v, a) theta_hat - K_D r                             (94)
 *   theta_hat' = -Gamma^-1 Y^T r,  V = 1/2 r^T D r + V_theta           (97, 86)
 *
 * arg: Lambda, K_D (n x n). x = theta_hat. */
#include "law.h"

int law_kernel(const law_ctx *c, const law_signals *s, const double *x, double *y, double *dx)
{
    const int n = c->n, p = c->p;
    const double *Lambda = c->arg[0], *K_D = c->arg[1];
    double v[LAW_MAX_N], a[LAW_MAX_N], r[LAW_MAX_N], tau[LAW_MAX_N], Kr[LAW_MAX_N];
    double Y[LAW_MAX_N * LAW_MAX_P], rho[LAW_MAX_P];

    law_matvec(n, n, Lambda, s->e, v);
    law_matvec(n, n, Lambda, s->de, a);
    for (int i = 0; i < n; i++) {
        v[i] = s->dq_d[i] - v[i];                      /* (92) */
        a[i] = s->ddq_d[i] - a[i];
        r[i] = s->dq[i] - v[i];                        /* (91) */
    }
    lm_regressor(c->model, s->q, s->dq, v, a, Y);      /* (96) */
    law_matvec(n, p, Y, x, tau);
    law_matvec(n, n, K_D, r, Kr);
    for (int i = 0; i < n; i++) tau[i] -= Kr[i];       /* (94) */
    law_matTvec(n, p, Y, r, rho);
    for (int j = 0; j < p; j++) rho[j] = -rho[j];      /* (97): theta_hat' = -Gamma^-1 Y^T r */
    law_adaptive_end(c, tau, x, lm_kinetic(c->model, c->theta, s->q, r), rho, y, dx);
    return 0;
}
