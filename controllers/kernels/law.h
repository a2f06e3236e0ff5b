/* The interface of a control law's compiled twin (controllers/kernels/<law>.c).
 *
 * A law is written once in Python (controllers/<law>.py), where it reads like the tutorial; that
 * file is the reference. A law may also have a twin in C here, the same equations on plain
 * arrays, which the block runs per step in its place when the configuration allows it (the
 * Python law's kernel_refusal() says when not). A Python step of a law is some ten numpy calls on
 * 2- to 6-vectors, each about a microsecond whatever the size; the twin is one call.
 * tests/laws/test_kernels.py checks every twin against its Python law.
 *
 * A twin defines one function, law_kernel(), compiled together with law.c (the per-step driver
 * and the robot models below) and fmus/serial_arm/arm_dynamics.c into its own shared library.
 *
 * Arrays are row-major doubles. n joints, p model parameters, nx block states.
 */
#ifndef COSIM_LAW_H
#define COSIM_LAW_H

#include "arm_dynamics.h"

#define LAW_MAX_N ARM_MAX_DOF
#define LAW_MAX_P 256          /* model parameters: 13 per joint at most (10 + armature + 2 friction) */
#define LAW_MAX_ARGS 16

/* TWOLINK: Slotine & Li's arm in a1..a4; SERIAL: a serial arm in base parameters; TWOLINK_ELASTIC:
 * the rigid reduced model of that arm with elastic joints, theta_A = (a1 + J1, a2, a3, a4, J2, B1,
 * B2), Y_A = [Y, (0, a_2)^T, diag(v)] (cosim/robots/flexible.py) */
enum { LAW_MODEL_TWOLINK = 1, LAW_MODEL_SERIAL = 2, LAW_MODEL_TWOLINK_ELASTIC = 3 };

/* The robot model a law names (cosim.robots.catalog.dynamics_model), in its parameters theta. */
typedef struct {
    int kind;                  /* LAW_MODEL_* */
    int n, p;
    /* LAW_MODEL_SERIAL: a serial arm in base parameters, theta_full = E theta, Y = Y_full[:, cols] */
    const arm_model *arm;
    int flags;                 /* ARM_GRAVITY | ARM_ARMATURE | ARM_FRICTION, as the model's */
    int nfull;
    const int *cols;           /* p */
    const double *E;           /* nfull x p */
    double *theta_last, *full_last;   /* p, nfull: the last E theta (a law's constant theta_c, the
                                         true theta: computed once, not every step) */
} law_model;

/* The update's options beyond theta_hat' = Gamma^-1 rho (controllers/base.py's AdaptiveController,
 * tutorial sections 5.2 and 5.3); law_ctx.upd is NULL when none is set. */
typedef struct {
    double sigma, sigma0, M0, dead_zone;   /* fixed sigma towards theta_c, switching sigma, dead zone */
    const double *theta_c;                 /* p */
    const double *theta_min, *theta_max;   /* p each, or NULL: no box */
    const double *Gamma_P;                 /* p x p, or NULL: the integral update */
    int period;                            /* m: theta_hat moves every m-th step, by m h theta_hat' */
    long k;                                /* the block's step count (set per step when m > 1) */
    /* the proportional-integral update calls the law twice (law_step, law_update_terms): */
    const double *theta_I;                 /* the state theta_I, in the second call; else NULL */
    double rho[LAW_MAX_P];                 /* the first call's driving term */
} law_update;

/* What the block holds for its law: sizes, the model, and the law's own gains and parameters in
 * the order its Python Kernel(...) names them. */
typedef struct {
    int n, p, nx;              /* joints, model parameters, block states */
    int has_ddq;               /* the inputs include the measured ddq (after q, dq) */
    const law_model *model;
    const double *theta;       /* the model's true parameters (for V) */
    const double *Gamma_inv;   /* p x p: the update's gain (adaptive laws) */
    const double *Gamma;       /* p x p: its pseudo-inverse, the metric of V's parameter part */
    double V_theta_scale;      /* V = V_err + V_theta_scale theta_tilde^T Gamma theta_tilde */
    const double *arg[LAW_MAX_ARGS];   /* matrices and vectors, as named */
    double k[LAW_MAX_ARGS];            /* scalars, as named */
    law_update *upd;                   /* the update's options, or NULL */
} law_ctx;

