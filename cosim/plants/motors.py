"""Drives between a torque-level controller and the DC motor FMU (``fmus/dc_motor``, eq. 112).

The tutorial's eq. 112 adds the armature circuit L_a i' + R_a i = u - G K_e q' to the rigid arm,
with the joint torque tau = G K_T i (G the gear ratio, motor angle = G x link angle). A controller
designed for the rigid model outputs a torque; ``torque_drive`` turns it into the armature voltage

    u = (R_a / (G K_T)) tau_cmd + G K_e q'

which cancels the back-emf and scales the command, so that the motor's torque obeys
mu tau' + tau = tau_cmd (mu = L_a / R_a): the rigid loop sees the first-order lag 1/(1 + mu s)
and nothing else (the reading of eq. 113-115 with mu the only unmodelled dynamics). The drive
carries its own motor constants, which may differ from the motor's: a wrong R_a or K_T scales the
torque, a wrong K_e leaves part of the back-emf as extra damping.
"""

from __future__ import annotations

from dataclasses import field

import numpy as np

from ..block import Port, PythonBlock, params_dataclass
from ..params import Vector
from ..registry import register

#: maxon RE40 148877 (48 V) datasheet: terminal resistance 1.16 Ohm, torque constant 60.3 mN m/A
#: (K_e = K_T in SI units); gear ratio 100 (a choice).
RE40_R_A, RE40_K_T, GEAR = 1.16, 60.3e-3, 100.0


def _scalar(value: float):
    return field(default_factory=lambda: np.array([value]))


def _joints(n: int | None, longest: int) -> int:
    """n if given, else the longest parameter, else 2 (the two-link arm)."""
    return n if n is not None else (longest if longest > 1 else 2)


@register("torque_drive")
class TorqueDrive(PythonBlock):
    """u = (R_a / (G K_T)) tau_cmd + G K_e dq, per joint (drive ii of eq. 112's motors).

    Ports: inputs ``tau_cmd`` (n, N.m, joint side) and ``dq`` (n, rad/s, joint side); output ``u``
    (n, V), which depends on both at the same instant (direct feedthrough). Parameters are the
    drive's own idea of the motors (default: the RE40 with a 100:1 gear); a one-entry parameter
    applies to every joint. n is the longest parameter, or ``n``, or 2 (the two-link arm).
    """

    @params_dataclass
    class Params:
        R_a: Vector = _scalar(RE40_R_A)    # armature resistance, Ohm
        K_T: Vector = _scalar(RE40_K_T)    # torque constant, N.m/A
        K_e: Vector = _scalar(RE40_K_T)    # back-emf constant, V.s/rad (= K_T in SI units)
        G: Vector = _scalar(GEAR)          # gear ratio: motor angle = G x joint angle
        n: int | None = None               # number of joints (default: see the class)

        def __post_init__(self):
            names = ("R_a", "K_T", "K_e", "G")
            sizes = {k: np.atleast_1d(getattr(self, k)).size for k in names}
            n = _joints(self.n, max(sizes.values()))
            if n < 1:
                raise ValueError(f"n = {n}: expected the number of joints, >= 1")
            for k in names:
                if sizes[k] not in (1, n):
                    raise ValueError(f"{k} has {sizes[k]} entries, expected 1 or n = {n} "
                                     "(the longest motor parameter, or n)")
            for k, ok, what in (("R_a", np.greater, "> 0"), ("K_T", np.greater, "> 0"),
                                ("K_e", np.greater_equal, ">= 0"), ("G", np.greater, "> 0")):
                x = np.atleast_1d(getattr(self, k))
                if not (np.all(np.isfinite(x)) and np.all(ok(x, 0.0))):
                    raise ValueError(f"{k} = {x.tolist()}: every entry must be finite and {what}")

    def __init__(self, name, params=None, *, rate=1):
        super().__init__(name, params, rate=rate)
        p = self.params
        vals = [np.atleast_1d(np.asarray(getattr(p, k), float)) for k in ("R_a", "K_T", "K_e", "G")]
        n = _joints(p.n, max(v.size for v in vals))
        R_a, K_T, K_e, G = (np.broadcast_to(v, (n,)).copy() for v in vals)
        self._k_tau = R_a / (G * K_T)   # V per N.m of joint torque
        self._k_dq = G * K_e            # V per rad/s of joint velocity (the back-emf)
        self.inputs = (Port("tau_cmd", n, "N.m", "joint torque command"),
                       Port("dq", n, "rad/s", "joint velocity"))
        self.outputs = (Port("u", n, "V", "armature voltage"),)
        self.feedthrough = {"u": ("tau_cmd", "dq")}

    def output(self, t, x, u):
        return (self._k_tau * u[0] + self._k_dq * u[1],)
