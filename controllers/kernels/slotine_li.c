/* Slotine-Li adaptive control, the twin of controllers/slotine_li.py (tutorial eqs. 91-97):
 *
 *   v = q_d' - Lambda e,  a = q_d'' - Lambda e',  r = q' - v          (91, 92, 100)
 *   tau = Y(q, q', v, a) theta_hat - K_D r                             (94)
 *   theta_hat' = -Gamma^-1 Y^T r,  V = 1/2 r^T D r + V_theta           (97, 86)
 *
 * arg: Lambda, K_D (n x n). x = theta_hat. */
#include "slotine_li.h"

int law_kernel(const law_ctx *c, const law_signals *s, const double *x, double *y, double *dx)
{
    const int n = c->n, p = c->p;
    double r[LAW_MAX_N], tau[LAW_MAX_N], Y[LAW_MAX_N * LAW_MAX_P], rho[LAW_MAX_P];

    slotine_li_control(c, s, c->arg[0], c->arg[1], x, r, Y, tau);   /* (91-96) */
    law_matTvec(n, p, Y, r, rho);
    for (int j = 0; j < p; j++) rho[j] = -rho[j];      /* (97): theta_hat' = -Gamma^-1 Y^T r */
    law_adaptive_end(c, tau, x, lm_kinetic(c->model, c->theta, s->q, r), rho, y, dx);
    return 0;
}
