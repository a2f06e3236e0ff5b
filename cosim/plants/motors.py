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

from ..block import Port, PythonBlock, params_dataclass, state_outputs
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

    def c_step(self):
        """For the compiled loop: the same products and sum in C (cosim/cblocks)."""
        from ..cblocks import simple
        return simple(self, "cb_torque_drive", (self._k_tau, self._k_dq))


@register("dc_motor")
class DCMotor(PythonBlock):
    """DC motors with armature inductance, L_a i' + R_a i = u - G K_e dq, tau = G K_T i (eq. 112).

    The Python twin of the ``dc_motor`` FMU (``fmus/dc_motor``): the same ports, parameters and
    step, the exact solution for the input held over the step (model.c), so the two agree to
    rounding; ``derivative`` is the circuit itself (for the linearizer; L_a > 0). Inputs ``u`` (n,
    V) and ``dq`` (n, rad/s, joint side); outputs ``tau`` (n, N.m), ``i`` (n, A, the state) and
    ``u_a`` (n, V, the voltage applied over the last step), none with direct feedthrough.
    """

    state_ports = ("i",)   # the state is the output i (cosim.linearize reads it off the FMU)

    @params_dataclass
    class Params:
        R_a: Vector = _scalar(RE40_R_A)    # armature resistance, Ohm (> 0)
        L_a: Vector = _scalar(0.33e-3)     # armature inductance, H (>= 0; 0: i follows u at once)
        K_T: Vector = _scalar(RE40_K_T)    # torque constant, N.m/A (> 0)
        K_e: Vector = _scalar(RE40_K_T)    # back-emf constant, V.s/rad, motor side (>= 0)
        G: Vector = _scalar(GEAR)          # gear ratio (> 0): motor angle = G x joint angle
        u_max: Vector = _scalar(0.0)       # supply limit, V; 0 = none
        i_max: Vector = _scalar(0.0)       # current limit, A; 0 = none
        i0: Vector = _scalar(0.0)          # initial current, A
        n: int | None = None               # number of motors (default: the longest parameter, or 2)

    _NAMES = ("R_a", "L_a", "K_T", "K_e", "G", "u_max", "i_max", "i0")

    def __init__(self, name, params=None, *, rate=1):
        super().__init__(name, params, rate=rate)
        p = self.params
        vals = {k: np.atleast_1d(np.asarray(getattr(p, k), float)) for k in self._NAMES}
        n = _joints(p.n, max(v.size for v in vals.values()))
        for k, v in vals.items():
            if v.size not in (1, n):
                raise ValueError(f"{k} has {v.size} entries, expected 1 or n = {n} (the longest "
                                 "motor parameter, or n)")
            setattr(self, k, np.broadcast_to(v, (n,)).copy())
        for k in ("R_a", "K_T", "G"):
            if not np.all(np.isfinite(getattr(self, k)) & (getattr(self, k) > 0)):
                raise ValueError(f"{k} = {getattr(self, k).tolist()}: every entry must be finite and > 0")
        for k in ("L_a", "K_e", "u_max", "i_max"):
            if not np.all(np.isfinite(getattr(self, k)) & (getattr(self, k) >= 0)):
                raise ValueError(f"{k} = {getattr(self, k).tolist()}: every entry must be finite and >= 0")
        if not np.all(np.isfinite(self.i0)) or np.any((self.i_max > 0) & (np.abs(self.i0) > self.i_max)):
            raise ValueError(f"i0 = {self.i0.tolist()}: expected a finite current within i_max")
        self._emf = self.G * self.K_e
        self._kt = self.G * self.K_T
        self.inputs = (Port("u", n, "V", "armature voltage command"),
                       Port("dq", n, "rad/s", "joint (link-side) velocity"))
        self.outputs = (Port("tau", n, "N.m", "joint-side torque G K_T i"),
                        Port("i", n, "A", "armature current (the state)"),
                        Port("u_a", n, "V", "voltage applied over the last step"))
        self.feedthrough = state_outputs("tau", "i", "u_a")

    def _clip(self, x, limit):
        return np.where(limit > 0, np.clip(x, -limit, limit), x)

    def initial_state(self):
        return self.i0.copy()

    def derivative(self, t, x, u):
        if np.any(self.L_a == 0):
            raise ValueError(f"block '{self.name}': L_a = 0 makes the current algebraic (mu = 0): "
                             "the circuit has no state to differentiate")
        di = (self._clip(u[0], self.u_max) - self._emf * u[1] - self.R_a * x) / self.L_a
        at_limit = (self.i_max > 0) & (np.abs(x) >= self.i_max) & (di * x > 0)
        return np.where(at_limit, 0.0, di)

    def update(self, t, x, u, h):
        """The FMU's step: i(t + h) = i_inf + (i - i_inf) exp(-h R_a / L_a), then the current limit."""
        i_inf = (self._clip(u[0], self.u_max) - self._emf * u[1]) / self.R_a
        with np.errstate(divide="ignore"):
            decay = -np.expm1(-h * self.R_a / self.L_a)   # 1 for L_a = 0: i = i_inf at once
        return self._clip(x + (i_inf - x) * decay, self.i_max)

    def output(self, t, x, u):
        return (self._kt * x, x, self._clip(u[0], self.u_max))