/* The measurements and references of one instant (tutorial names; e = q - q_d, de = q' - q_d'). */
typedef struct {
    double t;
    const double *q, *dq, *ddq, *q_d, *dq_d, *ddq_d;
    double e[LAW_MAX_N], de[LAW_MAX_N];
} law_signals;

/* The law: the block's outputs y (in their declared order) and the rates dx of its states x.
 * Returns 0, or non-zero when this instant needs the Python law (which then decides, e.g.
 * reports a singular estimate): the block runs the Python step instead. */
int law_kernel(const law_ctx *c, const law_signals *s, const double *x, double *y, double *dx);

/* One step of the block (called from Python): the signals from the inputs u (q, dq, [ddq], q_d,
 * dq_d, ddq_d), the kernel, and x_next = x + h dx (forward Euler, as the Python base). */
int law_step(const law_ctx *c, double t, double h, const double *u, const double *x, double *y,
             double *dx, double *x_next);

/* The block's buffers, fixed at its start, so that a step is one call with two arguments:
 * ux holds the inputs and then the state x (one copy in from Python). */
typedef struct {
    const law_ctx *c;
    double h;
    const double *ux;
    double *y, *dx, *x_next;
    int nu;
} law_block;

int law_run(const law_block *b, double t);

/* A bound twin in the compiled loop (cosim/cloop): law_loop_io and law_loop_advance are its C step. */
typedef struct {
    const law_block *b;
    int nx;
    int periodic;              /* update_period > 1: the update's step count is set before each law_run */
    int count;                 /* the block counts its steps (k, after each advance) */
    long k;
} law_loop;

int law_loop_io(void *self, double t, double H);
int law_loop_advance(void *self, double t, double H);

/* --- the model (theta: a parameter vector of the model, p long) --- */
void lm_regressor(const law_model *m, const double *q, const double *dq, const double *v,
                  const double *a, double *Y);                          /* Y, n x p */
void lm_torque(const law_model *m, const double *theta, const double *q, const double *dq,
               const double *v, const double *a, double *tau);          /* Y theta without Y */
void lm_inertia(const law_model *m, const double *theta, const double *q, double *D);
void lm_coriolis(const law_model *m, const double *theta, const double *q, const double *dq,
                 double *C);                                            /* Christoffel C, eq. 18 */
double lm_kinetic(const law_model *m, const double *theta, const double *q, const double *x);
                                                                        /* 1/2 x^T D(q) x */

/* --- small linear algebra --- */
void law_matvec(int rows, int cols, const double *A, const double *x, double *y);   /* y = A x */
void law_matTvec(int rows, int cols, const double *A, const double *x, double *y);  /* y = A^T x */
double law_dot(int n, const double *a, const double *b);
/* x = D^-1 b for a symmetric D (n x n): Cramer's rule for n = 2 (as controllers/_pd_adaptive.py's
 * solve_pd), Cholesky otherwise. Returns 0, or -1 when D is not positive definite. */
int law_solve_pd(int n, const double *D, const double *b, double *x);

/* A linear K(s) or L(s) on e (controllers/outer_loop.py's OuterLoop): G(s) e = k e' + C x + D e,
 * x' = A x + B e, n channels, ns states; k, D n x n, C n x ns, A ns x ns, B ns x n. */
typedef struct {
    int n, ns;
    const double *k, *A, *B, *C, *D;
} law_lti;

