"""Monitors: runtime checks on output ports, declared in a scenario.

::

    [[monitors]]
    name = "V_decreasing"          # optional; default "controller.V non_increasing"
    port = "controller.V"          # any output port, "block.port"
    check = "non_increasing"       # non_increasing | abs_below | norm_below | finite
    tol = 1e-6                     # allowed increase per recorded step (absolute) ...
    rtol = 0.0                     # ... plus rtol |x| (relative); both default 0
    halt = false                   # true: stop the run at the first violating step

    [[monitors]]
    port = "controller.tau"
    check = "abs_below"            # every component |x_i| <= bound
    bound = 50.0

Checks, row by row on the recorded rows (``logging.every`` thins them; a value that is not
finite violates every check):

``finite``          every component is finite;
``abs_below``       max_i |x_i| <= bound (a saturation);
``norm_below``      the Euclidean norm ||x|| <= bound;
``non_increasing``  x_i(t_k) - x_i(t_k-1) <= tol + rtol |x_i(t_k-1)| for every component (a
                    Lyapunov function; the first row has no predecessor and passes).

A violation is a maximal run of consecutive violating rows: it is reported once when it starts
and once when it ends, as an :class:`cosim.results.Event` and as a WARN (start) / INFO (end)
entry of the Rerun log's ``/events``. Each monitor counts its violations, the rows in
violation, the first time and the worst value. A monitor with ``halt = true`` stops the run at
its first violating row: the status is "halted", the log and the result end at that row.

The checks are vectorised over the chunks of rows the master's recorder hands over, so the
per-step path does not change; a scenario with a halting monitor is checked every
:data:`HALT_SCAN_ROWS` rows (the simulation overshoots the halt by at most that many steps,
which are discarded).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

from .errors import HaltedError, ScenarioError
from .results import Event

CHECKS = ("abs_below", "finite", "non_increasing", "norm_below")
KEYS = {"name", "port", "check", "tol", "rtol", "bound", "halt"}
HALT_SCAN_ROWS = 64
MAX_EVENTS = 100  # per monitor; a violation that flickers every step is counted, not logged each time


@dataclass(frozen=True)
class MonitorSpec:
    name: str
    port: str
    check: str
    where: str                  # "monitors[0]", for messages
    bound: float | None = None
    tol: float = 0.0
    rtol: float = 0.0
    halt: bool = False

    def describe(self) -> str:
        """'controller.tau abs_below 50' / 'controller.V non_increasing (tol 1e-06)'."""
        if self.bound is not None:
            return f"{self.port} {self.check} {self.bound:g}"
        if self.check == "non_increasing" and (self.tol or self.rtol):
            tols = [f"tol {self.tol:g}"] * bool(self.tol) + [f"rtol {self.rtol:g}"] * bool(self.rtol)
            return f"{self.port} {self.check} ({', '.join(tols)})"
        return f"{self.port} {self.check}"


def _number(v: Any, file: str, where: str, what: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ScenarioError(f"expected {what}, got {v!r}", file=file, field=where)
    return float(v)


def parse(raw: Any, file: str) -> list[MonitorSpec]:
    """Validate the ``[[monitors]]`` array of a scenario (ports are checked by :func:`check_ports`)."""
    if raw is None:
        return []
    if not isinstance(raw, list) or not all(isinstance(m, dict) for m in raw):
        raise ScenarioError("expected an array of tables [[monitors]] (port, check, ...)", file=file,
                            field="monitors")
    specs: list[MonitorSpec] = []
    names: dict[str, int] = {}
    for i, m in enumerate(raw):
        w = f"monitors[{i}]"
        extra = sorted(set(m) - KEYS)
        if extra:
            raise ScenarioError(f"unknown key '{extra[0]}' (allowed: {', '.join(sorted(KEYS))})",
                                file=file, field=f"{w}.{extra[0]}")
        for k in ("port", "check"):
            if k not in m:
                what = '"block.port"' if k == "port" else f"one of {', '.join(CHECKS)}"
                raise ScenarioError(f"missing '{k}' ({what})", file=file, field=f"{w}.{k}")
        port = m["port"]
        parts = port.split(".") if isinstance(port, str) else []
        if len(parts) != 2 or not all(parts):
            raise ScenarioError(f'expected an output port "block.port", got {port!r}', file=file,
                                field=f"{w}.port")
        check = m["check"]
        if check not in CHECKS:
            raise ScenarioError(f"unknown check {check!r} (known: {', '.join(CHECKS)})", file=file,
                                field=f"{w}.check")
        bound = None
        if check in ("abs_below", "norm_below"):
            if "bound" not in m:
                raise ScenarioError(f"missing 'bound' (check {check} needs a number > 0)", file=file,
                                    field=f"{w}.bound")
            bound = _number(m["bound"], file, f"{w}.bound", "a number > 0")
            if bound <= 0:
                raise ScenarioError(f"bound must be > 0, got {m['bound']!r}", file=file, field=f"{w}.bound")
        elif "bound" in m:
            raise ScenarioError(f"'bound' applies to abs_below and norm_below only, not {check}",
                                file=file, field=f"{w}.bound")
        tols = {}
        for k in ("tol", "rtol"):
            if k not in m:
                continue
            if check != "non_increasing":
                raise ScenarioError(f"'{k}' applies to non_increasing only, not {check}", file=file,
                                    field=f"{w}.{k}")
            tols[k] = _number(m[k], file, f"{w}.{k}", "a number >= 0")
            if tols[k] < 0:
                raise ScenarioError(f"{k} must be >= 0, got {m[k]!r}", file=file, field=f"{w}.{k}")
        halt = m.get("halt", False)
        if not isinstance(halt, bool):
            raise ScenarioError(f"expected true or false, got {halt!r}", file=file, field=f"{w}.halt")
        name = m.get("name", f"{port} {check}")
        if not isinstance(name, str) or not name.strip():
            raise ScenarioError(f"expected a non-empty string, got {name!r}", file=file, field=f"{w}.name")
        if name in names:
            raise ScenarioError(f"duplicate monitor name {name!r} (also monitors[{names[name]}])",
                                file=file, field=f"{w}.name")
        names[name] = i
        specs.append(MonitorSpec(name=name, port=port, check=check, where=w, bound=bound, halt=halt, **tols))
    return specs


def check_ports(specs: Sequence[MonitorSpec], outputs: Sequence[str], file: str) -> None:
    """Every monitored port must be an output port of the built blocks."""
    have = set(outputs)
    for s in specs:
        if s.port not in have:
            raise ScenarioError(f"no output port '{s.port}' (outputs: {', '.join(outputs)})", file=file,
                                field=f"{s.where}.port")


def _fmt(v: float) -> str:
    return "not finite" if not math.isfinite(v) else f"{v:.6g}"


class _Monitor:
    """One check with its carried state: the last row (for non_increasing) and the open violation."""

    def __init__(self, spec: MonitorSpec, cols: slice) -> None:
        self.spec, self.cols = spec, cols
        self.prev: np.ndarray | None = None
        self.active = False          # a violation is open at the end of the rows seen so far
        self.since = math.nan        # its start time
        self.open_rows = 0           # its rows so far
        self.open_worst = -math.inf
        self.violations = 0
        self.samples = 0
        self.first: float | None = None
        self.worst = -math.inf       # the largest checked value in violation
        self.events = 0

    def all_ok(self, x: np.ndarray) -> bool:
        """Whether no row violates: a few whole-chunk reductions, the common case."""
        s = self.spec
        with np.errstate(invalid="ignore", over="ignore"):
            if s.check == "abs_below":
                return bool(x.max() <= s.bound and x.min() >= -s.bound)
            if s.check == "norm_below":
                return bool(np.einsum("ij,ij->i", x, x).max() <= s.bound * s.bound)
            if s.check == "finite":
                return bool(np.isfinite(x.sum()))  # inf - inf and NaN both give NaN
            if self.prev is None:
                inc, before = x[1:] - x[:-1], x[:-1]
            else:
                inc, before = np.diff(x, axis=0, prepend=self.prev[None, :]), None
            if s.rtol:
                if before is None:
                    before = np.vstack([self.prev[None, :], x[:-1]])
                ok = bool((inc <= s.tol + s.rtol * np.abs(before)).all())
            else:
                ok = bool(inc.max(initial=-math.inf) <= s.tol)
            return ok and bool(np.isfinite(x.sum()))  # the first row ever has only to be finite

    def measure(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """(bad, value, allowed) per row, without changing the state: value is what is compared
        (|x|, ||x||, the increase), allowed its limit for non_increasing (the bound otherwise)."""
        s = self.spec
        with np.errstate(invalid="ignore", over="ignore"):
            if s.check == "abs_below":
                v = np.abs(x).max(1)  # NaN and inf propagate
                return ~(v <= s.bound), v, None
            if s.check == "norm_below":
                v = np.sqrt((x * x).sum(1))
                return ~(v <= s.bound), v, None
            if s.check == "finite":
                ok = np.isfinite(x).all(1)
                return ~ok, np.where(ok, 0.0, math.nan), None
            # non_increasing: the first row ever has no predecessor
            before = np.vstack([x[:1] if self.prev is None else self.prev[None, :], x[:-1]])
            inc = x - before
            allowed = s.tol + s.rtol * np.abs(before)
            margin = inc - allowed
            j = np.argmax(np.where(np.isnan(margin), math.inf, margin), 1)
            r = np.arange(len(x))
            v, a = inc[r, j], allowed[r, j]
            v[~np.isfinite(x).all(1) | ~np.isfinite(before).all(1)] = math.nan
            return ~(margin <= 0).all(1), v, a

    def text(self, v: float, a: float | None) -> str:
        s = self.spec
        if not math.isfinite(v) or s.check == "finite":
            return f"{s.port} is not finite"
        if s.check == "abs_below":
            return f"|{s.port}| = {v:.6g} exceeds {s.bound:g}"
        if s.check == "norm_below":
            return f"||{s.port}|| = {v:.6g} exceeds {s.bound:g}"
        return f"{s.port} increased by {v:.6g} in one step (allowed {a:.3g})"


class Monitors:
    """The monitors of a run, fed chunk by chunk by the recorder (:meth:`scan`).

    ``emit(event, level)`` receives every event as it is found (the runner appends it to the
    result and logs it to Rerun).
    """

    def __init__(self, specs: Sequence[MonitorSpec], columns: dict[str, slice],
                 emit: Callable[[Event, str], None] | None = None) -> None:
        self.monitors = [_Monitor(s, columns[s.port]) for s in specs]
        self.halts = any(s.halt for s in specs)
        self.emit = emit or (lambda e, level: None)

    def scan(self, t: np.ndarray, data: np.ndarray, halting: bool = True) -> HaltedError | None:
        """Check the rows (N,), (N, width) that follow those seen so far. With ``halting``, a
        halting monitor's first violation ends the scan at its row and is returned (the rows
        after it are not looked at); the caller keeps the rows up to ``row``."""
        n = len(t)
        if not n:
            return None
        found = []
        for m in self.monitors:
            x = data[:, m.cols]
            if not m.active and m.all_ok(x):
                m.prev = x[-1].copy()  # nothing to report in these rows
            else:
                found.append((m, *m.measure(x)))
        if not found:
            return None
        stop = None
        if halting:
            for m, bad, v, a in found:
                if m.spec.halt and bad.any():
                    i = int(np.argmax(bad))
                    if stop is None or i < stop[0]:
                        stop = (i, m, float(v[i]), None if a is None else float(a[i]))
        keep = n if stop is None else stop[0] + 1
        out: list[tuple[float, int, Event, str]] = []
        for m, bad, v, a in found:
            self._commit(m, t[:keep], data[:keep, m.cols], bad[:keep], v[:keep], a, out)
        for _, _, ev, level in sorted(out, key=lambda e: (e[0], e[1])):
            self.emit(ev, level)
        if stop is None:
            return None
        i, m, vi, ai = stop
        ti = float(t[i])
        return HaltedError(f"monitor '{m.spec.name}' halted the run at t = {ti:.6g} s: {m.text(vi, ai)}",
                           time=ti, monitor=m.spec.name, row=i)

    def _commit(self, m: _Monitor, t, x, bad, v, a, out) -> None:
        n = len(t)
        m.prev = x[-1].copy()
        if not bad.any() and not m.active:
            return
        was = np.concatenate([[m.active], bad[:-1]])
        starts = np.flatnonzero(bad & ~was)
        ends = np.flatnonzero(~bad & was)
        m.samples += int(bad.sum())
        score = np.where(np.isnan(v), math.inf, v)
        if bad.any():
            m.worst = max(m.worst, float(score[bad].max()))
            if m.first is None:
                m.first = float(t[int(np.argmax(bad))])
        seq = 0
        # walk the starts and ends in order; the rows of each violation give its count and worst
        bounds = sorted([(int(i), 1) for i in starts] + [(int(i), 0) for i in ends])
        open_at = 0 if m.active else None
        for i, is_start in bounds:
            if is_start:
                m.active, m.since, open_at = True, float(t[i]), i
                m.open_rows, m.open_worst = 0, -math.inf
                m.violations += 1
                if self._count(m, float(t[i]), seq, out):
                    ai = None if a is None else float(a[i])
                    out.append((float(t[i]), seq, Event(float(t[i]), m.spec.name, "violation",
                                f"monitor '{m.spec.name}': {m.text(float(v[i]), ai)} at t = {t[i]:.6g} s"), "WARN"))
            else:
                rows = m.open_rows + (i - open_at)
                worst = max(m.open_worst, float(score[open_at:i].max()) if i > open_at else -math.inf)
                m.active = False
                if self._count(m, float(t[i]), seq, out):
                    out.append((float(t[i]), seq, Event(float(t[i]), m.spec.name, "violation_end",
                                f"monitor '{m.spec.name}': violation since t = {m.since:.6g} s ended at "
                                f"t = {t[i]:.6g} s after {rows} rows (worst {_fmt(worst)})"), "INFO"))
                open_at = None
            seq += 1
        if m.active and open_at is not None:  # still open at the end of these rows
            m.open_rows += n - open_at
            m.open_worst = max(m.open_worst, float(score[open_at:].max()))

    @staticmethod
    def _count(m: _Monitor, t: float, seq: int, out: list) -> bool:
        """Whether to log one more event of ``m``: at most MAX_EVENTS, then one notice."""
        m.events += 1
        if m.events == MAX_EVENTS + 1:
            out.append((t, seq, Event(t, m.spec.name, "events_dropped",
                        f"monitor '{m.spec.name}': more than {MAX_EVENTS} events; further violations "
                        f"are counted, not logged"), "WARN"))
        return m.events <= MAX_EVENTS

    def report(self) -> dict[str, dict[str, Any]]:
        """Per monitor: what it checks, its violations, rows in violation, first time and worst
        value (NaN when none), and whether a violation was still open at the end."""
        return {m.spec.name: {"port": m.spec.port, "check": m.spec.check, "what": m.spec.describe(),
                              "halt": m.spec.halt, "violations": m.violations, "samples": m.samples,
                              "first": m.first, "worst": m.worst if m.samples else math.nan,
                              "open": m.active, "events_dropped": max(0, m.events - MAX_EVENTS)}
                for m in self.monitors}
