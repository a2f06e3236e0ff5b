"""The damping term of eq. 118 for robots with elastic joints (``fmus/flexible_joint``,
``fmus/flexible_arm``; tutorial section 5.4, eqs. 116-118).

A rigid law tau_r (any controller of the rigid model, applied to the link measurements q, q')
is given the extra motor-side damping

    tau = tau_r + K_fj (q' - q_m')                                                      (118)

with q' the link and q_m' the motor velocity. The OCR of eq. 118 drops the dot on the motor
angle: it is a velocity difference. The sign follows from the energy of eqs. 116-117: with
z = q - q_m, H = 1/2 q'^T D q' + 1/2 q_m'^T J q_m' + 1/2 z^T K z has H' = q_m'^T tau -
q_m'^T B q_m', and the elastic mode obeys z'' + J^-1 K_fj z' + (D^-1 + J^-1) K z = (slow
terms), so K_fj > 0 damps it (the opposite sign pumps energy in). K_fj = 2 zeta sqrt(K J)
with zeta = 0.7 gives the rotor side a well-damped mode: K_fj = 1.4 sqrt(K J).

The block ``flexible_joint`` is the Python twin of the FMU of that name (the motor side, eq.
117): the same ports, parameters and exact step, and ``derivative`` for :mod:`cosim.linearize`.
"""

from __future__ import annotations

import math
from dataclasses import field

import numpy as np

from ..block import Port, PythonBlock, params_dataclass, state_outputs
from ..params import Vector
from ..registry import fmu_check, register


@register("fj_damping")
class FlexibleJointDamping(PythonBlock):
    """tau = tau_r + K_fj (dq - dq_m), per joint (eq. 118).

    Ports: inputs ``tau_r`` (n, N.m, the rigid law's torque), ``dq`` (n, rad/s, link velocity),
    ``dq_m`` (n, rad/s, motor velocity, link side); output ``tau`` (n, N.m, the motor torque),
    with direct feedthrough from all three. ``K_fj`` > 0 (N.m.s/rad) per joint; one entry applies
    to every joint. n is the length of ``K_fj``, or ``n``, or 2 (the two-link arm).
    """

    @params_dataclass
    class Params:
        K_fj: Vector = field(default_factory=lambda: np.array([51.25]))  # 1.4 sqrt(1e4 x 0.134)
        n: int | None = None               # number of joints (default: see the class)

        def __post_init__(self):
            k = np.atleast_1d(np.asarray(self.K_fj, float))
            n = self.n if self.n is not None else (k.size if k.size > 1 else 2)
            if n < 1:
                raise ValueError(f"n = {n}: expected the number of joints, >= 1")
            if k.size not in (1, n):
                raise ValueError(f"K_fj has {k.size} entries, expected 1 or n = {n}")
            if not (np.all(np.isfinite(k)) and np.all(k > 0.0)):
                raise ValueError(f"K_fj = {k.tolist()}: every entry must be finite and > 0 "
                                 "(a negative gain pumps energy into the spring, eq. 118)")

    def __init__(self, name, params=None, *, rate=1):
        super().__init__(name, params, rate=rate)
        p = self.params
        k = np.atleast_1d(np.asarray(p.K_fj, float))
        n = p.n if p.n is not None else (k.size if k.size > 1 else 2)
        self._K_fj = np.broadcast_to(k, (n,)).copy()
        self.inputs = (Port("tau_r", n, "N.m", "rigid law's torque"),
                       Port("dq", n, "rad/s", "link velocity"),
                       Port("dq_m", n, "rad/s", "motor velocity (link side)"))
        self.outputs = (Port("tau", n, "N.m", "motor torque tau_r + K_fj (dq - dq_m)"),)
        self.feedthrough = {"tau": ("tau_r", "dq", "dq_m")}

    def output(self, t, x, u):
        return (u[0] + self._K_fj * (u[1] - u[2]),)

    def c_step(self):
        """For the compiled loop: eq. 118 in C (cosim/cblocks), the operations of ``output``."""
        from ..cblocks import simple
        return simple(self, "cb_fj_damping", (self._K_fj,))

    def start(self, t0):
        super().start(t0)
        # set either way, not popped from __dict__ (which in CPython 3.11+ turns the instance's
        # attributes into a plain dict: every attribute access of the block slower)
        two = self.comm_step is not None and self._K_fj.size == 2   # run by a master
        self.io = self._io_two_joints() if two else super().io

    def _io_two_joints(self):
        """io() of two joints in Python floats: eq. 118 runs at the plant rate (10 kHz in
        scenarios/slotine_li_2link_flexible.toml), where the three numpy operations of ``output``
        on arrays of two cost about 14,000 instructions a step (callgrind) and this about 8,000.
        The same IEEE operations in the same order as ``output``, so the same bits."""
        vals, get_u, out = self._vals, self._get_u, self._out_slots[0]
        k0, k1 = self._K_fj.tolist()
        array = np.array
        me = self

        def io(t):
            me.u = u = get_u(vals)
            r0, r1 = u[0].tolist()
            v0, v1 = u[1].tolist()
            m0, m1 = u[2].tolist()
            vals[out] = array([r0 + k0 * (v0 - m0), r1 + k1 * (v1 - m1)])
        return io


