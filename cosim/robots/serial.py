"""Dynamics of any serial revolute arm: :class:`SerialArm` (C kernels) and its base parameters.

:class:`SerialArm` implements :class:`~cosim.robots.DynamicsModel` for a
:class:`~cosim.robots.RobotDescription`:

    D(q) q'' + C(q, q') q' + g(q) [+ F_v q' + F_c s(q')] = tau           (eq. 17)
    Y(q, q', v, a) theta = D(q) a + C(q, q') v + g(q) [+ F_v v + F_c s(v)]   (eq. 96)

with C the Christoffel matrix of eq. 18 (dD/dt - 2C skew, Property 4). theta has 10 inertial
parameters per link about the link frame origin (m, m c, I_O; :mod:`.description`), then with
motors the reflected rotor inertia J_r,i = G_i^2 Jm_i per joint (D(q) includes diag(J_r); its
regressor column is a_i), then with friction (F_v,i, F_c,i) per joint, with s(v) = tanh(v / eps_c) (sign(v) for the
description's ``eps_c`` = 0, the default): ``friction_coulomb`` of ``fmus/common/friction.h``. Every method takes ``theta=None`` (the true values) or an
estimate, so that a controller can evaluate D-hat, C-hat, g-hat: ``Y @ theta_hat`` equals
``inertia(q, theta_hat) @ a + coriolis(q, dq, theta_hat) @ v + gravity(q, theta_hat)``.

The friction terms of the regressor use the reference velocity v: with v = q' they are the
physical friction; in the Slotine-Li loop the rest, F_v r and F_c (sign q' - sign v), is
dissipative.

The numbers come from the C kernels of ``fmus/serial_arm/arm_dynamics.c`` (the same code the arm
FMU runs); :class:`~cosim.robots.LagrangeReference` is the independent numpy yardstick.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import RobotModelError
from . import native
from .description import RobotDescription, load_description
from .urdf import load_urdf

DATA_DIR = Path(__file__).resolve().parent / "data"


def _ptr(arr: np.ndarray) -> ctypes.c_void_p:
    return ctypes.c_void_p(arr.ctypes.data)


class SerialArm:
    """A serial revolute arm with dynamics from the C kernels (module docstring).

    Parameters
    ----------
    description : RobotDescription
    friction : bool, optional
        Append viscous and Coulomb friction (2 per joint) to theta. Default: when the description
        has any non-zero friction. ``False`` gives the rigid-body model only.
    armature : bool, optional
        Append the reflected rotor inertias G^2 Jm (1 per joint) to theta, and add them to D(q).
        Default: when the description has any motor with rotor inertia.

    The methods share preallocated buffers (that is what keeps a call at a few microseconds):
    one instance is not to be used from several threads at once. Results are fresh arrays.

    Examples
    --------
    >>> from cosim.robots import load
    >>> arm = load("planar3")
    >>> q = [0.1, 0.2, 0.3]; dq = [0.0, 0.5, -0.2]; a = [1.0, 0.0, 0.0]
    >>> bool(np.allclose(arm.regressor(q, dq, dq, a) @ arm.theta, arm.inverse_dynamics(q, dq, a)))
    True
    """

    def __init__(self, description: RobotDescription, *, friction: bool | None = None,
                 armature: bool | None = None):
        self.description = description
        self.friction = description.has_friction if friction is None else bool(friction)
        self.armature = description.has_armature if armature is None else bool(armature)
        self.name = description.name
        self.n = n = description.n
        self.param_names = description.param_names(self.friction, self.armature)
        self._lib = lib = native.library()
        model = native.ArmModel()
        model.n = n
        model.gravity[:] = description.gravity.tolist()
        model.eps_c = float(description.eps_c)
        for i, (A, B) in enumerate(description.joint_transforms()):
            model.Ra[i][:] = A[:3, :3].ravel().tolist()
            model.pa[i][:] = A[:3, 3].tolist()
            model.Rb[i][:] = B[:3, :3].ravel().tolist()
            model.pb[i][:] = B[:3, 3].tolist()
        if lib.arm_model_init(ctypes.byref(model)) != 0:
            raise RobotModelError(f"{n} joints is outside 1..{native.MAX_DOF}",
                                  file=description.source, field="links")
        self._model = model
        self._m = ctypes.c_void_p(ctypes.addressof(model))
        p = len(self.param_names)
        # ctypes ints built once: gravity, armature and friction for the full model, none for C v
        self.flags = (native.GRAVITY | (native.ARMATURE if self.armature else 0)
                      | (native.FRICTION if self.friction else 0))
        self._cflags = ctypes.c_int(self.flags)
        self._rigid = ctypes.c_int(0)
        # preallocated buffers and their addresses: the per-call cost is copying in and out
        self._theta = description.parameters(self.friction, self.armature)
        self._th_user = np.zeros(p)
        self._q, self._dq, self._v, self._a = (np.zeros(n) for _ in range(4))
        self._out_n = np.zeros(n)
        self._out_nn = np.zeros((n, n))
        self._Y = np.zeros((n, p))
        self._T = np.zeros((n + 1, 4, 4))
        (self._pth, self._pthu, self._pq, self._pdq, self._pv, self._pa, self._pn, self._pnn,
         self._pY, self._pT) = (_ptr(x) for x in (
            self._theta, self._th_user, self._q, self._dq, self._v, self._a, self._out_n,
            self._out_nn, self._Y, self._T))
        self._tool = description.tool
        self._base = None
        self._check_inertia()

    # --- parameters ----------------------------------------------------------------------------
    @property
    def theta(self) -> np.ndarray:
        """The true parameters (read-only view; assign a new vector to change them)."""
        view = self._theta.view()
        view.flags.writeable = False
        return view

    @theta.setter
    def theta(self, value) -> None:
        value = np.asarray(value, float)
        if value.shape != self._theta.shape:
            raise ValueError(f"theta must have {self._theta.size} entries, got shape {value.shape}")
        self._theta[:] = value

    def _th(self, theta):
        if theta is None:
            return self._pth
        if len(theta) != len(self._th_user):
            raise ValueError(f"theta must have {len(self._th_user)} entries, got {len(theta)}")
        self._th_user[:] = theta
        return self._pthu

    def _check_inertia(self) -> None:
        """D(q) must be positive definite: a joint that moves no inertia is a bad description."""
        rng = np.random.default_rng(0)
        for _ in range(4):
            D = self.inertia(rng.uniform(-np.pi, np.pi, self.n))
            for k in range(1, self.n + 1):
                if np.linalg.eigvalsh(D[:k, :k])[0] <= 1e-12 * max(1.0, np.trace(D)):
                    raise RobotModelError(
                        f"D(q) is singular: turning joint {k} moves no mass or inertia (give the "
                        "link, or the links after it, mass and inertia)",
                        file=self.description.source, link=self.description.links[k - 1].name,
                        field="inertia")

    # --- the DynamicsModel protocol ------------------------------------------------------------
    def inertia(self, q, theta=None) -> np.ndarray:
        """D(q), (n, n), with the reflected rotor inertias on the diagonal."""
        self._q[:] = q
        self._lib.arm_mass_matrix(self._m, self._th(theta), self._cflags, self._pq, self._pnn)
        return self._out_nn.copy()

    def coriolis(self, q, dq, theta=None) -> np.ndarray:
        """The Christoffel C(q, dq) of eq. 18, (n, n)."""
        self._q[:] = q
        self._dq[:] = dq
        self._lib.arm_coriolis(self._m, self._th(theta), self._pq, self._pdq, self._pnn)
        return self._out_nn.copy()

    def gravity(self, q, theta=None) -> np.ndarray:
        """g(q) = dP/dq, (n,)."""
        self._q[:] = q
        self._lib.arm_gravity(self._m, self._th(theta), self._pq, self._pn)
        return self._out_n.copy()

    def torque(self, q, dq, v, a, theta=None) -> np.ndarray:
        """D(q) a + C(q, dq) v + g(q) [+ F_v v + F_c sign v] = Y(q, dq, v, a) theta (eq. 96)
        (D with J_r),
        in one Newton-Euler pass without forming Y."""
        self._q[:] = q
        self._dq[:] = dq
        self._v[:] = v
        self._a[:] = a
        self._lib.arm_rnea(self._m, self._th(theta), self._cflags, self._pq, self._pdq, self._pv,
                           self._pa, self._pn)
        return self._out_n.copy()

    def coriolis_times(self, q, dq, v, theta=None) -> np.ndarray:
        """C(q, dq) v without forming C."""
        self._q[:] = q
        self._dq[:] = dq
        self._v[:] = v
        self._lib.arm_rnea(self._m, self._th(theta), self._rigid, self._pq, self._pdq, self._pv,
                           None, self._pn)
        return self._out_n.copy()

    def inverse_dynamics(self, q, dq, ddq, theta=None) -> np.ndarray:
        """tau = D ddq + C dq + g [+ F_v dq + F_c sign dq]."""
        self._q[:] = q
        self._dq[:] = dq
        self._a[:] = ddq
        self._lib.arm_rnea(self._m, self._th(theta), self._cflags, self._pq, self._pdq, self._pdq,
                           self._pa, self._pn)
        return self._out_n.copy()

    def forward_dynamics(self, q, dq, tau, theta=None) -> np.ndarray:
        """ddq = D^-1 (tau - C dq - g [- friction]); LinAlgError if D(q; theta) is not positive
        definite (possible for an estimate theta)."""
        self._q[:] = q
        self._dq[:] = dq
        self._a[:] = tau
        rc = self._lib.arm_forward_dynamics(self._m, self._th(theta), self._cflags, self._pq,
                                            self._pdq, self._pa, self._pn)
        if rc != 0:
            raise np.linalg.LinAlgError(f"{self.name}: D(q) is not positive definite at q = {q}")
        return self._out_n.copy()

    def regressor(self, q, dq, v, a) -> np.ndarray:
        """Y(q, dq, v, a), (n, p): Y theta = D a + C(q, dq) v + g [+ F_v v + F_c sign v]."""
        self._q[:] = q
        self._dq[:] = dq
        self._v[:] = v
        self._a[:] = a
        self._lib.arm_regressor(self._m, self._cflags, self._pq, self._pdq, self._pv, self._pa,
                                self._pY)
        return self._Y.copy()

    # --- energy (eq. 27) -----------------------------------------------------------------------
    def kinetic_energy(self, q, dq, theta=None) -> float:
        dq = np.asarray(dq, float)
        return 0.5 * float(dq @ self.inertia(q, theta) @ dq)

    def potential_energy(self, q, theta=None) -> float:
        """P(q) = -gravity . sum_i (m_i p_i + R_i h_i), zero with every link frame at the base
        (the rotors' centres of mass are on their axes: no potential of their own)."""
        th = self._theta if theta is None else np.asarray(theta, float)
        T = self.fkine_all(q)[1:]
        m = th[0: 10 * self.n: 10]
        h = th[: 10 * self.n].reshape(self.n, 10)[:, 1:4]
        return -float(self.description.gravity @ (m @ T[:, :3, 3]
                                                  + np.einsum("iab,ib->a", T[:, :3, :3], h)))

    def energy(self, q, dq, theta=None) -> float:
        """H = 1/2 dq^T D dq + P (eq. 27)."""
        return self.kinetic_energy(q, dq, theta) + self.potential_energy(q, theta)

    # --- kinematics and drawing ----------------------------------------------------------------
    def fkine_all(self, q) -> np.ndarray:
        """Link frames 0 (base) .. n in the base frame, (n + 1, 4, 4)."""
        self._q[:] = q
        self._lib.arm_fkine(self._m, self._pq, self._pT)
        return self._T.copy()

    def tool_pose(self, q) -> np.ndarray:
        """The tool tip frame: link frame n times the description's tool transform."""
        return self.fkine_all(q)[-1] @ self._tool

    def link_points(self, q) -> np.ndarray:
        """Points to draw the arm for a batch q (N, n) -> (N, n + 1, 3): the origins of link frames
        0 .. n - 1 and the tool tip. (For standard DH these are the base, joints 2..n and the tip.)"""
        q = np.atleast_2d(np.asarray(q, float))
        out = np.empty((len(q), self.n + 1, 3))
        tip = self._tool[:3, 3]
        for r, qr in enumerate(q):
            self._q[:] = qr
            self._lib.arm_fkine(self._m, self._pq, self._pT)
            out[r, :-1] = self._T[:-1, :3, 3]
            out[r, -1] = self._T[-1, :3, :3] @ tip + self._T[-1, :3, 3]
        return out

    # --- base parameters -----------------------------------------------------------------------
    def base_parameters(self) -> "BaseParameters":
        """The identifiable combinations of theta (computed once, then cached)."""
        if self._base is None:
            self._base = base_parameters(self)
        return self._base

    def base(self) -> "BaseParameterModel":
        """This arm as a DynamicsModel in its base parameters."""
        return BaseParameterModel(self, self.base_parameters())

    def __repr__(self) -> str:
        return f"SerialArm({self.name!r}, n={self.n}, {self.description.convention} convention)"


# --- base (identifiable) parameters ----------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class BaseParameters:
    """theta_base = K theta and Y_base = Y[:, columns] = Y E, with Y_base theta_base = Y theta.

    ``E`` (p x r) puts base parameters back into a full theta with the same dynamics
    (zeros in the columns that were folded into others)."""

    columns: np.ndarray
    K: np.ndarray
    E: np.ndarray
    names: tuple[str, ...]


def _combination_name(names, row, tol=1e-12) -> str:
    terms = []
    for j in np.flatnonzero(np.abs(row) > tol):
        c, name = row[j], names[j]
        sign = "-" if c < 0 else "+"
        mag = abs(c)
        text = name if abs(mag - 1.0) < 1e-9 else f"{mag:.6g}*{name}"
        terms.append((sign, text))
    s = " ".join(f"{sg} {t}" for sg, t in terms)
    return s[2:] if s.startswith("+ ") else s


def base_parameters(model, *, samples: int | None = None, seed: int = 0,
                    rtol: float = 1e-9) -> BaseParameters:
    """Reduce theta to base parameters numerically.

    Stack the regressor Y(q, dq, v, a) of ``model`` over random states, scale its columns to unit
    norm, and take a QR factorization with column pivoting: the first r pivots (|R_kk| above
    ``rtol`` |R_00|) are independent; every other column is a fixed combination of them (the
    least-squares fit is exact to rounding), which folds its parameter into theirs.
    """
    n = model.n
    names = model.param_names
    p = len(names)
    samples = samples or max(40, 4 * p // n)
    rng = np.random.default_rng(seed)
    lim = getattr(getattr(model, "description", None), "q_limits", None)
    lo = np.maximum(lim[:, 0], -np.pi) if lim is not None else -np.pi * np.ones(n)
    hi = np.minimum(lim[:, 1], np.pi) if lim is not None else np.pi * np.ones(n)
    W = np.vstack([model.regressor(rng.uniform(lo, hi), *rng.normal(size=(3, n)))
                   for _ in range(samples)])
    norms = np.linalg.norm(W, axis=0)
    live = norms > 1e-12 * max(norms.max(), 1e-300)
    scale = np.where(live, norms, 1.0)
    Ws = W / scale
    import scipy.linalg  # here, not at the top: scipy.linalg costs ~0.3 s to import

    _, R, piv = scipy.linalg.qr(Ws, mode="economic", pivoting=True)
    diag = np.abs(np.diag(R))
    r = int(np.sum(diag > rtol * diag[0]))
    cols = np.sort(piv[:r])
    dep = np.setdiff1d(np.arange(p), cols)
    Kd_s = np.linalg.lstsq(Ws[:, cols], Ws[:, dep], rcond=None)[0]
    Kd = Kd_s / scale[cols][:, None] * scale[dep][None, :]
    Kd[np.abs(Kd) < 1e-10 * max(1.0, np.abs(Kd).max(initial=0.0))] = 0.0
    K = np.zeros((r, p))
    K[:, cols] = np.eye(r)
    K[:, dep] = Kd
    E = np.zeros((p, r))
    E[cols, np.arange(r)] = 1.0
    return BaseParameters(columns=cols, K=K, E=E,
                          names=tuple(_combination_name(names, row) for row in K))


class BaseParameterModel:
    """A DynamicsModel in base parameters: ``theta = K theta_full``, ``regressor = Y[:, columns]``;
    the other methods evaluate the full model at ``E theta`` (same D, C, g)."""

    def __init__(self, model, base: BaseParameters):
        self.model = model
        self.base = base
        self.name = model.name
        self.n = model.n
        self.param_names = base.names
        self.theta = base.K @ model.theta
        self._cols = base.columns
        self._full_key, self._full_theta = None, None

    def _full(self, theta):
        if theta is None:
            return None
        theta = np.asarray(theta, float)
        key = theta.tobytes()   # a law's constant theta_c or theta0: E theta once, not per step
        if key != self._full_key:
            self._full_key, self._full_theta = key, self.base.E @ theta
        return self._full_theta

    def inertia(self, q, theta=None):
        return self.model.inertia(q, self._full(theta))

    def kinetic_energy(self, q, dq, theta=None):
        return self.model.kinetic_energy(q, dq, self._full(theta))

    def torque(self, q, dq, v, a, theta=None):
        """Y_base(q, dq, v, a) theta_base, in one Newton-Euler pass of the full model."""
        return self.model.torque(q, dq, v, a, self._full(theta))

    def coriolis(self, q, dq, theta=None):
        return self.model.coriolis(q, dq, self._full(theta))

    def gravity(self, q, theta=None):
        return self.model.gravity(q, self._full(theta))

    def inverse_dynamics(self, q, dq, ddq, theta=None):
        return self.model.inverse_dynamics(q, dq, ddq, self._full(theta))

    def forward_dynamics(self, q, dq, tau, theta=None):
        return self.model.forward_dynamics(q, dq, tau, self._full(theta))

    def regressor(self, q, dq, v, a):
        return self.model.regressor(q, dq, v, a)[:, self._cols]

    def link_points(self, q):
        return self.model.link_points(q)

    def fkine_all(self, q):
        return self.model.fkine_all(q)


# --- loaders ---------------------------------------------------------------------------------------

def shipped() -> tuple[str, ...]:
    """Names of the descriptions shipped in ``cosim/robots/data``."""
    return tuple(sorted(p.stem for p in DATA_DIR.glob("*.toml")))


def load(name: str | Path, *, friction: bool | None = None) -> SerialArm:
    """A shipped arm by name (``"slotine_li_2link"``, ``"puma560"``, ``"planar3"``), or a
    description file (``.toml`` DH table, ``.urdf``)."""
    path = Path(name)
    if path.suffix.lower() == ".urdf":
        return SerialArm(load_urdf(path), friction=friction)
    if path.suffix.lower() == ".toml":
        return SerialArm(load_description(path), friction=friction)
    if str(name) not in shipped():
        raise RobotModelError(f"no shipped robot {str(name)!r}; shipped: {', '.join(shipped())} "
                              "(or give a .toml or .urdf path)", field="name")
    return SerialArm(load_description(DATA_DIR / f"{name}.toml"), friction=friction)
