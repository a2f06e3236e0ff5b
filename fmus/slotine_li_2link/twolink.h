/* Dynamics and RK4 step of the Slotine & Li two-link arm in its linear parameters a1..a4 (see
 * README.md), with joint friction (fmus/common/friction.h). One source for the FMU (model.c) and
 * for the Python block cosim.plants.arms, which loads twolink.c with ctypes: the two plants are
 * the same code, so they agree to the last bit. */
#ifndef TWOLINK_H
#define TWOLINK_H

#include "friction.h"

/* ddq = D(q)^-1 (tau - C(q, dq) dq). */
void twolink_acceleration(const double a[4], const double q[2], const double dq[2],
                          const double tau[2], double ddq[2]);

/* ddq = D(q)^-1 (tau - C(q, dq) dq - tau_f), tau_f = friction(dq, z) the friction torque at this
 * instant (friction_torque with h = 0: static joints F(dq), LuGre joints
 * sigma0 z + sigma1 dz/dt + F_v dq); fp NULL: no friction, z NULL: z = 0. tau_f, if not NULL,
 * receives that torque (the FMU's tau_f output; 0 without friction). */
void twolink_friction_acceleration(const double a[4], const friction_params fp[2],
                                   const double q[2], const double dq[2], const double z[2],
                                   const double tau[2], double ddq[2], double tau_f[2]);

/* x = (q1, q2, dq1, dq2) advanced by h with tau held: classic RK4, n_substeps substeps, with the
 * joint friction fp (NULL: none; LuGre joints advance their bristle state z, which may be NULL
 * when no joint is LuGre, and hold their mean torque over each substep: friction.h); then, if ddq
 * is not NULL, the acceleration at the new state with tau and the friction torque there into
 * tau_f (the arm's ddq and tau_f outputs; tau_f may be NULL). Returns 0, or -1 if the state is
 * not finite afterwards (x, z, ddq and tau_f are then left unchanged). */
int twolink_rk4(const double a[4], const double tau[2], int n_substeps, double h, double x[4],
                double ddq[2], double tau_f[2], const friction_params fp[2], double z[2]);

#endif