def _expm2(w2: float, a: float, h: float) -> np.ndarray:
    """exp(A h) for A = [[0, 1], [-w2, -2 a]], as fmus/flexible_joint/model.c (expm2): with the
    eigenvalues -a +- s, s^2 = a^2 - w2, exp(A h) = exp(-a h) [c I + S (A + a I)]."""
    s2 = a * a - w2
    if s2 > 0.0:
        s = math.sqrt(s2)
        e1, e2 = math.exp((-a + s) * h), math.exp((-a - s) * h)
        c = 0.5 * (e1 + e2)
        S = -e1 * math.expm1(-2.0 * s * h) / (2.0 * s) if s * h > 1e-8 else e1 * h
    else:
        s, ea = math.sqrt(-s2), math.exp(-a * h)
        c = ea * math.cos(s * h)
        S = ea * math.sin(s * h) / s if s * h > 1e-8 else ea * h
    return np.array([[c + a * S, S], [-w2 * S, c - a * S]])


@register("flexible_joint")
class FlexibleJoint(PythonBlock):
    """The motor side of n elastic joints (eq. 117), link-side coordinates:

        J q_m'' + B q_m' + tau_link = tau,   tau_link = K (q_m - q) + d (q_m' - q')

    The Python twin of the ``flexible_joint`` FMU (``fmus/flexible_joint``): the same ports,
    parameters and step (the exact solution for inputs held over the step, model.c), so the two
    agree to rounding; ``derivative`` is eq. 117 itself (for the linearizer). Inputs ``tau``,
    ``q``, ``dq`` (n each: motor torque, link angle and velocity); outputs ``tau_link`` (direct
    feedthrough from q and dq), ``q_m`` and ``dq_m`` (the state x = (q_m, dq_m)).
    """

    state_ports = ("q_m", "dq_m")   # x = (q_m, dq_m), read off the FMU's outputs by cosim.linearize

    @params_dataclass
    class Params:
        K: Vector = field(default_factory=lambda: np.array([1.0e4]))   # N.m/rad (> 0)
        J: Vector = field(default_factory=lambda: np.array([0.134]))   # kg.m2, reflected rotor (> 0)
        B: Vector = field(default_factory=lambda: np.array([1.0]))     # N.m.s/rad, motor viscous (>= 0)
        d: Vector = field(default_factory=lambda: np.array([0.0]))     # N.m.s/rad, spring damping (>= 0)
        q_m0: Vector = field(default_factory=lambda: np.array([0.0]))  # rad, initial motor angle
        dq_m0: Vector = field(default_factory=lambda: np.array([0.0]))  # rad/s, initial motor velocity
        n: int | None = None               # number of joints (default: the longest parameter, or 2)

    _NAMES = ("K", "J", "B", "d", "q_m0", "dq_m0")

    def __init__(self, name, params=None, *, rate=1):
        super().__init__(name, params, rate=rate)
        p = self.params
        vals = {k: np.atleast_1d(np.asarray(getattr(p, k), float)) for k in self._NAMES}
        longest = max(v.size for v in vals.values())
        n = p.n if p.n is not None else (longest if longest > 1 else 2)
        for k, v in vals.items():
            if v.size not in (1, n):
                raise ValueError(f"{k} has {v.size} entries, expected 1 or n = {n}")
            v = np.broadcast_to(v, (n,)).copy()
            if not np.all(np.isfinite(v)):
                raise ValueError(f"{k} = {v.tolist()}: every entry must be finite")
            positive, nonnegative = _SIGNS["flexible_joint"]
            if k in positive and not np.all(v > 0) or k in nonnegative and not np.all(v >= 0):
                raise ValueError(f"{k} = {v.tolist()}: every entry must be "
                                 + ("> 0" if k in positive else ">= 0"))
            setattr(self, k, v)
        self.n = n
        self._step_matrices: dict[float, list[np.ndarray]] = {}   # h -> exp(A h) per joint
        self.inputs = (Port("tau", n, "N.m", "motor torque (link side)"),
                       Port("q", n, "rad", "link angle"), Port("dq", n, "rad/s", "link velocity"))
        self.outputs = (Port("tau_link", n, "N.m", "spring torque on the link"),
                        Port("q_m", n, "rad", "motor angle (link side)"),
                        Port("dq_m", n, "rad/s", "motor velocity (link side)"))
        self.feedthrough = {"tau_link": ("q", "dq"), **state_outputs("q_m", "dq_m")}

    def initial_state(self):
        return np.concatenate([self.q_m0, self.dq_m0])

    def derivative(self, t, x, u):
        n = self.n
        q_m, dq_m = x[:n], x[n:]
        tau_link = self.K * (q_m - u[1]) + self.d * (dq_m - u[2])
        return np.concatenate([dq_m, (u[0] - self.B * dq_m - tau_link) / self.J])

    def update(self, t, x, u, h):
        """The FMU's step: x(t + h) = x_inf + exp(A h) (x(t) - x_inf) per joint (exp(A h) kept
        per step size, as the FMU keeps it: the parameters are fixed)."""
        n = self.n
        out = np.empty(2 * n)
        Es = self._step_matrices.get(h)
        if Es is None:
            Es = self._step_matrices[h] = [
                _expm2(self.K[k] / self.J[k], 0.5 * (self.B[k] + self.d[k]) / self.J[k], h)
                for k in range(n)]
        for k in range(n):
            K, d, E = self.K[k], self.d[k], Es[k]
            z_inf = u[1][k] + (u[0][k] + d * u[2][k]) / K
            z, w = x[k] - z_inf, x[n + k]
            out[k] = z_inf + E[0, 0] * z + E[0, 1] * w
            out[n + k] = E[1, 0] * z + E[1, 1] * w
        return out

    def output(self, t, x, u):
        n = self.n
        q_m, dq_m = x[:n], x[n:]
        return (self.K * (q_m - u[1]) + self.d * (dq_m - u[2]), q_m.copy(), dq_m.copy())


