/* Sadegh-Horowitz adaptive control, the twin of controllers/sadegh_horowitz.py (tutorial eq. 102
 * in Slotine-Li's eqs. 91-97), for any proper L(s) as controllers/outer_loop.py realises it:
 * L(s) e = C z + D e with z' = A z + B e (from L0 + L1/s + L2/s^2, z = (int e, int int e), or from
 * a user's L_s):
 *
 *   z' = A z + B e,  v = q_d' - (C z + D e),  a = v' = q_d'' - (C z' + D e'),  r = q' - v   (92, 91)
 *   tau = Y(q, q', v, a) theta_hat - K_D r                                                   (94)
 *   theta_hat' = -Gamma^-1 Y^T r,  V = 1/2 r^T D(q) r + V_theta                              (97, 86)
 *
 * arg: K_D (n x n), then L(s) as k, A, B, C, D (law_lti; k = 0). x = (theta_hat, z),
 * ns = nx - p (0: a static L). */
#include "law.h"

int law_kernel(const law_ctx *c, const law_signals *s, const double *x, double *y, double *dx)
{
    const int n = c->n, p = c->p, ns = c->nx - p;
    const double *K_D = c->arg[0];
    const law_lti L = law_lti_args(c, 1, ns);
    double Le[LAW_MAX_N], sLe[LAW_MAX_N], v[LAW_MAX_N], a[LAW_MAX_N], r[LAW_MAX_N];

    /* z' into dx after theta_hat's p rates (law_slotine_li_end writes dx[0:p] only) */
    law_lti_dx(&L, x + p, s->e, dx + p);
    law_lti_y(&L, x + p, s->e, s->de, Le);
    law_lti_sy(&L, x + p, s->e, s->de, sLe);
    for (int i = 0; i < n; i++) {
        v[i] = s->dq_d[i] - Le[i];                     /* (92) */
        a[i] = s->ddq_d[i] - sLe[i];                   /* a = v' = q_d'' - s L(s) e */
        r[i] = s->dq[i] - v[i];                        /* (91) */
    }
    law_slotine_li_end(c, s, K_D, v, a, r, x, y, dx);  /* (94, 97, 86) */
    return 0;
}
