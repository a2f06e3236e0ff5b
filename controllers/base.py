"""What every control law shares, so that a law's file holds only the law.

A law is a :class:`TrackingController` (known parameters) or an :class:`AdaptiveController`
(estimates theta_hat) with one method. The base owns the rest:

- **Named inputs** ``q``, ``dq``, ``q_d``, ``dq_d``, ``ddq_d`` (and ``ddq``, the measured joint
  acceleration, only for a law whose ``measures`` names it). The law sees them as the fields of
  ``s`` (:class:`Signals`), with ``s.e = q - q_d`` and ``s.de = q' - q_d'`` (tutorial eq. 38).
- **The robot model** ``model = "..."`` (:func:`cosim.robots.catalog.dynamics_model`): the
  paper's a1..a4 for ``slotine_li_2link``, base parameters for any other arm. ``self.model``
  gives D, C, g and the regressor Y(q, q', v, a) theta = D a + C v + g (eq. 96) at any theta.
- **Gains**: every ``Params`` field annotated :data:`Gain` (joint-sized) or :data:`ParamGain`
  (one row per model parameter) may be a scalar (broadcast), a list (the diagonal) or a matrix;
  it is checked against the model's size and for positive definiteness (``PSD`` fields: semi-)
  and set on the block as an n x n array of the same name (``self.K_p``). With
  ``gains = "inertia"`` they are given in the model's own scale (:func:`scale_gains`).
- **Adaptation** (:class:`AdaptiveController`): theta_hat is state, together with any extra
  states the law declares (filters, integrators, a least-squares gain), each by name. The law
  returns its *driving term* rho, and the base integrates theta_hat' = Gamma^-1 rho with the robust
  modifications of section 5.3 (sigma, switching sigma, dead zone, box projection; off by default)
  and the update variants of section 5.2 (proportional + integral, a discrete update every m
  steps).
- **Outputs** ``tau``, and for adaptive laws ``theta_hat`` and ``V`` (the law's Lyapunov
  function evaluated with the model's true parameters, so that a run shows whether it decreases).

Sampling. The controller is a sampled one, as on a real robot: it reads its inputs at t_k, its
outputs are held over [t_k, t_k+1) by the master, and its states advance by one forward-Euler step
with the rates of t_k (the discrete-time update of Hsu et al. 1987 that section 5.2 names; for
eq. 97 with held inputs it is exact). The continuous-time theorems hold up to O(h): V may rise by
O(h^2) per step.
"""

from __future__ import annotations

import math
from dataclasses import fields as dc_fields
from typing import Any, ClassVar, Literal, NamedTuple, get_type_hints

import numpy as np

from cosim.block import Port, PythonBlock, params_dataclass
from cosim.params import Gain, ParamGain, Vector
from cosim.robots.catalog import dynamics_model

from . import _kernel
from ._kernel import Kernel


class Signals:
    """The measurements and references of one instant, by their names in the tutorial."""

    __slots__ = ("t", "q", "dq", "ddq", "q_d", "dq_d", "ddq_d", "e", "de")


class LawTerms(NamedTuple):
    """What an adaptive law computes at one instant (built by :func:`Law`).

    tau : the joint torques.
    rho : the driving term of the update, theta_hat' = Gamma^-1 rho (eq. 97: rho = -Y^T r).
    err : the error signal a dead zone looks at (the law's r); default: no dead zone possible.
    V   : the error part of the law's Lyapunov function, at the true parameters (the base adds
          the parameter part V_theta).
    dx  : the derivatives of the law's extra states, by name.
    """

    tau: np.ndarray
    rho: np.ndarray
    err: np.ndarray | None = None
    V: float = 0.0
    dx: dict[str, np.ndarray] | None = None


_tuple_new = tuple.__new__


def Law(tau: np.ndarray, rho: np.ndarray, err: np.ndarray | None = None, V: float = 0.0,
        dx: dict[str, np.ndarray] | None = None) -> LawTerms:
    """A law's :class:`LawTerms`. A function, not the class: calling a NamedTuple class with
    keywords builds a dict for its __new__ (some 5,000 instructions, every step); this builds the
    same tuple for half of it."""
    return _tuple_new(LawTerms, (tau, rho, err, V, dx))


