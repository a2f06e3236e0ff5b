/* DC motors with armature dynamics (eq. 112), one per joint: L_a di/dt + R_a i = u - G K_e dq,
 * tau = G K_T i (see README.md). The state is the output i. For inputs held over the step the
 * electrical mode is linear in i, so the step is its exact solution,
 *     i(t + h) = i_inf + (i(t) - i_inf) exp(-h R_a / L_a),   i_inf = (u - G K_e dq) / R_a,
 * accurate for any mu = L_a / R_a however small against h (no stiffness limit), and i = i_inf for
 * L_a = 0. The supply limit clips u before the step; the current limit clips i after it, which is
 * the exact solution of the current held at the bound (i moves monotonically towards i_inf). */
#include "cosim_model.h"

#include <math.h>

#define NM N_R_a
#if NM < 2 || N_L_a != NM || N_K_T != NM || N_K_e != NM || N_G != NM || N_u_max != NM || \
    N_i_max != NM || N_i0 != NM || N_u != NM || N_dq != NM || N_tau != NM || N_i != NM || N_u_a != NM
#error "model.toml: every vector must have the same size n >= 2 (size 1 would be a scalar field)"
#endif

static double clip(double x, double limit) {
    if (limit <= 0.0) return x;                /* 0: no limit */
    return x > limit ? limit : (x < -limit ? -limit : x);
}

CosimStatus model_initialize(Model *m) {
    ModelVars *v = &m->v;
    for (int k = 0; k < NM; k++) {
        const char *bad = NULL;
        double val = 0.0;
        if (!(v->R_a[k] > 0.0)) bad = "R_a", val = v->R_a[k];
        else if (!(v->L_a[k] >= 0.0) || isinf(v->L_a[k])) bad = "L_a", val = v->L_a[k];
        else if (!(v->K_T[k] > 0.0) || isinf(v->K_T[k])) bad = "K_T", val = v->K_T[k];
        else if (!(v->K_e[k] >= 0.0) || isinf(v->K_e[k])) bad = "K_e", val = v->K_e[k];
        else if (!(v->G[k] > 0.0) || isinf(v->G[k])) bad = "G", val = v->G[k];
        else if (!(v->u_max[k] >= 0.0)) bad = "u_max", val = v->u_max[k];
        else if (!(v->i_max[k] >= 0.0)) bad = "i_max", val = v->i_max[k];
        else if (!isfinite(v->i0[k])) bad = "i0", val = v->i0[k];
        if (bad)
            return cosim_log(m, COSIM_ERROR, "motor %d: %s = %g; expected R_a, K_T, G > 0 and "
                             "L_a, K_e, u_max, i_max >= 0 (finite)", k + 1, bad, val);
        if (v->i_max[k] > 0.0 && fabs(v->i0[k]) > v->i_max[k])
            return cosim_log(m, COSIM_ERROR, "motor %d: i0 = %g is beyond the current limit "
                             "i_max = %g", k + 1, v->i0[k], v->i_max[k]);
        v->i[k] = v->i0[k];
        v->u_a[k] = clip(v->u[k], v->u_max[k]);  /* before the first step: the u set so far */
    }
    return COSIM_OK;
}

CosimStatus model_step(Model *m, double t, double h) {
    ModelVars *v = &m->v;
    for (int k = 0; k < NM; k++) {
        const double u = clip(v->u[k], v->u_max[k]);
        const double i_inf = (u - v->G[k] * v->K_e[k] * v->dq[k]) / v->R_a[k];
        double i = i_inf;
        if (v->L_a[k] > 0.0)  /* -expm1(-x) = 1 - exp(-x) without cancellation for small x */
            i = v->i[k] + (i_inf - v->i[k]) * -expm1(-h * v->R_a[k] / v->L_a[k]);
        i = clip(i, v->i_max[k]);
        if (!isfinite(i))
            return cosim_log(m, COSIM_ERROR, "motor %d: the current is not finite after the step "
                             "from t = %g (u = %g, dq = %g)", k + 1, t, v->u[k], v->dq[k]);
        v->i[k] = i;
        v->u_a[k] = u;
    }
    return COSIM_OK;
}

void model_outputs(Model *m) {
    ModelVars *v = &m->v;
    for (int k = 0; k < NM; k++) {
        v->tau[k] = v->G[k] * v->K_T[k] * v->i[k];
    }
}
