"""Any serial revolute arm as a Python block: the same plant as the ``serial_arm`` FMU.

    D(q) q'' + C(q, q') q' + g(q) = tau + tau_ext - tau_f,   tau_f = friction(q' [, z])   (eq. 17)

(D(q) with the motors' reflected rotor inertias G^2 Jm on its diagonal when the robot has motors.)

The robot is a shipped description (``cosim.robots.shipped()``: ``slotine_li_2link``,
``puma560``, ``planar3``) or a description file (DH ``.toml`` or ``.urdf``). The dynamics are the
C kernels of ``fmus/serial_arm/arm_dynamics.c`` through :class:`cosim.robots.SerialArm`, i.e. the
same code the FMU runs; both integrate with RK4, ``n_substeps`` substeps per step with the inputs
held, so the block and the FMU agree to rounding. The friction is the C code of
``fmus/common/friction.h`` too (:mod:`cosim.plants.friction`: viscous, smoothed Coulomb, Stribeck
or LuGre). A scenario swaps one for the other::

    [components.robot]
    fmu = "serial_arm"                 # the FMU, generated for the robot and cached
    robot = "puma560"
    # block = "serial_arm"             # ... or this block, with params.robot = "puma560"
"""

from __future__ import annotations

import ctypes
import dataclasses

import numpy as np

from ..block import Port, PythonBlock, params_dataclass, state_outputs
from ..errors import UserError
from ..params import Vector
from ..registry import register
from .friction import FrictionParams, JointFriction


def _vector(name: str, value, n: int, default: float = 0.0) -> np.ndarray:
    """``value`` as n numbers (None: ``default``; one number is broadcast)."""
    if value is None:
        return np.full(n, default)
    arr = np.asarray(value, float).reshape(-1)
    if arr.size == 1:
        return np.full(n, arr[0])
    if arr.size != n:
        raise ValueError(f"{name} must have {n} entries (one per joint), got {arr.size}")
    return arr


