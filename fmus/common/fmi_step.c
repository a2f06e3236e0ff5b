/* The FMI calls of a communication step of any FMU, several in one call, for cosim.fmu (loaded with
 * ctypes, not part of any FMU): set the Real inputs, do the step, get Real outputs, or some of
 * these. They are the calls FMUBlock would make one by one; made from C they cost one ctypes round
 * trip instead of three (a round trip costs more than the two-link arm's whole RK4 step). Only the
 * FMU's standard functions are called, through the pointers the importer loaded. */
#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

/* Filled once by cosim.fmu (mirrored there as a ctypes Structure). */
typedef struct {
    void *set, *step, *get;  /* fmi2SetReal, fmi2DoStep, fmi2GetReal or their FMI 3.0 Float64 twins;
                              * NULL: the call is not made */
    void *instance;
    const uint32_t *vr_in;
    size_t n_vr_in, n_in;    /* value references, values (they differ for FMI 3.0 arrays) */
    const double *u;
    const uint32_t *vr_out;
    size_t n_vr_out, n_out;
    double *y;
    int failed;              /* the call whose status is returned: 0 set, 1 step, 2 get */
    bool event, terminate, early;  /* FMI 3.0 fmi3DoStep's results */
    double last_t;
} cosim_step_call;

typedef int (*fmi2_access)(void *, const uint32_t *, size_t, const double *);
typedef int (*fmi2_do_step)(void *, double, double, int);
typedef int (*fmi3_access)(void *, const uint32_t *, size_t, const double *, size_t);
typedef int (*fmi3_do_step)(void *, double, double, bool, bool *, bool *, bool *, double *);

/* The calls that are set (NULL: not made), in the order set, step, get; they stop at the first
 * status above Warning (1), and the worst status is returned. */
int cosim_fmi2_calls(cosim_step_call *s, double t, double h)
{
    int st, worst = 0;
    if (s->set) {
        s->failed = 0;
        worst = ((fmi2_access)s->set)(s->instance, s->vr_in, s->n_vr_in, s->u);
        if (worst > 1) return worst;
    }
    if (s->step) {
        s->failed = 1;
        st = ((fmi2_do_step)s->step)(s->instance, t, h, 1);
        if (st > worst) worst = st;
        if (worst > 1) return worst;
    }
    if (s->get) {
        s->failed = 2;
        st = ((fmi2_access)s->get)(s->instance, s->vr_out, s->n_vr_out, s->y);
        if (st > worst) worst = st;
    }
    return worst;
}

/* The same for FMI 3.0; the outputs are not read after a step that asks for an event or for
 * termination, or that returned early (the importer refuses such a step). */
int cosim_fmi3_calls(cosim_step_call *s, double t, double h)
{
    int st, worst = 0;
    if (s->set) {
        s->failed = 0;
        worst = ((fmi3_access)s->set)(s->instance, s->vr_in, s->n_vr_in, s->u, s->n_in);
        if (worst > 1) return worst;
    }
    if (s->step) {
        s->failed = 1;
        st = ((fmi3_do_step)s->step)(s->instance, t, h, true, &s->event, &s->terminate, &s->early,
                                     &s->last_t);
        if (st > worst) worst = st;
        if (worst > 1 || s->event || s->terminate || s->early) return worst;
    }
    if (s->get) {
        s->failed = 2;
        st = ((fmi3_access)s->get)(s->instance, s->vr_out, s->n_vr_out, s->y, s->n_out);
        if (st > worst) worst = st;
    }
    return worst;
}

/* The same calls as a step of the compiled loop (cosim/cloop/loop.c): 0, or the worst status when
 * it is above Warning, or 256 + the status for an FMI 3.0 step that asked for an event or for
 * termination or returned early (the importer reports each as the Python step would). */
int cosim_fmi2_loop(void *s, double t, double h)
{
    const int st = cosim_fmi2_calls((cosim_step_call *)s, t, h);
    return st > 1 ? st : 0;
}

int cosim_fmi3_loop(void *s, double t, double h)
{
    cosim_step_call *c = (cosim_step_call *)s;
    const int st = cosim_fmi3_calls(c, t, h);
    if (st > 1) return st;
    return (c->step && (c->event || c->terminate || c->early)) ? 256 + st : 0;
}
