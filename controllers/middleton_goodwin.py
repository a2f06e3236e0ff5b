"""Middleton & Goodwin (1988) adaptive computed torque with a filtered regressor (tutorial
section 3.2, eqs. 72-82).

Filter W(s) = w / (s + w), (.)_f = W(.) (73). The torque filtered, tau_f = W[tau], is linear in
theta with a regressor that needs no q'' (72): from D q'' = d/dt(D q') - D' q', D' = C + C^T
(Property 4) and W s = w (1 - W),

    Y_f = w Y_D(q, q') + W[Y_2 - w Y_D(q, q')],   Y_f theta = tau_f,

with Y_D(q, x) theta = D(q; theta) x and Y_2 = Y(q, q', q', 0) - Y_Ddot(q, q') the regressor of
-C^T q' + g (Y_Ddot theta = D'(q, q'; theta) q', from the model in closed form when it gives one,
else by a central difference of Y_D along q'). Y_f is one n x p matrix filter
Z' = -w Z + w (Y_2 - w Y_D), Y_f = w Y_D + Z, Z(0) = -w Y_D(q(0), q'(0)), and
tau_f' = -w tau_f + w tau, tau_f(0) = 0, from the controller's own torque held over the step.
Other initial values leave an error w e^(-wt) D q'(0).

    eps = Y_f theta_hat - tau_f = Y_f theta_tilde                                   (74, 75)
    theta_hat' = Proj(-Gamma^-1 Y_f^T eps / (1 + kappa |Y_f|_F^2))                  (update)
    tau = D_hat a + C_hat q' + g_hat + (1/w) Y_f theta_hat' + (1/w) D_hat (D_hat^-1)' eps   (79)
        = Y(q, q', q', a) theta_hat + (1/w) [Y_f theta_hat' - D_hat' D_hat^-1 eps],
    D_hat' = C(q, q'; theta_hat) + C(q, q'; theta_hat)^T + D(q; theta_hat')         (80)

a = q_d'' - K_v e' - K_p e (38, 40). The paper allows "any standard update law"; this one is the
normalised gradient (Ioannou & Sun 1996), with the projection of Krstic, Kanellakopoulos &
Kokotovic (1995, App. E) that keeps D_hat^-1 bounded, as the text requires. OCR repairs: (77)'s
trailing "w" is the filter W; (80) prints -D_hat D_hat^-1 for -D_hat' D_hat^-1 (the dot lost),
and D_hat' includes D(q; theta_hat'); (81) drops the dot on theta_hat.

Why it works (81, 82): W^-1 eps = Y(q, q', q'') theta_hat + (1/w) Y_f theta_hat' - tau, so with
(79) and the swapping identity W^-1(M eps) = (1/w) M' eps + M W^-1 eps (78):
W^-1(D_hat^-1 eps) = q'' - a = (s^2 I + K_v s + K_p) e. That is, zeta = z + z'/w with
zeta = q'' - a and z = D_hat^-1 eps (the law's sharp test). V = theta_tilde^T Gamma theta_tilde has
V' = -2 |eps|^2 / (1 + kappa |Y_f|^2) <= 0 (projection only lowers it), so eps is in L2 and
e, e' -> 0 (Lemma 1). Measures q and q' only. theta_hat' in (79) is the update's value at t_k; the
filters are forward-Euler states with the inputs (and the block's own torque) held over the step,
so the identities hold up to O(h), and a step may carry theta_hat past g = delta by O(h).

On Example 9.2 from the prior the estimate reaches the projection boundary within 0.05 s, where
D_hat is nearly singular: D_hat^-1 eps, hence e, is large there (27 deg on joint 2 at 0.2 s, the
same in the continuous loop and at any h), and falls below 1 deg after 1 s. The peak scales with
the set's margin: epsilon = 0.6 (the true arm has 0.86) roughly halves it.

Projection set, for the two-link arm of Slotine & Li (D(q; a) > 0 for all q iff a2 > 0 and
a2 (a1 - a2) > a3^2 + a4^2): g(theta) = sqrt((2 a2 - a1)^2 + 4 a3^2 + 4 a4^2 + 4 epsilon) - a1 <= 0,
convex, the same as a2 (a1 - a2) >= a3^2 + a4^2 + epsilon with a1 >= 0; epsilon = 0.1, boundary
layer delta = 0.01. Other models: no projection (D_hat may become singular). An unscaled kappa = 1
makes adaptation far too slow (|Y_f|^2 >> 1 on this arm): leave it 0 or of the order 1 / |Y_f|^2.
Defaults for the two-link arm: K_p = 100, K_v = 20, w = 20 rad/s, Gamma^-1 =
diag(0.03, 0.05, 0.1, 0.3), kappa = 0, theta_hat(0) = (2.5, 0.8, 0.7, 0.3).
"""

from __future__ import annotations

import numpy as np

from cosim.params import Gain
from cosim.registry import register
from cosim.robots.twolink import SlotineLi2Link

from ._kernel import Kernel
from ._linalg import solve
from .base import AdaptiveController, Law


