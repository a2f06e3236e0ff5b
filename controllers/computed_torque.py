"""Computed torque (inverse dynamics) with a PD or PID outer loop (tutorial section 3.1, eqs. 35-41).

    tau = D(q) a + C(q, q') q' + g(q) = Y(q, q', q', a) theta_c          (35)
    a   = q_d'' - K(s) e,   K(s) = K_v s + K_p + K_I / s,   e = q - q_d  (38, 40)

With theta_c the true parameters, D (q'' - a) = 0 (36), so q'' = a (37) and the error obeys the
linear, decoupled (s^2 I + K(s)) e = 0 (39): e'' + K_v e' + K_p e = 0 for PD (41), and per joint
s^3 + K_v s^2 + K_p s + K_I, Hurwitz iff K_v K_p > K_I, for PID (state z' = e).

``theta_c`` (default: the model's true parameters) are the parameters the law uses: with a wrong
prior the error stays bounded but does not vanish, the baseline the adaptive laws of section 3.2
must beat. V = x^T P x with x = (e, e') and P from A^T P + P A + Q = 0 (eq. 50) decreases for PD
(V' = -x^T Q x; the ``V`` output, with lambda_P = K_v / 4). Measures q, dq.

``K_s`` (optional) is a general K(s), per joint, in place of K_p, K_v, K_I (then unused): a
transfer function ``{ num = [...], den = [...] }`` with at most one more zero than poles (its
k s part acts on the measured e'), or a state-space model ``{ A, B, C, D }``; in Python also a python-control system
(controllers/outer_loop.py). The PID above is ``K_s = { num = [K_v, K_p, K_I], den = [1, 0] }``.
det(s^2 I + K(s)) must be Hurwitz (eq. 39); V = xi^T P xi with xi = (e, e', x_K) and
M^T P + P M = -I for the closed-loop matrix M of (39).
"""

from __future__ import annotations

import numpy as np

from cosim.block import Port
from cosim.params import Gain, Vector
from cosim.registry import register

from .base import ErrorQuadratic, Kernel, TrackingController, lyapunov_P
from .outer_loop import LinearSystem, OuterLoop


@register("computed_torque")
class ComputedTorque(TrackingController):
    """Computed torque, eqs. 35-41, PD or PID; theta_c for a mismatched model. Measures q, dq."""

    units = {"K_p": "1/s2", "K_v": "1/s", "K_I": "1/s3", "K_s": "K(s) on e, in place of K_p, K_v, K_I"}
    PSD = ("K_I",)
    # controllers/kernels/computed_torque.c: K(s) as its realisation, P and the size of xi
    kernel = Kernel("computed_torque", args=("K.k", "K.A", "K.B", "K.C", "K.D", "P", "theta_c"),
                    scalars=("K.ns", lambda b: len(b.P)))

    class Params(TrackingController.Params):
        K_p: Gain = 100.0
        K_v: Gain = 20.0
        K_I: Gain = 0.0
        theta_c: Vector | None = None
        K_s: LinearSystem | None = None

    def setup(self):
        P = self.params
        self.theta_c = self.vector("theta_c", P.theta_c, self.model.theta)
        if P.K_s is not None:
            self.K = OuterLoop.from_spec(P.K_s, self.n, "K_s", derivative=True)
            M = self.K.check_hurwitz(2, "K_s", "det(s^2 I + K(s)) (eq. 39)")
            from scipy.linalg import solve_continuous_lyapunov
            self.P = solve_continuous_lyapunov(M.T, -np.eye(len(M)))
        else:
            if np.any(self.K_I):
                bad = np.diag(self.K_v) * np.diag(self.K_p) <= np.diag(self.K_I)
                if np.any(bad):
                    raise ValueError("K_I must be below K_v K_p per joint for a stable PID loop "
                                     f"(s^3 + K_v s^2 + K_p s + K_I Hurwitz), joints {np.flatnonzero(bad) + 1}")
            gains = [self.K_p, self.K_I] if np.any(self.K_I) else [self.K_p]
            self.K = OuterLoop.integrators(gains, self.K_v)    # K(s) = K_v s + K_p + K_I / s (40)
            self.P = lyapunov_P(self.K_p, self.K_v, 0.25 * self.K_v)
            self.V_x = ErrorQuadratic(self.P)
        self.outputs = (self.outputs[0], Port("V", 1, "", "x^T P x, x = (e, e') (eq. 50)", bounded=False))

    def initial_state(self):
        return np.zeros(self.K.ns)                            # the states of K(s): z = int e for PID

    def output(self, t, x, u):
        s = self.signals(t, u)
        a = s.ddq_d - self.K.y(x, s.e, s.de)                   # (38, 40)
        tau = self.model.inverse_dynamics(s.q, s.dq, a, self.theta_c)     # (35): D a + C q' + g
        if self.params.K_s is None:
            return (tau, np.array([self.V_x(s.e, s.de)]))                 # x^T P x, x = (e, e')
        xe = np.concatenate([s.e, s.de, x])
        return (tau, np.array([xe.dot(self.P.dot(xe))]))

    def derivative(self, t, x, u):
        return self.K.dx(x, u[0] - u[2])                      # x' = A x + B e

    def update(self, t, x, u, h):
        return x + h * self.derivative(t, x, u)
