"""The Rerun recording of a run: one ``rr.RecordingStream``, its sinks (file, viewer), the rows
sent as columns (``send_columns``) chunk by chunk, flushing, events and the scenario document.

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

import math
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from ..errors import CosimError, UserError
from .arm import ArmPoses, arm_styles, camera, check_fk, ns_array, send_poses
from .layout import blueprint
from .spec import SIM_TIME, TRUE_COLOR, Layout, Signal, color, plan

_LEVELS = {"trace": "TRACE", "debug": "DEBUG", "info": "INFO", "warn": "WARN", "warning": "WARN",
           "error": "ERROR", "critical": "CRITICAL"}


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
        What the viewer shows beyond every signal: tracked pairs, efforts, estimates, panels, the arm.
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
    t_span
        The run's expected length (s): true values are drawn as markers every ``t_span / 40``
        (else at the ends of each chunk).
    footer
        Write the RRD footer (a manifest of every chunk, for fast random access and
        ``rerun rrd verify``). Rerun keeps that manifest in memory until the file is closed,
        about 1 kB per chunk sent (one chunk per entity per ``chunk_rows`` rows): 20 signals at
        1 kHz with 2000-row chunks add about 40 MB per simulated hour. ``footer=False`` keeps the
        memory flat for very long runs; ``rerun rrd optimize`` adds the footer afterwards.
    arm_view
        ``(camera, reach)`` of the 3D arm when its poses are computed elsewhere and given to
        :meth:`draw` (``layout.arm.fk`` is None: the log's writer process, which has no fk).

    With no ``path``, no ``spawn`` and no ``connect`` the log is disabled: nothing is written,
    rerun is not imported and :meth:`append` does nothing.
    """

    def __init__(self, signals: Sequence[Signal], *, layout: Layout | None = None,
                 path: str | Path | None = None, spawn: bool = False, connect: str | None = None,
                 recording_name: str = "run", application_id: str = "cosim",
                 chunk_rows: int = 2000, metadata: Mapping[str, Any] | None = None,
                 scenario_text: str | None = None, scenario_file: str | None = None,
                 arm_fps: float = 60.0, footer: bool = True, viewer_port: int = 9876,
                 t_span: float | None = None,
                 arm_view: tuple[Mapping[str, Any], float] | None = None) -> None:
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
        self._plan = plan(self.signals, self.layout)
        self.width = self._plan.width
        self.slices = self._plan.slices
        self._t = np.empty(self.chunk_rows)
        self._buf = np.empty((self.chunk_rows, max(self.width, 1)))
        self._n = 0
        self._marker_dt = t_span / 40 if t_span and t_span > 0 and math.isfinite(t_span) else None
        self._marks = 0                 # true-value markers sent so far (at k * marker_dt)
        self._padded = False
        self._arm: ArmPoses | None = None
        self._flush_timeout = 30.0
        self._viewer = bool(spawn or connect)   # a sink that may be slow without being broken
        self._broken = False                    # the file cannot be written
        self.rec: Any = None
        self._active = self.enabled     # append() records rows
        self._fast = False              # append() may take the one-concatenate path
        if not self.enabled:
            return
        self._camera, self._reach = None, 1.0
        if self._plan.arm_q is not None:
            if self.layout.arm.fk is None:
                if arm_view is None:
                    raise UserError("run log: an arm without fk needs arm_view (camera, reach)")
                self._camera, self._reach = dict(arm_view[0]), float(arm_view[1])
            else:
                base, self._reach, pts = check_fk(self.layout.arm, self._plan.arm_q.stop - self._plan.arm_q.start)
                self._camera = camera(base, self._reach, pts)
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

    def draw(self, poses: Mapping[str, Any]) -> None:
        """Send arm poses computed elsewhere (:meth:`cosim.log.arm.ArmPoses.poses`)."""
        if self.enabled and not self._closed:
            send_poses(_rr(), self.rec, poses)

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
            if self._arm is not None and (last := self._arm.last()) is not None:
                send_poses(_rr(), self.rec, last)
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
        rec.send_blueprint(blueprint(self._plan, self.signals, self.layout, camera=self._camera,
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
        for pt in p.tracks:
            for i, path in enumerate(pt.paths):
                rec.log(path, rr.SeriesLines(names=f"e[{i + 1}]", colors=color(i), widths=1.5), static=True)
        for pe in p.estimates:
            for i, path in enumerate(pe.true_paths):
                rec.log(path, rr.SeriesPoints(names=f"{pe.names[i]} true", colors=TRUE_COLOR,
                                              markers="diamond", marker_sizes=4.0), static=True)
            for i, path in enumerate(pe.pad_paths):
                rec.log(path, rr.SeriesPoints(names=f"{pe.names[i]} (range)", colors=(0, 0, 0, 0),
                                              marker_sizes=0.0), static=True)
        if p.arm_q is not None:
            arm_styles(rr, rec, p, self._reach)
            if self.layout.arm.fk is not None:
                self._arm = ArmPoses(p, self.layout.arm, self._reach, self.arm_fps,
                                     lambda t, text: self._event(t, text, "WARN"))
        flat = _flatten(metadata or {})
        if flat:
            rec.send_property("cosim", rr.AnyValues(**{k: v for k, v in flat.items()}))
        rec.log("/scenario", rr.TextDocument(_scenario_markdown(self.recording_name, flat, scenario_text,
                                                                scenario_file, self.signals),
                                             media_type=rr.MediaType.MARKDOWN), static=True)

    def _send_chunk(self) -> None:
        n = self._n
        self._send(self._t[:n], self._buf[:n, :self.width])
        self._n = 0                 # after the send: rows interrupted mid-send are sent again
        self._t_sent = float(self._t[n - 1])

    def _wait(self) -> None:
        """Wait until what was sent reached the sinks (bounded). A stalled viewer stops the waits;
        a file that cannot be written (disk full, a size limit: rerun's file writer stops, its
        error line naming the OS error, or the flush times out) is an error, raised once."""
        if self._broken:
            return
        try:
            self.rec.flush(timeout_sec=self._flush_timeout)
        except Exception as exc:  # noqa: BLE001 - a slow viewer must not stop the run
            if self.path is not None and (not self._viewer or "file" in str(exc).lower()):
                self._broken = True   # every later row would be lost; closing takes no time
                raise CosimError(f"run log {self.path}: writing the file failed ({exc})") from None
            if self._flush_timeout > 0:
                import warnings

                warnings.warn(f"run log '{self.recording_name}': flush timed out ({exc}); "
                              "no longer waiting for the sinks", RuntimeWarning, stacklevel=3)
            self._flush_timeout = 0.0

    def _send(self, t: np.ndarray, data: np.ndarray) -> None:
        rr, rec, p = _rr(), self.rec, self._plan
        n = t.size
        times = [rr.TimeColumn(SIM_TIME, duration=ns_array(t))]
        cols = np.ascontiguousarray(data.T)
        desc = rr.Scalars.descriptor_scalars()

        def scalars(path: str, index, values: np.ndarray) -> None:
            rr.send_columns(path, indexes=index,
                            columns=[rr.ComponentColumn(desc, rr.components.ScalarBatch(values))],
                            recording=rec, strict=True)

        for ent in p.entities:
            scalars(ent.path, times, cols[ent.column])
        for pt in p.tracks:
            e = cols[pt.actual] - cols[pt.desired]
            for i, path in enumerate(pt.paths):
                scalars(path, times, e[i])
        if not self._padded:
            self._send_pads(t, scalars)
            self._padded = True
        marks = self._true_marks(t)
        if marks.size:
            at = [rr.TimeColumn(SIM_TIME, duration=ns_array(marks))]
            for pe in p.estimates:
                for i, path in enumerate(pe.true_paths):
                    scalars(path, at, np.full(marks.size, pe.true[i]))
        if self._arm is not None and (poses := self._arm.poses(t, data)) is not None:
            send_poses(rr, rec, poses)
        self.rows += n
        # Written through before returning: what was sent survives a kill of the process.
        self._wait()

    def _send_pads(self, t: np.ndarray, scalars) -> None:
        """Two invisible points 10 % above and below each true value, so that the panel's
        automatic range never puts the true value on its border (where an estimate that stays
        below it would leave it, half hidden)."""
        at = [_rr().TimeColumn(SIM_TIME, duration=ns_array(t[[0, -1]]))]
        for pe in self._plan.estimates:
            for i, path in enumerate(pe.pad_paths):
                v = float(pe.true[i])
                m = 0.1 * abs(v) or 0.1
                scalars(path, at, np.array([v + m, v - m]))

    def _true_marks(self, t: np.ndarray) -> np.ndarray:
        """The times of this chunk at which the true values are drawn: k * t_span / 40, or both
        ends of the chunk when the run's length is unknown."""
        if not any(pe.true_paths for pe in self._plan.estimates):
            return np.empty(0)
        if self._marker_dt is None:
            return t[[0, -1]]
        dt, k0 = self._marker_dt, self._marks
        k1 = math.floor(t[-1] / dt + 1e-9)
        k = np.arange(max(k0, math.ceil(t[0] / dt - 1e-9)), k1 + 1)
        self._marks = max(k0, k1 + 1)
        out = k * dt
        if k0 == 0 and (not out.size or out[0] > t[0]):
            out = np.concatenate([t[:1], out])     # the first row: drawn from the start
        return out


def _ns(t: float) -> np.timedelta64:
    return np.timedelta64(int(round(float(t) * 1e9)), "ns")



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


