/* Step rejection and error test model (model.toml): x' = u, exact with u held. */
#include "cosim_model.h"

CosimStatus model_initialize(Model *m) {
    m->v.x = m->v.x0;
    return COSIM_OK;
}

CosimStatus model_step(Model *m, double t, double h) {
    ModelVars *v = &m->v;
    const double eps = 1e-9 * h;
    if (v->mode == 1 && h > v->h_max * (1.0 + 1e-9) && t + h > v->t_lo + eps && t < v->t_hi - eps)
        return cosim_log(m, COSIM_DISCARD, "step of %g s from t = %g s is longer than h_max = %g s",
                         h, t, v->h_max);
    if (v->mode >= 2 && t >= v->t_lo - eps)
        return cosim_log(m, v->mode == 2 ? COSIM_ERROR : COSIM_FATAL, "failing at t = %g s "
                         "(mode %d)", t, (int)v->mode);
    v->x += h * v->u;
    return COSIM_OK;
}

void model_outputs(Model *m) {}
