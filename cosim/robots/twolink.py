"""The Slotine & Li two-link arm (Applied Nonlinear Control, Examples 9.1-9.2).

Horizontal plane, so g = 0. In the parameters a = (a1, a2, a3, a4) of Property 3:

    D11 = a1 + 2 a3 cos q2 + 2 a4 sin q2,  D12 = D21 = a2 + a3 cos q2 + a4 sin q2,  D22 = a2
    h   = a3 sin q2 - a4 cos q2,           C = [[-h dq2, -h (dq1 + dq2)], [h dq1, 0]]

This C is the Christoffel one (eq. 18): dD/dt - 2C is skew. Written with scalars, not numpy
matrix calls, because the controller evaluates it every step and 2 x 2 numpy calls cost more than
the arithmetic; the scalars are Python floats (``tolist``), as arithmetic on numpy scalars costs
several times more (the same IEEE operations, so the same numbers). Each result is built by one
``np.array`` call on a flat list (a nested list costs more to convert), and the true a1..a4 are
kept as floats: a numpy call costs some 3,000 instructions here, a float operation some 30.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True, kw_only=True)
class SlotineLiParams:
    """Physical parameters (SI). ``delta_e`` in rad."""

    m1: float = 1.0
    l1: float = 1.0
    me: float = 2.0
    delta_e: float = math.radians(30.0)
    I1: float = 0.12
    lc1: float = 0.5
    Ie: float = 0.25
    lce: float = 0.6

    def a(self) -> np.ndarray:
        p = self
        return np.array([
            p.I1 + p.m1 * p.lc1 ** 2 + p.Ie + p.me * p.lce ** 2 + p.me * p.l1 ** 2,
            p.Ie + p.me * p.lce ** 2,
            p.me * p.l1 * p.lce * math.cos(p.delta_e),
            p.me * p.l1 * p.lce * math.sin(p.delta_e),
        ])


@dataclass
class SlotineLi2Link:
    """Closed-form dynamics of the two-link arm, parametrised by a1..a4 (the base parameters)."""

    params: SlotineLiParams = field(default_factory=SlotineLiParams)
    name: str = "slotine_li_2link"
    n: int = 2
    param_names: tuple[str, ...] = ("a1", "a2", "a3", "a4")
    gravity_free = True   # horizontal plane: g = 0, so Y(q, 0, 0, 0) = 0 (a law may skip it)

    def __post_init__(self) -> None:
        self.theta = self.params.a()

    @property
    def theta(self) -> np.ndarray:
        """The true a1..a4 (read-only; assign a new vector to change them)."""
        return self._theta

    @theta.setter
    def theta(self, value) -> None:
        self._theta = np.array(value, dtype=float)
        self._theta.flags.writeable = False
        self._theta_l = self._theta.tolist()

    def _a(self, theta) -> list[float]:
        """a1..a4 as Python floats (the true ones when theta is None)."""
        return self._theta_l if theta is None else np.asarray(theta, dtype=float).tolist()

    def inertia(self, q, theta=None):
        a1, a2, a3, a4 = self._a(theta)
        q2 = float(q[1])
        c2, s2 = math.cos(q2), math.sin(q2)
        d12 = a2 + a3 * c2 + a4 * s2
        D = np.array([a1 + 2.0 * a3 * c2 + 2.0 * a4 * s2, d12, d12, a2])
        D.shape = (2, 2)
        return D

    def kinetic_energy(self, q, dq, theta=None) -> float:
        """1/2 dq^T D(q) dq (eq. 27; a law's 1/2 r^T D r, eq. 86), on floats."""
        a1, a2, a3, a4 = self._a(theta)
        q2 = float(q[1])
        c2, s2 = math.cos(q2), math.sin(q2)
        d12 = a2 + a3 * c2 + a4 * s2
        x1, x2 = dq.tolist()
        return 0.5 * (x1 * ((a1 + 2.0 * a3 * c2 + 2.0 * a4 * s2) * x1 + d12 * x2) + x2 * (d12 * x1 + a2 * x2))

    def coriolis(self, q, dq, theta=None):
        _, _, a3, a4 = self._a(theta)
        q2 = float(q[1])
        dq1, dq2 = float(dq[0]), float(dq[1])
        h = a3 * math.sin(q2) - a4 * math.cos(q2)
        return np.array([[-h * dq2, -h * (dq1 + dq2)], [h * dq1, 0.0]])

    def gravity(self, q, theta=None):
        return np.zeros(2)

    def torque(self, q, dq, v, a, theta=None):
        """D(q) a + C(q, dq) v = Y(q, dq, v, a) theta (eq. 96), on floats without forming Y."""
        a1, a2, a3, a4 = self._a(theta)
        q2 = float(q[1])
        c2, s2 = math.cos(q2), math.sin(q2)
        d12 = a2 + a3 * c2 + a4 * s2
        h = a3 * s2 - a4 * c2
        dq1, dq2 = dq.tolist()
        v1, v2 = v.tolist()
        x1, x2 = a.tolist()
        return np.array([(a1 + 2.0 * a3 * c2 + 2.0 * a4 * s2) * x1 + d12 * x2 - h * (dq2 * v1 + (dq1 + dq2) * v2),
                         d12 * x1 + a2 * x2 + h * dq1 * v1])

    def inverse_dynamics(self, q, dq, ddq, theta=None):
        return self.torque(q, dq, dq, ddq, theta)

    def forward_dynamics(self, q, dq, tau, theta=None):
        """q'' = D^-1 (tau - C dq - g), by Cramer's rule on the 2 x 2 system."""
        a1, a2, a3, a4 = self._a(theta)
        q2 = float(q[1])
        c2, s2 = math.cos(q2), math.sin(q2)
        d11 = a1 + 2.0 * a3 * c2 + 2.0 * a4 * s2
        d12 = a2 + a3 * c2 + a4 * s2
        h = a3 * s2 - a4 * c2
        dq1, dq2 = float(dq[0]), float(dq[1])
        tau1, tau2 = float(tau[0]), float(tau[1])
        b1 = tau1 + h * dq2 * dq1 + h * (dq1 + dq2) * dq2
        b2 = tau2 - h * dq1 * dq1
        det = d11 * a2 - d12 * d12
        return np.array([(a2 * b1 - d12 * b2) / det, (d11 * b2 - d12 * b1) / det])

    def regressor(self, q, dq, v, a):
        """Y(q, dq, v, a) with Y @ (a1..a4) = D(q) a + C(q, dq) v."""
        q2 = float(q[1])
        c2, s2 = math.cos(q2), math.sin(q2)
        dq1, dq2 = dq.tolist()
        v1, v2 = v.tolist()
        a1_, a2_ = a.tolist()
        # C v = h * [-(dq2 v1 + (dq1 + dq2) v2), dq1 v1], h = a3 s2 - a4 c2
        cv1 = -(dq2 * v1 + (dq1 + dq2) * v2)
        cv2 = dq1 * v1
        Y = np.array([
            a1_, a2_, 2.0 * c2 * a1_ + c2 * a2_ + s2 * cv1, 2.0 * s2 * a1_ + s2 * a2_ - c2 * cv1,
            0.0, a1_ + a2_, c2 * a1_ + s2 * cv2, s2 * a1_ - c2 * cv2,
        ])
        Y.shape = (2, 4)
        return Y

    def inertia_margin(self, theta, epsilon: float) -> tuple[float, np.ndarray]:
        """g(theta) and its gradient for the set {g <= 0} of the estimates whose D(q; theta) is
        positive definite at every q with a margin: g = sqrt((2 a2 - a1)^2 + 4 (a3^2 + a4^2 +
        epsilon)) - a1 <= 0 iff a2 (a1 - a2) >= a3^2 + a4^2 + epsilon and a1 >= 0 (the projection
        set of the laws that must keep D_hat invertible: craig, middleton_goodwin)."""
        a1, a2, a3, a4 = np.asarray(theta, dtype=float).tolist()
        b = 2.0 * a2 - a1
        R = math.sqrt(b * b + 4.0 * (a3 * a3 + a4 * a4 + epsilon))
        return R - a1, np.array([-b / R - 1.0, 2.0 * b / R, 4.0 * a3 / R, 4.0 * a4 / R])

    def regressor_Ddot(self, q, dq):
        """Y_Ddot(q, dq) with Y_Ddot @ (a1..a4) = D'(q, dq) dq, the rate of D along dq, in closed
        form (a filtered-regressor law needs it every step): only cos q2 and sin q2 vary, at rate dq2."""
        q2 = float(q[1])
        c2, s2 = math.cos(q2), math.sin(q2)
        dq1, dq2 = dq.tolist()
        k1, k2 = (2.0 * dq1 + dq2) * dq2, dq1 * dq2   # d/dt of D's rows' (cos q2, sin q2) factors / dq2
        return np.array([0.0, 0.0, -s2 * k1, c2 * k1, 0.0, 0.0, -s2 * k2, c2 * k2]).reshape(2, 4)

    # Drawing only: link 2 is drawn to its tip at twice its centre of mass distance, along the
    # offset angle delta_e of the end effector's centre of mass.
    def link_points(self, q):
        q = np.atleast_2d(q)
        p = self.params
        l2 = 2.0 * p.lce
        x1 = p.l1 * np.cos(q[:, 0])
        y1 = p.l1 * np.sin(q[:, 0])
        ang = q[:, 0] + q[:, 1] - p.delta_e  # the c.o.m. sits at -delta_e (D12 has + a4 sin q2)
        x2 = x1 + l2 * np.cos(ang)
        y2 = y1 + l2 * np.sin(ang)
        z = np.zeros_like(x1)
        return np.stack([np.stack([z, z, z], -1), np.stack([x1, y1, z], -1),
                         np.stack([x2, y2, z], -1)], axis=1)
