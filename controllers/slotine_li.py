"""Slotine & Li adaptive controller (Slotine and Li, 1987a,b).

Tutorial section 4.3 with K(s) = Lambda / s (eq. 100), so F(s) = (sI + Lambda)^-1 (eq. 101):

    v = q_d' - Lambda e,  a = v' = q_d'' - Lambda e',  r = q' - v       (91, 92)
    tau = Y(q, q', v, a) theta_hat - K_D r                               (94)
    theta_hat' = -Gamma^-1 Y(q, q', v, a)^T r                            (97)

Y theta = D a + C v + g is the regressor of eq. 96. ``Gamma_inv`` is the adaptation gain as it
appears in eq. 97 (Gamma^-1). V = 1/2 r^T D r + 1/2 theta_tilde^T Gamma theta_tilde does not
increase along the closed loop (eqs. 86-88, 98-99).

The update is integrated over the control period with the inputs held; since the right-hand side
of eq. 97 does not depend on theta_hat, forward Euler over the held interval is exact.
"""

from __future__ import annotations

from dataclasses import field

import numpy as np

from cosim.block import Port, PythonBlock, params_dataclass
from cosim.params import Matrix, Vector
from cosim.registry import register

from ._common import diagonal, model, square, tracking_inputs


@register("slotine_li")
class SlotineLi(PythonBlock):
    """Inputs q, dq, q_d, dq_d, ddq_d; outputs tau and theta_hat (the estimates)."""

    @params_dataclass
    class Params:
        model: str = "slotine_li_2link"
        Lambda: Matrix = field(default_factory=lambda: np.diag([20.0, 20.0]))
        K_D: Matrix = field(default_factory=lambda: np.diag([100.0, 100.0]))
        Gamma_inv: Matrix = field(default_factory=lambda: np.diag([0.03, 0.05, 0.1, 0.3]))
        theta_hat0: Vector | None = None

    def __init__(self, name, params=None, *, rate=1):
        super().__init__(name, params, rate=rate)
        self.robot = model(self.params.model)
        n, p = self.robot.n, self.robot.theta.size
        self.Lambda = square("Lambda", self.params.Lambda, n)
        self.K_D = square("K_D", self.params.K_D, n)
        self.Gamma_inv = square("Gamma_inv", self.params.Gamma_inv, p)
        th0 = self.params.theta_hat0
        if th0 is not None and th0.shape != (p,):
            raise ValueError(f"theta_hat0 must have {p} entries ({', '.join(self.robot.param_names)})")
        self._theta_hat0 = np.zeros(p) if th0 is None else th0
        self.inputs = tracking_inputs(n)
        self.outputs = (Port("tau", n, "N.m", "joint torques"),
                        Port("theta_hat", p, "", "parameter estimates " + ", ".join(self.robot.param_names)))
        self.feedthrough = {"tau": tuple(p.name for p in self.inputs)}
        self._memo_u = None
        # Diagonal gains (the usual case) act elementwise: a 2 x 2 matmul costs more than the law.
        self._lam = diagonal(self.Lambda)
        self._kd = diagonal(self.K_D)
        self._g = diagonal(self.Gamma_inv)
        self._h = None

    def initial_state(self):
        return self._theta_hat0.copy()

    def _terms(self, u):
        """Y and r for inputs u; memoised on the identity of u (the master passes the same tuple to
        output() and update() of one step)."""
        if u is not self._memo_u:
            q, dq, q_d, dq_d, ddq_d = u
            e, de = q - q_d, dq - dq_d
            lam = self._lam
            if lam is not None:
                r = de + lam * e            # r = q' - v, v = q_d' - Lambda e
                a = ddq_d - lam * de
            else:
                r = de + self.Lambda.dot(e)
                a = ddq_d - self.Lambda.dot(de)
            v = dq - r
            self._memo = (self.robot.regressor(q, dq, v, a), r)
            self._memo_u = u
        return self._memo

    # ndarray.dot rather than @: on 2 x 4 arrays the matmul ufunc's overhead is most of the cost.
    def output(self, t, x, u):
        Y, r = self._terms(u)
        kd = self._kd
        return (Y.dot(x) - (kd * r if kd is not None else self.K_D.dot(r)), x)

    def update(self, t, x, u, h):
        Y, r = self._terms(u)
        if h != self._h:
            self._h = h
            self._hG = h * self._g if self._g is not None else h * self.Gamma_inv
        hG = self._hG
        return x - (hG * r.dot(Y) if self._g is not None else hG.dot(r.dot(Y)))

    def lyapunov(self, x, u, D, theta):
        """V of eqs. 86 and 99 (for tests): 1/2 r^T D r + 1/2 theta_tilde^T Gamma theta_tilde."""
        _, r = self._terms(u)
        tt = x - theta
        return 0.5 * r @ D @ r + 0.5 * tt @ np.linalg.solve(self.Gamma_inv, tt)
