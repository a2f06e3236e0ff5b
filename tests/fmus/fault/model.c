/* Fault-injection FMU for the tests: x'' = -omega^2 x + u, integrated with RK4, which misbehaves
 * as `fault` selects in the communication step [t, t + h) that contains t_fault (and in later
 * steps starting before t_fault + duration). See README.md. */
#include "cosim_model.h"

#include <math.h>
#include <stdint.h>
#include <stdlib.h>

enum { F_NONE, F_ERROR, F_DISCARD, F_NAN, F_SEGFAULT, F_ABORT, F_HANG, F_EXIT };

/* Read through volatiles so that the compiler cannot prove the crash and hang undefined
 * behaviour and replace them with something else (a trap instruction, or nothing). */
static volatile uintptr_t null_address = 0;
static volatile unsigned long spin;

static int fault_now(const ModelVars *v, double t, double h) {
    const double eps = 1e-9 * fmax(1.0, fabs(t));
    return v->fault != F_NONE && t <= v->t_fault + v->duration + eps && v->t_fault < t + h - eps;
}

CosimStatus model_initialize(Model *m) {
    ModelVars *v = &m->v;
    if (v->n_substeps < 1)
        return cosim_log(m, COSIM_ERROR, "n_substeps = %d, must be >= 1", (int)v->n_substeps);
    if (v->fault < F_NONE || v->fault > F_EXIT)
        return cosim_log(m, COSIM_ERROR, "fault = %d, must be 0..7", (int)v->fault);
    v->x = v->x0;
    v->v = v->v0;
    return COSIM_OK;
}

CosimStatus model_step(Model *m, double t, double h) {
    ModelVars *v = &m->v;
    if (fault_now(v, t, h)) {
        switch (v->fault) {
        case F_ERROR:
            return cosim_log(m, COSIM_ERROR, "injected fault: error in the step from t = %g", t);
        case F_DISCARD:
            if (h > v->max_step * (1.0 + 1e-9))
                return cosim_log(m, COSIM_DISCARD, "injected fault: step of %g s from t = %g "
                                 "discarded (steps up to %g s are accepted)", h, t, v->max_step);
            break;
        case F_NAN:
            v->x = v->v = NAN;
            return COSIM_OK;
        case F_SEGFAULT:
            *(volatile int *)null_address = 1;
            break;
        case F_ABORT:
            abort();
        case F_HANG:
            for (;;) spin++;
        case F_EXIT:
            exit(3);
        }
    }
    const double w2 = v->omega * v->omega, dt = h / v->n_substeps;
    double x = v->x, y = v->v;
    for (int k = 0; k < v->n_substeps; k++) {
        /* (x, y)' = (y, -w2 x + u) */
        const double k1x = y, k1y = -w2 * x + v->u;
        const double k2x = y + 0.5 * dt * k1y, k2y = -w2 * (x + 0.5 * dt * k1x) + v->u;
        const double k3x = y + 0.5 * dt * k2y, k3y = -w2 * (x + 0.5 * dt * k2x) + v->u;
        const double k4x = y + dt * k3y, k4y = -w2 * (x + dt * k3x) + v->u;
        x += dt / 6.0 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x);
        y += dt / 6.0 * (k1y + 2.0 * k2y + 2.0 * k3y + k4y);
    }
    v->x = x;
    v->v = y;
    return COSIM_OK;
}

void model_outputs(Model *m) {
    ModelVars *v = &m->v;
    v->a = -v->omega * v->omega * v->x + v->u;
}