@register("serial_arm")
class SerialArmPlant(PythonBlock):
    """A serial revolute arm of n joints, integrated with RK4 (module docstring).

    Ports, as the FMU: inputs ``tau`` and ``tau_ext`` (n, N.m; ``tau_ext`` is an external joint
    disturbance torque, acting exactly like ``tau``); outputs ``q`` (rad), ``dq`` (rad/s),
    ``ddq`` (rad/s2) and ``tau_f`` (N.m), ``ddq`` being the acceleration at the current time with
    the inputs held over the last step (a one-step-old measurement) and ``tau_f`` the friction
    torque in that ``ddq``, at the state alone (0 without friction), so that no output depends on
    an input at the same instant: no direct feedthrough.

    Parameters (``None``: from the description): ``gravity`` (3, m/s^2, base frame; zeros switch
    gravity off) and the friction of :class:`~cosim.plants.friction.FrictionParams`: ``F_v`` and
    ``F_c`` (n each; N m s/rad, N m; default the description's), ``eps_c`` (rad/s; the Coulomb
    term is F_c tanh(dq / eps_c), exactly F_c sign(dq) with 0), ``F_s``, ``v_s`` (Stribeck), and
    ``friction = "lugre"`` with ``sigma0``, ``sigma1``, ``sigma2``. With LuGre the state carries
    the bristle deflections z after q and dq; z advances exactly over each substep and its mean
    torque is held over it, as in the FMU.
    """

    feedthrough = state_outputs("q", "dq", "ddq", "tau_f")
    state_ports = ("q", "dq")   # x = (q, dq): the state, read off the FMU's outputs by cosim.linearize

    @params_dataclass
    class Params(FrictionParams):
        robot: str
        q0: Vector | None = None
        dq0: Vector | None = None
        n_substeps: int = 10
        gravity: Vector | None = None

        def __post_init__(self):
            if self.n_substeps < 1:
                raise ValueError("n_substeps must be >= 1")
            if self.gravity is not None and self.gravity.shape != (3,):
                raise ValueError("gravity must have 3 entries (m/s^2, base frame)")

    def __init__(self, name, params=None, *, rate=1):
        if params is None:
            raise UserError(f"block '{name}': serial_arm needs params.robot (a shipped robot or a "
                            "description file)")
        super().__init__(name, params, rate=rate)
        from ..robots import SerialArm, load
        p = self.params
        desc = load(p.robot).description
        if p.gravity is not None:
            desc = dataclasses.replace(desc, gravity=np.asarray(p.gravity, float))
        self.description = desc
        # friction is added here (friction.h, as in the FMU), so the arm is the rigid body and the
        # motors' reflected rotor inertias only
        self.arm = SerialArm(desc, friction=False)
        n = self.n = desc.n
        self.q0 = _vector("q0", p.q0, n)
        self.dq0 = _vector("dq0", p.dq0, n)
        self.joint_friction = fr = JointFriction(n, p, F_v=[lk.viscous for lk in desc.links],
                                                 F_c=[lk.coulomb for lk in desc.links])
        self.fv, self.fc = fr.F_v, fr.F_c
        self._friction = fr.active
        self._held = np.zeros(n)        # the LuGre torques held over the current substep
        self.substeps = p.n_substeps
        self.inputs = (Port("tau", n, "N.m", "joint torques"),
                       Port("tau_ext", n, "N.m", "external joint disturbance torques"))
        self.outputs = (Port("q", n, "rad", "joint angles"), Port("dq", n, "rad/s", "joint velocities"),
                        Port("ddq", n, "rad/s2", "joint accelerations (one step old)"),
                        Port("tau_f", n, "N.m", "joint friction torques at the current state"))
        self._bind_kernel()

    def _bind_kernel(self) -> None:
        """Call arm_forward_dynamics straight, with preallocated buffers (the hot path)."""
        arm = self.arm
        n = self.n
        self._fd = arm._lib.arm_forward_dynamics
        self._theta = np.array(arm.theta)
        self._bq, self._bdq, self._bu, self._bddq = (np.zeros(n) for _ in range(4))
        ptr = lambda a: ctypes.c_void_p(a.ctypes.data)  # noqa: E731
        # gravity, and the reflected rotor inertias when the robot has motors (friction is added here)
        self._args = (arm._m, ptr(self._theta), ctypes.c_int(arm.flags), ptr(self._bq),
                      ptr(self._bdq), ptr(self._bu), ptr(self._bddq))

    # -- the model ------------------------------------------------------------------------------
    def friction(self, dq, z=None) -> np.ndarray:
        """The joint friction torque at dq (and the LuGre bristle state z), friction.h's."""
        return self.joint_friction.torque(dq, None if z is None else np.array(z, float))

    def acceleration(self, q, dq, tau, tau_ext, held=None, tau_f=None) -> np.ndarray:
        """ddq = D(q)^-1 (tau + tau_ext - C(q, dq) dq - g(q) - friction), the LuGre joints' torque
        ``held`` (None: no LuGre joint), or every joint's friction ``tau_f`` when given."""
        self._bq[:] = q
        self._bdq[:] = dq
        np.add(tau, tau_ext, out=self._bu)
        if tau_f is not None:
            np.subtract(self._bu, tau_f, out=self._bu)
        elif self._friction:
            self.joint_friction.net(self._bdq, self._held if held is None else held, self._bu,
                                    self._bu)
        if self._fd(*self._args) != 0:
            raise np.linalg.LinAlgError(f"block '{self.name}': D(q) is not positive definite at q = {q}")
        return self._bddq.copy()

    def initial_state(self):
        z0 = np.zeros(self.n) if self.joint_friction.lugre else np.zeros(0)
        return np.concatenate([self.q0, self.dq0, z0])

    def derivative(self, t, x, u):
        """dx/dt; with LuGre the friction at the state's z, and dz/dt (friction.h)."""
        n = self.n
        q, dq = x[:n], x[n:2 * n]
        if not self.joint_friction.lugre:
            return np.concatenate([dq, self.acceleration(q, dq, u[0], u[1])])
        z = np.array(x[2 * n:])
        held = self.joint_friction.torque(dq, z, 0.0)
        return np.concatenate([dq, self.acceleration(q, dq, u[0], u[1], held),
                               self.joint_friction.dz(dq, z)])

    def update(self, t, x, u, h):
        """RK4 of (q, dq), ``substeps`` substeps, inputs held; with LuGre, z advances exactly over
        each substep and its mean torque is held there (friction_hold of friction.h)."""
        if not self.joint_friction.lugre:
            return super().update(t, x, u, h)
        n, m = self.n, self.substeps
        dt = h / m
        y, z = np.array(x[:2 * n]), np.array(x[2 * n:])
        held = np.zeros(n)

        def f(y):
            return np.concatenate([y[n:], self.acceleration(y[:n], y[n:], u[0], u[1], held)])

        for _ in range(m):
            self.joint_friction.hold(np.ascontiguousarray(y[n:]), z, dt, held)
            k1 = f(y)
            k2 = f(y + 0.5 * dt * k1)
            k3 = f(y + 0.5 * dt * k2)
            k4 = f(y + dt * k3)
            y = y + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return np.concatenate([y, z])

    def output(self, t, x, u):
        """q, dq, ddq and tau_f, the friction torque at this instant (friction_torque at h = 0, z
        unchanged), subtracted as the FMU's model_outputs does, so that both agree to the bit."""
        n = self.n
        q, dq = x[:n], x[n:2 * n]
        if not self._friction:
            tau_f = np.zeros(n)
        else:
            z = np.array(x[2 * n:]) if self.joint_friction.lugre else None    # a copy: h = 0 keeps it
            tau_f = self.joint_friction.torque(dq, z)
        return (q, dq, self.acceleration(q, dq, u[0], u[1], tau_f=tau_f), tau_f)

    def energy(self, q, dq) -> float:
        """H = 1/2 dq^T D(q) dq + P(q) (eq. 27), with this block's gravity."""
        return self.arm.energy(q, dq)

    def kinematics(self):
        from ..declared import Kinematics
        return Kinematics(self.arm.link_points, self.arm.fkine_all)

    def true_parameters(self):
        """theta as the controller's model of this robot estimates it
        (``cosim.robots.catalog.dynamics_model(robot)``: a1..a4 for slotine_li_2link, else the
        base parameters), or nothing when that model is not available."""
        try:
            from ..robots.catalog import dynamics_model
            model = dynamics_model(self.params.robot)
        except Exception:  # a description the catalog cannot reduce: nothing to show
            return {}
        base = getattr(model, "base", None)
        inner = getattr(model, "model", None)
        if base is None or inner is None:  # closed-form model (slotine_li_2link): its own theta
            return {"theta": np.array(model.theta)}
        theta = self.description.parameters(friction=False, armature=inner.armature)
        if inner.friction:
            theta = np.concatenate([theta, np.column_stack([self.fv, self.fc]).ravel()])
        if theta.size != base.K.shape[1]:
            return {}
        return {"theta": base.K @ theta}
