"""Rigid arms as Python blocks: D(q) q'' + C(q, q') q' + g(q) = tau (eq. 17).

The same model exists as an FMU (``fmus/slotine_li_2link``); a scenario swaps one for the other by
editing only the ``robot`` entry, and the two agree to integration accuracy (both RK4 with the
input held over the step).
"""

from __future__ import annotations

import dataclasses
from dataclasses import field

import numpy as np

from ..block import Port, PythonBlock, params_dataclass, state_outputs
from ..params import Vector
from ..registry import register
from ..robots.twolink import SlotineLi2Link, SlotineLiParams


@register("slotine_li_2link")
class SlotineLiArm(PythonBlock):
    """The Slotine & Li two-link arm (REFERENCE.md §1), horizontal, integrated with RK4.

    Ports: input ``tau`` (2, N.m); outputs ``q`` (rad), ``dq`` (rad/s) and ``ddq`` (rad/s2).
    ``ddq`` is the acceleration at the current time with the input held over the last step
    (a one-step-old measurement, as from a sensor), so no output depends on ``tau`` at the same
    instant: the block has no direct feedthrough, like the FMU.
    """

    inputs = (Port("tau", 2, "N.m", "joint torques"),)
    outputs = (Port("q", 2, "rad"), Port("dq", 2, "rad/s"), Port("ddq", 2, "rad/s2"))
    feedthrough = state_outputs("q", "dq", "ddq")

    @params_dataclass
    class Params(SlotineLiParams):
        """The physical parameters of :class:`SlotineLiParams`, the initial state, RK4 substeps."""

        q0: Vector = field(default_factory=lambda: np.zeros(2))
        dq0: Vector = field(default_factory=lambda: np.zeros(2))
        n_substeps: int = 10

        def __post_init__(self):
            for k in ("q0", "dq0"):
                if getattr(self, k).shape != (2,):
                    raise ValueError(f"{k} must have 2 entries")
            if self.n_substeps < 1:
                raise ValueError("n_substeps must be >= 1")
            if min(self.m1, self.me, self.I1, self.Ie) <= 0:
                raise ValueError("masses and inertias must be > 0")

    def __init__(self, name, params=None, *, rate=1):
        super().__init__(name, params, rate=rate)
        p = self.params
        self.model = SlotineLi2Link(SlotineLiParams(
            **{f.name: getattr(p, f.name) for f in dataclasses.fields(SlotineLiParams)}))
        self.substeps = p.n_substeps

    def initial_state(self):
        return np.concatenate([self.params.q0, self.params.dq0])

    def derivative(self, t, x, u):
        q, dq = x[:2], x[2:]
        return np.concatenate([dq, self.model.forward_dynamics(q, dq, u[0])])

    def output(self, t, x, u):
        q, dq = x[:2], x[2:]
        return (q, dq, self.model.forward_dynamics(q, dq, u[0]))

    def true_parameters(self):
        return {"theta": self.model.theta}
