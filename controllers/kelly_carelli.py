"""Kelly & Carelli (1988) adaptive computed torque without acceleration measurements (tutorial
section 4.4, eqs. 103-107).

With the PD outer loop a = q_d'' - K_v e' - K_p e (38, 40) and the first-order filter
W(s) = w / (s + w), (.)_f = W(.) (73):

    tau = D_hat a + C_hat ((1/w) a_f + q'_f) + g_hat = Y(q, q', v_KC, a) theta_hat,
          v_KC = q'_f + a_f / w                                                   (103)
    theta_hat' = -Gamma^-1 Y(q, q', v_KC, a)^T r_f                                (107)

r is the *acceleration* error r = q'' - a = e'' + K_v e' + K_p e of computed torque, not the r of
section 4: only then does (104), tau = D_hat a + C_hat q' + g_hat - (1/w) C_hat r_f, agree with
(103), because q' - q'_f = (1/w) W[q'']. Its filtered value needs no q'':

    r_f = W[r] = w (q' - q'_f) - a_f,   exact with q'_f(0) = q'(0), a_f(0) = 0.

OCR repairs: (104)-(106) carry spurious dots (r, not r'), "(171)" is (17), and (107) prints Gamma
for the matrix that multiplies the update (here Gamma^-1, as in eq. 97) and r_f with a dot.

Error equation, with the true C (tau is linear in theta_hat, and the plant equals
Y theta + D r + (1/w) C r_f): D r + (1/w) C r_f = Y theta_tilde (105); with r = r_f + r_f'/w,
D r_f' + C r_f + w D r_f = w Y theta_tilde (106 times w), which is eq. 83 with r -> r_f and
K_D -> w D(q). So

    V = 1/2 r_f^T D r_f + (w/2) theta_tilde^T Gamma theta_tilde,   V' = -w r_f^T D r_f <= 0,

r_f is in L2 and e = (s + w) w^-1 (s^2 I + K_v s + K_p)^-1 r_f -> 0. Measures q and q' only; the
filters q'_f and a_f are states of the controller, advanced by forward Euler with the inputs held
over the step (w h = 0.05 at the defaults and 1 kHz). From theta_hat(0) = 0 the update is stiff
during the first 0.1 s: at 1 kHz theta_hat overshoots there (its distance from the continuous
law's is O(h) but large), and a 2 ms step diverges. As w -> infinity the law tends to adaptive computed torque. Defaults for the
two-link arm: K_p = 400, K_v = 40, w = 50 rad/s, Gamma^-1 = diag(0.03, 0.05, 0.1, 0.3).
"""

from __future__ import annotations

import numpy as np

from cosim.params import Gain
from cosim.registry import register

from .base import AdaptiveController, Kernel, Law


@register("kelly_carelli")
class KellyCarelli(AdaptiveController):
    """Kelly-Carelli adaptive computed torque with filtered acceleration error, eqs. 103-107.
    Measures q, dq."""

    units = {"K_p": "1/s2", "K_v": "1/s", "w": "rad/s"}
    kernel = Kernel("kelly_carelli", args=("K_p", "K_v"), scalars=("w",))   # kernels/kelly_carelli.c

    class Params(AdaptiveController.Params):
        K_p: Gain = 400.0
        K_v: Gain = 40.0
        w: float = 50.0

    def setup(self):
        if not self.params.w > 0:
            raise ValueError(f"w must be > 0 (the filter's corner frequency, rad/s), got {self.params.w}")
        self.w = self.params.w
        self.V_theta_scale = 0.5 * self.w            # V = ... + (w/2) theta_tilde^T Gamma theta_tilde

    def initial_states(self, s):
        return {"dq_f": s.dq.copy(), "a_f": np.zeros(self.n)}   # r_f(0) = 0

    def law(self, t, s, theta_hat):
        w, x = self.w, self.state
        a = s.ddq_d - self.K_v.dot(s.de) - self.K_p.dot(s.e)       # (38, 40)
        ddq_f = w * (s.dq - x.dq_f)                                 # W[q''] = (q'_f)'
        r_f = ddq_f - x.a_f                                        # W[q'' - a] without q''
        Y = self.model.regressor(s.q, s.dq, x.dq_f + x.a_f / w, a)  # v_KC = q'_f + a_f / w
        return Law(tau=Y.dot(theta_hat),                          # (103)
                   rho=-r_f.dot(Y),                               # (107)
                   err=r_f,
                   V=0.5 * r_f.dot(self.model.inertia(s.q).dot(r_f)),
                   dx={"dq_f": ddq_f, "a_f": w * (a - x.a_f)})             # (73)