def resolve_gain(name: str, value: np.ndarray, n: int, what: str, *, psd: bool = False) -> np.ndarray:
    """A scalar, a diagonal or a matrix as an n x n matrix, symmetric positive (semi-)definite.

    ``what`` says where n comes from, for the message ("the model puma560 has 6 joints")."""
    v = np.asarray(value, dtype=float)
    if v.ndim == 0:
        M = float(v) * np.eye(n)
    elif v.ndim == 1:
        if v.size != n:
            raise ValueError(f"{name} has {v.size} entries but {what}")
        M = np.diag(v)
    else:
        if v.shape != (n, n):
            raise ValueError(f"{name} is {v.shape[0]} x {v.shape[1]} but {what}")
        if not np.allclose(v, v.T, rtol=1e-12, atol=1e-12):
            raise ValueError(f"{name} must be symmetric")
        M = v.copy()
    lo = np.linalg.eigvalsh(M).min()
    if lo < 0 or (lo == 0 and not psd):
        raise ValueError(f"{name} must be positive {'semi-' if psd else ''}definite "
                         f"(smallest eigenvalue {lo:g})")
    return M


def scale_gains(block: "TrackingController", only: str | None = None) -> None:
    """``gains = "inertia"``: the gains as given are in the model's own scale, so that one number
    fits every joint of any arm (the Puma's diagonal of D spans 2.6 to 4e-5 kg m^2).

    - A torque gain (its unit N.m...: K_D in N.m.s/rad) is read as a bandwidth (1/s) and becomes
      S K S with S = diag(D(q*))^(1/2), D at ``gain_pose`` q* with the model's parameters: then
      D^-1 K_D has eigenvalues near K on every joint (near, as D is not diagonal).
    - An adaptation gain (a ParamGain: Gamma_inv, Gamma_P, F0) is read relative to the model's
      parameters: T G T with T = diag(|theta|), so each estimate moves in proportion to its own
      size; a parameter that is 0 in the model (|theta_j| <= 1e-12 max |theta|: the Puma's
      products of inertia) takes the smallest nonzero |theta_i|, so that the gain stays positive
      definite (composite's least squares inverts it) and the estimate may still leave 0.
    Gains in 1/s, 1/s^2 (Lambda, K_p, K_v: already accelerations) are left as they are.
    ``only``: that gain alone (one set between steps)."""
    P, model = block.params, block.model
    q = np.zeros(block.n) if P.gain_pose is None else np.asarray(P.gain_pose, float)
    if q.shape != (block.n,):
        raise ValueError(f"gain_pose has {q.size} entries but the model {P.model} has {block.n} joints")
    S = np.sqrt(np.diag(model.inertia(q)))
    T = np.abs(np.asarray(model.theta, float))
    zero = T <= 1e-12 * T.max()
    if zero.any() and not zero.all():
        T[zero] = T[~zero].min()
    hints = get_type_hints(type(P))
    for f in dc_fields(P):
        if only is not None and f.name != only:
            continue
        M = getattr(block, f.name, None) if getattr(P, f.name) is not None else None
        if not isinstance(M, np.ndarray):
            continue
        tp = hints[f.name]
        if (tp is Gain or tp == Gain | None) and block.units.get(f.name, "").startswith("N.m"):
            setattr(block, f.name, S[:, None] * M * S[None, :])
        elif tp is ParamGain or tp == ParamGain | None:
            setattr(block, f.name, T[:, None] * M * T[None, :])


# the methods that define what a law computes: a subclass that overrides one needs its own twin
_LAW_METHODS = ("law", "torque", "output", "derivative", "update", "setup", "initial_state",
                "initial_states", "constraint", "adaptation_gain", "rate_of", "signals", "outer",
                "theta_hat_initial", "Y_D", "Y_Ddot", "filter_input")


