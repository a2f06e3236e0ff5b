"""Run logs in Rerun: the one module of ours that imports ``rerun``.

Every output port of every block is logged as one scalar entity per component, on a ``sim_time``
timeline (a duration, in seconds), together with a few derived signals, a 3D arm and a viewer
layout (blueprint), so that opening the ``.rrd`` file shows the run at once::

    from cosim.log import Arm, Layout, RunLog, Signal

    signals = [Signal("robot.q", 2, "rad"), Signal("reference.q_d", 2, "rad"),
               Signal("controller.tau", 2, "N.m"), Signal("controller.theta_hat", 4)]
    layout = Layout(q="robot.q", q_d="reference.q_d", tau="controller.tau",
                    theta_hat="controller.theta_hat", theta_true=[3.34, 0.97, 1.0392, 0.6],
                    theta_names=("a1", "a2", "a3", "a4"), arm=Arm(q="robot.q", fk=fk))
    with RunLog(signals, layout=layout, path="runs/x.rrd", recording_name="slotine_li") as log:
        for k in range(n):
            log.append(t[k], [q[k], q_d[k], tau[k], theta_hat[k]])   # in `signals` order
        log.event(t_end, "done")

Entity paths
    ``/{block}/{port}/{i}``       each component (1-based) of each signal, ``rr.Scalars``,
                                  named ``port[i]`` (``port`` if the signal has one component)
    ``/tracking/e/{i}``           e = q - q_d, computed at flush time from the chunk
    ``/{block}/theta_true/{i}``   the true parameters, a constant line next to ``theta_hat``
    ``/world``                    static world frame (right-handed, z up)
    ``/world/arm``                the arm (``LineStrips3D`` + ``Points3D``), at most
                                  ``arm_fps`` frames per simulated second
    ``/world/arm_d``              the arm at the reference q_d (a grey ghost), if q_d is given
    ``/events``                   ``rr.TextLog`` entries (``event()``, start, end, errors)
    ``/scenario``                 ``rr.TextDocument``: scenario name, parameters, scenario file
    recording properties          ``metadata`` (flattened) under the property ``cosim``

Cost
    :meth:`RunLog.append` copies one row into a preallocated chunk buffer (one
    ``np.concatenate(..., out=row)``); when the buffer is full it is sent with one
    ``send_columns`` per entity and reused, so memory does not grow with the run. After sending
    a chunk the stream is flushed: the chunk is in the file (written through to the operating
    system) when the call returns, so a process killed or crashed later loses only the rows not
    yet sent, and nothing piles up in flight when the disk is slower than the simulation.
    Rerun's file sink alone keeps the last chunks in memory until a flush (checked with rerun
    0.41: kill -9 after three unflushed sends left one readable chunk).
    :meth:`RunLog.write` takes a whole chunk at once (the sink protocol of the master's recorder).
    The only memory that grows is Rerun's own manifest for the file footer, about 1 kB per chunk
    sent (``footer=False`` removes it; see :class:`RunLog`).

Rerun is imported lazily: a log without sink (``path=None``, no viewer) never imports it and its
``append`` is a no-op.
"""

from __future__ import annotations

import dataclasses
import math
import re
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from .errors import CosimError, UserError

__all__ = ["Arm", "Layout", "RunLog", "Signal", "SIM_TIME", "read_scalars"]

SIM_TIME = "sim_time"
"""Name of the timeline of every run (a duration timeline, seconds since the start)."""

_LEVELS = {"trace": "TRACE", "debug": "DEBUG", "info": "INFO", "warn": "WARN", "warning": "WARN",
           "error": "ERROR", "critical": "CRITICAL"}

# Tableau-like palette, bright enough on the viewer's dark background.
_PALETTE = ((78, 160, 230), (255, 150, 40), (80, 200, 90), (235, 75, 75), (175, 130, 220),
            (190, 130, 100), (240, 130, 200), (190, 190, 60), (40, 200, 215), (160, 160, 160))
_REF_COLOR = (220, 220, 220)


def _color(i: int, alpha: int = 255) -> tuple[int, int, int, int]:
    return (*_PALETTE[i % len(_PALETTE)], alpha)


# ----------------------------------------------------------------------------------------------
# Description of what is logged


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


@dataclass(frozen=True)
class Arm:
    """A serial arm to animate in 3D.

    ``fk(q)`` maps a batch of joint positions ``q`` of shape (N, n) to the points of the arm,
    shape (N, n_points, 3), in metres: the base, each joint and the tool tip, in order. It is
    called once per logged frame batch (vectorised), never per step.
    """

    q: str
    fk: Callable[[np.ndarray], np.ndarray]
    frames: Callable[[np.ndarray], np.ndarray] | None = None
    """Optional ``frames(q)``: the link frames 0..n of one configuration, (n + 1, 4, 4), drawn as
    small red-green-blue axis triads at ``/world/arm/frames``."""