def lambda_min_inertia(model, samples: int = 256, seed: int = 0) -> float:
    """The smallest eigenvalue of D(q) over the joint space, sampled: the grid of q2 for the
    two-link arm (D depends on q2 only), random q in [-pi, pi]^n otherwise."""
    n = model.n
    if n == 2 and getattr(model, "name", "").startswith("slotine_li_2link"):
        qs = [np.array([0.0, q2]) for q2 in np.linspace(-np.pi, np.pi, samples)]
    else:
        qs = np.random.default_rng(seed).uniform(-np.pi, np.pi, (samples, n))
    return min(float(np.linalg.eigvalsh(model.inertia(q))[0]) for q in qs)


def elastic_frequency(model, K, J, lambda_min: float | None = None) -> float:
    """omega_e = max_i sqrt(K_i (1/lambda_min(D) + 1/J_i)), rad/s: the fastest elastic mode of
    the arm ``model`` (a dynamics model, :mod:`cosim.robots`) with joints of stiffness K and
    reflected rotor inertia J (an upper estimate: the link side through the smallest inertia)."""
    lam = lambda_min_inertia(model) if lambda_min is None else lambda_min
    K, J = np.broadcast_arrays(np.asarray(K, float), np.asarray(J, float))
    return float(np.max(np.sqrt(K * (1.0 / lam + 1.0 / J))))


#: the elastic-joint FMUs of fmus/
ELASTIC_FMUS = ("flexible_joint", "flexible_arm")
#: FMUs of fmus/ and their parameters that must be > 0 / >= 0 (the FMUs' own checks, done before
#: the build; the DC motor's as in fmus/dc_motor/model.c, L_a = 0 being the limit without inductance)
_SIGNS = {**{m: (("K", "J"), ("B", "d")) for m in ELASTIC_FMUS},
          "dc_motor": (("R_a", "K_T", "G"), ("L_a", "K_e", "u_max", "i_max"))}


def _sign_check(positive: tuple[str, ...], nonnegative: tuple[str, ...]):
    def check_fmu_params(params: dict, robot: str | None = None) -> dict:
        """Refuse, before anything is built, a parameter of the wrong sign (a stiffness, rotor
        inertia, resistance, torque constant or gear ratio <= 0, a negative damping, inductance or
        limit; the FMU would refuse it only once running): ValueError "FIELD: problem", which the
        scenario loader turns into a ScenarioError naming the file and the field."""
        for key in (k for k in (*positive, *nonnegative) if k in params):
            value = params[key]
            x = np.atleast_1d(np.asarray(value, dtype=float)) if _numbers(value) else None
            ok = x is not None and np.all(np.isfinite(x)) and np.all(x > 0.0 if key in positive
                                                                      else x >= 0.0)
            if not ok:
                what = "> 0" if key in positive else ">= 0"
                raise ValueError(f"{key}: {key} = {value!r}: expected finite numbers {what}, one per joint")
        return params
    return check_fmu_params


