"""Linear time-invariant systems: the ``lti`` block and :func:`realise` for controllers.

A continuous-time system is given either as transfer functions, one per channel,

    y_i(s) = num_i(s) / den_i(s) u_i(s),   i = 1..n     (coefficients, highest power of s first)

or as a state-space model x' = A x + B u, y = C x + D u. It is realised once (when the block is
built) and discretised exactly for the input held over each step (zero-order hold):

    x_k+1 = Ad x_k + Bd u_k,   [[Ad, Bd], [0, I]] = expm([[A, B], [0, 0]] H)

at the block's own step H (``rate`` times the communication step), so the sampled output equals
the continuous system's response to the held input at every step and a step costs one small
matrix-vector product. The output has direct feedthrough only when D != 0 (a proper but not
strictly proper transfer function); otherwise y(t_k) = C x_k, as a plant's state output.

The matrices are computed with numpy and ``scipy.linalg.expm`` rather than python-control, whose
import takes about 2 s; the tests compare both against python-control's ``tf2ss``, ``c2d``,
``step_response`` and ``frequency_response``. A transfer function is realised in controllable
canonical form (the form of ``control.tf2ss``), which is fine for the low orders of filters and
compensators; give a high-order model as a (balanced) state-space model instead.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from .block import Port, PythonBlock, params_dataclass
from .errors import ScenarioError, UserError
from .params import Vector
from .registry import register


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


class Polynomials(tuple):
    """Polynomial coefficients, highest power first: one list (the same for every channel) or one
    list per channel. A tuple of 1-D float arrays."""

    description = "coefficients, or a list per channel"

    @classmethod
    def from_toml(cls, value: Any, where: str, file: str | None) -> "Polynomials":
        if _is_number(value):
            return cls((np.array([float(value)]),))
        if isinstance(value, list) and value and all(_is_number(v) for v in value):
            return cls((np.array(value, dtype=float),))
        if (isinstance(value, list) and value and all(isinstance(r, list) and r for r in value)
                and all(_is_number(v) for r in value for v in r)):
            return cls(tuple(np.array(r, dtype=float) for r in value))
        raise ScenarioError(f"expected {cls.description} (finite numbers), got {value!r}", file=file, field=where)


class Rows:
    """A 2-D float array given as a list of rows (a number is a 1 x 1 matrix)."""

    description = "a matrix (a list of rows)"

    @classmethod
    def from_toml(cls, value: Any, where: str, file: str | None) -> np.ndarray:
        if _is_number(value):
            return np.array([[float(value)]])
        if (isinstance(value, list) and value and all(isinstance(r, list) and r for r in value)
                and all(_is_number(v) for r in value for v in r)):
            if len({len(r) for r in value}) != 1:
                raise ScenarioError(f"rows of different lengths ({', '.join(str(len(r)) for r in value)})",
                                    file=file, field=where)
            return np.array(value, dtype=float)
        raise ScenarioError(f"expected {cls.description} of finite numbers, e.g. [[0, 1], [-2, -3]], "
                            f"got {value!r}", file=file, field=where)


def _get(spec: Any, key: str) -> Any:
    return spec.get(key) if isinstance(spec, Mapping) else getattr(spec, key, None)


def _poly(p: Any, what: str) -> np.ndarray:
    a = np.atleast_1d(np.asarray(p, dtype=float))
    if a.ndim != 1 or not a.size or not np.all(np.isfinite(a)):
        raise UserError(f"{what} must be a list of finite coefficients, got {p!r}")
    nz = np.flatnonzero(a)
    return a[nz[0]:] if nz.size else a[-1:]


def _siso(num: np.ndarray, den: np.ndarray, ch: str, nn: str, dn: str):
    """Controllable canonical form of num/den (as control.tf2ss and scipy.signal.tf2ss)."""
    if not np.any(den):
        raise UserError(f"{dn}{ch} is zero")
    nd = den.size - 1
    if np.any(num) and num.size - 1 > nd:
        raise UserError(f"{nn}{ch} has degree {num.size - 1} > {nd}, the degree of {dn}: the transfer "
                        f"function is improper (not realisable); add poles or remove zeros")
    a = den / den[0]
    b = np.zeros(nd + 1)
    b[nd + 1 - num.size:] = num / den[0]
    A = np.zeros((nd, nd))
    if nd:
        A[0, :] = -a[1:]
        A[1:, :-1] = np.eye(nd - 1)
    B = np.zeros((nd, 1))
    if nd:
        B[0, 0] = 1.0
    C = (b[1:] - b[0] * a[1:]).reshape(1, nd)
    D = np.array([[b[0]]])
    return A, B, C, D


def _matrix(v: Any, what: str) -> np.ndarray:
    m = np.asarray(v, dtype=float)
    if m.ndim == 0:
        m = m.reshape(1, 1)
    if m.ndim != 2 or not np.all(np.isfinite(m)):
        raise UserError(f"{what} must be a matrix (a list of rows) of finite numbers, got shape {m.shape}")
    return m


def realise(spec: Any, n: int | None = None, *,
            names: Mapping[str, str] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The continuous-time state-space matrices (A, B, C, D) of a linear system.

    ``spec`` is a mapping (a dict, a scenario table) or an object with attributes (a block's
    ``Params``, a ``control.StateSpace`` or a SISO ``control.TransferFunction``) holding either

    ``num``, ``den``
        transfer functions, coefficients highest power of s first: one list each (the same for
        every channel) or one list per channel. Channel i is y_i = num_i(s)/den_i(s) u_i (a
        diagonal system: one per joint, e.g. a PID K(s) = (K_v s^2 + K_p s + K_I)/s needs a
        pole added to be proper). The result is block-diagonal, channel by channel, each in
        controllable canonical form; ``n`` is the number of channels (default: the number of
        lists given, or 1). Leading zero coefficients are dropped.
    ``A``, ``B``, ``C`` and optionally ``D`` (zeros by default)
        a state-space model x' = A x + B u, y = C x + D u; ``n``, if given, must be the number
        of inputs.

    Returns float arrays of shapes (ns, ns), (ns, m), (p, ns), (p, m); ns may be 0 (a static
    gain, e.g. num = [2], den = [1]). Raises :class:`cosim.errors.UserError` with a one-line
    message that begins with the parameter's name ("den of channel 2 is zero", "A must be
    square, got 2 x 3"), so a block's constructor can let it through and the scenario loader
    points at that field. ``names`` renames the keys, for the lookup and in the messages: a
    controller with parameters ``K_num`` and ``K_den`` passes ``names={"num": "K_num", "den":
    "K_den"}``. Discretise the result with :func:`discretise`.
    """
    nm = {k: k for k in ("num", "den", "A", "B", "C", "D")}
    nm.update(names or {})
    if not isinstance(spec, Mapping) and hasattr(spec, "dt") and spec.dt not in (0, None):
        raise UserError(f"a discrete-time system (dt = {spec.dt}): expected a continuous-time one")
    num, den = _get(spec, nm["num"]), _get(spec, nm["den"])
    A = _get(spec, nm["A"])
    ss = {k: _get(spec, nm[k]) for k in "BCD"}
    if num is not None or den is not None:
        if A is not None or any(v is not None for v in ss.values()):
            raise UserError(f"{nm['num']} and {nm['den']} (transfer functions) and {nm['A']}, {nm['B']}, "
                            f"{nm['C']} (a state-space model) are both given: give one")
        if num is None or den is None:
            missing = nm["num"] if num is None else nm["den"]
            raise UserError(f"{missing} is missing ({nm['num']} and {nm['den']} go together)")
        if not isinstance(spec, Mapping) and hasattr(spec, "ninputs") and hasattr(spec, "dt"):
            if spec.ninputs != 1 or spec.noutputs != 1:  # a control.TransferFunction
                raise UserError("a MIMO transfer function: give control.ss(sys) or one SISO "
                                "transfer function per channel")
            num, den = num[0][0], den[0][0]
        return _realise_tf(num, den, n, nm["num"], nm["den"])
    if A is None:
        raise UserError(f"{nm['num']} and {nm['den']} (transfer functions) or {nm['A']}, {nm['B']}, "
                        f"{nm['C']} (a state-space model) must be given")
    return _realise_ss(A, ss["B"], ss["C"], ss["D"], n, nm)