/* The law_lti whose k, A, B, C, D are c->arg[i .. i + 4]. */
law_lti law_lti_args(const law_ctx *c, int i, int ns);
void law_lti_y(const law_lti *G, const double *x, const double *e, const double *de, double *y);
void law_lti_dx(const law_lti *G, const double *x, const double *e, double *dx);
/* s G(s) e = C (A x + B e) + D e' for a proper G (k = 0): no q'' needed. */
void law_lti_sy(const law_lti *G, const double *x, const double *e, const double *de, double *y);

/* The projection of controllers/base.py's AdaptiveController._rate (Krstic, Kanellakopoulos &
 * Kokotovic 1995, App. E) on a set {g <= 0}: where g > 0 and the rate points outwards
 * (grad g . rate > 0), its component along G grad g is removed in the proportion min(1, g / delta).
 * G: the update's gain (p x p). */
void law_project(int p, const double *G, double delta, double g, const double *dg, double *rate);
/* The two-link arm's set of estimates with D(q; theta) positive definite at every q, with the
 * margin epsilon (SlotineLi2Link.inertia_margin): g(theta), and its gradient in dg (4). */
double law_twolink_inertia_margin(const double *theta, double epsilon, double *dg);

/* The update's modifications of the driving term rho at the estimate theta_hat (base.py's
 * _rate; rho_m may be rho): the dead zone on |err| (err: n long, or NULL), fixed sigma, switching
 * sigma. A copy of rho without c->upd. */
void law_robust(const law_ctx *c, const double *theta_hat, const double *rho, const double *err,
                double *rho_m);
/* theta_hat' = G rho_m (law_robust), then the box: a component at a bound pointing outwards is 0
 * (base.py's _rate up to the law's own projection). */
void law_rate(const law_ctx *c, const double *theta_hat, const double *rho, const double *err,
              const double *G, double *rate);
/* What the update of theta_hat uses: in the proportional-integral update's second call of the
 * law (law_step; theta_hat = theta_I + Gamma_P rho there), the state theta_I and the first call's
 * rho, to which it points *theta_hat and *rho, returning 1; otherwise they stay and, with a PI
 * update (Gamma_P), rho is kept for that second call (returns 0). The law's err and gain are the second call's, as in
 * base.py's _evaluate. */
int law_update_terms(const law_ctx *c, const double **theta_hat, const double **rho);

/* An adaptive law's outputs y = (tau, theta_hat, V_err + V_theta), without its rate. */
void law_adaptive_y(const law_ctx *c, const double *tau, const double *theta_hat, double V_err, double *y);

/* The common end of an adaptive law: y = (tau, theta_hat, V_err + V_theta) and
 * dx[0:p] = Gamma^-1 rho with the update's options (law_rate; eq. 97's form; the law fills any
 * extra states' rates after p). err: the signal a dead zone looks at (n long). */
void law_adaptive_end(const law_ctx *c, const double *tau, const double *theta_hat, double V_err,
                      const double *rho, const double *err, double *y, double *dx);

/* Slotine-Li's v = q_d' - Lambda e, a = q_d'' - Lambda e', r = q' - v (eqs. 91, 92, 100). */
void law_slotine_li_var(const law_ctx *c, const law_signals *s, const double *Lambda, double *v,
                        double *a, double *r);
/* Y = Y(q, q', v, a) (n x p) and tau = Y theta_hat - K_D r (eqs. 94, 96). */
void law_slotine_li_tau(const law_ctx *c, const law_signals *s, const double *K_D, const double *v,
                        const double *a, const double *r, const double *theta_hat, double *Y, double *tau);

/* The end of a law of Slotine-Li's form (eqs. 94, 96, 97, 86) from its v, a and r = q' - v:
 * tau = Y(q, q', v, a) theta_hat - K_D r, theta_hat' = -Gamma^-1 Y^T r, V = 1/2 r^T D r + V_theta,
 * as law_adaptive_end packs them. */
void law_slotine_li_end(const law_ctx *c, const law_signals *s, const double *K_D, const double *v,
                        const double *a, const double *r, const double *theta_hat, double *y, double *dx);

#endif
