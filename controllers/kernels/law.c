/* The per-step driver of a law's compiled twin and the robot models it evaluates (law.h). */
#include <math.h>
#include <string.h>

#include "law.h"

void law_matvec(int rows, int cols, const double *A, const double *x, double *y)
{
    for (int i = 0; i < rows; i++) {
        double s = 0.0;
        for (int j = 0; j < cols; j++) s += A[i * cols + j] * x[j];
        y[i] = s;
    }
}

void law_matTvec(int rows, int cols, const double *A, const double *x, double *y)
{
    for (int j = 0; j < cols; j++) {
        double s = 0.0;
        for (int i = 0; i < rows; i++) s += A[i * cols + j] * x[i];
        y[j] = s;
    }
}

double law_dot(int n, const double *a, const double *b)
{
    double s = 0.0;
    for (int i = 0; i < n; i++) s += a[i] * b[i];
    return s;
}

int law_solve_pd(int n, const double *D, const double *b, double *x)
{
    if (n == 2) {
        const double d11 = D[0], d12 = D[1], d22 = D[3], det = d11 * d22 - d12 * d12;
        if (!(d11 > 0.0 && det > 0.0)) return -1;
        x[0] = (d22 * b[0] - d12 * b[1]) / det;
        x[1] = (d11 * b[1] - d12 * b[0]) / det;
        return 0;
    }
    double L[LAW_MAX_N * LAW_MAX_N], z[LAW_MAX_N];
    for (int j = 0; j < n; j++) {
        double d = D[j * n + j];
        for (int k = 0; k < j; k++) d -= L[j * n + k] * L[j * n + k];
        if (!(d > 0.0)) return -1;
        L[j * n + j] = sqrt(d);
        for (int i = j + 1; i < n; i++) {
            double v = D[i * n + j];
            for (int k = 0; k < j; k++) v -= L[i * n + k] * L[j * n + k];
            L[i * n + j] = v / L[j * n + j];
        }
    }
    for (int i = 0; i < n; i++) {            /* L z = b */
        double v = b[i];
        for (int k = 0; k < i; k++) v -= L[i * n + k] * z[k];
        z[i] = v / L[i * n + i];
    }
    for (int i = n - 1; i >= 0; i--) {       /* L^T x = z */
        double v = z[i];
        for (int k = i + 1; k < n; k++) v -= L[k * n + i] * x[k];
        x[i] = v / L[i * n + i];
    }
    return 0;
}

int law_step(const law_ctx *c, double t, double h, const double *u, const double *x, double *y,
             double *dx, double *x_next)
{
    const int n = c->n, p = c->p, nx = c->nx;
    law_update *up = c->upd;
    law_signals s;
    int off = 2 * n;
    s.t = t;
    s.q = u;
    s.dq = u + n;
    s.ddq = NULL;
    if (c->has_ddq) { s.ddq = u + off; off += n; }
    s.q_d = u + off;
    s.dq_d = u + off + n;
    s.ddq_d = u + off + 2 * n;
    for (int i = 0; i < n; i++) {
        s.e[i] = s.q[i] - s.q_d[i];
        s.de[i] = s.dq[i] - s.dq_d[i];
    }
    int rc = law_kernel(c, &s, x, y, dx);
    if (rc != 0) return rc;
    if (up && up->Gamma_P) {   /* theta_hat = theta_I + Gamma_P rho, and the law again there (law_update_terms) */
        double xp[nx], Gr[LAW_MAX_P];
        law_matvec(p, p, up->Gamma_P, up->rho, Gr);
        for (int j = 0; j < p; j++) xp[j] = x[j] + Gr[j];
        memcpy(xp + p, x + p, (size_t)(nx - p) * sizeof(double));
        up->theta_I = x;
        rc = law_kernel(c, &s, xp, y, dx);
        up->theta_I = NULL;
        if (rc != 0) return rc;
    }
    for (int i = 0; i < nx; i++) x_next[i] = x[i] + h * dx[i];
    if (!up) return 0;
    if (up->period > 1) {      /* the discrete update: by m h theta_hat' every m-th step, else none */
        const int now = up->k % up->period == 0;
        const double hm = h * up->period;
        for (int j = 0; j < p; j++) x_next[j] = now ? x[j] + hm * dx[j] : x[j];
    }
    if (up->theta_min)         /* np.clip: NaN passes */
        for (int j = 0; j < p; j++) {
            const double v = x_next[j];
            x_next[j] = v < up->theta_min[j] ? up->theta_min[j] : (v > up->theta_max[j] ? up->theta_max[j] : v);
        }
    return 0;
}

