"""What a run log holds: the signals, what the viewer shows of them (:class:`Layout`), and the
entities and styles planned from both once, before the first row. No rerun here."""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import UserError

SIM_TIME = "sim_time"
"""Name of the timeline of every run (a duration timeline, seconds since the start)."""

# Tableau-like palette, readable on the viewer's dark and light backgrounds.
PALETTE = ((78, 160, 230), (255, 150, 40), (80, 200, 90), (235, 75, 75), (175, 130, 220),
           (190, 130, 100), (240, 130, 200), (190, 190, 60), (40, 200, 215), (160, 160, 160))
DESIRED_COLOR = (225, 30, 225, 90)      # desired signals: a wide translucent magenta band
TRUE_COLOR = (235, 40, 40, 255)         # true parameter values: red diamonds
# The actual line is thin and opaque, the desired one a band around it: both stay visible whichever
# the viewer draws on top (it orders series by entity path, not by role).
ACTUAL_WIDTH, DESIRED_WIDTH = 1.8, 7.0


def color(i: int, alpha: int = 255) -> tuple[int, int, int, int]:
    return (*PALETTE[i % len(PALETTE)], alpha)


def escape(part: str) -> str:
    """One entity-path part: Rerun's escaping (a backslash before any special character)."""
    return re.sub(r"([^\w\-.])", r"\\\1", part)


@dataclass(frozen=True)
class Signal:
    """One logged signal: an output port ``"block.port"`` of ``size`` components in ``unit``."""

    name: str
    size: int = 1
    unit: str = ""
    description: str = ""

    def __post_init__(self) -> None:
        if "." not in self.name or self.name.startswith(".") or self.name.endswith("."):
            raise UserError(f"signal '{self.name}': expected 'block.port'")
        if not (isinstance(self.size, (int, np.integer)) and self.size >= 1):
            raise UserError(f"signal '{self.name}': size must be a whole number >= 1, got {self.size!r}")

    @property
    def block(self) -> str:
        return self.name.split(".", 1)[0]

    @property
    def port(self) -> str:
        return self.name.split(".", 1)[1]

    def path(self, i: int | str) -> str:
        """The entity of component ``i`` (1-based; ``"**"`` for all)."""
        return f"/{escape(self.block)}/{escape(self.port)}/{i}"


@dataclass(frozen=True)
class Arm:
    """A serial arm to animate in 3D.

    ``fk(q)`` maps a batch of joint positions ``q`` of shape (N, n) to the points of the arm,
    shape (N, n_points, 3), in metres: the base, each joint and the tool tip, in order. It is
    called once per logged frame batch (vectorised), never per step. ``desired`` names a signal of
    desired angles drawn as a translucent ghost arm. ``fk = None``: the poses are computed by the
    caller and given to :meth:`RunLog.draw <cosim.log.stream.RunLog.draw>` (the log's writer
    process, see :mod:`cosim.log.process`).
    """

    q: str
    fk: Callable[[np.ndarray], np.ndarray] | None
    frames: Callable[[np.ndarray], np.ndarray] | None = None
    """Optional ``frames(q)``: the link frames 0..n of one configuration, (n + 1, 4, 4), drawn as
    small red-green-blue axis triads at ``/world/arm/frames``."""
    desired: str | None = None


@dataclass(frozen=True)
class Track:
    """A compared pair: e = actual - desired, drawn per component and as an error panel."""

    actual: str
    desired: str
    name: str = ""          # default: the actual port's name


@dataclass(frozen=True)
class Estimate:
    """Estimates drawn one panel per entry, beside their ``true`` values if known."""

    estimate: str
    true: Any = None
    names: Sequence[str] = ()


@dataclass(frozen=True)
class Panel:
    """A named plot of whole signals."""

    name: str
    signals: Sequence[str]


@dataclass(frozen=True)
class Layout:
    """What the viewer shows beyond every signal's own entities (each field may be empty)."""

    tracks: Sequence[Track] = ()
    effort: Sequence[str] = ()
    estimates: Sequence[Estimate] = ()
    panels: Sequence[Panel] = ()
    arm: Arm | None = None


@dataclass
class Entity:
    path: str
    column: int              # column of the row buffer
    name: str                # series name in the legend
    color: tuple[int, int, int, int] | None = None
    width: float | None = None


@dataclass
class PlannedTrack:
    name: str
    actual: slice
    desired: slice
    paths: list[str]         # /tracking/{name}/{i}: e = actual - desired, computed per chunk


@dataclass
class PlannedEstimate:
    signal: Signal
    cols: slice
    names: list[str]
    true: np.ndarray | None
    true_paths: list[str]    # /{block}/{port}/true/{i}
    pad_paths: list[str]     # /{block}/{port}/true_range/{i}: invisible, keeps true off the border


@dataclass
class Plan:
    """Everything derived once from signals and layout: columns, entities, derived signals."""

    slices: dict[str, slice]
    width: int
    entities: list[Entity]
    by_name: dict[str, Signal]
    tracks: list[PlannedTrack] = field(default_factory=list)
    estimates: list[PlannedEstimate] = field(default_factory=list)
    arm_q: slice | None = None
    arm_d: slice | None = None


