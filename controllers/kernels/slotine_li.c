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
    double v[LAW_MAX_N], a[LAW_MAX_N], r[LAW_MAX_N];
    law_slotine_li_var(c, s, c->arg[0], v, a, r);              /* (91, 92) */
    law_slotine_li_end(c, s, c->arg[1], v, a, r, x, y, dx);    /* (94, 96, 97, 86) */
    return 0;
}