class TrackingController(PythonBlock):
    """Base of every control law: named inputs, the robot model, checked gains; output ``tau``.

    A known-parameter law implements ``torque(self, t, s) -> tau``.
    """

    measures: ClassVar[tuple[str, ...]] = ("q", "dq")   # what the law needs from the plant
    PSD: ClassVar[tuple[str, ...]] = ()                  # gains that may be semi-definite (0)
    units: ClassVar[dict[str, str]] = {}                 # parameter units, for `cosim blocks`
    kernel: ClassVar[Kernel | None] = None               # the law's compiled twin (controllers/_kernel.py)

    @params_dataclass
    class Params:
        model: str = "slotine_li_2link"
        compiled: bool = True    # run the law's compiled twin per step when it has one (same numbers)
        gains: Literal["absolute", "inertia"] = "absolute"   # "inertia": see scale_gains
        gain_pose: Vector | None = None   # the q of D(q) for gains = "inertia" (default: zeros)

    def __init_subclass__(cls, **kw: Any) -> None:
        # A law writes `class Params(Base.Params): K_p: Gain = 100.0`; make it the frozen dataclass.
        super().__init_subclass__(**kw)
        if "kernel" not in cls.__dict__ and any(k in cls.__dict__ for k in _LAW_METHODS):
            cls.kernel = None   # a subclass that changes the law does not inherit the twin of its base
        P = cls.__dict__.get("Params")
        if P is not None and "__dataclass_fields__" not in P.__dict__:
            cls.Params = params_dataclass(P)

    def __init__(self, name: str, params: Any = None, *, rate: int = 1) -> None:
        super().__init__(name, params, rate=rate)
        self.model = dynamics_model(self.params.model)
        self.n = n = self.model.n
        self.p = p = len(self.model.theta)
        hints = get_type_hints(type(self.params))
        joints = f"the model {self.params.model} has {n} joints"
        params_ = f"the model {self.params.model} has {p} parameters ({', '.join(self.model.param_names)})"
        for f in dc_fields(self.params):
            value = getattr(self.params, f.name)
            if value is None:
                continue
            tp = hints[f.name]
            if tp is Gain or tp == Gain | None:
                setattr(self, f.name, resolve_gain(f.name, value, n, joints, psd=f.name in self.PSD))
            elif tp is ParamGain or tp == ParamGain | None:
                setattr(self, f.name, resolve_gain(f.name, value, p, params_, psd=f.name in self.PSD))
        if self.params.gains == "inertia":
            scale_gains(self)
        self._ddq = "ddq" in self.measures
        q = (Port("q", n, "rad", "measured joint angles"), Port("dq", n, "rad/s", "measured joint velocities"))
        ddq = ((Port("ddq", n, "rad/s2", "measured joint accelerations (this law needs them)"),)
               if self._ddq else ())
        self.inputs = q + ddq + (Port("q_d", n, "rad", "desired joint angles"),
                                 Port("dq_d", n, "rad/s", "desired joint velocities"),
                                 Port("ddq_d", n, "rad/s2", "desired joint accelerations"))
        self.outputs = (Port("tau", n, "N.m", "joint torques"),)
        self.s = Signals()
        self.setup()

    # -- for laws ---------------------------------------------------------------------------------
    def setup(self) -> None:
        """Precompute what the law needs once (called at the end of __init__)."""

    def vector(self, name: str, value: np.ndarray | None, default: np.ndarray) -> np.ndarray:
        """A parameter vector of the model's size (``default`` when not given), checked."""
        if value is None:
            return np.array(default, dtype=float)
        if value.shape != (self.p,):
            raise ValueError(f"{name} has {value.size} entries but the model {self.params.model} has "
                             f"{self.p} parameters ({', '.join(self.model.param_names)})")
        return value.copy()

    def torque(self, t: float, s: Signals) -> np.ndarray:
        raise NotImplementedError(f"{type(self).__name__}.torque")

    def kernel_refusal(self) -> str | None:
        """Why this block runs its Python law per step rather than its compiled twin (None: the
        twin runs). A law whose twin lacks a feature of its Python form says so here."""
        if self.kernel is None:
            return "the law has no compiled twin"
        if not self.params.compiled:
            return "compiled = false"
        return None

    def c_step(self):
        return _kernel.c_step(self)

    def start(self, t0: float) -> None:
        _kernel.unbind(self)
        super().start(t0)
        if self.kernel_refusal() is None and self.comm_step and hasattr(self, "_get_u"):   # run by a master
            _kernel.bind(self, self.kernel)

    # -- the block --------------------------------------------------------------------------------
    def signals(self, t: float, u: tuple) -> Signals:
        s = self.s
        if self._ddq:
            q, dq, s.ddq, q_d, dq_d, ddq_d = u
        else:
            q, dq, q_d, dq_d, ddq_d = u
        s.q, s.dq, s.q_d, s.dq_d, s.ddq_d = q, dq, q_d, dq_d, ddq_d
        s.t = t
        s.e = q - q_d
        s.de = dq - dq_d
        return s

    def output(self, t, x, u):
        return (self.torque(t, self.signals(t, u)),)

    def parameter_names(self, port: str):
        """The model's parameter names for the estimates ``theta_hat`` (a1, ... or the base
        parameters' names), which the viewer shows beside them."""
        return tuple(self.model.param_names) if port == "theta_hat" else None

    def set_param(self, name: str, value: Any) -> None:
        """Change a joint gain (a ``Params`` field annotated :data:`Gain`: ``K_p``, ``K_D``,
        ``Lambda``, ...) between steps (:meth:`cosim.Simulation.set`); the law's precomputations
        (:meth:`setup`) and its compiled twin follow. Other parameters fix the law's structure."""
        from dataclasses import replace

        from cosim.errors import UserError
        hints = get_type_hints(type(self.params))
        gains = [f.name for f in dc_fields(self.params) if hints[f.name] is Gain or hints[f.name] == Gain | None]
        if name not in gains:
            raise UserError(f"block '{self.name}': '{name}' cannot change between steps (its joint gains can: "
                            f"{', '.join(gains) or 'none'})")
        old = getattr(self, name, None), self.params
        try:
            v = np.asarray(value, dtype=float)
            setattr(self, name, resolve_gain(name, v, self.n, f"the model {self.params.model} has {self.n} joints",
                                             psd=name in self.PSD))
            self.params = replace(self.params, **{name: v})
            if self.params.gains == "inertia":   # in the model's scale, as at the start
                scale_gains(self, only=name)
            self.setup()
        except (TypeError, ValueError) as exc:
            setattr(self, name, old[0])
            self.params = old[1]
            self.setup()
            raise UserError(f"block '{self.name}': {name}: {exc}") from None
        _kernel.retune(self)   # a bound twin took the old gains at its start