@dataclass(frozen=True)
class Layout:
    """Which signals play which role in the viewer layout; any field may be None.

    ``q``, ``q_d``, ``tau``, ``theta_hat`` name signals (``"block.port"``); ``theta_true`` is the
    true parameter vector shown next to ``theta_hat``; ``n_joints`` defaults to the size of ``q``.
    """

    n_joints: int | None = None
    q: str | None = None
    q_d: str | None = None
    tau: str | None = None
    theta_hat: str | None = None
    V: str | None = None          # a Lyapunov function, drawn beside the torques
    theta_true: Any = None
    theta_names: Sequence[str] | None = None
    arm: Arm | None = None


@dataclass
class _Entity:
    path: str
    column: int              # column of the row buffer
    name: str                # series name in the legend
    color: tuple[int, int, int, int] | None = None
    width: float | None = None


@dataclass
class _Plan:
    """Everything derived once from signals and layout: columns, entities, views."""

    slices: dict[str, slice]
    width: int
    entities: list[_Entity]
    n_joints: int = 0
    q: slice | None = None
    q_d: slice | None = None
    e_paths: list[str] = field(default_factory=list)
    theta_true: np.ndarray | None = None
    theta_true_paths: list[str] = field(default_factory=list)
    arm_q: slice | None = None


def check_connect(url: str, timeout: float = 3.0) -> None:
    """Refuse a ``--connect`` URL that is not a Rerun gRPC URL, or where nothing listens (a TCP
    connect within ``timeout`` s), instead of many seconds of flush time-outs at the end."""
    from urllib.parse import urlsplit

    import socket

    example = "expected a viewer URL like rerun+http://127.0.0.1:9876/proxy"
    try:
        u = urlsplit(url)
        host, port = u.hostname, u.port
    except ValueError as exc:
        raise UserError(f"--connect {url!r}: {example} ({exc})") from None
    if u.scheme not in ("rerun", "rerun+http", "rerun+https") or not host or u.path != "/proxy":
        raise UserError(f"--connect {url!r}: {example}")
    port = port or (443 if u.scheme == "rerun+https" else 9876)
    try:
        socket.create_connection((host, port), timeout=timeout).close()
    except OSError as exc:
        raise UserError(f"--connect {url}: no viewer listens at {host}:{port} "
                        f"({exc.strerror or exc}); start one with 'rerun' or use --spawn") from None


