"""Computed torque (inverse dynamics) with a PD outer loop, known parameters.

Tutorial section 3.1, eqs. 35-41:

    tau = D(q) a + C(q, q') q' + g(q)            (35)
    a   = q_d'' - K_v e' - K_p e,  e = q - q_d  (38, 40)

which gives the linear, decoupled error equation e'' + K_v e' + K_p e = 0 (41).
"""

from __future__ import annotations

from dataclasses import field

import numpy as np

from cosim.block import Port, PythonBlock, params_dataclass
from cosim.params import Matrix
from cosim.registry import register

from ._common import diagonal, model, square, tracking_inputs


@register("computed_torque")
class ComputedTorque(PythonBlock):
    """Inputs q, dq, q_d, dq_d, ddq_d; output tau. ``model`` names the robot model."""

    @params_dataclass
    class Params:
        model: str = "slotine_li_2link"
        K_p: Matrix = field(default_factory=lambda: np.diag([100.0, 100.0]))
        K_v: Matrix = field(default_factory=lambda: np.diag([20.0, 20.0]))

    def __init__(self, name, params=None, *, rate=1):
        super().__init__(name, params, rate=rate)
        self.robot = model(self.params.model)
        n = self.robot.n
        self.K_p = square("K_p", self.params.K_p, n)
        self.K_v = square("K_v", self.params.K_v, n)
        self.inputs = tracking_inputs(n)
        self.outputs = (Port("tau", n, "N.m", "joint torques"),)
        self.feedthrough = {"tau": tuple(p.name for p in self.inputs)}
        self._kp, self._kv = diagonal(self.K_p), diagonal(self.K_v)

    def output(self, t, x, u):
        q, dq, q_d, dq_d, ddq_d = u
        if self._kp is not None and self._kv is not None:
            a = ddq_d - self._kv * (dq - dq_d) - self._kp * (q - q_d)
        else:
            a = ddq_d - self.K_v @ (dq - dq_d) - self.K_p @ (q - q_d)
        return (self.robot.inverse_dynamics(q, dq, a),)