int law_run(const law_block *b, double t)
{
    return law_step(b->c, t, b->h, b->ux, b->ux + b->nu, b->y, b->dx, b->x_next);
}

int law_update_terms(const law_ctx *c, const double **theta_hat, const double **rho)
{
    law_update *up = c->upd;
    if (!up || !up->Gamma_P) return 0;                 /* only the PI update reads rho again */
    if (up->theta_I) {                                 /* the proportional-integral second call */
        *theta_hat = up->theta_I;
        *rho = up->rho;
        return 1;
    }
    memcpy(up->rho, *rho, c->p * sizeof(double));
    return 0;
}

void law_robust(const law_ctx *c, const double *theta_hat, const double *rho, const double *err,
                double *rho_m)
{
    const int p = c->p;
    const law_update *up = c->upd;
    if (!up) {
        if (rho_m != rho) memcpy(rho_m, rho, p * sizeof(double));
        return;
    }
    const double *th = theta_hat;
    double f = 1.0;
    if (up->dead_zone > 0.0 && err) {                  /* max(0, 1 - d / |err|) rho; 0 rho at err = 0 */
        const double ne = sqrt(law_dot(c->n, err, err));
        f = ne > 0.0 ? fmax(0.0, 1.0 - up->dead_zone / ne) : 0.0;
    }
    for (int j = 0; j < p; j++) rho_m[j] = rho[j] * f;
    if (up->sigma > 0.0)                               /* - sigma (theta_hat - theta_c) */
        for (int j = 0; j < p; j++) rho_m[j] = rho_m[j] - up->sigma * (th[j] - up->theta_c[j]);
    if (up->sigma0 > 0.0) {                            /* - sigma_s(|theta_hat|) theta_hat */
        const double nth = sqrt(law_dot(p, th, th));
        const double ss = up->sigma0 * fmin(1.0, fmax(0.0, nth / up->M0 - 1.0));
        if (ss > 0.0)
            for (int j = 0; j < p; j++) rho_m[j] = rho_m[j] - ss * th[j];
    }
}

void law_rate(const law_ctx *c, const double *theta_hat, const double *rho, const double *err,
              const double *G, double *rate)
{
    const int p = c->p;
    const law_update *up = c->upd;
    if (!up) {
        law_matvec(p, p, G, rho, rate);
        return;
    }
    double rm[LAW_MAX_P];
    law_robust(c, theta_hat, rho, err, rm);
    law_matvec(p, p, G, rm, rate);
    if (!up->theta_min) return;
    for (int j = 0; j < p; j++)                        /* stop at a bound pointing outwards */
        if ((theta_hat[j] >= up->theta_max[j] && rate[j] > 0.0)
            || (theta_hat[j] <= up->theta_min[j] && rate[j] < 0.0))
            rate[j] = 0.0;
}

void law_adaptive_y(const law_ctx *c, const double *tau, const double *theta_hat, double V_err, double *y)
{
    const int n = c->n, p = c->p;
    double tt[LAW_MAX_P], Gtt[LAW_MAX_P];
    memcpy(y, tau, n * sizeof(double));
    memcpy(y + n, theta_hat, p * sizeof(double));
    for (int i = 0; i < p; i++) tt[i] = theta_hat[i] - c->theta[i];
    law_matvec(p, p, c->Gamma, tt, Gtt);
    y[n + p] = V_err + c->V_theta_scale * law_dot(p, tt, Gtt);
}

void law_adaptive_end(const law_ctx *c, const double *tau, const double *theta_hat, double V_err,
                      const double *rho, const double *err, double *y, double *dx)
{
    law_adaptive_y(c, tau, theta_hat, V_err, y);
    const double *th = theta_hat;
    law_update_terms(c, &th, &rho);
    law_rate(c, th, rho, err, c->Gamma_inv, dx);
}

