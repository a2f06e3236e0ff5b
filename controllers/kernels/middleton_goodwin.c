/* Middleton & Goodwin adaptive computed torque with a filtered regressor, the twin of
 * controllers/middleton_goodwin.py (tutorial eqs. 72-82), on the two-link arm:
 *
 *   Y_f = w Y_D + Z,  eps = Y_f theta_hat - tau_f,  tau_f' = w (tau - tau_f)             (72, 74)
 *   rho = -Y_f^T eps / (1 + kappa |Y_f|_F^2),  theta_hat' = Proj(Gamma^-1 rho)
 *   Proj: on D(q; theta_hat) > 0 with the margin epsilon (law_twolink_inertia_margin), boundary
 *   layer delta (law_project, as the base's rate_of)
 *   a = q_d'' - K_v e' - K_p e                                                          (38, 40)
 *   D_hat' = C_hat + C_hat^T + D(q; theta_hat')                                         (80)
 *   tau = Y(q, q', q', a) theta_hat + (1/w) [Y_f theta_hat' - D_hat' D_hat^-1 eps]      (79)
 *   V = theta_tilde^T Gamma theta_tilde
 *
 * The projection is the two-link arm's (MiddletonGoodwin.constraint); other models have none.
 * arg: K_p, K_v (n x n). k: w, kappa, epsilon, delta. x = (theta_hat, Z (n x p), tau_f). */
#include "filtered_regressor.h"
#include "lu.h"
#include "pd_adaptive.h"

/* numpy's sum of the squares of the n p entries (pairwise: eight partial sums from 8 terms on). */
static double sum_squares(int m, const double *A)
{
    double s = 0.0;
    if (m < 8) {
        for (int k = 0; k < m; k++) s += A[k] * A[k];
        return s;
    }
    double r[8];
    for (int k = 0; k < 8; k++) r[k] = A[k] * A[k];
    int k = 8;
    for (; k + 8 <= m; k += 8)
        for (int j = 0; j < 8; j++) r[j] += A[k + j] * A[k + j];
    s = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
    for (; k < m; k++) s += A[k] * A[k];
    return s;
}

int law_kernel(const law_ctx *c, const law_signals *s, const double *x, double *y, double *dx)
{
    const int n = c->n, p = c->p;
    const double *K_p = c->arg[0], *K_v = c->arg[1], *G = c->Gamma_inv;
    const double w = c->k[0], kappa = c->k[1], epsilon = c->k[2], delta = c->k[3];
    const double *th = x, *Z = x + p, *tau_f = Z + n * p;
    double *dZ = dx + p, *dtau_f = dZ + n * p;
    double Yf[LAW_MAX_N * LAW_MAX_P], Y[LAW_MAX_N * LAW_MAX_P], eps[LAW_MAX_N], rho[LAW_MAX_P];
    double dth[LAW_MAX_P], a[LAW_MAX_N], tau[LAW_MAX_N], z[LAW_MAX_N];
    double D[LAW_MAX_N * LAW_MAX_N], dD[LAW_MAX_N * LAW_MAX_N], C[LAW_MAX_N * LAW_MAX_N];
    double Yfd[LAW_MAX_N], dDz[LAW_MAX_N];

    filtered_regressor(c, s, w, Z, tau_f, th, Yf, eps, dZ);
    law_matTvec(n, p, Yf, eps, rho);
    for (int j = 0; j < p; j++) rho[j] = -rho[j];
    if (kappa != 0.0) {
        const double nrm = 1.0 + kappa * sum_squares(n * p, Yf);
        for (int j = 0; j < p; j++) rho[j] /= nrm;
    }
    law_rate(c, th, rho, eps, G, dth);                 /* theta_hat' now (robust, box), projected: */
    if (c->model->kind == LAW_MODEL_TWOLINK) {         /* Proj on D(q; theta_hat) > 0 */
        double dg[4];
        const double g = law_twolink_inertia_margin(th, epsilon, dg);
        law_project(p, G, delta, g, dg, dth);
    }
    pd_outer(n, K_p, K_v, s, a);                       /* (38, 40) */
    lm_coriolis(c->model, th, s->q, s->dq, C);         /* C(q, q'; theta_hat) */
    lm_inertia(c->model, dth, s->q, dD);
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++) dD[n * i + j] = C[n * i + j] + C[n * j + i] + dD[n * i + j];   /* (80) */
    lm_inertia(c->model, th, s->q, D);
    if (lu_solve(n, D, eps, z)) return 1;              /* a singular D_hat: the Python law decides */
    lm_regressor(c->model, s->q, s->dq, s->dq, a, Y);
    law_matvec(n, p, Y, th, tau);
    law_matvec(n, p, Yf, dth, Yfd);
    law_matvec(n, n, dD, z, dDz);
    for (int i = 0; i < n; i++) {
        tau[i] += (Yfd[i] - dDz[i]) / w;               /* (79) */
        dtau_f[i] = w * (tau[i] - tau_f[i]);
    }
    law_adaptive_y(c, tau, th, 0.0, y);
    const double *th_u = th, *rho_u = rho;            /* keeps rho for a PI update's second call */
    law_update_terms(c, &th_u, &rho_u);
    memcpy(dx, dth, p * sizeof(double));              /* the projected rate, computed once above */
    return 0;
}
