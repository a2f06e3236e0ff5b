/* What the compiled twins of tutorial section 3.2's laws share (spong_ortega.c, amestegui.c,
 * craig.c; the outer loop also middleton_goodwin.c and kelly_carelli.c), as
 * controllers/_pd_adaptive.py and controllers/base.py compute them: the PD outer loop
 * (eqs. 38, 40), B^T P x = e' + lambda_P e (eq. 50) and x^T P x with x = (e, e') (eqs. 52, 61),
 * in the Python forms' order of operations. Gains are n x n, row-major. */
#ifndef COSIM_PD_ADAPTIVE_H
#define COSIM_PD_ADAPTIVE_H

#include "law.h"

/* a = q_d'' - K_v e' - K_p e (eqs. 38, 40) */
static inline void pd_outer(int n, const double *K_p, const double *K_v, const law_signals *s, double *a)
{
    double Kve[LAW_MAX_N], Kpe[LAW_MAX_N];
    law_matvec(n, n, K_v, s->de, Kve);
    law_matvec(n, n, K_p, s->e, Kpe);
    for (int i = 0; i < n; i++) a[i] = s->ddq_d[i] - Kve[i] - Kpe[i];
}

/* B^T P x = e' + lambda_P e (eq. 50) */
static inline void pd_BtPx(int n, const double *lambda_P, const law_signals *s, double *sP)
{
    law_matvec(n, n, lambda_P, s->e, sP);
    for (int i = 0; i < n; i++) sP[i] = s->de[i] + sP[i];
}

/* x^T P x, x = (e, e'), P 2n x 2n, summed joint by joint as base.py's ErrorQuadratic does for
 * the diagonal blocks of eq. 50 (the same numbers then; any P otherwise) */
static inline double pd_error_quadratic(int n, const double *P, const law_signals *s)
{
    double x[2 * LAW_MAX_N], Px[2 * LAW_MAX_N], v = 0.0;
    for (int i = 0; i < n; i++) {
        x[i] = s->e[i];
        x[n + i] = s->de[i];
    }
    law_matvec(2 * n, 2 * n, P, x, Px);
    for (int i = 0; i < n; i++) v += x[i] * Px[i] + x[n + i] * Px[n + i];
    return v;
}

#endif
