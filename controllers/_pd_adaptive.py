"""What the adaptive laws of tutorial section 3.2 share (eqs. 42-71): the PD outer loop
a = q_d'' - K_v e' - K_p e (eqs. 38, 40), the measured acceleration q'' (each law uses it, see
its module), and a Lyapunov function with the full theta_tilde^T Gamma theta_tilde (eqs. 52, 61, 69)."""

from __future__ import annotations

import numpy as np

from cosim.params import Gain

from .base import AdaptiveController, Signals


class PDAdaptive(AdaptiveController):
    """Base of craig, spong_ortega and amestegui. Measures q, dq, ddq."""

    measures = ("q", "dq", "ddq")
    units = {"K_p": "1/s2", "K_v": "1/s", "lambda_P": "1/s"}
    V_theta_scale = 1.0     # V = ... + theta_tilde^T Gamma theta_tilde, without the 1/2

    class Params(AdaptiveController.Params):
        K_p: Gain = 100.0
        K_v: Gain = 20.0

    def outer(self, s: Signals) -> np.ndarray:
        """a = q_d'' - K_v e' - K_p e (eqs. 38, 40)."""
        return s.ddq_d - self.K_v.dot(s.de) - self.K_p.dot(s.e)


def solve_pd(D: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """D^-1 b for a symmetric D, or None when D is not positive definite. Two joints by Cramer's
    rule (a numpy solve costs some 20 us a step); more by Cholesky."""
    if D.shape[0] == 2:
        (d11, d12), (_, d22) = D.tolist()          # Python floats: numpy scalars cost more
        det = d11 * d22 - d12 * d12
        if not (d11 > 0.0 and det > 0.0):
            return None
        b1, b2 = b.tolist()
        return np.array([(d22 * b1 - d12 * b2) / det, (d11 * b2 - d12 * b1) / det])
    try:
        L = np.linalg.cholesky(D)
    except np.linalg.LinAlgError:
        return None
    return np.linalg.solve(L.T, np.linalg.solve(L, b))
