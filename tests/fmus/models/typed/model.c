/* Typed ports test model (model.toml): x' = u + n + b + f with the inputs held, integrated exactly;
 * n2 = 2 n, nb = !b, f2 = 1.5 f at the same instant (direct feedthrough). The float32 variables
 * exist in the FMI 3.0 build only (VR_f is then defined). */
#include "cosim_model.h"

static double rate(const ModelVars *v) {
    double r = v->u + v->n + (v->b ? 1.0 : 0.0);
#ifdef VR_f
    r += v->f;
#endif
    return r;
}

CosimStatus model_initialize(Model *m) {
    m->v.x = m->v.x0;
    model_outputs(m);
    return COSIM_OK;
}

CosimStatus model_step(Model *m, double t, double h) {
    m->v.x += h * rate(&m->v);
    return COSIM_OK;
}

void model_outputs(Model *m) {
    ModelVars *v = &m->v;
    v->n2 = 2 * v->n;
    v->nb = !v->b;
#ifdef VR_f
    v->f2 = 1.5f * v->f;
#endif
}