class States:
    """The extra states of a law as named views into the block's flat state vector."""

    def __init__(self, layout: dict[str, tuple[slice, tuple[int, ...]]]) -> None:
        self._layout = layout
        # a vector state is its slice as it is (no reshape call a step); others take their shape
        self._views = [(k, sl, None if shape == (sl.stop - sl.start,) else shape)
                       for k, (sl, shape) in layout.items()]

    def bind(self, x: np.ndarray) -> "States":
        for k, sl, shape in self._views:
            setattr(self, k, x[sl] if shape is None else x[sl].reshape(shape))
        return self


class AdaptiveController(TrackingController):
    """Base of the adaptive laws: theta_hat (and extra states) as state; outputs tau, theta_hat, V.

    A law implements ``law(self, t, s, theta_hat) -> Law`` and, when it has extra states,
    ``initial_states(self, s) -> {name: array}`` (from the first measurements); they are read in
    the law as ``self.state.<name>`` and their derivatives returned in ``Law.dx``.

    The update, with rho from the law (item numbers of tutorial section 5.3 / 5.2):

        rho_m  = max(0, 1 - dead_zone / |err|) rho                       dead zone
                 - sigma (theta_hat - theta_c)                           fixed sigma
                 - sigma_s(|theta_hat|) theta_hat                        switching sigma (M0, sigma0)
        theta_hat' = Proj(Gamma^-1 rho_m)                                box [theta_min, theta_max]

    ``update = "proportional_integral"``: theta_hat = theta_I + Gamma_P rho with theta_I' as above
    (Landau & Horowitz). ``update_period = m``: theta_hat changes every m-th step only, by
    m h Gamma^-1 rho (the discrete-time update of Hsu et al.).
    """

    PSD: ClassVar[tuple[str, ...]] = ("Gamma_inv", "Gamma_P")
    V_theta_scale: float = 0.5     # V = V_err + V_theta_scale theta_tilde^T Gamma theta_tilde

    class Params(TrackingController.Params):
        Gamma_inv: ParamGain = 0.1
        theta_hat0: Vector | None = None
        update: Literal["integral", "proportional_integral"] = "integral"
        Gamma_P: ParamGain = 0.0
        update_period: int = 1
        sigma: float = 0.0
        theta_c: Vector | None = None
        sigma0: float = 0.0
        M0: float | None = None
        dead_zone: float = 0.0
        theta_min: Vector | None = None
        theta_max: Vector | None = None

    def theta_hat_initial(self) -> np.ndarray:
        """theta_hat(0): ``theta_hat0``, or zeros (a law may override, e.g. with its prior theta0)."""
        return self.vector("theta_hat0", getattr(self.params, "theta_hat0", None), np.zeros(self.p))

    def __init__(self, name: str, params: Any = None, *, rate: int = 1) -> None:
        super().__init__(name, params, rate=rate)
        P, n, p = self.params, self.n, self.p
        self.outputs = (Port("tau", n, "N.m", "joint torques"),
                        Port("theta_hat", p, "", "parameter estimates " + ", ".join(self.model.param_names)),
                        Port("V", 1, "", "Lyapunov function at the true parameters", bounded=False))
        self.theta = np.asarray(self.model.theta, dtype=float)
        # Gamma_inv = 0 switches adaptation off; V then weighs only the adapted directions (the
        # others are constant), so that its decrease still shows.
        self.Gamma = np.linalg.pinv(self.Gamma_inv)
        self._diag_G = np.array_equal(self.Gamma_inv, np.diag(np.diag(self.Gamma_inv)))
        # Per-step shortcuts, decided once (numpy costs about 1 us a call on these small vectors):
        # V_theta on Python floats for a diagonal Gamma, and the plain update theta_hat' = Gamma^-1 rho.
        # (Gamma = pinv(Gamma_inv) is diagonal exactly when Gamma_inv is)
        self._Gamma_diag = np.diag(self.Gamma).tolist() if self._diag_G else None
        self._theta_list = self.theta.tolist()
        self._Gi_diag = np.diag(self.Gamma_inv).copy() if self._diag_G else None
        self._hG: tuple[float, np.ndarray] | None = None   # (h, h Gamma^-1), for the plain update
        if P.update_period < 1:
            raise ValueError(f"update_period must be a positive integer (steps), got {P.update_period}")
        for k in ("sigma", "sigma0", "dead_zone"):
            if getattr(P, k) < 0:
                raise ValueError(f"{k} must be >= 0, got {getattr(P, k)}")
        if P.sigma0 > 0 and (P.M0 is None or P.M0 <= 0):
            raise ValueError("M0 must be given (> 0, at least |theta|) with sigma0 > 0")
        self.theta_c = self.vector("theta_c", P.theta_c, np.zeros(p))
        self.theta_min = self.vector("theta_min", P.theta_min, np.full(p, -np.inf))
        self.theta_max = self.vector("theta_max", P.theta_max, np.full(p, np.inf))
        self._box = P.theta_min is not None or P.theta_max is not None
        if np.any(self.theta_min > self.theta_max):
            i = int(np.flatnonzero(self.theta_min > self.theta_max)[0])
            raise ValueError(f"theta_min must not exceed theta_max: {self.model.param_names[i]} has "
                             f"[{self.theta_min[i]:g}, {self.theta_max[i]:g}]")
        if self._box and not self._diag_G:
            raise ValueError("theta_min/theta_max (box projection) need a diagonal Gamma_inv")
        th0 = self.theta_hat_initial()
        if self._box and (np.any(th0 < self.theta_min) or np.any(th0 > self.theta_max)):
            raise ValueError("theta_hat0 lies outside [theta_min, theta_max]")
        self._theta_hat0 = th0
        self._robust = P.sigma > 0 or P.sigma0 > 0 or P.dead_zone > 0
        self._pi = P.update == "proportional_integral"
        # Decided once, not per step: whether the law has a projection set.
        self._constrained = type(self).constraint is not AdaptiveController.constraint
        # theta_hat += h Gamma^-1 rho with nothing else to apply (the extra states are checked per step)
        self._plain = (P.update_period == 1 and not self._robust and not self._box and not self._constrained
                       and type(self).adaptation_gain is AdaptiveController.adaptation_gain
                       and type(self).rate_of is AdaptiveController.rate_of)
        self._law_cache: tuple[float, LawTerms, np.ndarray] | None = None
        self._no_dth = np.zeros(p)   # theta_hat's increment between the steps of a discrete update
        self._rate_cache: tuple | None = None
        self._k = 0
        self._layout: dict = {}
        self.state = States({})

    # -- for laws ---------------------------------------------------------------------------------
    def initial_states(self, s: Signals) -> dict[str, np.ndarray]:
        """The law's extra states at t0, from the first measurements (none by default)."""
        return {}

    def law(self, t: float, s: Signals, theta_hat: np.ndarray) -> LawTerms:
        raise NotImplementedError(f"{type(self).__name__}.law")

    def constraint(self, theta: np.ndarray) -> tuple[float, np.ndarray] | None:
        """A convex set {g <= 0} the estimate must stay in, as (g(theta), grad g), for the
        projection of Krstic, Kanellakopoulos & Kokotovic (1995, App. E); None: no such set."""
        return None

    projection_delta: float = 0.01  # the boundary layer of that projection

    def adaptation_gain(self) -> np.ndarray:
        """The matrix that multiplies the update, theta_hat' = G rho (and the metric of the
        projection): Gamma^-1; a law with a time-varying gain (least squares) returns it here."""
        return self.Gamma_inv

    def V_theta(self, theta_hat: np.ndarray) -> float:
        g = self._Gamma_diag
        if g is not None:   # sum_i Gamma_ii tt_i^2 on floats (a plain loop: cheaper than map or numpy)
            v = 0.0
            for x, th, gi in zip(theta_hat.tolist(), self._theta_list, g):
                d = x - th
                v += d * (gi * d)
            return self.V_theta_scale * v
        tt = theta_hat - self.theta
        return self.V_theta_scale * float(tt.dot(self.Gamma.dot(tt)))

    # -- state ------------------------------------------------------------------------------------
    def initial_state(self):
        # Sized from zero measurements here; refilled from the first real ones at the first io.
        zero = tuple(np.zeros(p.size) for p in self.inputs)
        return self._initial_x(self.signals(0.0, zero))

    def _initial_x(self, s: Signals) -> np.ndarray:
        extra = {k: np.asarray(v, dtype=float) for k, v in self.initial_states(s).items()}
        layout, off = {}, self.p
        for k, v in extra.items():
            layout[k] = (slice(off, off + v.size), v.shape)
            off += v.size
        self._layout = layout
        self.state = States(layout)
        return np.concatenate([self._theta_hat0] + [v.ravel() for v in extra.values()])

    def start(self, t0: float) -> None:
        self._k = 0
        self._law_cache = self._rate_cache = None
        self._fresh = True
        super().start(t0)

    def get_state(self):   # for the master's rollback: the update counter is state too
        return super().get_state(), self._k, self._fresh

    def set_state(self, state) -> None:
        base, self._k, self._fresh = state
        super().set_state(base)
        self._law_cache = self._rate_cache = None

    def io(self, t: float) -> None:   # PythonBlock.io inlined (every output is feedthrough)
        self.u = u = self._get_u(self._vals)
        if self._fresh:
            self._fresh = False
            self.x = self._initial_x(self.signals(t, u))
        self._vals[self._out_slice] = self.output(t, self.x, u)

    # -- the block --------------------------------------------------------------------------------
    def _evaluate(self, t: float, x: np.ndarray, u: tuple) -> tuple[LawTerms, np.ndarray]:
        s = self.signals(t, u)
        th = x[:self.p] if self._layout else x   # theta_hat is all of x without extra states
        if self._layout:
            self.state.bind(x)
        L = self.law(t, s, th)
        if self._pi:   # theta_hat = theta_I + Gamma_P rho, then the law again at that estimate
            th = th + self.Gamma_P.dot(L.rho)
            L = self.law(t, s, th)._replace(rho=L.rho)
        return L, th

    def output(self, t, x, u):
        L, th = self._evaluate(t, x, u)
        self._law_cache = (t, L, th)
        return (L.tau, th, np.array([L.V + self.V_theta(th)]))

    def derivative(self, t, x, u):
        """The continuous-time rates that ``update`` integrates by forward Euler: theta_hat' (with
        the robust modifications and projection) and each extra state's rate (for the linearizer,
        :mod:`cosim.linearize`; a discrete update every m steps has the same average rate)."""
        L, _ = self._evaluate(t, x, u)
        rate = self.rate_of(x[:self.p], L)
        if not self._layout:
            return rate
        dx = L.dx or {}
        return np.concatenate([rate] + [np.ravel(dx[k]) if k in dx else np.zeros(sl.stop - sl.start)
                                        for k, (sl, _) in self._layout.items()])

    def state_names(self) -> list[str]:
        """theta_hat[i] (theta_I[i] for the proportional-integral update), then the extra states."""
        th = "theta_I" if self._pi else "theta_hat"
        names = [f"{th}[{i + 1}]" for i in range(self.p)]
        for k, (sl, _) in self._layout.items():
            names += [f"{k}[{i + 1}]" for i in range(sl.stop - sl.start)]
        return names

    def update(self, t, x, u, h):
        c = self._law_cache
        L = c[1] if c is not None and c[0] == t else self._evaluate(t, x, u)[0]
        if self._plain and not self._layout and not L.dx:
            self._k += 1
            return x + self._h_gain_times(h, L.rho)
        if self._plain:   # with extra states: h Gamma^-1 rho, without rate_of and its cache
            dth = self._h_gain_times(h, L.rho)
            k, self._k = self._k, self._k + 1
        else:
            m = self.params.update_period
            k, self._k = self._k, self._k + 1
            if m == 1 or k % m == 0:
                dth = (h * m) * self.rate_of(x[:self.p], L)
            elif not self._layout and not L.dx:
                return x
            else:
                dth = self._no_dth
        if self._layout or L.dx:   # one increment for the whole state: theta_hat, then each extra state
            dx = L.dx or {}
            unknown = dx.keys() - self._layout.keys() if k == 0 else ()   # a law's bug: checked once
            if unknown:
                raise KeyError(f"{type(self).__name__}.law returned dx for {sorted(unknown)}, which "
                               f"initial_states does not declare ({', '.join(self._layout)})")
            dth = np.concatenate([dth] + [h * np.ravel(dx[k]) if k in dx else np.zeros(sl.stop - sl.start)
                                          for k, (sl, _) in self._layout.items()])
        x = x + dth
        if self._box:
            np.clip(x[:self.p], self.theta_min, self.theta_max, out=x[:self.p])
        return x

    def _h_gain_times(self, h: float, rho: np.ndarray) -> np.ndarray:
        """h Gamma^-1 rho for the plain update, with h Gamma^-1 (its diagonal when Gamma^-1 is
        diagonal) computed once per step size."""
        hG = self._hG
        if hG is None or hG[0] != h:
            self._hG = hG = (h, h * (self._Gi_diag if self._diag_G else self.Gamma_inv))
        return hG[1] * rho if self._diag_G else hG[1].dot(rho)

    def rate_of(self, theta_hat: np.ndarray, L: LawTerms) -> np.ndarray:
        """theta_hat' from the law's driving term, with the robust modifications and projection.

        Kept for the step: a law that needs theta_hat' itself (middleton_goodwin) calls this in
        ``law`` and the update would compute it again from the same rho, estimate and gain."""
        G = self.adaptation_gain()
        key = theta_hat.tobytes()
        c = self._rate_cache
        if c is not None and c[0] is L.rho and c[1] is L.err and c[2] is G and c[3] == key:
            return c[4]
        rate = self._rate(theta_hat, L, G)
        self._rate_cache = (L.rho, L.err, G, key, rate)   # holding rho keeps its id unique
        return rate

    def _rate(self, theta_hat: np.ndarray, L: LawTerms, G: np.ndarray) -> np.ndarray:
        P = self.params
        rho = L.rho
        if self._robust:
            if P.dead_zone > 0 and L.err is not None:
                ne = math.sqrt(float(L.err.dot(L.err)))
                rho = rho * max(0.0, 1.0 - P.dead_zone / ne) if ne > 0 else 0.0 * rho
            if P.sigma > 0:
                rho = rho - P.sigma * (theta_hat - self.theta_c)
            if P.sigma0 > 0:
                nth = math.sqrt(float(theta_hat.dot(theta_hat)))
                s_ = P.sigma0 * min(1.0, max(0.0, nth / P.M0 - 1.0))
                if s_ > 0:
                    rho = rho - s_ * theta_hat
        rate = G.dot(rho)
        if self._box:   # diagonal Gamma: stop a component at its bound when it points outwards
            out = ((theta_hat >= self.theta_max) & (rate > 0)) | ((theta_hat <= self.theta_min) & (rate < 0))
            if out.any():
                rate = np.where(out, 0.0, rate)
        con = self.constraint(theta_hat) if self._constrained else None
        if con is not None:
            g, dg = con
            if g > 0:
                gr = float(dg.dot(rate))
                if gr > 0:
                    Gdg = G.dot(dg)
                    c = min(1.0, g / self.projection_delta)
                    rate = rate - c * Gdg * (gr / float(dg.dot(Gdg)))
        return rate