for _model, (_pos, _nonneg) in _SIGNS.items():      # the FMUs' own checks, through the loader's hook
    fmu_check((_model,))(_sign_check(_pos, _nonneg))


def _numbers(value) -> bool:
    items = value if isinstance(value, list) else [value]
    return bool(items) and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                               for v in items)


# -- the limit of the split (bench/bench_flexible.py, docs/plants.md, "Flexible joints")

#: omega_e h beyond which the split (arm FMU + flexible_joint) departs from the monolithic robot,
#: with an fj_damping block damping the elastic mode (eq. 118): the split's error then grows as
#: about 0.07 deg x K h (K in N.m/rad, h in s) and is some 10-20 % of Example 9.2's tracking error
#: at omega_e h = 0.05. Without it the held coupling feeds the spring more energy per cycle than
#: the joint's own damping removes once omega_e h exceeds about the damping ratio
#: zeta = (B + d) / (2 sqrt(K J)) of the joint (0.014 for K = 1e4, J = 0.134, B = 1): the split
#: drifts off, then diverges (bench/bench_flexible.py, open loop).
SPLIT_LIMIT_DAMPED = 0.05


def split_limit(K, J, B, d, damped: bool) -> float:
    """The largest omega_e h at which the split is trusted (see SPLIT_LIMIT_DAMPED)."""
    if damped:
        return SPLIT_LIMIT_DAMPED
    K, J, B, d = np.broadcast_arrays(*(np.asarray(x, float) for x in (K, J, B, d)))
    return float(min(SPLIT_LIMIT_DAMPED, np.min((B + d) / (2.0 * np.sqrt(K * J)))))


def _arm_model(spec):
    """The dynamics model of an arm component, or None when it is not one the project knows."""
    from ..robots.catalog import dynamics_model
    robot = spec.robot if spec.kind == "fmu" else spec.params.get("robot")
    if spec.ref == "slotine_li_2link":
        return dynamics_model("slotine_li_2link")
    if spec.ref == "serial_arm" and robot is not None:
        from ..errors import UserError
        from ..robots import load
        try:
            return load(robot)
        except UserError:      # the run reports a bad description; a warning needs none
            return None
    return None


def _default(name: str, key: str) -> np.ndarray:
    from ..fmu_build import FMUS_DIR, load_model
    return np.asarray(load_model(FMUS_DIR / name).variable(key).start, dtype=float)


def split_warnings(scn) -> list[str]:
    """One line per ``flexible_joint`` component coupled to an arm at a communication step
    beyond the split's limit (``cosim check`` prints them as warnings): the components, omega_e h
    and the step that would be needed."""
    comps = {c.name: c for c in scn.components}
    out: list[str] = []
    for joint in comps.values():
        if joint.kind != "fmu" or joint.ref != "flexible_joint":
            continue
        arms = [c.dst for c in scn.connections if c.src == joint.name and c.src_port == "tau_link"]
        drivers = [c.src for c in scn.connections if c.dst == joint.name and c.dst_port == "tau"]
        damped = any(comps[d].kind == "block" and comps[d].ref == "fj_damping" for d in drivers
                     if d in comps)
        K, J, B, d = (np.asarray(joint.params.get(k, _default("flexible_joint", k)), dtype=float)
                      for k in ("K", "J", "B", "d"))
        limit = split_limit(K, J, B, d, damped)
        for name in arms:
            arm = comps.get(name)
            if arm is None:
                continue
            model = _arm_model(arm)
            # an arm the project does not know: the rotor side alone, a lower bound of omega_e
            w = (elastic_frequency(model, K, J) if model is not None
                 else float(np.max(np.sqrt(K / J))))
            h = scn.step * max(joint.rate, arm.rate)
            why = ("with an fj_damping block" if damped
                   else "no fj_damping block: the joint damping ratio")
            if w * h > limit:
                out.append(
                    f"{joint.name} and {name}: the elastic joints are split at omega_e h = "
                    f"{w * h:.2g} (omega_e = {w:.0f} rad/s, h = {h:g} s), beyond the split's "
                    f"limit of {limit:.2g} ({why}): "
                    f"a step <= {limit / w:.2g} s is needed, or the monolithic fmu = "
                    f"\"flexible_arm\" (docs/plants.md, \"Flexible joints\")")
    return out
