/* The C steps of small Python blocks for the compiled loop (cosim/cloop): torque_drive,
 * fj_damping, gain, sum (cb_simple) and sensor (cb_sensor). Each is an
 * int f(void *self, double t, double H) over the block's buffers, called by the loop after it
 * copied the block's inputs into u, and followed by copies of y into the block's slots.
 *
 * A run must give the same bits in the compiled loop as in the Python loop, so each function
 * does the IEEE operations of the block's numpy code, in the same order, element by element
 * (numpy's elementwise operations round each one; compiled with -ffp-contract=off, so no
 * multiply-add is fused). Nothing is skipped for a zero parameter: 0 * w is -0.0 for w < 0
 * and x + -0.0 keeps x's sign, as in numpy. */
#include <math.h>
#include <string.h>

/* A stateless block of n-vectors: u its inputs one after the other, y its output, p its
 * parameters (each broadcast to n, or scalars, as the function says). */
typedef struct {
    const double *u;
    double *y;
    const double *p;
    long n;
} cb_simple;

/* torque_drive: y = k_tau * tau_cmd + k_dq * dq; p = (k_tau, k_dq), u = (tau_cmd, dq). */
int cb_torque_drive(void *self, double t, double H)
{
    const cb_simple *s = (const cb_simple *)self;
    const long n = s->n;
    (void)t; (void)H;
    for (long i = 0; i < n; i++) s->y[i] = s->p[i] * s->u[i] + s->p[n + i] * s->u[n + i];
    return 0;
}

/* fj_damping (eq. 118): y = tau_r + K_fj * (dq - dq_m); p = K_fj, u = (tau_r, dq, dq_m). */
int cb_fj_damping(void *self, double t, double H)
{
    const cb_simple *s = (const cb_simple *)self;
    const long n = s->n;
    (void)t; (void)H;
    for (long i = 0; i < n; i++) s->y[i] = s->u[i] + s->p[i] * (s->u[n + i] - s->u[2 * n + i]);
    return 0;
}

/* gain: y = k * u; p = k (broadcast to n). */
int cb_gain(void *self, double t, double H)
{
    const cb_simple *s = (const cb_simple *)self;
    (void)t; (void)H;
    for (long i = 0; i < s->n; i++) s->y[i] = s->p[i] * s->u[i];
    return 0;
}

/* sum: y = s1 * u1 + s2 * u2; p = (s1, s2), two scalars. */
int cb_sum(void *self, double t, double H)
{
    const cb_simple *s = (const cb_simple *)self;
    const long n = s->n;
    const double s1 = s->p[0], s2 = s->p[1];
    (void)t; (void)H;
    for (long i = 0; i < n; i++) s->y[i] = s1 * s->u[i] + s2 * s->u[n + i];
    return 0;
}

/* sensor (cosim/plants/sensor.py): the state x is the noise of the current step (2n), then the
 * delay line, oldest first (d x 2n); the noise of the next steps comes from a table drawn by
 * numpy (rows of 2n, `row` the next one, `rows` in all); xprev is x before the last advance
 * (a step the loop left unfinished is retaken in Python from there). */
typedef struct {
    const double *u;          /* q (n), dq (n) */
    double *y;                /* the measurement (2n), without a delay */
    double *x, *xprev;        /* (2 + 2 d) n */
    const double *sigma;      /* 2n standard deviations */
    const double *delta;      /* nq quantization steps */
    const long *qidx;         /* nq indices into the measurement's first n */
    const double *table;
    long row, rows;
    long n, d, nq;
} cb_sensor;

/* Sensor.measure: m = (q, dq); m += sigma * w; m[i] = delta * round(m[i] / delta) for the
 * quantized joints (np.round: half to even, as rint in the default rounding mode). */
static void measure(const cb_sensor *s, const double *w, double *m)
{
    const long n2 = 2 * s->n;
    for (long i = 0; i < n2; i++) m[i] = s->u[i] + s->sigma[i] * w[i];
    for (long j = 0; j < s->nq; j++) {
        const long i = s->qidx[j];
        m[i] = s->delta[j] * rint(m[i] / s->delta[j]);
    }
}

/* io without a delay: the outputs measure the inputs of this instant. */
int cb_sensor_io(void *self, double t, double H)
{
    const cb_sensor *s = (const cb_sensor *)self;
    (void)t; (void)H;
    measure(s, s->x, s->y);
    return 0;
}

/* Sensor.update: the next noise from the table; with a delay the line moves on by one (the
 * oldest leaves) and the measurement with this step's noise enters. 1: the table ran out. */
int cb_sensor_advance(void *self, double t, double H)
{
    cb_sensor *s = (cb_sensor *)self;
    const long n2 = 2 * s->n, len = n2 * (1 + s->d);
    (void)t; (void)H;
    if (s->row >= s->rows) return 1;
    memcpy(s->xprev, s->x, (size_t)len * sizeof(double));
    if (s->d) {
        memmove(s->x + n2, s->x + 2 * n2, (size_t)(n2 * (s->d - 1)) * sizeof(double));
        measure(s, s->x, s->x + n2 * s->d);
    }
    memcpy(s->x, s->table + (size_t)n2 * (size_t)s->row++, (size_t)n2 * sizeof(double));
    return 0;
}
