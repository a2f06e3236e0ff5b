"""The linear outer loops of the laws: K(s) of computed torque (eq. 38) and L(s) of the
passivity-based laws (eqs. 91-93), as a realised linear system on e = q - q_d, one channel per joint.

    G(s) e = k e' + C x + D e,   x' = A x + B e       (G(s) = k s + C (sI - A)^-1 B + D)

k is a derivative gain on the measured e' (K(s) may have one more zero than poles, as the PD
K_v s + K_p of eq. 40; L(s) must be proper, so that a = v' = q_d'' - s L(s) e needs no q''); then
s G(s) e = C (A x + B e) + D e' when k = 0. The states advance by forward Euler with the
controller's step, like theta_hat: keep the poles of G(s) well below 1/h.

When given, K_s / L_s replace the fixed-form gains (K_p, K_v, K_I; Lambda; L0, L1, L2), which are
then not used: ``--set controller.params.L_s=...`` works on a scenario that sets them.

A user designs G(s) in python-control and gives it as a parameter:

    import control
    s = control.tf("s")
    L = 15 + 75 / s + 125 / s**2                  # Sadegh-Horowitz, a triple pole at -5
    SadeghHorowitz.Params(L_s=L)                  # a SISO tf (every joint; minreal is applied),
                                                  # a list of them (one per joint) or a minimal
                                                  # control.ss(L.minreal())

or in a scenario the coefficients, highest power of s first (``L.num[0][0]``, ``L.den[0][0]``):

    L_s = { num = [15, 75, 125], den = [1, 0, 0] }                  # every joint
    L_s = { num = [[15, 75, 125], [20, 100]], den = [[1, 0, 0], [1, 0]] }   # per joint
    L_s = { A = [[...]], B = [[...]], C = [[...]], D = [[...]] }     # state space, n inputs and outputs

Realised with :func:`cosim.lti.realise` (controllable canonical form per channel, as
``control.tf2ss``); give the transfer functions coprime (a cancelled pole stays in the realisation
and is checked by the Hurwitz test).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from cosim.errors import ScenarioError, UserError
from cosim.lti import Polynomials, Rows, _channels, _poly, realise

KEYS = ("num", "den", "A", "B", "C", "D")


class LinearSystem(dict):
    """A scenario value ``{ num = [...], den = [...] }`` or ``{ A, B, C, D }`` (see the module)."""

    description = "a linear system {num, den} or {A, B, C, D}"

    @classmethod
    def from_toml(cls, value: Any, where: str, file: str | None) -> "LinearSystem":
        if not isinstance(value, Mapping):
            raise ScenarioError(f"expected {cls.description}, got {value!r:.80}", file=file, field=where)
        unknown = sorted(set(value) - set(KEYS))
        if unknown:
            raise ScenarioError(f"unknown key '{unknown[0]}' (known: {', '.join(KEYS)})", file=file,
                                field=f"{where}.{unknown[0]}")
        return cls({k: (Polynomials if k in ("num", "den") else Rows).from_toml(v, f"{where}.{k}", file)
                    for k, v in value.items()})


def _as_dict(spec: Any) -> dict:
    """A mapping, a python-control TransferFunction / StateSpace, or a list of SISO TransferFunctions."""
    if isinstance(spec, Mapping):
        return dict(spec)
    if isinstance(spec, (list, tuple)) and spec and all(hasattr(g, "num") for g in spec):
        parts = [_as_dict(g) for g in spec]
        return {"num": [p["num"] for p in parts], "den": [p["den"] for p in parts]}
    if getattr(spec, "dt", None) not in (0, None):
        raise UserError(f"a discrete-time system (dt = {spec.dt}): expected a continuous-time one")
    if hasattr(spec, "num") and hasattr(spec, "den"):
        if getattr(spec, "ninputs", 1) != 1 or getattr(spec, "noutputs", 1) != 1:
            raise UserError("a MIMO transfer function: give control.ss(sys) or a list of SISO ones, one per joint")
        if hasattr(spec, "minreal"):     # 15 + 75/s + 125/s**2 comes as (...)/s^3: cancel the pole
            spec = spec.minreal()
        return {"num": np.ravel(spec.num[0][0]), "den": np.ravel(spec.den[0][0])}
    if hasattr(spec, "A"):
        return {k: np.asarray(getattr(spec, k)) for k in "ABCD"}
    raise UserError(f"expected num/den or A, B, C, D, got {type(spec).__name__}")


class OuterLoop:
    """G(s) e = k e' + C x + D e with x' = A x + B e, n channels (see the module)."""

    def __init__(self, k: np.ndarray, A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray) -> None:
        self.k, self.A, self.B, self.C, self.D = k, A, B, C, D
        self.ns = A.shape[0]
        self._k = bool(np.any(k))   # the terms that are zero by construction are skipped per step
        # Diagonal k and D (decided once) act as elementwise products: the same numbers as the
        # matrix products (the off-diagonal zeros add nothing), one cheaper numpy call each.
        diag = all(np.array_equal(M, np.diag(np.diag(M))) for M in (k, D))
        self._kd, self._Dd = (np.diag(k).copy(), np.diag(D).copy()) if diag else (None, None)
        self._dx_cache: tuple | None = None

    @classmethod
    def from_spec(cls, spec: Any, n: int, field: str, *, derivative: bool = False) -> "OuterLoop":
        """Realise a user's K(s) or L(s); ``derivative``: one more zero than poles is allowed (k s)."""
        try:
            d = _as_dict(spec)
            k = np.zeros(n)
            if derivative and d.get("num") is not None and d.get("den") is not None:
                nums, dens = _channels(d["num"], "num"), _channels(d["den"], "den")
                m = max(len(nums), len(dens))
                if m not in (1, n):
                    raise UserError(f"num/den have {m} polynomials for {n} joints: give one or {n}")
                nums2 = []
                for i in range(m):
                    b, a = _poly(nums[min(i, len(nums) - 1)], "num"), _poly(dens[min(i, len(dens) - 1)], "den")
                    if np.any(b) and b.size > a.size + 1:
                        raise UserError(f"num of joint {i + 1} has degree {b.size - 1} > {a.size}, the degree "
                                        "of den + 1: K(s) may have one more zero than poles (k s acts on q')")
                    if np.any(b) and b.size == a.size + 1:   # K(s) = k s + proper remainder
                        k[i] = b[0] / a[0]
                        b = (b - k[i] * np.append(a, 0.0))[1:]
                    nums2.append(b)
                if m == 1:
                    k[:] = k[0]
                d["num"] = nums2
            if d.get("A") is not None and d.get("B") is not None and n > 1 and np.ndim(d["B"]) == 2 \
                    and np.shape(d["B"])[1] == 1 and np.shape(d.get("C"))[0:1] == (1,):
                # a SISO model: the same on every joint
                d = {k: np.kron(np.eye(n), np.atleast_2d(v)) for k, v in d.items() if v is not None}
            A, B, C, D = realise(d, n)
        except UserError as exc:
            raise UserError(f"{field}: {exc}") from None
        if C.shape[0] != n:
            raise UserError(f"{field}: C has {C.shape[0]} rows (outputs) but the model has {n} joints")
        return cls(np.diag(k), A, B, C, D)

    @classmethod
    def integrators(cls, gains: list[np.ndarray], k: np.ndarray | None = None) -> "OuterLoop":
        """G(s) = k s + G0 + G1/s + ... + Gm/s^m (n x n gains), x = (int e, int int e, ...)."""
        n, m = len(gains[0]), len(gains) - 1
        A = np.zeros((m * n, m * n))
        if m > 1:
            A[n:, :-n] = np.eye((m - 1) * n)
        B = np.vstack([np.eye(n)] + [np.zeros((n, n))] * (m - 1)) if m else np.zeros((0, n))
        C = np.hstack(gains[1:]) if m else np.zeros((n, 0))
        return cls(np.zeros((n, n)) if k is None else k, A, B, C, gains[0])

    def y(self, x: np.ndarray, e: np.ndarray, de: np.ndarray) -> np.ndarray:
        """G(s) e."""
        if self._Dd is not None and not self.ns:   # a static diagonal G: k e' + D e
            return self._kd * de + self._Dd * e if self._k else self._Dd * e
        if self._k and self.ns:
            return self.k.dot(de) + self.C.dot(x) + self.D.dot(e)
        if self._k:
            return self.k.dot(de) + self.D.dot(e)
        return self.C.dot(x) + self.D.dot(e) if self.ns else self.D.dot(e)

    def sy(self, x: np.ndarray, e: np.ndarray, de: np.ndarray) -> np.ndarray:
        """s G(s) e, for a proper G (k = 0): no q'' needed."""
        if not self.ns:
            return self._Dd * de if self._Dd is not None else self.D.dot(de)
        return self.C.dot(self.dx(x, e)) + self.D.dot(de)

    def frequency_response(self, w: np.ndarray) -> np.ndarray:
        """G(jw) without the k s part, n x n for each w."""
        I = np.eye(self.ns)
        return np.array([self.C.dot(np.linalg.solve(1j * x * I - self.A, self.B)) + self.D for x in w])

    def dx(self, x: np.ndarray, e: np.ndarray) -> np.ndarray:
        """x' = A x + B e; kept for the same x and e (the objects): a law asks for s G(s) e, which
        contains it, and then for x' itself."""
        c = self._dx_cache
        if c is not None and c[0] is x and c[1] is e:   # held here, so the ids are not reused
            return c[2]
        d = self.A.dot(x) + self.B.dot(e)
        self._dx_cache = (x, e, d)
        return d

    def closed_loop(self, order: int) -> np.ndarray:
        """The matrix of (s^order I + G(s)) e = 0 in (e, .., e^(order-1), x): order 2 for
        computed torque (eq. 39), 1 for e = (sI + L(s))^-1 r with r = 0 (eq. 93)."""
        n, ns = len(self.D), self.ns
        N = order * n + ns
        M = np.zeros((N, N))
        M[:(order - 1) * n, n:order * n] = np.eye((order - 1) * n)
        last = slice((order - 1) * n, order * n)
        M[last, :n] = -self.D
        if order > 1:
            M[last, n:2 * n] -= self.k
        M[last, order * n:] = -self.C
        M[order * n:, :n] = self.B
        M[order * n:, order * n:] = self.A
        return M

    def check_hurwitz(self, order: int, field: str, what: str) -> np.ndarray:
        """Raise a one-line UserError naming ``field`` when the closed loop is not Hurwitz."""
        M = self.closed_loop(order)
        lam = np.linalg.eigvals(M)
        if lam.size and lam.real.max() >= 0:
            root = lam[np.argmax(lam.real)]
            raise UserError(f"{field}: {what} is not Hurwitz (a root at {root:.4g}), so e would not tend to 0 "
                            "(a cancelled pole counts: give a minimal realisation)")
        return M


def outer_loop(block: Any, gains: list[np.ndarray]) -> OuterLoop:
    """A passivity-based law's L(s): its ``L_s`` when given (checked: proper, det(sI + L(s))
    Hurwitz; the law's gains are then not used, so that ``--set controller.params.L_s=...``
    works on a scenario that gives them), else L0 + L1/s + ... from its gains (checked by the law)."""
    spec = block.params.L_s
    if spec is None:
        return OuterLoop.integrators(gains)
    L = OuterLoop.from_spec(spec, block.n, "L_s")
    L.check_hurwitz(1, "L_s", "det(sI + L(s)) (eq. 93)")
    return L