def filter_refusal(block: AdaptiveController) -> str | None:
    """Why a filtered-regressor law (this one, composite) runs in Python on its model: the twins'
    filter (kernels/filtered_regressor.h) has the two-link arm (gravity-free, closed-form Y_Ddot)
    and serial arms in base parameters (gravity, Y_Ddot by the central difference) only."""
    m = block.model
    if type(m) is not SlotineLi2Link and (getattr(m, "gravity_free", False) or hasattr(m, "regressor_Ddot")):
        return f"the model {block.params.model}: its Y_D or Y_Ddot only in the Python law"
    return None


@register("middleton_goodwin")
class MiddletonGoodwin(AdaptiveController):
    """Middleton-Goodwin filtered-regressor adaptive computed torque with a normalised gradient
    and projection, eqs. 72-82. Measures q, dq."""

    units = {"K_p": "1/s2", "K_v": "1/s", "w": "rad/s"}
    V_theta_scale = 1.0                   # V = theta_tilde^T Gamma theta_tilde
    epsilon = 0.1                         # margin of the projection set (D_hat >= epsilon / ...)
    kernel = Kernel("middleton_goodwin", args=("K_p", "K_v"),
                    scalars=("w", "kappa", "epsilon", "projection_delta"))

    class Params(AdaptiveController.Params):
        K_p: Gain = 100.0
        K_v: Gain = 20.0
        w: float = 20.0
        kappa: float = 0.0

    def setup(self):
        P = self.params
        if not P.w > 0:
            raise ValueError(f"w must be > 0 (the filter's corner frequency, rad/s), got {P.w}")
        if P.kappa < 0:
            raise ValueError(f"kappa must be >= 0, got {P.kappa}")
        if P.update != "integral" or P.update_period != 1:
            raise ValueError("middleton_goodwin needs update = \"integral\" and update_period = 1: its "
                             "torque (eq. 79) uses theta_hat' at the current instant")
        self.w, self.kappa = P.w, P.kappa
        self._zero = np.zeros(self.n)
        self._twolink = self.params.model == "slotine_li_2link"

    def kernel_refusal(self):
        why = super().kernel_refusal() or filter_refusal(self)
        if why is None and self._twolink != (type(self.model) is SlotineLi2Link):   # the twin's projection
            return f"the model {self.params.model}: its projection set only in the Python law"
        return why

    def theta_hat_initial(self):
        th = self.vector("theta_hat0", self.params.theta_hat0, self.model.theta if not self._twolink
                         else np.array([2.5, 0.8, 0.7, 0.3]))
        con = self.constraint(th)
        if con is not None and con[0] > 0:
            raise ValueError(f"theta_hat0 lies outside the projection set (D_hat must be positive "
                             f"definite: a2 (a1 - a2) >= a3^2 + a4^2 + {self.epsilon:g})")
        return th

    def constraint(self, th):
        if not self._twolink:
            return None
        return self.model.inertia_margin(th, self.epsilon)

    def Y_D(self, q, x):
        """Y_D(q, x) theta = D(q; theta) x."""
        z = self._zero
        Y = self.model.regressor(q, z, z, x)
        return Y if getattr(self.model, "gravity_free", False) else Y - self.model.regressor(q, z, z, z)

    def Y_Ddot(self, q, dq, h=1e-6):
        """Y_Ddot(q, q') theta = D'(q, q'; theta) q', the derivative of Y_D along q': the model's
        closed form when it has one (``regressor_Ddot``), else a central difference."""
        closed = getattr(self.model, "regressor_Ddot", None)
        if closed is not None:
            return closed(q, dq)
        hdq = h * dq
        return (self.Y_D(q + hdq, dq) - self.Y_D(q - hdq, dq)) / (2 * h)

    def filter_input(self, q, dq):
        """Y_D(q, q') and the input Y_2 - w Y_D of the filter Z."""
        # Y is linear in its acceleration argument: Y(q, q', q', 0) - w Y_D(q, q') = Y(q, q', q', -w q')
        return self.Y_D(q, dq), self.model.regressor(q, dq, dq, -self.w * dq) - self.Y_Ddot(q, dq)

    def initial_states(self, s):
        return {"Z": -self.w * self.Y_D(s.q, s.dq), "tau_f": np.zeros(self.n)}

    def law(self, t, s, theta_hat):
        w, x, m = self.w, self.state, self.model
        YD, U = self.filter_input(s.q, s.dq)
        Yf = w * YD + x.Z                                              # (72)
        eps = Yf.dot(theta_hat) - x.tau_f                              # (74)
        rho = -eps.dot(Yf)
        if self.kappa:
            rho = rho / (1.0 + self.kappa * float((Yf * Yf).sum()))
        dth = self.rate_of(theta_hat, Law(None, rho, eps))             # theta_hat' now
        a = s.ddq_d - self.K_v.dot(s.de) - self.K_p.dot(s.e)           # (38, 40)
        Ch = m.coriolis(s.q, s.dq, theta_hat)
        dDh = Ch + Ch.T + m.inertia(s.q, dth)                          # (80)
        z = solve(m.inertia(s.q, theta_hat), eps)            # D_hat^-1 eps
        tau = m.regressor(s.q, s.dq, s.dq, a).dot(theta_hat) + (Yf.dot(dth) - dDh.dot(z)) / w   # (79)
        return Law(tau=tau, rho=rho, err=eps,
                   dx={"Z": w * (U - x.Z), "tau_f": w * (tau - x.tau_f)})