def plan(signals: Sequence[Signal], layout: Layout) -> Plan:
    slices: dict[str, slice] = {}
    by_name: dict[str, Signal] = {}
    col = 0
    for s in signals:
        if s.name in slices:
            raise UserError(f"run log: signal '{s.name}' is listed twice")
        slices[s.name] = slice(col, col + int(s.size))
        by_name[s.name] = s
        col += int(s.size)

    def sig(name: str, what: str) -> slice:
        if name not in slices:
            raise UserError(f"run log: layout.{what} names '{name}', which is not a logged signal "
                            f"(signals: {', '.join(slices) or 'none'})")
        return slices[name]

    styles: dict[int, tuple[Any, float]] = {}
    tracks: list[PlannedTrack] = []
    # a desired signal that is also an effort keeps its joint's colour (as a translucent band), so
    # that its own panel tells the joints apart (controller.tau as the command of a motor's torque);
    # a signal that is the actual of one track and the desired of another (robot.q against q_d and
    # under joint.q_m) stays a line, and the other track's actual takes the next colours
    efforts = set(layout.effort)
    actuals = {t.actual for t in layout.tracks}
    for k, t in enumerate(layout.tracks):
        a, d = sig(t.actual, f"tracks[{k}].actual"), sig(t.desired, f"tracks[{k}].desired")
        if a.stop - a.start != d.stop - d.start:
            raise UserError(f"run log: '{t.actual}' and '{t.desired}' differ in size")
        name = t.name or by_name[t.actual].port
        shift = a.stop - a.start if t.desired in actuals else 0
        for i in range(a.stop - a.start):
            styles[a.start + i] = (color(i + shift), ACTUAL_WIDTH)
            if t.desired not in actuals:
                styles[d.start + i] = (color(i, DESIRED_COLOR[3]) if t.desired in efforts
                                       else DESIRED_COLOR, DESIRED_WIDTH)
        tracks.append(PlannedTrack(name, a, d, [f"/tracking/{escape(name)}/{i + 1}"
                                                for i in range(a.stop - a.start)]))
    for k, e in enumerate(layout.effort):
        sl = sig(e, f"effort[{k}]")
        for i in range(sl.stop - sl.start):
            styles.setdefault(sl.start + i, (color(i), 2.0))
    estimates: list[PlannedEstimate] = []
    est_names: dict[int, str] = {}
    for k, e in enumerate(layout.estimates):
        sl = sig(e.estimate, f"estimates[{k}].estimate")
        s, n = by_name[e.estimate], sl.stop - sl.start
        names = list(e.names or ())[:n]
        names += [f"{s.port}[{i + 1}]" for i in range(len(names), n)]
        true = None
        if e.true is not None:
            true = np.asarray(e.true, dtype=float).reshape(-1)
            if true.size != n:
                raise UserError(f"run log: estimates[{k}].true has {true.size} values, '{e.estimate}' has {n}")
        for i in range(n):
            styles[sl.start + i] = (color(i), 2.0)
            est_names[sl.start + i] = f"{names[i]} estimate"
        known = range(n) if true is not None else range(0)
        estimates.append(PlannedEstimate(s, sl, names, true, [s.path(f"true/{i + 1}") for i in known],
                                         [s.path(f"true_range/{i + 1}") for i in known]))
    arm_q = arm_d = None
    if layout.arm is not None:
        arm_q = sig(layout.arm.q, "arm.q")
        if layout.arm.desired is not None:
            arm_d = sig(layout.arm.desired, "arm.desired")
            if arm_d.stop - arm_d.start != arm_q.stop - arm_q.start:
                raise UserError(f"run log: '{layout.arm.desired}' and '{layout.arm.q}' differ in size")
    for p in layout.panels:
        for j, n in enumerate(p.signals):
            sl = sig(n, f"panels['{p.name}'].signals[{j}]")
            for i in range(sl.stop - sl.start):     # one colour per component, as the efforts
                styles.setdefault(sl.start + i, (color(i), 2.0))

    # a port name that several blocks have (motor.tau, controller.tau) is named with its block,
    # so that a panel showing both tells them apart
    blocks_of: dict[str, int] = {}
    for s in signals:
        blocks_of[s.port] = blocks_of.get(s.port, 0) + 1
    entities: list[Entity] = []
    for s in signals:
        sl = slices[s.name]
        label = s.name if blocks_of[s.port] > 1 else s.port
        for i in range(s.size):
            c = sl.start + i
            nm = est_names.get(c, label if s.size == 1 else f"{label}[{i + 1}]")
            clr, width = styles.get(c, (None, None))
            entities.append(Entity(s.path(i + 1), c, nm, clr, width))
    return Plan(slices=slices, width=col, entities=entities, by_name=by_name, tracks=tracks,
                estimates=estimates, arm_q=arm_q, arm_d=arm_d)
