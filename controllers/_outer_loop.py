"""What the adaptive laws of tutorial section 3.2 share (eqs. 42-71): the PD outer loop
a = q_d'' - K_v e' - K_p e (eqs. 38, 40), the measured acceleration q'' (each law uses it, see
its module), and a Lyapunov function with the full theta_tilde^T Gamma theta_tilde (eqs. 52, 61, 69)."""

from __future__ import annotations

import numpy as np

from cosim.params import Gain

from .base import AdaptiveController, Signals


class OuterLoopAdaptive(AdaptiveController):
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