def check_spawn() -> None:
    """Refuse ``--spawn`` where no viewer can open, before anything is written: on Linux without
    a display the viewer binds its port and exits at once, and every send then times out."""
    import os
    import shutil

    if (sys.platform.startswith("linux")
            and not any(os.environ.get(v) for v in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET"))):
        raise UserError("--spawn: no display here (DISPLAY and WAYLAND_DISPLAY are unset), so the "
                        "Rerun viewer cannot open a window; open the .rrd with 'rerun FILE' where "
                        "there is one, or stream to a viewer elsewhere with --connect URL")
    if shutil.which("rerun") is None:
        raise UserError("--spawn: the Rerun viewer 'rerun' is not on PATH (it comes with the "
                        "rerun-sdk package); install it or use --connect URL")


def _listening(port: int, timeout: float) -> bool:
    import socket

    try:
        socket.create_connection(("127.0.0.1", port), timeout=timeout).close()
        return True
    except OSError:
        return False


def _escape(part: str) -> str:
    """One entity-path part: Rerun's escaping (a backslash before any special character)."""
    return re.sub(r"([^\w\-.])", r"\\\1", part)


# Subpackages that ``import rerun`` executes although a run never uses them (the catalog client,
# the experimental viewer API, the server, URDF import, the RRD reader of read_scalars): loaded
# lazily, on first use, they take about 40 ms off the import (rerun 0.41).
_RERUN_UNUSED = frozenset({"rerun.catalog", "rerun.experimental", "rerun.server", "rerun.urdf",
                           "rerun.chunk"})


class _LazyRerunParts:
    """A meta-path finder, installed only while rerun is first imported, that gives the
    subpackages of ``_RERUN_UNUSED`` a lazy loader (:class:`importlib.util.LazyLoader`)."""

    def find_spec(self, name: str, path: Any = None, target: Any = None) -> Any:
        if name not in _RERUN_UNUSED:
            return None
        import importlib.machinery
        import importlib.util

        spec = importlib.machinery.PathFinder.find_spec(name, path)
        if spec is None or not hasattr(spec.loader, "exec_module"):
            return spec
        spec.loader = importlib.util.LazyLoader(spec.loader)
        return spec


def _rr() -> Any:
    rerun = sys.modules.get("rerun")
    if rerun is not None:
        return rerun
    finder = _LazyRerunParts()
    sys.meta_path.insert(0, finder)
    try:
        import rerun
    finally:
        sys.meta_path.remove(finder)
    return rerun


# ----------------------------------------------------------------------------------------------
# The log


class RunLog:
    """Logs one run to an ``.rrd`` file and/or a viewer, through its own ``rr.RecordingStream``.

    Parameters
    ----------
    signals
        The logged signals, in the order of the values given to :meth:`append`.
    layout
        Roles of the signals for the derived entities and the viewer layout (optional).
    path
        ``.rrd`` file to write (parent directories are created); ``None`` for no file.
    spawn
        Start a viewer (``rerun`` on PATH, listening on ``viewer_port``) and stream to it, in
        addition to the file; an already running viewer on that port is used instead.
    connect
        URL of a running viewer (``rerun+http://127.0.0.1:9876/proxy``) to stream to.
    recording_name, application_id
        Shown in the viewer; recordings of one application share their layout there.
    chunk_rows
        Rows buffered before a chunk is sent (memory is ``chunk_rows * width * 8`` bytes).
    metadata
        Parameters of the run, stored as recording properties and shown in ``/scenario``.
    scenario_text, scenario_file
        Text of the scenario file (and its name), shown in ``/scenario``.
    arm_fps
        At most this many 3D arm frames per simulated second.
    footer
        Write the RRD footer (a manifest of every chunk, for fast random access and
        ``rerun rrd verify``). Rerun keeps that manifest in memory until the file is closed,
        about 1 kB per chunk sent (one chunk per entity per ``chunk_rows`` rows): 20 signals at
        1 kHz with 2000-row chunks add about 40 MB per simulated hour. ``footer=False`` keeps the
        memory flat for very long runs; ``rerun rrd optimize`` adds the footer afterwards.

    With no ``path``, no ``spawn`` and no ``connect`` the log is disabled: nothing is written,
    rerun is not imported and :meth:`append` does nothing.
    """

    def __init__(self, signals: Sequence[Signal], *, layout: Layout | None = None,
                 path: str | Path | None = None, spawn: bool = False, connect: str | None = None,
                 recording_name: str = "run", application_id: str = "cosim",
                 chunk_rows: int = 2000, metadata: Mapping[str, Any] | None = None,
                 scenario_text: str | None = None, scenario_file: str | None = None,
                 arm_fps: float = 60.0, footer: bool = True, viewer_port: int = 9876) -> None:
        self.signals = list(signals)
        self.viewer_port = int(viewer_port)
        self.layout = layout or Layout()
        self.path = Path(path) if path is not None else None
        self.recording_name = recording_name
        self.chunk_rows = int(chunk_rows)
        if self.chunk_rows < 1:
            raise UserError(f"chunk_rows must be >= 1, got {chunk_rows}")
        if not arm_fps > 0:
            raise UserError(f"arm_fps must be > 0, got {arm_fps}")
        self.arm_fps = float(arm_fps)
        self.footer = bool(footer)
        self.enabled = bool(self.path is not None or spawn or connect)
        self.rows = 0                 # rows sent so far
        self._t_sent = math.nan       # time of the last row sent
        self._closed = False
        self._plan = _plan(self.signals, self.layout)
        self.width = self._plan.width
        self.slices = self._plan.slices
        self._t = np.empty(self.chunk_rows)
        self._buf = np.empty((self.chunk_rows, max(self.width, 1)))
        self._n = 0
        self._last_frame: int | None = None    # arm frame index of the last arm frame logged
        self._last_row: np.ndarray | None = None
        self._last_row_sent = True
        self._flush_timeout = 30.0
        self.rec: Any = None
        self._active = self.enabled     # append() records rows
        self._fast = False              # append() may take the one-concatenate path
        if not self.enabled:
            return
        self._arm_base, self._reach = self._check_fk() if self._plan.arm_q is not None else (None, 1.0)
        self.rec = self._open(spawn=spawn, connect=connect, application_id=application_id,
                              metadata=metadata, scenario_text=scenario_text,
                              scenario_file=scenario_file)

    @property
    def t_last(self) -> float:
        """Time of the last row recorded (NaN before the first)."""
        return float(self._t[self._n - 1]) if self._n else self._t_sent

    @classmethod
    def disabled(cls, signals: Sequence[Signal] = ()) -> RunLog:
        """A log that writes nothing and costs one no-op call per :meth:`append`."""
        return cls(signals)

    # -- per step --------------------------------------------------------------------------------
    def append(self, t: float, values: Sequence[Any]) -> None:
        """Record one row: ``values[k]`` (a 1-D array, or a float for a size-1 signal) per signal.

        The first row is checked signal by signal; later rows take one ``np.concatenate`` into
        the chunk buffer when every value is a 1-D array (else a loop over the signals). Safe to
        bind once (``app = log.append``). Does nothing on a disabled log; raises once closed.
        """
        if not self._active:
            if self._closed:
                raise CosimError(f"run log '{self.recording_name}' is closed")
            return
        i = self._n
        if self._fast:
            try:
                np.concatenate(values, out=self._buf[i])
            except (ValueError, TypeError):  # a float or a wrong size: check signal by signal
                self._fill_checked(i, values)
        else:
            self._fill_checked(i, values)
            self._fast = all(isinstance(v, np.ndarray) and v.ndim == 1 for v in values)
        self._t[i] = t
        self._n = i + 1
        if self._n == self.chunk_rows:
            self._send_chunk()

    def _fill_checked(self, i: int, values: Sequence[Any]) -> None:
        if len(values) != len(self.signals):
            raise CosimError(f"run log: {len(values)} values for {len(self.signals)} signals")
        row = self._buf[i]
        for s, sl, v in zip(self.signals, self._plan.slices.values(), values):
            v = np.asarray(v, dtype=float).reshape(-1)
            if v.size != s.size:
                raise CosimError(f"run log: signal '{s.name}' has {v.size} values, expected {s.size}")
            row[sl] = v

    def write(self, t: np.ndarray, data: np.ndarray) -> None:
        """Record a whole chunk: ``t`` (N,), ``data`` (N, width) with columns in signal order.

        This is the sink protocol of the master's recorder (no per-step cost here); rows
        already appended go first.
        """
        if not self.enabled:
            return
        if self._closed:
            raise CosimError(f"run log '{self.recording_name}' is closed")
        t = np.asarray(t, dtype=float).reshape(-1)
        data = np.asarray(data, dtype=float)
        if data.ndim != 2 or data.shape[0] != t.size or data.shape[1] < self.width:
            raise CosimError(f"run log: write() expects data of shape ({t.size}, {self.width}), "
                             f"got {data.shape}")
        if self._n:
            self._send_chunk()
        if t.size:
            self._send(t, data[:, :self.width])
            self._t_sent = float(t[-1])

    # -- events and end --------------------------------------------------------------------------
    def event(self, t: float, text: str, level: str = "INFO") -> None:
        """Log a text entry to ``/events`` at simulated time ``t`` (level INFO, WARN, ERROR...)."""
        if self.enabled and not self._closed:
            self._event(t, text, level)

    def _event(self, t: float, text: str, level: str) -> None:
        rr = _rr()
        lvl = _LEVELS.get(str(level).lower(), str(level).upper())
        self.rec.set_time(SIM_TIME, duration=_ns(t))
        self.rec.log("/events", rr.TextLog(text, level=lvl))

    def flush(self) -> None:
        """Send the rows buffered so far (a partial chunk) and wait until they are written."""
        if not self.enabled or self._closed:
            return
        if self._n:
            self._send_chunk()
        self._wait()

    def close(self, status: str | None = None) -> None:
        """Send the buffered rows, log an end event, flush and close the file. Idempotent.

        Safe to call after an error or a KeyboardInterrupt: the file holds every row appended.
        ``status`` replaces the default end event ("run log closed at t = ...") and is logged
        as a warning.
        """
        if self._closed:
            return
        self._closed = True
        self._active = False
        if not self.enabled:
            return
        try:
            t_end = self.t_last if math.isfinite(self.t_last) else 0.0
            if self._n:
                self._send_chunk()
            self._send_last_arm_frame()
            self._event(t_end, status or f"run log closed at t = {t_end:.6g} s after {self.rows} rows",
                        "INFO" if status is None else "WARN")
        finally:
            try:
                self._wait()
            finally:
                self.rec.disconnect()   # finalizes the file (footer) and closes it

    def __enter__(self) -> RunLog:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        status = None
        if exc_type is not None:
            what = "interrupted" if issubclass(exc_type, KeyboardInterrupt) else "failed"
            t = self.t_last if math.isfinite(self.t_last) else 0.0
            status = f"run {what} at t = {t:.6g} s: {exc_type.__name__}: {exc}".rstrip(": ")
        self.close(status)

    # -- internals -------------------------------------------------------------------------------
    def _open(self, *, spawn: bool, connect: str | None, application_id: str,
              metadata: Mapping[str, Any] | None, scenario_text: str | None,
              scenario_file: str | None) -> Any:
        rr = _rr()
        rec = rr.RecordingStream(application_id, send_properties=True)
        rec.set_log_time_enabled(False)
        rec.set_log_tick_enabled(False)
        sinks: list[Any] = []
        if spawn:
            port = self.viewer_port
            # the recording must be passed: without a global recording rerun ignores the call
            rr.spawn(port=port, connect=False, recording=rec)
            if not _listening(port, 2.0):  # rerun only warns, then every flush times out
                raise UserError(f"--spawn: the Rerun viewer did not start (nothing listens on port "
                                f"{port}); run 'rerun' by hand to see why, or use --connect URL")
            connect = connect or f"rerun+http://127.0.0.1:{port}/proxy"
        if connect:
            sinks.append(rr.GrpcSink(connect))
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(self.path, write_footer=self.footer))
        rec.set_sinks(*sinks)
        rec.send_recording_name(self.recording_name)
        rec.send_blueprint(_blueprint(self._plan, self.signals, self.layout, arm_base=self._arm_base,
                                      reach=self._reach), make_active=True, make_default=True)
        self.rec = rec
        self._log_static(metadata, scenario_text, scenario_file)
        rec.set_time(SIM_TIME, duration=0.0)
        rec.log("/events", rr.TextLog(f"run '{self.recording_name}' started", level="INFO"))
        if connect:
            # What listens there must be a Rerun viewer: a proxy or another server accepts the
            # connection, then fails every send (and the run's last flush waits half a minute).
            try:
                rec.flush(timeout_sec=3.0)
            except Exception as exc:  # noqa: BLE001 - rerun raises RuntimeError, or its own
                rec.disconnect()
                what = "--spawn: the spawned viewer" if spawn else f"--connect {connect}: what listens there"
                raise UserError(f"{what} does not answer as a Rerun viewer ({exc})") from None
        return rec

    def _log_static(self, metadata: Mapping[str, Any] | None, scenario_text: str | None,
                    scenario_file: str | None) -> None:
        rr, rec, p = _rr(), self.rec, self._plan
        rec.log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for ent in p.entities:
            rec.log(ent.path, rr.SeriesLines(names=ent.name, colors=ent.color, widths=ent.width),
                    static=True)
        for i, path in enumerate(p.e_paths):
            rec.log(path, rr.SeriesLines(names=f"e[{i + 1}]", colors=_color(i), widths=1.5),
                    static=True)
        names = self._theta_names()
        for i, path in enumerate(p.theta_true_paths):
            rec.log(path, rr.SeriesLines(names=f"{names[i]} true", colors=(*_REF_COLOR, 255), widths=2.0),
                    static=True)
        if p.arm_q is not None:
            r = 0.015 * self._reach
            rec.log("/world/arm", rr.LineStrips3D.from_fields(radii=r, colors=(255, 170, 60)),
                    rr.Points3D.from_fields(radii=1.8 * r, colors=(240, 240, 240)), static=True)
            if p.q_d is not None and p.q_d.stop - p.q_d.start == p.arm_q.stop - p.arm_q.start:
                rec.log("/world/arm_d", rr.LineStrips3D.from_fields(radii=0.5 * r, colors=(160, 160, 160, 110)),
                        rr.Points3D.from_fields(radii=0.9 * r, colors=(160, 160, 160, 110)), static=True)
        flat = _flatten(metadata or {})
        if flat:
            rec.send_property("cosim", rr.AnyValues(**{k: v for k, v in flat.items()}))
        rec.log("/scenario", rr.TextDocument(_scenario_markdown(self.recording_name, flat, scenario_text,
                                                                scenario_file, self.signals),
                                             media_type=rr.MediaType.MARKDOWN), static=True)

    def _theta_names(self) -> list[str]:
        p, lay = self._plan, self.layout
        k = len(p.theta_true_paths)
        given = list(lay.theta_names or ())
        return [given[i] if i < len(given) else f"theta[{i + 1}]" for i in range(k)]

    def _check_fk(self) -> tuple[np.ndarray, float]:
        """Call fk once on q = 0 to fail early on a bad shape; returns the base and the reach."""
        arm, n = self.layout.arm, self._plan.arm_q.stop - self._plan.arm_q.start
        try:
            pts = np.asarray(arm.fk(np.zeros((1, n))), dtype=float)
        except Exception as exc:  # noqa: BLE001 - re-raised with context
            raise UserError(f"run log: arm fk failed on q = 0: {exc}") from exc
        if pts.ndim != 3 or pts.shape[0] != 1 or pts.shape[2] != 3 or pts.shape[1] < 2:
            raise UserError(f"run log: arm fk must return shape (N, n_points >= 2, 3), got {pts.shape}")
        seg = float(np.linalg.norm(np.diff(pts[0], axis=0), axis=1).sum())
        return pts[0, 0], (seg if seg > 0 and math.isfinite(seg) else 1.0)

    def _send_chunk(self) -> None:
        n = self._n
        self._send(self._t[:n], self._buf[:n, :self.width])
        self._n = 0                 # after the send: rows interrupted mid-send are sent again
        self._t_sent = float(self._t[n - 1])

    def _wait(self) -> None:
        """Wait until what was sent reached the sinks (bounded; a stalled viewer stops the waits)."""
        try:
            self.rec.flush(timeout_sec=self._flush_timeout)
        except Exception as exc:  # noqa: BLE001 - a slow sink must not stop the run
            if self._flush_timeout > 0:
                import warnings

                warnings.warn(f"run log '{self.recording_name}': flush timed out ({exc}); "
                              "no longer waiting for the sinks", RuntimeWarning, stacklevel=3)
            self._flush_timeout = 0.0

    def _send(self, t: np.ndarray, data: np.ndarray) -> None:
        rr, rec, p = _rr(), self.rec, self._plan
        n = t.size
        times = [rr.TimeColumn(SIM_TIME, duration=_ns_array(t))]
        cols = np.ascontiguousarray(data.T)
        desc = rr.Scalars.descriptor_scalars()
        for ent in p.entities:
            rr.send_columns(ent.path, indexes=times,
                            columns=[rr.ComponentColumn(desc, rr.components.ScalarBatch(cols[ent.column]))],
                            recording=rec, strict=True)
        if p.e_paths:
            e = cols[p.q] - cols[p.q_d]
            for i, path in enumerate(p.e_paths):
                rr.send_columns(path, indexes=times,
                                columns=[rr.ComponentColumn(desc, rr.components.ScalarBatch(e[i]))],
                                recording=rec, strict=True)
        if p.theta_true is not None:
            ends = [rr.TimeColumn(SIM_TIME, duration=_ns_array(t[[0, n - 1]]))]
            for i, path in enumerate(p.theta_true_paths):
                rr.send_columns(path, indexes=ends,
                                columns=[rr.ComponentColumn(desc, rr.components.ScalarBatch(
                                    np.full(2, p.theta_true[i])))],
                                recording=rec, strict=True)
        if p.arm_q is not None:
            self._send_arm(t, data)
        self.rows += n
        # Written through before returning: what was sent survives a kill of the process.
        self._wait()

    def _send_arm(self, t: np.ndarray, data: np.ndarray) -> None:
        frame = np.floor(t * self.arm_fps + 1e-9).astype(np.int64)
        keep = np.empty(t.size, dtype=bool)
        keep[0] = self._last_frame is None or frame[0] != self._last_frame
        keep[1:] = frame[1:] != frame[:-1]
        self._last_frame = int(frame[-1])
        # the last row is kept aside so that close() can show the final pose
        self._last_row = np.concatenate([[t[-1]], data[-1]])
        self._last_row_sent = bool(keep[-1])
        idx = np.flatnonzero(keep)
        if idx.size:
            self._send_arm_rows(t[idx], data[idx])

    def _send_last_arm_frame(self) -> None:
        if self._plan.arm_q is None or self._last_row_sent or self._last_row is None:
            return
        row = self._last_row
        self._send_arm_rows(row[:1], row[None, 1:])
        self._last_row_sent = True

    def _send_arm_rows(self, t: np.ndarray, data: np.ndarray) -> None:
        rr, rec, p = _rr(), self.rec, self._plan
        times = [rr.TimeColumn(SIM_TIME, duration=_ns_array(t))]
        arms = [("/world/arm", p.arm_q)]
        if p.q_d is not None and p.q_d.stop - p.q_d.start == p.arm_q.stop - p.arm_q.start:
            arms.append(("/world/arm_d", p.q_d))
        for path, sl in arms:
            try:
                pts = np.asarray(self.layout.arm.fk(data[:, sl]), dtype=np.float32)
                n_frames, n_points = pts.shape[0], pts.shape[1]
                if pts.shape != (t.size, n_points, 3):
                    raise ValueError(f"fk returned shape {pts.shape} for {t.size} frames")
            except Exception as exc:  # noqa: BLE001 - the animation must not stop the run
                self._event(float(t[0]), f"arm animation stopped: fk failed: {exc}", "WARN")
                p.arm_q = None
                return
            rr.send_columns(path, indexes=times,
                            columns=[*rr.LineStrips3D.columns(strips=pts),
                                     *rr.Points3D.columns(positions=pts.reshape(-1, 3)).partition(
                                         np.full(n_frames, n_points))],
                            recording=rec, strict=True)
            if path == "/world/arm" and self.layout.arm.frames is not None:
                self._send_frames(times, data[:, sl], pts)

    def _send_frames(self, times, q: np.ndarray, pts: np.ndarray) -> None:
        """Link frames from forward kinematics as axis triads (x red, y green, z blue)."""
        rr = _rr()
        try:
            F = np.stack([np.asarray(self.layout.arm.frames(qi), dtype=float) for qi in q])
            if F.ndim != 4 or F.shape[2:] != (4, 4):
                raise ValueError(f"frames returned shape {F.shape[1:]}, expected (n + 1, 4, 4)")
        except Exception as exc:  # noqa: BLE001 - drawing must not stop the run
            self._event(0.0, f"link frames not drawn: {exc}", "WARN")
            self.layout = dataclasses.replace(self.layout, arm=dataclasses.replace(self.layout.arm, frames=None))
            return
        N, m = F.shape[:2]
        reach = float(np.linalg.norm(pts[0] - pts[0, :1], axis=1).max()) or 1.0
        scale = 0.12 * reach
        origins = np.repeat(F[:, :, :3, 3], 3, axis=1)                      # (N, 3m, 3)
        vectors = (scale * np.swapaxes(F[:, :, :3, :3], 2, 3)).reshape(N, 3 * m, 3)  # columns = axes
        colors = np.tile(np.array([[230, 60, 60], [60, 200, 60], [70, 110, 240]], np.uint8), (m, 1))
        rr.send_columns("/world/arm/frames", indexes=times,
                        columns=[*rr.Arrows3D.columns(origins=origins.reshape(-1, 3).astype(np.float32),
                                                      vectors=vectors.reshape(-1, 3).astype(np.float32),
                                                      colors=np.tile(colors, (N, 1))).partition(np.full(N, 3 * m))],
                        recording=self.rec, strict=True)


def _ns(t: float) -> np.timedelta64:
    return np.timedelta64(int(round(float(t) * 1e9)), "ns")


def _ns_array(t: np.ndarray) -> np.ndarray:
    return np.rint(np.asarray(t, dtype=float) * 1e9).astype(np.int64).view("timedelta64[ns]")


# ----------------------------------------------------------------------------------------------
# Planning: columns, entities, derived signals


def _plan(signals: Sequence[Signal], layout: Layout) -> _Plan:
    slices: dict[str, slice] = {}
    col = 0
    for s in signals:
        if s.name in slices:
            raise UserError(f"run log: signal '{s.name}' is listed twice")
        slices[s.name] = slice(col, col + int(s.size))
        col += int(s.size)

    def role(name: str | None, what: str) -> slice | None:
        if name is None:
            return None
        if name not in slices:
            raise UserError(f"run log: layout.{what} names '{name}', which is not a logged signal "
                            f"(signals: {', '.join(slices) or 'none'})")
        return slices[name]

    q, q_d = role(layout.q, "q"), role(layout.q_d, "q_d")
    tau, theta_hat = role(layout.tau, "tau"), role(layout.theta_hat, "theta_hat")
    role(layout.V, "V")
    arm_q = role(layout.arm.q, "arm.q") if layout.arm is not None else None
    n_joints = layout.n_joints or (q.stop - q.start if q is not None else 0)

    styles: dict[int, tuple[Any, float]] = {}
    for sl, kind in ((q, "q"), (q_d, "q_d"), (tau, "tau"), (theta_hat, "theta")):
        if sl is None:
            continue
        for i in range(sl.stop - sl.start):
            styles[sl.start + i] = ((_REF_COLOR + (255,)) if kind == "q_d" else _color(i),
                                         1.5 if kind == "q_d" else 2.0)
    names = list(layout.theta_names or ())
    entities: list[_Entity] = []
    for s in signals:
        sl = slices[s.name]
        for i in range(s.size):
            c = sl.start + i
            nm = s.port if s.size == 1 else f"{s.port}[{i + 1}]"
            if s.name == layout.theta_hat and i < len(names):
                nm = f"{names[i]} estimate"
            color, width = styles.get(c, (None, None))
            entities.append(_Entity(f"/{_escape(s.block)}/{_escape(s.port)}/{i + 1}", c, nm, color, width))

    plan = _Plan(slices=slices, width=col, entities=entities, n_joints=n_joints, arm_q=arm_q)
    if q is not None and q_d is not None:
        if q.stop - q.start != q_d.stop - q_d.start:
            raise UserError(f"run log: layout.q ('{layout.q}') and layout.q_d ('{layout.q_d}') differ in size")
        plan.q, plan.q_d = q, q_d
        plan.e_paths = [f"/tracking/e/{i + 1}" for i in range(q.stop - q.start)]
    if layout.theta_true is not None:
        theta = np.asarray(layout.theta_true, dtype=float).reshape(-1)
        if theta_hat is not None and theta.size != theta_hat.stop - theta_hat.start:
            raise UserError(f"run log: layout.theta_true has {theta.size} values, "
                            f"'{layout.theta_hat}' has {theta_hat.stop - theta_hat.start}")
        block = layout.theta_hat.split(".", 1)[0] if layout.theta_hat else "parameters"
        plan.theta_true = theta
        plan.theta_true_paths = [f"/{_escape(block)}/theta_true/{i + 1}" for i in range(theta.size)]
    return plan


# ----------------------------------------------------------------------------------------------
# Blueprint


def _blueprint(plan: _Plan, signals: Sequence[Signal], layout: Layout, *,
               arm_base: np.ndarray | None = None, reach: float = 1.0) -> Any:
    """The viewer layout: joints, errors and torques on the left; arm, parameters, tabs right."""
    import rerun.blueprint as rrb

    unit = {s.name: s.unit for s in signals}

    def path(name: str, i: int | str) -> str:
        b, p = name.split(".", 1)
        return f"/{_escape(b)}/{_escape(p)}/{i}"

    def units(name: str | None) -> str:
        u = unit.get(name or "", "")
        return f" [{u}]" if u else ""

    def ts(name: str, contents: Any, legend: bool = True) -> Any:
        return rrb.TimeSeriesView(name=name, contents=contents,
                                  plot_legend=rrb.PlotLegend(corner="RightBottom", visible=legend))

    joints: list[Any] = []
    if layout.q is not None:
        nq = plan.slices[layout.q].stop - plan.slices[layout.q].start
        for i in range(1, min(nq, plan.n_joints or nq) + 1):
            contents = [path(layout.q, i)] + ([path(layout.q_d, i)] if layout.q_d else [])
            title = f"Joint {i}: q[{i}]" + (f" vs q_d[{i}]" if layout.q_d else "") + units(layout.q)
            joints.append(ts(title, contents))
    lower: list[Any] = []          # errors and torques, under the joints
    if plan.e_paths:
        lower.append(ts("Tracking error e = q - q_d" + units(layout.q), "/tracking/e/**"))
    if layout.tau is not None:
        lower.append(ts(f"Joint torques {layout.tau.split('.', 1)[1]}" + units(layout.tau),
                        path(layout.tau, "**")))
    if layout.V is not None:
        lower.append(ts("Lyapunov function V (true parameters)", path(layout.V, "**"), legend=False))
    params: list[Any] = []
    if layout.theta_hat is not None:
        k = plan.slices[layout.theta_hat].stop - plan.slices[layout.theta_hat].start
        b, p = layout.theta_hat.split(".", 1)
        names = list(layout.theta_names or ())
        names += [f"{p}[{i + 1}]" for i in range(len(names), k)]
        true = bool(plan.theta_true_paths)
        if k <= 6:   # one small plot per parameter: readable without a legend
            for i in range(k):
                contents = [path(layout.theta_hat, i + 1)]
                if true:
                    contents.append(plan.theta_true_paths[i])
                params.append(ts(f"{names[i]}: estimate" + (" vs true (grey)" if true else ""),
                                 contents, legend=False))
        else:
            contents = [path(layout.theta_hat, "**")]
            if true:
                contents.append(f"/{_escape(b)}/theta_true/**")
            params.append(ts(f"Parameter estimates {p}" + (" vs true values" if true else ""), contents))
    arm = None
    if plan.arm_q is not None:
        base = np.zeros(3) if arm_base is None else np.asarray(arm_base, dtype=float)
        arm = rrb.Spatial3DView(
            name="Arm (press play to animate)", origin="/world",
            line_grid=rrb.LineGrid3D(visible=True, spacing=_nice_spacing(reach)),
            background=rrb.BackgroundKind.GradientDark,
            eye_controls=rrb.EyeControls3D(position=base + reach * np.array([0.45, -0.95, 0.85]),
                                           look_target=base, eye_up=(0.0, 0.0, 1.0)))

    blocks: list[str] = []
    for s in signals:
        if s.block not in blocks:
            blocks.append(s.block)
    tabs = rrb.Tabs(rrb.TextLogView(name="Events", origin="/events"),
                    rrb.TextDocumentView(name="Scenario", origin="/scenario"),
                    *[rrb.TimeSeriesView(name=f"{b}: all outputs", origin=f"/{_escape(b)}") for b in blocks],
                    active_tab=0)

    def grid(views: list[Any], columns: int) -> Any:
        return views[0] if len(views) == 1 else rrb.Grid(*views, grid_columns=columns)

    left: list[Any] = []
    if joints:
        left.append(grid(joints, 2 if len(joints) <= 4 else 3))
    if lower:
        left.append(rrb.Horizontal(*lower))
    right: list[Any] = []
    shares: list[float] = []
    if arm is not None:
        right.append(arm)
        shares.append(4)
    if params:
        right.append(grid(params, 2 if len(params) > 1 else 1))
        shares.append(4)
    if not left and not right:      # no roles: every block's outputs
        left = [grid([rrb.TimeSeriesView(name=b, origin=f"/{_escape(b)}") for b in blocks], 2)] if blocks else []
    right.append(tabs)
    shares.append(2.5)
    if left:
        left_c = rrb.Vertical(*left, row_shares=[3, 2][:len(left)]) if len(left) > 1 else left[0]
        root = rrb.Horizontal(left_c, rrb.Vertical(*right, row_shares=shares), column_shares=[3, 2])
    else:
        root = rrb.Vertical(*right, row_shares=shares)
    return rrb.Blueprint(root, rrb.BlueprintPanel(state="collapsed"),
                         rrb.SelectionPanel(state="collapsed"),
                         rrb.TimePanel(timeline=SIM_TIME, state="collapsed"),
                         auto_views=False)


def _nice_spacing(reach: float) -> float:
    """A 1-2-5 grid spacing giving about 5 lines over the arm's reach."""
    raw = max(reach, 1e-6) / 5
    mag = 10 ** math.floor(math.log10(raw))
    return float(next(m * mag for m in (1, 2, 5, 10) if m * mag >= raw))


# ----------------------------------------------------------------------------------------------
# Metadata


def _flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(_flatten(v, key + "."))
        elif isinstance(v, (str, bool, int, float, np.integer, np.floating)):
            out[key] = v
        elif v is None:
            out[key] = "None"
        else:
            try:
                a = np.asarray(v, dtype=float)
                out[key] = a.reshape(-1) if a.ndim else float(a)
            except (TypeError, ValueError):
                out[key] = str(v)
    return out


def _scenario_markdown(name: str, flat: Mapping[str, Any], text: str | None, file: str | None,
                       signals: Sequence[Signal]) -> str:
    lines = [f"# {name}", ""]
    if flat:
        lines += ["## Parameters", "", "| name | value |", "| --- | --- |"]
        for k, v in flat.items():
            val = np.array2string(v, precision=6, separator=", ") if isinstance(v, np.ndarray) else str(v)
            lines.append(f"| `{k}` | {val.replace('|', '/')} |")
        lines.append("")
    if signals:
        lines += ["## Signals", "", "| signal | size | unit |", "| --- | --- | --- |"]
        lines += [f"| `{s.name}` | {s.size} | {s.unit} |" for s in signals]
        lines.append("")
    if text is not None:
        lang = {".yaml": "yaml", ".yml": "yaml", ".toml": "toml", ".json": "json"}.get(
            Path(file).suffix.lower(), "") if file else ""
        lines += [f"## Scenario file{f' `{file}`' if file else ''}", "", f"```{lang}", text.rstrip("\n"), "```", ""]
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------
# Reading back (tests, tools)


def read_scalars(path: str | Path, entity: str) -> tuple[np.ndarray, np.ndarray]:
    """Times (s) and values of one scalar entity of an ``.rrd`` file, sorted by time.

    Uses Rerun's own reader (``rerun.chunk.RrdReader``); meant for tests and small files.
    """
    rr = _rr()
    ts, vs = [], []
    for chunk in rr.chunk.RrdReader(path).stream():
        if chunk.entity_path != entity or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        names = batch.schema.names
        if SIM_TIME not in names or "Scalars:scalars" not in names:
            continue
        ts.append(batch.column(names.index(SIM_TIME)).cast("int64").to_numpy())
        vals = batch.column(names.index("Scalars:scalars"))
        vs.append(vals.flatten().to_numpy(zero_copy_only=False))
    if not ts:
        return np.empty(0), np.empty(0)
    t, v = np.concatenate(ts) * 1e-9, np.concatenate(vs)
    order = np.argsort(t, kind="stable")
    return t[order], v[order]
