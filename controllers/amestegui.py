"""Amestegui, Ortega & Ibarra adaptive control with a fixed nominal model (Amestegui et al. 1987;
tutorial section 3.2, eqs. 62-71, Theorem 2).

With D0, C0, g0 the model at a fixed prior theta0 and, in this section's notation,
Delta(.) = (.) - (.)0, so Delta theta = theta - theta0:

    a   = q_d'' - K_v e' - K_p e                                            (38, 40)
    tau = D0 a + C0 q' + g0 + u,   u = Y(q, q', q'') Delta theta_hat        (62, 65)
    eps = D0 (a - q'')                                                      (64)
    Delta theta_hat' = Gamma^-1 Y(q, q', q'')^T eps                         (66)

From eq. 63, Delta D q'' + Delta C q' + Delta g = eps + u = Y Delta theta, so
eps = -Y Delta theta_tilde (68), Delta theta_tilde = Delta theta_hat - Delta theta, and
V = Delta theta_tilde^T Gamma Delta theta_tilde (69) has V' = -2 |eps|^2 <= 0 (70): the estimate's
Gamma-distance to theta never grows, whatever the tracking error does, and the integral of
|eps|^2 is at most V(0)/2. Then e = -(s^2 I + K_v s + K_p)^-1 D0^-1 eps -> 0 (71, 67). OCR repairs:
eq. 64 prints v for a, eq. 66 loses its dot, eq. 70 lacks the factor 2 and a transpose, eq. 71 the
minus sign. The block's state and ``theta_hat`` output are theta_hat = theta0 + Delta theta_hat,
so V = theta_tilde^T Gamma theta_tilde; theta_hat0 (default theta0, i.e. Delta theta_hat(0) = 0)
sets the initial estimate; theta0 defaults to the model's true parameters.

Measured: q, q' and q''; q'' enters u and eps, so in continuous time the loop is implicit,
(D - D(q; Delta theta_hat)) q'' = ..., well posed while D0 - D(q; Delta theta_tilde) is
nonsingular: Theorem 2's "assuming that a solution is defined on [t0, inf)".

Why sampling hurts. The arm's ddq is one step old (the acceleration at t_k with tau_{k-1} held),
so the sampled loop resolves the implicit equation by one fixed-point iteration per step:
q''_{k+1} = M q''_k + ..., M = D^-1 D(q; Delta theta_hat) = D^-1 D(q; theta_hat - theta0), the
same M as spong_ortega's. It converges iff D(q; theta + theta_hat - theta0) > 0 and
D(q; theta - theta_hat + theta0) > 0, whatever the step. Moreover eps_k pairs a_k with the
response to tau_{k-1}, so the update is roughly a gradient step on one-step-old data,
theta_tilde_{k+1} ~ theta_tilde_k - h Gamma^-1 Y^T Y theta_tilde_{k-1}, which wants
h Gamma^-1 Y^T Y well below 1 (Y holds q'', tens of rad/s2 here). Measured on Example 9.2's
trajectory with the tutorial's Gamma_inv = diag(0.03, 0.05, 0.1, 0.3): the continuous loop (true
q'') tracks, but the spectral radius of M along it passes 1 at 0.016 s, and the co-simulation
diverges at 0.067 s at 1 kHz, 0.059 s at 2 kHz, 0.055 s at 4 kHz. Adapting a3, a4 slowly,
Gamma_inv = diag(0.1, 0.05, 0.01, 0.01), keeps M stable; at 1 kHz V = |theta_hat - theta|_Gamma^2
still jumps (by 0.7 in one step of a 5 s run), at 2 kHz it falls monotonically up to O(h^2) per
step. The scenario ships these settings.
"""

from __future__ import annotations

from cosim.params import Vector
from cosim.registry import register

from ._pd_adaptive import PDAdaptive
from .base import Kernel, Law


@register("amestegui")
class Amestegui(PDAdaptive):
    """Amestegui et al., eqs. 62-71 (Theorem 2). Measures q, dq, ddq."""

    kernel = Kernel("amestegui", args=("K_p", "K_v", "theta0"))   # controllers/kernels/amestegui.c

    class Params(PDAdaptive.Params):
        theta0: Vector | None = None    # the fixed nominal model (default: the model's parameters)

    def setup(self):
        self.theta0 = self.vector("theta0", self.params.theta0, self.model.theta)

    def theta_hat_initial(self):
        return self.vector("theta_hat0", self.params.theta_hat0, self.theta0)

    def law(self, t, s, theta_hat):
        a = self.outer(s)                                                   # (38, 40)
        Y = self.model.regressor(s.q, s.dq, s.dq, s.ddq)                    # Y(q, q', q'')
        eps = self.model.inertia(s.q, self.theta0).dot(a - s.ddq)           # (64)
        return Law(tau=self.model.inverse_dynamics(s.q, s.dq, a, self.theta0)   # (62): D0 a + C0 q' + g0 + u
                   + Y.dot(theta_hat - self.theta0),                        # (65)
                   rho=eps.dot(Y),                                          # (66)
                   err=eps)
