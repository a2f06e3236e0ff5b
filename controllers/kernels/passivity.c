/* Passivity-based control with known parameters, the twin of controllers/passivity.py (tutorial
 * eqs. 89-93):
 *
 *   v = q_d' - L(s) e,  a = q_d'' - s L(s) e,  r = q' - v       (91, 92; L(s) = Lambda by default)
 *   tau = Y(q, q', v, a) theta - K_D r                           (89)
 *   V = 1/2 r^T D r                                              (Theorem 3)
 *
 * arg: L(s) as k, A, B, C, D (law_lti), K_D; k: ns (the states of L(s)). */
#include "law.h"

int law_kernel(const law_ctx *c, const law_signals *s, const double *x, double *y, double *dx)
{
    const int n = c->n, ns = (int)c->k[0];
    const law_lti L = law_lti_args(c, 0, ns);
    const double *K_D = c->arg[5];
    double v[LAW_MAX_N], a[LAW_MAX_N], r[LAW_MAX_N], Kr[LAW_MAX_N];

    law_lti_y(&L, x, s->e, s->de, v);
    law_lti_sy(&L, x, s->e, s->de, a);
    for (int i = 0; i < n; i++) {
        v[i] = s->dq_d[i] - v[i];                                   /* (92) */
        a[i] = s->ddq_d[i] - a[i];
        r[i] = s->dq[i] - v[i];                                     /* (91) */
    }
    lm_torque(c->model, c->theta, s->q, s->dq, v, a, y);
    law_matvec(n, n, K_D, r, Kr);
    for (int i = 0; i < n; i++) y[i] -= Kr[i];                      /* (89) */
    y[n] = lm_kinetic(c->model, c->theta, s->q, r);
    law_lti_dx(&L, x, s->e, dx);                                    /* the states of L(s), on e */
    return 0;
}
