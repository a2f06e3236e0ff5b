/* See twolink.h. */
#include "twolink.h"

#include <math.h>

void twolink_acceleration(const double a[4], const double q[2], const double dq[2],
                          const double tau[2], double ddq[2]) {
    const double c = cos(q[1]), s = sin(q[1]);
    const double H11 = a[0] + 2.0 * a[2] * c + 2.0 * a[3] * s;
    const double H12 = a[1] + a[2] * c + a[3] * s;
    const double H22 = a[1];
    const double h = a[2] * s - a[3] * c;
    /* b = tau - C dq with C = [[-h dq2, -h (dq1 + dq2)], [h dq1, 0]] */
    const double b1 = tau[0] + h * dq[1] * dq[0] + h * (dq[0] + dq[1]) * dq[1];
    const double b2 = tau[1] - h * dq[0] * dq[0];
    /* D is symmetric positive definite (it is the inertia matrix), so det > 0: Cramer's rule. */
    const double det = H11 * H22 - H12 * H12;
    ddq[0] = (H22 * b1 - H12 * b2) / det;
    ddq[1] = (H11 * b2 - H12 * b1) / det;
}

/* dx/dt = (dq, ddq) */
static void derivative(const double a[4], const double tau[2], const double x[4], double dx[4]) {
    dx[0] = x[2];
    dx[1] = x[3];
    twolink_acceleration(a, &x[0], &x[2], tau, &dx[2]);
}

int twolink_rk4(const double a[4], const double tau[2], int n_substeps, double h, double x_io[4],
                double ddq[2]) {
    double x[4] = {x_io[0], x_io[1], x_io[2], x_io[3]};
    const double dt = h / n_substeps;
    for (int k = 0; k < n_substeps; k++) {
        double k1[4], k2[4], k3[4], k4[4], y[4];
        derivative(a, tau, x, k1);
        for (int i = 0; i < 4; i++) y[i] = x[i] + 0.5 * dt * k1[i];
        derivative(a, tau, y, k2);
        for (int i = 0; i < 4; i++) y[i] = x[i] + 0.5 * dt * k2[i];
        derivative(a, tau, y, k3);
        for (int i = 0; i < 4; i++) y[i] = x[i] + dt * k3[i];
        derivative(a, tau, y, k4);
        for (int i = 0; i < 4; i++) x[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
    for (int i = 0; i < 4; i++)
        if (!isfinite(x[i])) return -1;
    for (int i = 0; i < 4; i++) x_io[i] = x[i];
    if (ddq) twolink_acceleration(a, &x[0], &x[2], tau, ddq);
    return 0;
}
