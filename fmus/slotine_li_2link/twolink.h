/* Dynamics and RK4 step of the Slotine & Li two-link arm in its linear parameters a1..a4 (see
 * README.md). One source for the FMU (model.c) and for the Python block cosim.plants.arms, which
 * loads twolink.c with ctypes: the two plants are the same code, so they agree to the last bit. */
#ifndef TWOLINK_H
#define TWOLINK_H

/* ddq = D(q)^-1 (tau - C(q, dq) dq). */
void twolink_acceleration(const double a[4], const double q[2], const double dq[2],
                          const double tau[2], double ddq[2]);

/* x = (q1, q2, dq1, dq2) advanced by h with tau held: classic RK4, n_substeps substeps; then, if
 * ddq is not NULL, the acceleration at the new state with tau (the arm's ddq output). Returns 0,
 * or -1 if the state is not finite afterwards (x and ddq are then left unchanged). */
int twolink_rk4(const double a[4], const double tau[2], int n_substeps, double h, double x[4],
                double ddq[2]);

#endif
