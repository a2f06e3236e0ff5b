/* Joint friction: the one implementation that the arm FMUs (fmus/slotine_li_2link, fmus/serial_arm),
 * the flexible FMUs, the regressor's friction columns (arm_dynamics.c) and the Python arm blocks
 * (through fmus/common/friction.c and ctypes) share. Header only, plain C99, no state.
 *
 * Static model (viscous + smoothed Coulomb + Stribeck), torque opposing the joint velocity v:
 *
 *     F(v) = F_v v + g(v) s(v),   g(v) = F_c + (F_s - F_c) exp(-(v / v_s)^2),
 *     s(v) = tanh(v / eps_c)   (exactly sign(v) with eps_c = 0)
 *
 * F_s = F_c is plain Coulomb friction. g is the Stribeck curve of Canudas de Wit, Olsson, Astrom
 * and Lischinsky, "A new model for control of systems with friction", IEEE TAC 40(3), 1995,
 * eq. (3), and F(v) at constant v is its steady-state friction; s(v) = friction_coulomb(v, eps_c) is
 * also the Coulomb column of the regressor, so a controller's friction column matches the plant.
 *
 * LuGre model (same paper, eqs. (1)-(2)), bristle deflection z (rad):
 *
 *     dz/dt = v - sigma0 |v| z / g(v),   F = sigma0 z + sigma1 dz/dt + F_v v
 *
 * (F_v is the paper's sigma2). For v held over a step h the z equation is linear in z with the
 * constant rate a = sigma0 |v| / g(v), so friction_torque() updates z exactly:
 *     z(h) = z_ss + (z(0) - z_ss) exp(-a h),   z_ss = sign(v) g(v) / sigma0,
 * which is stable and bounded at any h (|z| <= F_s / sigma0 stays invariant, Property 1 of the
 * paper), and returns the mean friction over the step (z averaged exactly, dz/dt as
 * (z(h) - z(0)) / h). The mechanical equations see that mean as a torque held over the step.
 *
 * Dissipativity. With the storage sigma0 z^2 / 2 and |z| <= F_s / sigma0, the power balance
 * F v = d/dt(sigma0 z^2 / 2) + sigma0 a z^2 - sigma1 a z v + (sigma1 + F_v) v^2 has a
 * non-negative dissipation for every v and z exactly when (the limit v -> infinity at
 * z = F_s / sigma0 being the binding case)
 *
 *     sigma1 (F_s - F_c) <= F_v F_c,
 *
 * a sufficient condition for the map v -> F to be passive (Barabanov & Ortega, "Necessary and
 * sufficient conditions for passivity of the LuGre friction model", IEEE TAC 45(4), 2000, study
 * the exact condition for a constant sigma1; this one may refuse a set theirs accepts).
 * friction_problem() rejects a LuGre set that fails it. Without the Stribeck effect
 * (F_s = F_c) any sigma1 >= 0 passes. */
#ifndef COSIM_FRICTION_H
#define COSIM_FRICTION_H

#include <math.h>
#include <stddef.h>

#define FRICTION_STATIC 0 /* viscous + Coulomb (+ Stribeck): F(v) */
#define FRICTION_LUGRE 1  /* LuGre: F(v, z), with the bristle state z */

typedef struct {
    int model;     /* FRICTION_STATIC or FRICTION_LUGRE */
    double F_v;    /* viscous coefficient, N m s/rad, >= 0 (LuGre's sigma2) */
    double F_c;    /* Coulomb level, N m, >= 0 (> 0 for LuGre) */
    double eps_c;  /* velocity scale of the smoothed Coulomb term, rad/s, >= 0 (static model) */
    double F_s;    /* breakaway (static) level, N m, >= F_c; F_s = F_c: no Stribeck effect */
    double v_s;    /* Stribeck velocity, rad/s, > 0 */
    double sigma0; /* LuGre bristle stiffness, N m/rad, > 0 */
    double sigma1; /* LuGre bristle damping, N m s/rad, >= 0 */
} friction_params;

/* The parameters of one joint as an FMU carries them: F_s = 0 stands for F_s = F_c (no Stribeck
 * effect), so that a model's defaults need no F_s. */
static inline friction_params friction_make(int model, double F_v, double F_c, double eps_c,
                                            double F_s, double v_s, double sigma0, double sigma1)
{
    friction_params p;
    p.model = model;
    p.F_v = F_v;
    p.F_c = F_c;
    p.eps_c = eps_c;
    p.F_s = F_s == 0.0 ? F_c : F_s;
    p.v_s = v_s;
    p.sigma0 = sigma0;
    p.sigma1 = sigma1;
    return p;
}

/* The smoothed sign: tanh(v / eps_c), exactly sign(v) (sign(0) = 0) with eps_c = 0. */
static inline double friction_coulomb(double v, double eps_c)
{
    if (eps_c > 0.0) return tanh(v / eps_c);
    return v > 0.0 ? 1.0 : (v < 0.0 ? -1.0 : 0.0);
}

/* The Stribeck curve g(v) = F_c + (F_s - F_c) exp(-(v / v_s)^2). Without the Stribeck effect
 * (F_s = F_c) it is F_c, the value the formula gives for every finite v, without the exp. */
static inline double friction_stribeck(const friction_params *p, double v)
{
    if (p->F_s == p->F_c) return p->F_c;
    const double r = v / p->v_s;
    return p->F_c + (p->F_s - p->F_c) * exp(-r * r);
}

