"""Craig, Hsu & Sastry adaptive computed torque (Craig, Hsu & Sastry 1987; tutorial section 3.2,
eqs. 42-55, Theorem 1).

    a   = q_d'' - K_v e' - K_p e                                            (38, 40)
    tau = D(q; th) a + C(q, q'; th) q' + g(q; th) = Y(q, q', q', a) th      (42, 43)
    th' = -Gamma^-1 Y(q, q', q'')^T D(q; th)^-1 (e' + lambda_P e)            (49)

with th = theta_hat. The error equation is D_hat (e'' + K_v e' + K_p e) = Y(q, q', q'') theta_tilde
(45), i.e. x' = A x + B Phi theta_tilde with x = (e, e'), Phi = D_hat^-1 Y(q, q', q'') (46, 47).
P solves A^T P + P A + Q = 0 (50) with Q = diag(2 K_p lambda_P, 2 (K_v - lambda_P)), so that
B^T P x = e' + lambda_P e (0 < lambda_P < K_v; K_p = 100, K_v = 20, lambda_P = 5 give
P = [[200, 5], [5, 1]] per joint). V = x^T P x + theta_tilde^T Gamma theta_tilde (52) has
V' = -x^T Q x (54): x -> 0 (51), theta_hat bounded. OCR repairs: eq. 42 has C_hat (the text says
"replacing D, C, g by their estimates", and eq. 44 has it); eq. 49 prints theta_tilde' for
theta_hat' and eq. 53 Gamma theta_tilde for Gamma theta_tilde'.

Projection. The law needs D_hat^-1 bounded, which the paper leaves to "a modification of the
update (Craig 1988)". For the two-link arm, det D(q; a) = a2 (a1 - a2) - (a3 cos q2 + a4 sin q2)^2,
so D(q; a) > 0 for every q iff a2 > 0 and a2 (a1 - a2) > a3^2 + a4^2. The update is projected
(Krstic, Kanellakopoulos & Kokotovic 1995, App. E; Ioannou & Sun 1996, sec. 4.4.2) onto the convex
set g(a) = sqrt((2 a2 - a1)^2 + 4 a3^2 + 4 a4^2 + 4 epsilon) - a1 <= 0, i.e.
a2 (a1 - a2) >= a3^2 + a4^2 + epsilon with a1 >= 0, on which
lambda_min(D) >= epsilon / (a1 + a2 + 2 sqrt(a3^2 + a4^2)); the estimate stays in {g <= delta}
(a boundary layer; still D > 0 for a1 < 5), and V' <= -x^T Q x keeps its sign. theta_hat0 must
lie in the set (0 does not: D_hat would be singular). For other models no such set is built here
(a box checked on a q grid would be conservative and costly): there the update runs unprojected
(epsilon, delta unused) and only the check that follows guards D_hat. If D_hat loses positive
definiteness (no projection, or a sampled update overshooting the layer), the run stops as a
divergence, naming the time and the estimate.

Measured: q, q' and q'' (the update only; the arm's ddq is one step old, the acceleration at
t_k with tau_{k-1} held: an O(h) error in Phi).

Why sampling hurts. The projection acts on the rate at t_k only, and not at all inside the set
(g < 0), while the rate scales with D_hat^-1, largest near the boundary (lambda_min(D_hat) >=
epsilon / (a1 + a2 + 2 sqrt(a3^2 + a4^2)), about 0.02 at epsilon = 0.1): one forward-Euler step
can then carry the estimate across the whole layer. Measured on Example 9.2's trajectory at
1 kHz with the tutorial's gains (Gamma_inv = diag(0.03, 0.05, 0.1, 0.3), epsilon = 0.1): the
estimate reaches the set's boundary at 0.54 s, then oscillates across it with a growing amplitude
(near 0.77 s g swings between -0.06 and +0.08 within 10 ms, by up to 0.037 in one step, more than
the layer delta = 0.01), lambda_min(D_hat) falls to 0.007, and D_hat is indefinite at 0.79 s; at
2 kHz the same happens at 1.27 s. A smaller step (4 kHz) or a larger margin (epsilon = 0.5:
lambda_min(D_hat) stays above 0.08) restores what Theorem 1 says; without the projection D_hat
becomes indefinite whatever the step. If D_hat loses positive definiteness the run stops as a
divergence, naming the time and the estimate. The scenario says which settings it ships.
"""

from __future__ import annotations

import numpy as np

from cosim.errors import DivergedError
from cosim.params import Gain
from cosim.registry import register

from ._pd_adaptive import PDAdaptive, solve_pd
from .base import ErrorQuadratic, Kernel, Law, lyapunov_P


@register("craig")
class Craig(PDAdaptive):
    """Craig-Hsu-Sastry, eqs. 42-49, with projection keeping D_hat > 0. Measures q, dq, ddq."""

    # controllers/kernels/craig.c, with the projection; k[2]: whether the set applies (the two-link arm)
    kernel = Kernel("craig", args=("K_p", "K_v", "lambda_P", "P"), scalars=("epsilon", "projection_delta", "_set"))

    class Params(PDAdaptive.Params):
        lambda_P: Gain = 5.0
        epsilon: float = 0.1    # margin of the projection set
        delta: float = 0.01     # its boundary layer

    def setup(self):
        P = self.params
        self._set = P.model == "slotine_li_2link"     # the projection set is built for that arm
        for k in ("epsilon", "delta"):
            if not getattr(P, k) > 0:
                raise ValueError(f"{k} must be > 0 (the projection's margin and layer), got {getattr(P, k):g}")
        self.P = lyapunov_P(self.K_p, self.K_v, self.lambda_P)
        self.V_x = ErrorQuadratic(self.P)                             # x^T P x, x = (e, e')
        self.projection_delta = P.delta

    def theta_hat_initial(self):
        th = self.vector("theta_hat0", self.params.theta_hat0, self.model.theta)
        g = self.model.inertia_margin(th, self.params.epsilon)[0] if self._set else 0.0
        if g > 0:
            raise ValueError(f"theta_hat0 = {np.array2string(th, precision=4)} lies outside the projection set "
                             f"a2 (a1 - a2) >= a3^2 + a4^2 + epsilon (epsilon = {self.params.epsilon:g}; "
                             f"g = {g:.3g} > 0): D(q; theta_hat) must start positive definite")
        return th

    def constraint(self, th):
        return self.model.inertia_margin(th, self.params.epsilon) if self._set else None

    def law(self, t, s, theta_hat):
        a = self.outer(s)                                                   # (38, 40)
        Dh = self.model.inertia(s.q, theta_hat)
        sP = s.de + self.lambda_P.dot(s.e)                                  # B^T P x
        DinvsP = solve_pd(Dh, sP)
        if DinvsP is None:
            raise DivergedError(f"diverged at t = {t:.6g} s: D(q; theta_hat) is not positive definite "
                                f"(theta_hat = {np.array2string(theta_hat, precision=4)}, q = {np.array2string(s.q, precision=4)} rad)",
                                time=t, block=self.name)
        Y = self.model.regressor(s.q, s.dq, s.dq, s.ddq)                    # Y(q, q', q'')
        return Law(tau=self.model.inverse_dynamics(s.q, s.dq, a, theta_hat),   # (42, 43): D_hat a + C_hat q' + g_hat
                   rho=-DinvsP.dot(Y),                                      # (49)
                   err=sP, V=self.V_x(s.e, s.de))                           # (52)