law_lti law_lti_args(const law_ctx *c, int i, int ns)
{
    law_lti G = {c->n, ns, c->arg[i], c->arg[i + 1], c->arg[i + 2], c->arg[i + 3], c->arg[i + 4]};
    return G;
}

void law_lti_y(const law_lti *G, const double *x, const double *e, const double *de, double *y)
{
    double t[LAW_MAX_N];   /* k e' + C x + D e, in the Python OuterLoop's order */
    law_matvec(G->n, G->n, G->k, de, y);
    if (G->ns) {
        law_matvec(G->n, G->ns, G->C, x, t);
        for (int i = 0; i < G->n; i++) y[i] += t[i];
    }
    law_matvec(G->n, G->n, G->D, e, t);
    for (int i = 0; i < G->n; i++) y[i] += t[i];
}

void law_lti_dx(const law_lti *G, const double *x, const double *e, double *dx)
{
    double t[LAW_MAX_P];
    if (!G->ns) return;
    law_matvec(G->ns, G->ns, G->A, x, dx);
    law_matvec(G->ns, G->n, G->B, e, t);
    for (int i = 0; i < G->ns; i++) dx[i] += t[i];
}

void law_lti_sy(const law_lti *G, const double *x, const double *e, const double *de, double *y)
{
    double dx[LAW_MAX_P], t[LAW_MAX_N];
    law_matvec(G->n, G->n, G->D, de, y);
    if (G->ns) {
        law_lti_dx(G, x, e, dx);
        law_matvec(G->n, G->ns, G->C, dx, t);
        for (int i = 0; i < G->n; i++) y[i] += t[i];
    }
}

void law_slotine_li_var(const law_ctx *c, const law_signals *s, const double *Lambda, double *v,
                        double *a, double *r)
{
    law_matvec(c->n, c->n, Lambda, s->e, v);
    law_matvec(c->n, c->n, Lambda, s->de, a);
    for (int i = 0; i < c->n; i++) {
        v[i] = s->dq_d[i] - v[i];                      /* (92) */
        a[i] = s->ddq_d[i] - a[i];
        r[i] = s->dq[i] - v[i];                        /* (91) */
    }
}

void law_slotine_li_tau(const law_ctx *c, const law_signals *s, const double *K_D, const double *v,
                        const double *a, const double *r, const double *theta_hat, double *Y, double *tau)
{
    const int n = c->n, p = c->p;
    double Kr[LAW_MAX_N];
    lm_regressor(c->model, s->q, s->dq, v, a, Y);      /* (96) */
    law_matvec(n, p, Y, theta_hat, tau);
    law_matvec(n, n, K_D, r, Kr);
    for (int i = 0; i < n; i++) tau[i] -= Kr[i];       /* (94) */
}

void law_slotine_li_end(const law_ctx *c, const law_signals *s, const double *K_D, const double *v,
                        const double *a, const double *r, const double *theta_hat, double *y, double *dx)
{
    const int n = c->n, p = c->p;
    double tau[LAW_MAX_N], Y[LAW_MAX_N * LAW_MAX_P], rho[LAW_MAX_P];
    law_slotine_li_tau(c, s, K_D, v, a, r, theta_hat, Y, tau);
    law_matTvec(n, p, Y, r, rho);
    for (int j = 0; j < p; j++) rho[j] = -rho[j];      /* (97): theta_hat' = -Gamma^-1 Y^T r */
    law_adaptive_end(c, tau, theta_hat, lm_kinetic(c->model, c->theta, s->q, r), rho, r, y, dx);
}

void law_project(int p, const double *G, double delta, double g, const double *dg, double *rate)
{
    if (!(g > 0.0)) return;
    const double gr = law_dot(p, dg, rate);
    if (!(gr > 0.0)) return;
    double Gdg[LAW_MAX_P];
    law_matvec(p, p, G, dg, Gdg);
    const double cg = fmin(1.0, g / delta), k = gr / law_dot(p, dg, Gdg);
    for (int j = 0; j < p; j++) rate[j] = rate[j] - cg * Gdg[j] * k;
}

