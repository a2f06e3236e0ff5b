/* The RK4 substeps of a Model Exchange FMU's communication step, for cosim.fmu.me (loaded with
 * ctypes, not part of any FMU): made from C they cost one ctypes round trip per communication step
 * instead of some 15 per substep. The arithmetic, and the FMI calls in their order, are those of
 * MEBlock's Python RK4 (cosim/fmu/me.py, _rk4 and _integrate), so both give the same numbers bit
 * for bit. Only the FMU's standard functions are called, through the pointers the importer loaded.
 * The substeps stop at the first one after which an event indicator left its domain (the caller
 * locates the crossing within that substep), or that asked for a step event or termination. */
#include <stdbool.h>
#include <stddef.h>
#include <string.h>

typedef struct {
    void *set_time, *set_x, *get_dx, *get_z, *completed;  /* completed NULL: not needed */
    void *instance;
    int fmi3;                 /* fmi3CompletedIntegratorStep takes bool, fmi2's fmi2Boolean (int) */
    size_t nx, nz;
    double *x;                /* in: the states at t; out: at t_reached */
    double *work;             /* 6 nx doubles */
    double *z;                /* nz doubles: the indicators at t_reached */
    const unsigned char *zpos;/* each indicator's domain at t (z > 0) */
    int failed;               /* the call whose status is returned: 0 time, 1 states, 2 derivatives,
                               * 3 indicators, 4 completed step, 5 set inputs, 6 get outputs */
    int event;                /* 0 none, 1 an indicator left its domain, 2 step event, 3 terminate */
    double t_reached, t_before;   /* the substep of a state event: from t_before (x_before) */
    double *x_before;         /* nx doubles */
    /* The block's Real inputs set before the substeps and its Real outputs got after them, so
     * that a plain step is one ctypes call (as fmi_step.c makes a Co-Simulation step); NULL: not
     * made. The outputs are not read after a substep that ends in an event. */
    void *set_in, *get_out;
    const unsigned int *vr_in;
    size_t n_vr_in, n_in;
    const double *u;
    const unsigned int *vr_out;
    size_t n_vr_out, n_out;
    double *y;
} cosim_me_call;

typedef int (*set_time_f)(void *, double);
typedef int (*vec_f)(void *, double *, size_t);
typedef int (*completed2_f)(void *, int, int *, int *);
typedef int (*completed3_f)(void *, bool, bool *, bool *);
typedef int (*access2_f)(void *, const unsigned int *, size_t, const double *);
typedef int (*access3_f)(void *, const unsigned int *, size_t, const double *, size_t);

#define CALL(k, expr) do { c->failed = (k); int st_ = (expr); if (st_ > 1) return st_; } while (0)

static int derivatives(cosim_me_call *c, double t, double *x, double *dx)
{
    CALL(0, ((set_time_f)c->set_time)(c->instance, t));
    CALL(1, ((vec_f)c->set_x)(c->instance, x, c->nx));
    CALL(2, ((vec_f)c->get_dx)(c->instance, dx, c->nx));
    return 0;
}

/* n RK4 substeps from t to t_stop (dt = (t_stop - t) / n, the last one ending at t_stop). */
int cosim_me_rk4(cosim_me_call *c, double t, double t_stop, int n)
{
    size_t nx = c->nx;
    double *k1 = c->work, *k2 = k1 + nx, *k3 = k2 + nx, *k4 = k3 + nx, *xs = k4 + nx, *x1 = xs + nx;
    double *x = c->x, dt = (t_stop - t) / n, time = t;
    int st;
    c->event = 0;
    if (c->set_in)
        CALL(5, c->fmi3 ? ((access3_f)c->set_in)(c->instance, c->vr_in, c->n_vr_in, c->u, c->n_in)
                        : ((access2_f)c->set_in)(c->instance, c->vr_in, c->n_vr_in, c->u));
    for (int k = 0; k < n; k++) {
        double t1 = k == n - 1 ? t_stop : t + (k + 1) * dt, h = t1 - time;
        if ((st = derivatives(c, time, x, k1))) return st;
        for (size_t i = 0; i < nx; i++) xs[i] = x[i] + h / 2 * k1[i];
        if ((st = derivatives(c, time + h / 2, xs, k2))) return st;
        for (size_t i = 0; i < nx; i++) xs[i] = x[i] + h / 2 * k2[i];
        if ((st = derivatives(c, time + h / 2, xs, k3))) return st;
        for (size_t i = 0; i < nx; i++) xs[i] = x[i] + h * k3[i];
        if ((st = derivatives(c, time + h, xs, k4))) return st;
        for (size_t i = 0; i < nx; i++) x1[i] = x[i] + h / 6 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]);
        CALL(0, ((set_time_f)c->set_time)(c->instance, t1));
        CALL(1, ((vec_f)c->set_x)(c->instance, x1, nx));
        c->t_reached = t1;
        if (c->nz) {
            CALL(3, ((vec_f)c->get_z)(c->instance, c->z, c->nz));
            for (size_t i = 0; i < c->nz; i++) {
                if ((c->z[i] > 0) != (c->zpos[i] != 0)) {
                    memcpy(c->x_before, x, nx * sizeof(double));
                    c->t_before = time;
                    memcpy(x, x1, nx * sizeof(double));
                    c->event = 1;
                    return 0;
                }
            }
        }
        memcpy(x, x1, nx * sizeof(double));
        time = t1;
        if (c->completed) {
            if (c->fmi3) {
                bool enter = false, term = false;
                CALL(4, ((completed3_f)c->completed)(c->instance, true, &enter, &term));
                c->event = term ? 3 : enter ? 2 : 0;
            } else {
                int enter = 0, term = 0;
                CALL(4, ((completed2_f)c->completed)(c->instance, 1, &enter, &term));
                c->event = term ? 3 : enter ? 2 : 0;
            }
            if (c->event) return 0;
        }
    }
    if (c->get_out)
        CALL(6, c->fmi3 ? ((access3_f)c->get_out)(c->instance, c->vr_out, c->n_vr_out, c->y, c->n_out)
                        : ((access2_f)c->get_out)(c->instance, c->vr_out, c->n_vr_out, c->y));
    return 0;
}

/* A communication step of the compiled loop (cosim/cloop/loop.c): n RK4 substeps over [t, t + H]
 * (the inputs set and the outputs got in the call, as cosim_me_rk4 does). Returns 0, the status
 * when it is above Warning, or 256 + the event it stopped at (which cosim.fmu.me handles). */
typedef struct {
    cosim_me_call *call;
    int n;
} cosim_me_loop_step;

int cosim_me_loop(void *self, double t, double H)
{
    cosim_me_loop_step *s = (cosim_me_loop_step *)self;
    const int st = cosim_me_rk4(s->call, t, t + H, s->n);
    if (st > 1) return st;
    return s->call->event ? 256 + s->call->event : 0;
}
