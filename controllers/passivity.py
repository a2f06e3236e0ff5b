"""Passivity-based control with known parameters (tutorial section 4.2, eqs. 89-93, Theorem 3).

    v = q_d' - Lambda e,   a = v' = q_d'' - Lambda e',   r = q' - v       (91, 92; L(s) = Lambda)
    tau = D(q) a + C(q, q') v + g(q) - K_D r = Y(q, q', v, a) theta - K_D r   (89; the OCR prints q - v)

The closed loop is D r' + C r + K_D r = 0 (90), so V = 1/2 r^T D r has V' = -r^T K_D r (Property 4
makes r^T (D' - 2C) r vanish): r -> 0 exponentially and e = (sI + Lambda)^-1 r -> 0 (93). Unlike
computed torque, the closed loop is not linear. Measures q, dq.

``L_s`` (optional) is a general L(s) in place of Lambda (then unused; eqs. 91-93): v = q_d' - L(s) e,
a = v' = q_d'' - s L(s) e, r = (sI + L(s)) e; a proper transfer function per joint
``{ num = [...], den = [...] }`` or a state-space model ``{ A, B, C, D }``, in Python also a
python-control system (controllers/outer_loop.py), e.g. ``L_s = { num = [20], den = [1] }`` is
Lambda = 20. det(sI + L(s)) must be Hurwitz, so that e = (sI + L(s))^-1 r -> 0 when r does.
"""

from __future__ import annotations

import numpy as np

from cosim.block import Port
from cosim.params import Gain
from cosim.registry import register

from .base import Kernel, TrackingController
from .outer_loop import LinearSystem, outer_loop


@register("passivity")
class Passivity(TrackingController):
    """Known-parameter passivity-based control, eqs. 89-93. Measures q, dq."""

    units = {"Lambda": "1/s", "K_D": "N.m.s/rad", "L_s": "L(s) on e, in place of Lambda"}
    # controllers/kernels/passivity.c: L(s) as its realisation
    kernel = Kernel("passivity", args=("L.k", "L.A", "L.B", "L.C", "L.D", "K_D"), scalars=("L.ns",))

    class Params(TrackingController.Params):
        Lambda: Gain = 20.0
        K_D: Gain = 100.0
        L_s: LinearSystem | None = None

    def setup(self):
        self.L = outer_loop(self, [self.Lambda])
        self.outputs = (self.outputs[0], Port("V", 1, "", "1/2 r^T D r (Theorem 3)", bounded=False))

    def initial_state(self):
        return np.zeros(self.L.ns)

    def derivative(self, t, x, u):
        return self.L.dx(x, u[0] - u[2])                                   # the states of L(s), on e

    def update(self, t, x, u, h):
        return x + h * self.derivative(t, x, u)

    def output(self, t, x, u):
        s = self.signals(t, u)
        v = s.dq_d - self.L.y(x, s.e, s.de)                                # (92)
        a = s.ddq_d - self.L.sy(x, s.e, s.de)
        r = s.dq - v                                                       # (91)
        tau = self.model.torque(s.q, s.dq, v, a) - self.K_D.dot(r)         # (89): D a + C v + g - K_D r
        return (tau, np.array([self.model.kinetic_energy(s.q, r)]))        # 1/2 r^T D r