class ErrorQuadratic:
    """x^T P x with x = (e, e'), P (2n x 2n) fixed: the outer loop's part of a Lyapunov function.

    Decided once: when the four n x n blocks of P are diagonal (eq. 50 with diagonal gains), the
    sum sum_i P11_i e_i^2 + 2 P12_i e_i e'_i + P22_i e'_i^2 on Python floats, which costs less
    than the concatenation and two products of the plain form (some 3,000 instructions a numpy
    call); otherwise that plain form."""

    def __init__(self, P: np.ndarray) -> None:
        self.P = P
        n = len(P) // 2
        blocks = (P[:n, :n], P[:n, n:], P[n:, n:])
        self._diag = (len(P) == 2 * n and np.array_equal(P[n:, :n], P[:n, n:].T)
                      and all(np.array_equal(B, np.diag(np.diag(B))) for B in blocks))
        self._rows = list(zip(*(np.diag(B).tolist() for B in blocks))) if self._diag else None

    def __call__(self, e: np.ndarray, de: np.ndarray) -> float:
        if self._rows is not None:
            v = 0.0
            for (p11, p12, p22), x, dx in zip(self._rows, e.tolist(), de.tolist()):
                v += x * (p11 * x + p12 * dx) + dx * (p12 * x + p22 * dx)
            return v
        x = np.concatenate((e, de))
        return float(x.dot(self.P.dot(x)))


def lyapunov_P(K_p: np.ndarray, K_v: np.ndarray, lambda_P: np.ndarray) -> np.ndarray:
    """P of eq. 50 for the outer loop x = (e, e'), A = [[0, I], [-K_p, -K_v]], with the Q that
    makes B^T P x = e' + lambda_P e (0 < lambda_P < K_v, gains diagonal):
    P = [[K_v lambda_P + K_p, lambda_P], [lambda_P, I]], Q = diag(2 K_p lambda_P, 2 (K_v - lambda_P))."""
    return np.block([[K_v.dot(lambda_P) + K_p, lambda_P], [lambda_P, np.eye(len(K_p))]])
