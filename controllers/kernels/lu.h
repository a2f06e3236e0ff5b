/* A x = b by LU with partial pivoting, as numpy's solve (LAPACK gesv), for the twins whose Python
 * law calls np.linalg.solve or inv on a matrix that need not be symmetric positive definite (a
 * block's state may be anything). Row-major n x n. */
#ifndef COSIM_LU_H
#define COSIM_LU_H

#include <math.h>
#include <string.h>

/* A = P L U in place (LU: n x n, piv: n). Returns -1 when a pivot is zero or not finite (numpy
 * then raises LinAlgError or returns nan: the Python law decides). */
static int lu_factor(int n, double *LU, int *piv)
{
    for (int k = 0; k < n; k++) {
        int m = k;
        for (int i = k + 1; i < n; i++)
            if (fabs(LU[i * n + k]) > fabs(LU[m * n + k])) m = i;
        piv[k] = m;
        if (!(LU[m * n + k] != 0.0) || !isfinite(LU[m * n + k])) return -1;
        if (m != k)
            for (int j = 0; j < n; j++) {
                const double t = LU[k * n + j];
                LU[k * n + j] = LU[m * n + j];
                LU[m * n + j] = t;
            }
        for (int i = k + 1; i < n; i++) {
            const double l = LU[i * n + k] / LU[k * n + k];
            LU[i * n + k] = l;
            for (int j = k + 1; j < n; j++) LU[i * n + j] -= l * LU[k * n + j];
        }
    }
    return 0;
}

/* x = A^-1 b (A n x n, not modified); -1 as lu_factor. */
static int lu_solve(int n, const double *A, const double *b, double *x)
{
    double LU[n * n];
    int piv[n];
    memcpy(LU, A, (size_t)n * n * sizeof(double));
    if (lu_factor(n, LU, piv)) return -1;
    memcpy(x, b, (size_t)n * sizeof(double));
    for (int k = 0; k < n; k++) {
        const double t = x[k];
        x[k] = x[piv[k]];
        x[piv[k]] = t;
    }
    for (int i = 0; i < n; i++)
        for (int k = 0; k < i; k++) x[i] -= LU[i * n + k] * x[k];
    for (int i = n - 1; i >= 0; i--) {
        for (int k = i + 1; k < n; k++) x[i] -= LU[i * n + k] * x[k];
        x[i] /= LU[i * n + i];
    }
    return isfinite(x[0]) ? 0 : -1;
}

#endif