double law_twolink_inertia_margin(const double *th, double epsilon, double *dg)
{
    const double a1 = th[0], a2 = th[1], a3 = th[2], a4 = th[3];
    const double b = 2.0 * a2 - a1, R = sqrt(b * b + 4.0 * (a3 * a3 + a4 * a4 + epsilon));
    dg[0] = -b / R - 1.0;
    dg[1] = 2.0 * b / R;
    dg[2] = 4.0 * a3 / R;
    dg[3] = 4.0 * a4 / R;
    return R - a1;
}

/* ---- the two-link arm of Slotine & Li (cosim/robots/twolink.py), parameters a1..a4 ---- */

static void twolink_regressor(const double *q, const double *dq, const double *v, const double *a,
                              double *Y)
{
    const double c2 = cos(q[1]), s2 = sin(q[1]);
    const double cv1 = -(dq[1] * v[0] + (dq[0] + dq[1]) * v[1]), cv2 = dq[0] * v[0];
    Y[0] = a[0];
    Y[1] = a[1];
    Y[2] = 2.0 * c2 * a[0] + c2 * a[1] + s2 * cv1;
    Y[3] = 2.0 * s2 * a[0] + s2 * a[1] - c2 * cv1;
    Y[4] = 0.0;
    Y[5] = a[0] + a[1];
    Y[6] = c2 * a[0] + s2 * cv2;
    Y[7] = s2 * a[0] - c2 * cv2;
}

static void twolink_inertia(const double *th, const double *q, double *D)
{
    const double c2 = cos(q[1]), s2 = sin(q[1]);
    const double d12 = th[1] + th[2] * c2 + th[3] * s2;
    D[0] = th[0] + 2.0 * th[2] * c2 + 2.0 * th[3] * s2;
    D[1] = d12;
    D[2] = d12;
    D[3] = th[1];
}

static void twolink_torque(const double *th, const double *q, const double *dq, const double *v,
                           const double *a, double *tau)
{
    const double c2 = cos(q[1]), s2 = sin(q[1]);
    const double d12 = th[1] + th[2] * c2 + th[3] * s2, h = th[2] * s2 - th[3] * c2;
    tau[0] = (th[0] + 2.0 * th[2] * c2 + 2.0 * th[3] * s2) * a[0] + d12 * a[1]
             - h * (dq[1] * v[0] + (dq[0] + dq[1]) * v[1]);
    tau[1] = d12 * a[0] + th[1] * a[1] + h * dq[0] * v[0];
}

/* ---- a serial arm in base parameters (cosim/robots/serial.py BaseParameterModel) ---- */

static const double *serial_full(const law_model *m, const double *theta, double *full)
{
    if (memcmp(theta, m->theta_last, m->p * sizeof(double)) == 0)
        return m->full_last;
    law_matvec(m->nfull, m->p, m->E, theta, full);
    memcpy(m->theta_last, theta, m->p * sizeof(double));
    memcpy(m->full_last, full, m->nfull * sizeof(double));
    return full;
}

void lm_regressor(const law_model *m, const double *q, const double *dq, const double *v,
                  const double *a, double *Y)
{
    if (m->kind == LAW_MODEL_TWOLINK) {
        twolink_regressor(q, dq, v, a, Y);
        return;
    }
    if (m->kind == LAW_MODEL_TWOLINK_ELASTIC) {   /* [Y, (0, a_2)^T, diag(v)], 2 x 7 */
        double Yr[8];
        twolink_regressor(q, dq, v, a, Yr);
        const double tail[6] = {0.0, v[0], 0.0, a[1], 0.0, v[1]};
        for (int i = 0; i < 2; i++) {
            for (int j = 0; j < 4; j++) Y[i * 7 + j] = Yr[i * 4 + j];
            for (int j = 0; j < 3; j++) Y[i * 7 + 4 + j] = tail[i * 3 + j];
        }
        return;
    }
    double Yf[LAW_MAX_N * ARM_MAX_DOF * 13];
    const int n = m->n, p = m->p, nf = m->nfull;
    arm_regressor(m->arm, m->flags, q, dq, v, a, Yf);
    for (int i = 0; i < n; i++)
        for (int j = 0; j < p; j++) Y[i * p + j] = Yf[i * nf + m->cols[j]];
}

