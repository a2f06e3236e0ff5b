/* Computed torque, the twin of controllers/computed_torque.py (tutorial eqs. 35-41):
 *
 *   a   = q_d'' - K(s) e,  K(s) e = K_v e' + K_p e + K_I x (x' = e), or a user's K(s)   (38, 40)
 *   tau = D(q) a + C(q, q') q' + g(q) = Y(q, q', q', a) theta_c                         (35)
 *   V   = xi^T P xi, xi = (e, e') (eq. 50), or (e, e', x) for a user's K(s)
 *
 * arg: K(s) as k, A, B, C, D (law_lti), P, theta_c; k: ns (the states of K(s)), the size of P. */
#include "law.h"

int law_kernel(const law_ctx *c, const law_signals *s, const double *x, double *y, double *dx)
{
    const int n = c->n, ns = (int)c->k[0], m = (int)c->k[1];
    const law_lti K = law_lti_args(c, 0, ns);
    const double *P = c->arg[5], *theta_c = c->arg[6];
    double a[LAW_MAX_N], xi[3 * LAW_MAX_N + LAW_MAX_P], Pxi[3 * LAW_MAX_N + LAW_MAX_P];

    law_lti_y(&K, x, s->e, s->de, a);
    for (int i = 0; i < n; i++) a[i] = s->ddq_d[i] - a[i];          /* (38, 40) */
    lm_torque(c->model, theta_c, s->q, s->dq, s->dq, a, y);          /* (35) */
    for (int i = 0; i < n; i++) {
        xi[i] = s->e[i];
        xi[n + i] = s->de[i];
    }
    for (int i = 0; i < ns; i++) xi[2 * n + i] = x[i];
    law_matvec(m, m, P, xi, Pxi);
    y[n] = law_dot(m, xi, Pxi);                                       /* (50) */
    law_lti_dx(&K, x, s->e, dx);                                      /* x' = A x + B e */
    return 0;
}
