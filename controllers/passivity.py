"""Passivity-based control with known parameters (tutorial section 4.2, eqs. 89-93, Theorem 3).

    v = q_d' - Lambda e,   a = v' = q_d'' - Lambda e',   r = q' - v       (91, 92; L(s) = Lambda)
    tau = D(q) a + C(q, q') v + g(q) - K_D r = Y(q, q', v, a) theta - K_D r   (89; the OCR prints q - v)

The closed loop is D r' + C r + K_D r = 0 (90), so V = 1/2 r^T D r has V' = -r^T K_D r (Property 4
makes r^T (D' - 2C) r vanish): r -> 0 exponentially and e = (sI + Lambda)^-1 r -> 0 (93). Unlike
computed torque, the closed loop is not linear. Measures q, dq.
"""

from __future__ import annotations

import numpy as np

from cosim.block import Port
from cosim.params import Gain
from cosim.registry import register

from .base import TrackingController


@register("passivity")
class Passivity(TrackingController):
    """Known-parameter passivity-based control, eqs. 89-93. Measures q, dq."""

    units = {"Lambda": "1/s", "K_D": "N.m.s/rad"}

    class Params(TrackingController.Params):
        Lambda: Gain = 20.0
        K_D: Gain = 100.0

    def setup(self):
        self.outputs = (self.outputs[0], Port("V", 1, "", "1/2 r^T D r (Theorem 3)", bounded=False))

    def output(self, t, x, u):
        s = self.signals(t, u)
        v = s.dq_d - self.Lambda.dot(s.e)                                  # (92)
        a = s.ddq_d - self.Lambda.dot(s.de)
        r = s.dq - v                                                       # (91)
        tau = self.model.regressor(s.q, s.dq, v, a).dot(self.model.theta) - self.K_D.dot(r)  # (89)
        return (tau, np.array([0.5 * r.dot(self.model.inertia(s.q).dot(r))]))