def _channels(p: Any, name: str) -> list:
    """A polynomial or a list of polynomials -> a list of coefficient sequences."""
    if isinstance(p, np.ndarray):
        return [p] if p.ndim <= 1 else list(p)
    if isinstance(p, (list, tuple)) and p and all(isinstance(x, (list, tuple, np.ndarray)) for x in p):
        return list(p)
    return [p]


def _realise_tf(num: Any, den: Any, n: int | None, nn: str, dn: str):
    nums, dens = _channels(num, nn), _channels(den, dn)
    counts = {len(nums), len(dens)} - {1}
    if len(counts) > 1:
        raise UserError(f"{nn} has {len(nums)} polynomials but {dn} has {len(dens)}: give one each, "
                        "or one per channel")
    k = counts.pop() if counts else 1
    if n is None:
        n = k
    if not (isinstance(n, int) and not isinstance(n, bool) and n >= 1):
        raise UserError(f"n must be a whole number of channels >= 1, got {n!r}")
    for p, what in ((nums, nn), (dens, dn)):
        if len(p) not in (1, n):
            raise UserError(f"{what} has {len(p)} polynomials for n = {n} channels: give one (the same for "
                            f"every channel) or {n}")
    parts = []
    for i in range(n):
        ch = f" of channel {i + 1}" if n > 1 else ""
        a = _poly(dens[i if len(dens) > 1 else 0], f"{dn}{ch}")
        b = _poly(nums[i if len(nums) > 1 else 0], f"{nn}{ch}")
        parts.append(_siso(b, a, ch, nn, dn))
    ns = sum(p[0].shape[0] for p in parts)
    A, B, C, D = np.zeros((ns, ns)), np.zeros((ns, n)), np.zeros((n, ns)), np.zeros((n, n))
    o = 0
    for i, (a, b, c, d) in enumerate(parts):
        k = a.shape[0]
        A[o:o + k, o:o + k], B[o:o + k, i], C[i, o:o + k], D[i, i] = a, b[:, 0], c[0], d[0, 0]
        o += k
    return A, B, C, D


