/* Composite adaptation, the twin of controllers/composite.py (tutorial eqs. 108-111; Slotine & Li,
 * Applied Nonlinear Control, 8.8 for the bounded-gain forgetting):
 *
 *   v = q_d' - Lambda e,  a = q_d'' - Lambda e',  r = q' - v                    (91, 92)
 *   tau = Y(q, q', v, a) theta_hat - K_D r                                       (94)
 *   Y_f = w Y_D + Z,  eps = Y_f theta_hat - tau_f,  tau_f' = w (tau - tau_f)     (72, 74)
 *   theta_hat' = -F (Y^T r + Y_f^T eps)                                          (108)
 *   least squares: d/dt F^-1 = Y_f^T Y_f (109); forgetting: - lambda F^-1 added,
 *   lambda = lambda0 max(0, 1 - 1 / (lambda_min(F^-1) k0)); gradient: F = F0
 *   V = 1/2 r^T D r + 1/2 theta_tilde^T F^-1 theta_tilde (F0^-1 for the gradient)
 *
 * arg: Lambda, K_D (n x n). k: w, least squares or forgetting (1/0), forgetting (1/0), lambda0, k0.
 * x = (theta_hat, Z (n x p), tau_f, F^-1 (p x p, least squares and forgetting only)).
 * F rho is solved from F^-1 (the Python law forms F = inv(F^-1): the same to rounding). */
#include <math.h>
#include <string.h>

#include "filtered_regressor.h"
#include "lu.h"

/* The smallest eigenvalue of the symmetric matrix whose lower triangle A holds (numpy's
 * eigvalsh(A)[0]), by cyclic Jacobi rotations (O(p^3) a sweep: kernel_refusal() keeps p small). */
static double smallest_eigenvalue(int p, const double *A)
{
    double S[p * p];
    for (int i = 0; i < p; i++)
        for (int j = 0; j <= i; j++) S[i * p + j] = S[j * p + i] = A[i * p + j];
    for (int sweep = 0; sweep < 50; sweep++) {
        double off = 0.0, diag = 0.0;
        for (int i = 0; i < p; i++) {
            diag += S[i * p + i] * S[i * p + i];
            for (int j = i + 1; j < p; j++) off += S[i * p + j] * S[i * p + j];
        }
        if (off <= 1e-34 * diag) break;
        for (int k = 0; k < p; k++)
            for (int l = k + 1; l < p; l++) {
                const double akl = S[k * p + l];
                if (akl == 0.0) continue;
                const double th = (S[l * p + l] - S[k * p + k]) / (2.0 * akl);
                const double t = (th >= 0 ? 1.0 : -1.0) / (fabs(th) + sqrt(th * th + 1.0));
                const double cs = 1.0 / sqrt(t * t + 1.0), sn = t * cs;
                for (int i = 0; i < p; i++) {    /* S = J^T S J on columns k, l, then rows */
                    const double sik = S[i * p + k], sil = S[i * p + l];
                    S[i * p + k] = cs * sik - sn * sil;
                    S[i * p + l] = sn * sik + cs * sil;
                }
                for (int j = 0; j < p; j++) {
                    const double skj = S[k * p + j], slj = S[l * p + j];
                    S[k * p + j] = cs * skj - sn * slj;
                    S[l * p + j] = sn * skj + cs * slj;
                }
                S[k * p + l] = S[l * p + k] = 0.0;
            }
    }
    double lo = S[0];
    for (int i = 1; i < p; i++)
        if (S[i * p + i] < lo) lo = S[i * p + i];
    return lo;
}

int law_kernel(const law_ctx *c, const law_signals *s, const double *x, double *y, double *dx)
{
    const int n = c->n, p = c->p;
    const double *Lambda = c->arg[0], *K_D = c->arg[1];
    const double w = c->k[0], lambda0 = c->k[3], k0 = c->k[4];
    const int ls = c->k[1] != 0.0, forget = c->k[2] != 0.0;
    const double *th = x, *Z = x + p, *tau_f = Z + n * p, *F_inv = tau_f + n;
    double *dZ = dx + p, *dtau_f = dZ + n * p, *dF_inv = dtau_f + n;
    double v[LAW_MAX_N], a[LAW_MAX_N], r[LAW_MAX_N], tau[LAW_MAX_N], eps[LAW_MAX_N];
    double Y[LAW_MAX_N * LAW_MAX_P], Yf[LAW_MAX_N * LAW_MAX_P], rho[LAW_MAX_P], e2[LAW_MAX_P];

    law_slotine_li_var(c, s, Lambda, v, a, r);                          /* (91, 92) */
    law_slotine_li_tau(c, s, K_D, v, a, r, th, Y, tau);                 /* (94, 96) */
    filtered_regressor(c, s, w, Z, tau_f, th, Yf, eps, dZ);
    for (int i = 0; i < n; i++) dtau_f[i] = w * (tau[i] - tau_f[i]);
    law_matTvec(n, p, Y, r, rho);
    law_matTvec(n, p, Yf, eps, e2);
    for (int j = 0; j < p; j++) rho[j] = -(rho[j] + e2[j]);   /* (108) */
    const double V_err = lm_kinetic(c->model, c->theta, s->q, r);
    if (!ls) {                                         /* gradient: F = F0 = the base's Gamma^-1 */
        law_adaptive_end(c, tau, th, V_err, rho, y, dx);
        return 0;
    }
    for (int j = 0; j < p; j++)                        /* (109): Y_f^T Y_f */
        for (int k = 0; k < p; k++) {
            double t = 0.0;
            for (int i = 0; i < n; i++) t += Yf[i * p + j] * Yf[i * p + k];
            dF_inv[j * p + k] = t;
        }
    if (forget) {
        const double lam_min = smallest_eigenvalue(p, F_inv);
        const double f = 1.0 - 1.0 / (lam_min * k0);
        const double lam = lambda0 * (f > 0.0 ? f : 0.0);
        for (int k = 0; k < p * p; k++) dF_inv[k] -= lam * F_inv[k];
    }
    double tt[LAW_MAX_P], Ftt[LAW_MAX_P];
    if (lu_solve(p, F_inv, rho, dx)) return 1;         /* theta_hat' = F rho (singular: Python) */
    memcpy(y, tau, n * sizeof(double));
    memcpy(y + n, th, p * sizeof(double));
    for (int j = 0; j < p; j++) tt[j] = th[j] - c->theta[j];
    law_matvec(p, p, F_inv, tt, Ftt);
    y[n + p] = V_err + 0.5 * law_dot(p, tt, Ftt);
    return 0;
}