void lm_torque(const law_model *m, const double *theta, const double *q, const double *dq,
               const double *v, const double *a, double *tau)
{
    if (m->kind == LAW_MODEL_TWOLINK) {
        twolink_torque(theta, q, dq, v, a, tau);
        return;
    }
    if (m->kind == LAW_MODEL_TWOLINK_ELASTIC) {   /* (D + J) a + C v + B v */
        twolink_torque(theta, q, dq, v, a, tau);
        tau[0] = tau[0] + 0.0 + theta[5] * v[0];
        tau[1] = tau[1] + theta[4] * a[1] + theta[6] * v[1];
        return;
    }
    double full[ARM_MAX_DOF * 13];
    arm_rnea(m->arm, serial_full(m, theta, full), m->flags, q, dq, v, a, tau);
}

void lm_inertia(const law_model *m, const double *theta, const double *q, double *D)
{
    if (m->kind == LAW_MODEL_TWOLINK || m->kind == LAW_MODEL_TWOLINK_ELASTIC) {
        twolink_inertia(theta, q, D);
        if (m->kind == LAW_MODEL_TWOLINK_ELASTIC) D[3] += theta[4];   /* + J2; J1 is in a1 */
        return;
    }
    double full[ARM_MAX_DOF * 13];
    arm_mass_matrix(m->arm, serial_full(m, theta, full), m->flags, q, D);
}

void lm_coriolis(const law_model *m, const double *theta, const double *q, const double *dq,
                 double *C)
{
    if (m->kind == LAW_MODEL_TWOLINK || m->kind == LAW_MODEL_TWOLINK_ELASTIC) {   /* J adds none */
        const double h = theta[2] * sin(q[1]) - theta[3] * cos(q[1]), dq1 = dq[0], dq2 = dq[1];
        C[0] = -h * dq2;
        C[1] = -h * (dq1 + dq2);
        C[2] = h * dq1;
        C[3] = 0.0;
        return;
    }
    double full[ARM_MAX_DOF * 13];
    arm_coriolis(m->arm, serial_full(m, theta, full), q, dq, C);
}

double lm_kinetic(const law_model *m, const double *theta, const double *q, const double *x)
{
    const int n = m->n;
    double D[LAW_MAX_N * LAW_MAX_N], Dx[LAW_MAX_N];
    lm_inertia(m, theta, q, D);
    if (m->kind == LAW_MODEL_TWOLINK)   /* the Python model's order of operations */
        return 0.5 * (x[0] * (D[0] * x[0] + D[1] * x[1]) + x[1] * (D[2] * x[0] + D[3] * x[1]));
    if (m->kind == LAW_MODEL_TWOLINK_ELASTIC) {   /* the rigid arm's, + 1/2 J2 x2^2 */
        twolink_inertia(theta, q, D);
        return 0.5 * (x[0] * (D[0] * x[0] + D[1] * x[1]) + x[1] * (D[2] * x[0] + D[3] * x[1]))
               + 0.5 * theta[4] * (x[1] * x[1]);
    }
    law_matTvec(n, n, D, x, Dx);        /* x^T D, then . x: numpy's dq @ D @ dq */
    return 0.5 * law_dot(n, Dx, x);
}

/* The bound twin as a block of the compiled loop (cosim/cloop): io runs the law on the inputs the
 * loop copied into ux (and sets the update's step count), advance takes x_next as the state, as
 * controllers/_kernel.py's bound io and advance do. */
int law_loop_io(void *self, double t, double H)
{
    law_loop *l = (law_loop *)self;
    (void)H;
    if (l->periodic) l->b->c->upd->k = l->k;
    return law_run(l->b, t);
}

int law_loop_advance(void *self, double t, double H)
{
    law_loop *l = (law_loop *)self;
    (void)t; (void)H;
    memcpy((double *)l->b->ux + l->b->nu, l->b->x_next, (size_t)l->nx * sizeof(double));
    if (l->count) l->k++;
    return 0;
}
