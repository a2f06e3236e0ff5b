"""Sadegh & Horowitz adaptive control: Slotine-Li with a PID outer loop (Sadegh & Horowitz 1990;
tutorial section 4.3, eq. 102).

Eq. 102 gives the outer loop as a PID; read literally through eq. 92 (L = s K) the reference
velocity would contain e' and r would contain e'' (unusable). Here the PID is the outer loop of
eq. 38, as the text's "a identical to (38)" says: s L(s) = K_d s + K_p + K_I / s, i.e.

    L(s) = L0 + L1 / s + L2 / s^2,   z1 = int e,  z2 = int z1                      (102, 92)
    v = q_d' - L0 e - L1 z1 - L2 z2,   a = v' = q_d'' - L0 e' - L1 e - L2 z1         (92)
    r = q' - v = e' + L0 e + L1 z1 + L2 z2 = (sI + L(s)) e                           (91, 93)
    tau = Y(q, q', v, a) theta_hat - K_D r,   theta_hat' = -Gamma^-1 Y^T r          (94, 97)

so a = q_d'' - K_d e' - K_p e - K_I int e is eq. 38 with a PID (L0, L1, L2) = (K_d, K_p, K_I), and
F(s) = s^2 (s^3 I + L0 s^2 + L1 s + L2)^-1 has relative degree one: no acceleration is measured.
The error equation, V = 1/2 r^T D r + 1/2 theta_tilde^T Gamma theta_tilde with V' = -r^T K_D r
and the proof are Slotine-Li's (eqs. 86, 96-99): r -> 0, and e = F(s) r -> 0 when
s^3 + L0 s^2 + L1 s + L2 is Hurwitz (per joint: all positive, L0 L1 > L2; with L2 = 0 the
polynomial loses its root at 0 and s^2 + L0 s + L1 must be). Instances: (Lambda, 0, 0) is
Slotine-Li; (K_p, K_I, 0) a PI in v; the default (15, 75, 125) is a triple pole at -5.

What the integral buys: with a constant disturbance d at a set point (g = 0 on the horizontal
arm, so Y = 0 at rest and theta_hat stops), Slotine-Li ends at r = K_D^-1 d, e = (Lambda K_D)^-1 d,
while with L1 > 0 r = K_D^-1 d is reached with e = 0 (z1 carries the offset; with L2 > 0 too,
z2 = (L2)^-1 (K_D^-1 d)). Measures q, dq. The states z1, z2 advance by forward Euler with the
controller's step, like theta_hat.

``L_s`` (optional) is any proper L(s) in place of L0, L1, L2 (then unused), per joint: a transfer
function ``{ num = [...], den = [...] }`` or a state-space model ``{ A, B, C, D }``, in Python also a
python-control system (controllers/outer_loop.py). The default is
``L_s = { num = [15, 75, 125], den = [1, 0, 0] }``, i.e. with python-control
``s = control.tf("s"); L = 15 + 75 / s + 125 / s**2``; det(sI + L(s)) must be Hurwitz.
"""

from __future__ import annotations

import numpy as np

from cosim.params import Gain
from cosim.registry import register

from .base import AdaptiveController, Kernel, Law
from .outer_loop import LinearSystem, outer_loop


@register("sadegh_horowitz")
class SadeghHorowitz(AdaptiveController):
    """Sadegh-Horowitz: Slotine-Li with L(s) = L0 + L1/s + L2/s^2 (eq. 102). Measures q, dq."""

    units = {"L0": "1/s", "L1": "1/s2", "L2": "1/s3", "K_D": "N.m.s/rad",
             "L_s": "L(s) on e, in place of L0, L1, L2"}
    PSD = AdaptiveController.PSD + ("L1", "L2")
    # controllers/kernels/sadegh_horowitz.c, on the realised L(s): every L(s) runs compiled
    kernel = Kernel("sadegh_horowitz", args=("K_D", "L.k", "L.A", "L.B", "L.C", "L.D"))

    class Params(AdaptiveController.Params):
        L0: Gain = 15.0
        L1: Gain = 75.0
        L2: Gain = 125.0
        K_D: Gain = 100.0
        L_s: LinearSystem | None = None

    def setup(self):
        if self.params.L_s is None:
            hurwitz_check(self.L0, self.L1, self.L2)
        order = 3 if np.any(self.L2) else 2 if np.any(self.L1) else 1   # the integrators in use
        self.L = outer_loop(self, [self.L0, self.L1, self.L2][:order])

    def initial_states(self, s):
        return {"z": np.zeros(self.L.ns)}                  # (z1, z2) = (int e, int z1), or L_s's

    def law(self, t, s, theta_hat):
        z = self.state.z
        v = s.dq_d - self.L.y(z, s.e, s.de)                # (92): v = q_d' - L0 e - L1 z1 - L2 z2
        a = s.ddq_d - self.L.sy(z, s.e, s.de)              #       a = q_d'' - L0 e' - L1 e - L2 z1
        r = s.dq - v                                                          # (91)
        Y = self.model.regressor(s.q, s.dq, v, a)                             # (96)
        return Law(tau=Y.dot(theta_hat) - self.K_D.dot(r),                    # (94)
                   rho=-r.dot(Y),                                             # (97)
                   err=r,
                   V=self.model.kinetic_energy(s.q, r),                       # (86): 1/2 r^T D r
                   dx={"z": self.L.dx(z, s.e)})


def hurwitz_check(L0: np.ndarray, L1: np.ndarray, L2: np.ndarray) -> None:
    """det(s^3 I + L0 s^2 + L1 s + L2) Hurwitz, of the order the nonzero gains give (the roots at
    s = 0 of unused integrators cancel in F(s)); per joint, named, for diagonal gains."""
    def unstable(Ls):  # Ls = (L0, L1, L2) as matrices: the block companion matrix's eigenvalues
        n = len(Ls[0])
        order = 3 if np.any(Ls[2]) else 2 if np.any(Ls[1]) else 1
        comp = np.zeros((order * n, order * n))
        comp[:-n, n:] = np.eye((order - 1) * n)
        comp[-n:, :] = -np.hstack(Ls[order - 1::-1])
        return np.linalg.eigvals(comp).real.max() >= 0

    if all(np.array_equal(M, np.diag(np.diag(M))) for M in (L0, L1, L2)):
        bad = [i + 1 for i in range(len(L0)) if unstable([M[i:i + 1, i:i + 1] for M in (L0, L1, L2)])]
        where = f" (joint{'s' if len(bad) > 1 else ''} {', '.join(map(str, bad))})"
    else:
        bad, where = unstable((L0, L1, L2)), ""
    if bad:
        raise ValueError(f"L2 must be below L0 L1, with L0, L1 > 0, for s^3 + L0 s^2 + L1 s + L2 to be "
                         f"Hurwitz{where}: the outer loop r = (sI + L(s)) e would not bring e to 0")
