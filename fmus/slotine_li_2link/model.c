/* Slotine & Li two-link arm in the horizontal plane: D(q) ddq + C(q, dq) dq = tau (see README.md).
 * The state is the outputs q and dq themselves; RK4 with n_substeps substeps per communication
 * step, the input tau held over the step. */
#include "cosim_model.h"

#include <math.h>

/* ddq = D(q)^-1 (tau - C(q, dq) dq), with D and C of eq. 17 in the linear parameters a1..a4. */
static void acceleration(const ModelVars *v, const double q[2], const double dq[2],
                         const double tau[2], double ddq[2]) {
    const double c = cos(q[1]), s = sin(q[1]);
    const double H11 = v->a1 + 2.0 * v->a3 * c + 2.0 * v->a4 * s;
    const double H12 = v->a2 + v->a3 * c + v->a4 * s;
    const double H22 = v->a2;
    const double h = v->a3 * s - v->a4 * c;
    /* b = tau - C dq with C = [[-h dq2, -h (dq1 + dq2)], [h dq1, 0]] */
    const double b1 = tau[0] + h * dq[1] * dq[0] + h * (dq[0] + dq[1]) * dq[1];
    const double b2 = tau[1] - h * dq[0] * dq[0];
    /* D is symmetric positive definite (it is the inertia matrix), so det > 0: Cramer's rule. */
    const double det = H11 * H22 - H12 * H12;
    ddq[0] = (H22 * b1 - H12 * b2) / det;
    ddq[1] = (H11 * b2 - H12 * b1) / det;
}

/* x = (q1, q2, dq1, dq2); dx/dt = (dq, ddq). */
static void derivative(const ModelVars *v, const double x[4], double dx[4]) {
    dx[0] = x[2];
    dx[1] = x[3];
    acceleration(v, &x[0], &x[2], v->tau, &dx[2]);
}

CosimStatus model_initialize(Model *m) {
    ModelVars *v = &m->v;
    if (v->n_substeps < 1)
        return cosim_log(m, COSIM_ERROR, "n_substeps = %d, must be >= 1", (int)v->n_substeps);
    v->a1 = v->I1 + v->m1 * v->lc1 * v->lc1 + v->Ie + v->me * v->lce * v->lce + v->me * v->l1 * v->l1;
    v->a2 = v->Ie + v->me * v->lce * v->lce;
    v->a3 = v->me * v->l1 * v->lce * cos(v->delta_e);
    v->a4 = v->me * v->l1 * v->lce * sin(v->delta_e);
    /* D > 0 for every q2 iff a1 a2 - a2^2 > a3^2 + a4^2 (the worst case of det over q2). */
    if (!(v->a2 > 0.0 && v->a1 * v->a2 - v->a2 * v->a2 > v->a3 * v->a3 + v->a4 * v->a4))
        return cosim_log(m, COSIM_ERROR, "the parameters give an inertia matrix D(q) that is not "
                         "positive definite for all q (a1 = %g, a2 = %g, a3 = %g, a4 = %g)",
                         v->a1, v->a2, v->a3, v->a4);
    for (int i = 0; i < 2; i++) {
        v->q[i] = v->q0[i];
        v->dq[i] = v->dq0[i];
    }
    return COSIM_OK;
}

CosimStatus model_step(Model *m, double t, double h) {
    ModelVars *v = &m->v;
    double x[4] = {v->q[0], v->q[1], v->dq[0], v->dq[1]};
    const double dt = h / v->n_substeps;
    for (int k = 0; k < v->n_substeps; k++) {
        double k1[4], k2[4], k3[4], k4[4], y[4];
        derivative(v, x, k1);
        for (int i = 0; i < 4; i++) y[i] = x[i] + 0.5 * dt * k1[i];
        derivative(v, y, k2);
        for (int i = 0; i < 4; i++) y[i] = x[i] + 0.5 * dt * k2[i];
        derivative(v, y, k3);
        for (int i = 0; i < 4; i++) y[i] = x[i] + dt * k3[i];
        derivative(v, y, k4);
        for (int i = 0; i < 4; i++) x[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
    for (int i = 0; i < 4; i++)
        if (!isfinite(x[i]))
            return cosim_log(m, COSIM_ERROR, "the state is not finite after the step from t = %g "
                             "(tau = [%g, %g])", t, v->tau[0], v->tau[1]);
    v->q[0] = x[0], v->q[1] = x[1], v->dq[0] = x[2], v->dq[1] = x[3];
    return COSIM_OK;
}

void model_outputs(Model *m) {
    ModelVars *v = &m->v;
    acceleration(v, v->q, v->dq, v->tau, v->ddq);
}