/* The friction torque at joint velocity dq (it opposes dq: the arm sees -friction_torque).
 * Static model: F(dq); z and h are not used (z may be NULL). LuGre: with h > 0, *z advances by h
 * exactly for dq held, and the mean torque over the step is returned; with h = 0, the torque at
 * (dq, *z), *z unchanged. */
static inline double friction_torque(const friction_params *p, double dq, double *z, double h)
{
    double g, a, z0, z_ss, e, mean;
    if (p->model != FRICTION_LUGRE) {
        /* g = 0 (no Coulomb friction, the default of every arm) adds 0 to F_v dq: the tanh is
         * skipped, which makes a joint without friction cost two multiplications per stage. */
        g = friction_stribeck(p, dq);
        return g != 0.0 ? p->F_v * dq + g * friction_coulomb(dq, p->eps_c) : p->F_v * dq;
    }
    g = friction_stribeck(p, dq);
    a = p->sigma0 * fabs(dq) / g;
    z0 = *z;
    if (h <= 0.0) return p->sigma0 * z0 + p->sigma1 * (dq - a * z0) + p->F_v * dq;
    if (a * h < 1e-12) {            /* (nearly) at rest: z moves by dq h */
        *z = z0 + dq * h;
        return p->sigma0 * (z0 + 0.5 * dq * h) + p->sigma1 * dq + p->F_v * dq;
    }
    z_ss = (dq > 0.0 ? g : -g) / p->sigma0;
    e = exp(-a * h);
    *z = z_ss + (z0 - z_ss) * e;
    mean = z_ss + (z0 - z_ss) * (-expm1(-a * h)) / (a * h);
    return p->sigma0 * mean + p->sigma1 * (*z - z0) / h + p->F_v * dq;
}

/* How an arm integrates its friction, n joints at a time. Over each substep of length h:
 * friction_hold() advances the LuGre joints' z exactly (dq held at the substep's start) and keeps
 * their mean torque in held[]; then at each integrator stage friction_net() gives
 * out = tau - friction, the static joints evaluated at the stage's dq, the LuGre ones held.
 * For an output at one instant, friction_hold() with h = 0 gives the LuGre torque at (dq, z). */
static inline void friction_hold(int n, const friction_params *p, const double *dq, double *z,
                                 double h, double *held)
{
    int i;
    for (i = 0; i < n; ++i)
        held[i] = p[i].model == FRICTION_LUGRE ? friction_torque(&p[i], dq[i], &z[i], h) : 0.0;
}

static inline void friction_net(int n, const friction_params *p, const double *dq,
                                const double *held, const double *tau, double *out)
{
    int i;
    for (i = 0; i < n; ++i)
        out[i] = tau[i] - (p[i].model == FRICTION_LUGRE ? held[i]
                                                         : friction_torque(&p[i], dq[i], NULL, 0.0));
}

/* 1 when none of the n joints has friction (static, F_v = F_c = F_s = 0: the torque is 0 at every
 * finite velocity), so that an integrator can skip friction_hold() and friction_net(). */
static inline int friction_none(int n, const friction_params *p)
{
    int i;
    for (i = 0; i < n; ++i)
        if (p[i].model == FRICTION_LUGRE || p[i].F_v != 0.0 || p[i].F_c != 0.0 || p[i].F_s != 0.0)
            return 0;
    return 1;
}

/* LuGre's dz/dt = dq - sigma0 |dq| z / g(dq) at one instant (0 for a static model). */
static inline double friction_dz(const friction_params *p, double dq, double z)
{
    if (p->model != FRICTION_LUGRE) return 0.0;
    return dq - p->sigma0 * fabs(dq) * z / friction_stribeck(p, dq);
}

/* NULL if the parameters are valid, else the problem, starting with the field's name. */
static inline const char *friction_problem(const friction_params *p)
{
    if (p->model != FRICTION_STATIC && p->model != FRICTION_LUGRE)
        return "friction: must be 0 (static: viscous, Coulomb, Stribeck) or 1 (LuGre)";
    if (!(p->F_v >= 0.0) || !isfinite(p->F_v)) return "F_v: must be finite and >= 0";
    if (!(p->F_c >= 0.0) || !isfinite(p->F_c)) return "F_c: must be finite and >= 0";
    if (!(p->eps_c >= 0.0) || !isfinite(p->eps_c)) return "eps_c: must be finite and >= 0";
    if (!(p->F_s >= p->F_c) || !isfinite(p->F_s))
        return "F_s: the breakaway level must be finite and >= F_c (F_s = F_c: no Stribeck effect)";
    if (!(p->v_s > 0.0) || !isfinite(p->v_s)) return "v_s: the Stribeck velocity must be finite and > 0";
    if (p->model == FRICTION_LUGRE) {
        if (!(p->F_c > 0.0)) return "F_c: LuGre needs a Coulomb level > 0 (g(v) divides)";
        if (!(p->sigma0 > 0.0) || !isfinite(p->sigma0)) return "sigma0: must be finite and > 0";
        if (!(p->sigma1 >= 0.0) || !isfinite(p->sigma1)) return "sigma1: must be finite and >= 0";
        if (p->sigma1 * (p->F_s - p->F_c) > p->F_v * p->F_c)
            return "sigma1: the LuGre set is not dissipative: it needs sigma1 (F_s - F_c) <= "
                   "sigma2 F_c, sigma2 being the viscous F_v (Canudas de Wit et al. 1995, "
                   "Barabanov & Ortega 2000): lower sigma1 or F_s, or raise F_v";
    }
    return NULL;
}

#endif /* COSIM_FRICTION_H */
