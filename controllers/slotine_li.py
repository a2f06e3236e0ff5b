"""Slotine & Li adaptive controller (Slotine & Li 1987; tutorial section 4.3, eqs. 94-101).

With K(s) = Lambda / s (eq. 100), so that F(s) = (sI + Lambda)^-1 (eq. 101):

    v = q_d' - Lambda e,   a = v' = q_d'' - Lambda e',   r = q' - v = e' + Lambda e     (91, 92, 100)
    tau = Y(q, q', v, a) theta_hat - K_D r                                            (94)
    theta_hat' = -Gamma^-1 Y(q, q', v, a)^T r                                         (97)

Y theta = D a + C v + g is the regressor of eq. 96 (the OCR begins eq. 94 with "r ="; it is tau).
The error equation is D r' + C r + K_D r = Y theta_tilde (96), and
V = 1/2 r^T D r + 1/2 theta_tilde^T Gamma theta_tilde has V' = -r^T K_D r (eqs. 86, 98-99), so
e, e' -> 0, theta_hat stays bounded, and theta_hat -> theta when Y(q_d, q_d', q_d', q_d'') is
persistently exciting (section 5.1). Measures q and q' only.

``Gamma_inv`` is the gain as it multiplies the update in eq. 97. Slotine & Li's Example 9.2 uses
diag(0.03, 0.05, 0.1, 0.3) there; read as Gamma instead, adaptation is far faster: a scenario says
which it uses.
"""

from __future__ import annotations

from cosim.params import Gain
from cosim.registry import register

from .base import AdaptiveController, Kernel, Law


@register("slotine_li")
class SlotineLi(AdaptiveController):
    """Slotine-Li adaptive control, eqs. 94 and 97. Measures q, dq."""

    units = {"Lambda": "1/s", "K_D": "N.m.s/rad"}
    kernel = Kernel("slotine_li", args=("Lambda", "K_D"))   # controllers/kernels/slotine_li.c

    class Params(AdaptiveController.Params):
        Lambda: Gain = 20.0
        K_D: Gain = 100.0

    def law(self, t, s, theta_hat):
        v = s.dq_d - self.Lambda.dot(s.e)                   # (92)
        a = s.ddq_d - self.Lambda.dot(s.de)
        r = s.dq - v                                        # (91)
        Y = self.model.regressor(s.q, s.dq, v, a)           # (96)
        return Law(tau=Y.dot(theta_hat) - self.K_D.dot(r),  # (94)
                   rho=-r.dot(Y),                           # (97): theta_hat' = -Gamma^-1 Y^T r
                   err=r,
                   V=self.model.kinetic_energy(s.q, r))        # (86): 1/2 r^T D(q) r
