"""Spong & Ortega adaptive inverse dynamics with a fixed nominal model (Spong & Ortega 1990;
tutorial section 3.2, eqs. 56-61).

With D0, C0, g0 the model at a fixed prior theta0 and, in this section's notation,
Delta(.) = (.)0 - (.), so Delta theta = theta0 - theta:

    a       = q_d'' - K_v e' - K_p e                                        (38, 40)
    tau     = D0 (a + delta_a) + C0 q' + g0                                 (56)
    delta_a = -Phi0 Delta theta_hat,   Phi0 = D0^-1 Y(q, q', q'')           (58, 59)
    Delta theta_hat' = +Gamma^-1 Phi0^T B^T P x,   B^T P x = e' + lambda_P e   (60, sign corrected)

The error equation is e'' + K_v e' + K_p e = Phi0 Delta theta + delta_a (57, 58), so
x' = A x - B Phi0 (Delta theta_hat - Delta theta): the opposite sign to eq. 47, hence the update's
sign is the opposite of the printed eq. 60. With it, V = x^T P x + Delta theta_tilde^T Gamma
Delta theta_tilde (61) has V' = -x^T Q x (P, Q as in eq. 50, see craig); with the printed sign V'
is indefinite. The block's state and ``theta_hat`` output are the estimate of theta itself,
theta_hat = theta0 - Delta theta_hat, for which the law reads theta_hat' = -Gamma^-1 Phi0^T B^T P x
(the printed eq. 60 with theta_hat for Delta theta_hat) and V = x^T P x + theta_tilde^T Gamma
theta_tilde. Other OCR repairs: eq. 56 prints C0 q for C0 q', eq. 57 e' + K_v e' for e'' + K_v e'.
theta_hat0 (default theta0, i.e. Delta theta_hat(0) = 0) sets the initial estimate; theta0 defaults
to the model's true parameters.

Measured: q, q' and q''; q'' enters the torque, tau = D0 a + C0 q' + g0 - Y(q, q', q'') Delta theta_hat.
In continuous time the loop is then implicit, (D + D(q; Delta theta_hat)) q'' = ..., well posed
while D0 + D(q; Delta theta_tilde) is nonsingular (the proof does not ensure it).

Why sampling hurts. The arm's ddq is one step old (the acceleration at t_k with tau_{k-1} held),
so the sampled loop resolves that implicit equation by one fixed-point iteration per step:
q''_{k+1} = M q''_k + ..., M = -D^-1 D(q; Delta theta_hat) = D^-1 D(q; theta_hat - theta0). It
converges iff the eigenvalues of M (real: D > 0) lie in (-1, 1), i.e. iff
D(q; theta + theta_hat - theta0) > 0 and D(q; theta - theta_hat + theta0) > 0: a condition on the
estimate alone, not on the step, which holds at theta_hat = theta iff D(q; theta0) > 0 and
D(q; 2 theta - theta0) > 0 (true for the prior of the scenario) but not along every path to it.
Measured on Example 9.2's trajectory with the tutorial's Gamma_inv = diag(0.03, 0.05, 0.1, 0.3):
the continuous loop (true q'') tracks, but its estimates of a3, a4 overshoot and the spectral
radius of M along it passes 1 at 0.65 s; the co-simulation diverges at 0.77 s at 1 kHz, 0.73 s at
2 kHz, 0.70 s at 4 kHz: a smaller step does not help. A gain that adapts a3, a4 slowly,
Gamma_inv = diag(0.1, 0.05, 0.01, 0.01), keeps M stable at 1 kHz. The scenario ships that.
"""

from __future__ import annotations

import numpy as np

from cosim.errors import DivergedError
from cosim.params import Gain, Vector
from cosim.registry import register

from ._pd_adaptive import PDAdaptive, solve_pd
from .base import ErrorQuadratic, Kernel, Law, lyapunov_P


@register("spong_ortega")
class SpongOrtega(PDAdaptive):
    """Spong-Ortega, eqs. 56-61 (eq. 60's sign corrected). Measures q, dq, ddq."""

    kernel = Kernel("spong_ortega", args=("K_p", "K_v", "lambda_P", "theta0", "P"))   # controllers/kernels/spong_ortega.c

    class Params(PDAdaptive.Params):
        lambda_P: Gain = 5.0
        theta0: Vector | None = None    # the fixed nominal model (default: the model's parameters)

    def setup(self):
        self.theta0 = self.vector("theta0", self.params.theta0, self.model.theta)
        self.P = lyapunov_P(self.K_p, self.K_v, self.lambda_P)
        self.V_x = ErrorQuadratic(self.P)                             # x^T P x, x = (e, e')

    def theta_hat_initial(self):
        return self.vector("theta_hat0", self.params.theta_hat0, self.theta0)

    def law(self, t, s, theta_hat):
        a = self.outer(s)                                                   # (38, 40)
        Y = self.model.regressor(s.q, s.dq, s.dq, s.ddq)                    # Y(q, q', q'')
        dth = self.theta0 - theta_hat                                       # Delta theta_hat
        tau = self.model.inverse_dynamics(s.q, s.dq, a, self.theta0) - Y.dot(dth)    # (56, 59): D0 a + C0 q' + g0 + ...
        sP = s.de + self.lambda_P.dot(s.e)                                  # B^T P x
        D0inv_sP = solve_pd(self.model.inertia(s.q, self.theta0), sP)
        if D0inv_sP is None:
            raise DivergedError(f"diverged at t = {t:.6g} s: the nominal D(q; theta0) is not positive definite "
                                f"at q = {np.array2string(s.q, precision=4)} rad (choose another theta0)",
                                time=t, block=self.name)
        return Law(tau=tau,
                   rho=-D0inv_sP.dot(Y),                                    # (60)
                   err=sP, V=self.V_x(s.e, s.de))                           # (61)