def _realise_ss(A: Any, B: Any, C: Any, D: Any, n: int | None, nm: Mapping[str, str]):
    A = _matrix(A, nm["A"])
    if A.shape[0] != A.shape[1]:
        raise UserError(f"{nm['A']} must be square, got {A.shape[0]} x {A.shape[1]}")
    ns = A.shape[0]
    for k, v in (("B", B), ("C", C)):
        if v is None:
            raise UserError(f"{nm[k]} is missing ({nm['A']}, {nm['B']} and {nm['C']} go together)")
    B, C = _matrix(B, nm["B"]), _matrix(C, nm["C"])
    if B.shape[0] != ns:
        raise UserError(f"{nm['B']} must have {ns} rows (one per state, as {nm['A']}), got {B.shape[0]}")
    if C.shape[1] != ns:
        raise UserError(f"{nm['C']} must have {ns} columns (one per state, as {nm['A']}), got {C.shape[1]}")
    m, p = B.shape[1], C.shape[0]
    if D is None:
        D = np.zeros((p, m))
    D = _matrix(D, nm["D"])
    if D.shape != (p, m):
        raise UserError(f"{nm['D']} must be {p} x {m} (outputs of {nm['C']} x inputs of {nm['B']}), "
                        f"got {D.shape[0]} x {D.shape[1]}")
    if n is not None and n != m:
        raise UserError(f"n = {n} but {nm['B']} has {m} columns (inputs)")
    return A, B, C, D


def discretise(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """(Ad, Bd) of the exact zero-order-hold discretisation over a step h: the input held
    constant over [t, t + h), as ``control.c2d(sys, h, "zoh")``."""
    ns, m = B.shape
    if not ns:
        return np.zeros((0, 0)), np.zeros((0, m))
    from scipy.linalg import expm

    M = np.zeros((ns + m, ns + m))
    M[:ns, :ns], M[:ns, ns:] = A * h, B * h
    E = expm(M)
    return E[:ns, :ns].copy(), E[:ns, ns:].copy()


@register("lti")
class LTI(PythonBlock):
    """y = G(s) u, linear: transfer functions per channel (num, den) or state space (A, B, C, D), exact for held u.

    Input ``u``, output ``y`` (no units: they connect to any port). Direct feedthrough only when
    D != 0. Discretised once, at the block's own step, by :func:`discretise`.
    """

    @params_dataclass
    class Params:
        num: Polynomials | None = None   # numerator(s), highest power of s first
        den: Polynomials | None = None   # denominator(s)
        n: int | None = None             # channels of num/den; default: the number of lists, else 1
        A: Rows | None = None
        B: Rows | None = None
        C: Rows | None = None
        D: Rows | None = None            # default zeros: no direct feedthrough
        x0: Vector | None = None         # initial state (state space only; default zeros)

    def __init__(self, name, params=None, *, rate=1):
        super().__init__(name, params, rate=rate)
        p = self.params
        self.A, self.B, self.C, self.D = realise(p, p.n)
        ns, m, q = self.A.shape[0], self.B.shape[1], self.C.shape[0]
        if p.x0 is not None:
            if p.num is not None:
                raise UserError("x0 applies to a state-space model (A, B, C, D) only")
            if p.x0.size != ns:
                raise UserError(f"x0 must have {ns} entries (one per state of A), got {p.x0.size}")
        self.inputs = (Port("u", m),)
        self.outputs = (Port("y", q),)
        self._ft = bool(np.any(self.D))
        self.feedthrough = {"y": ("u",) if self._ft else ()}
        self._H: float | None = None
        self.Ad = self.Bd = None

    def initial_state(self):
        p = self.params
        return p.x0.copy() if p.x0 is not None else np.zeros(self.A.shape[0])

    def start(self, t0):
        if self.comm_step is not None:
            self._discretise(self.rate * self.comm_step)
        super().start(t0)

    def _discretise(self, H: float) -> None:
        self.Ad, self.Bd = discretise(self.A, self.B, H)
        self._H = H

    def derivative(self, t, x, u):
        """x' = A x + B u, the continuous-time system ``update`` discretises (for the linearizer)."""
        return self.A.dot(x) + self.B.dot(u[0])

    def update(self, t, x, u, h):
        if h != self._H:
            self._discretise(h)
        return self.Ad.dot(x) + self.Bd.dot(u[0])  # .dot: a third of @'s cost on these sizes

    def c_step(self):
        """None for the compiled loop: a step's products are numpy's ``dot`` through the BLAS
        (OpenBLAS's kernels, chosen for the CPU at run time, sum in lanes with fused
        multiply-adds), which a plain C loop does not reproduce bit for bit; the run takes the
        Python loop so that both loops give the same rows."""
        return "has no C step (an lti block: its matrix products are the BLAS's, not matched bit for bit in C)"

    def output(self, t, x, u):
        if self._ft:
            return (self.C.dot(x) + self.D.dot(u[0]),)
        return (self.C.dot(x),)
