"""A run's log written by a child process, the *writer*: the run's process never imports rerun.

Importing rerun takes about 0.6-0.7 s in a fresh process (0.3 s of it ``rerun.blueprint``), longer
than building and simulating the default scenario, and sending to Rerun costs the simulating
process about 4 us a step. ``cosim run`` therefore takes the log server's spare writer, which
has imported rerun already (:mod:`cosim.log.server`), or else starts the writer at its very
beginning (a fork of the CLI's process, which then has imported only the standard library: no
interpreter start of its own; elsewhere ``python -m cosim.log.process``); the writer imports rerun on the other core while
the run's process builds the scenario and simulates, and receives the recorder's chunks over a
pipe. The run's process keeps what needs the run's objects: the plan of the signals (checked
there, so that a bad layout is refused before anything runs), the arm's kinematics (the poses of
the decimated frames are computed there, :class:`~cosim.log.arm.ArmPoses`, and sent as arrays).

``cosim.run`` from Python keeps one writer for the session (:meth:`LogProcess.session`): after a
log's close the writer answers ``closed`` and waits for the next ``o``, so a loop of runs imports
rerun once, and each logged run costs its process what ``cosim run`` costs it (a new writer if
the last one failed, died, is busy in another thread, or belongs to the process this one was
forked from).

Parent::

    w = LogProcess.start()                       # first thing: the child imports rerun meanwhile
    log = w.open(signals, layout=layout, path="runs/x.rrd", recording_name="run")
    log.write(t, data); log.event(t, "text", "WARN"); log.close()
    # as RunLog: write() is the recorder's sink protocol; close() waits for the file to be closed

Messages (stdin of the child): a 9-byte header, the kind (one byte) and the payload's length
(``<Q``), then the payload: ``w`` a chunk, ``<QQ`` (rows N, width W) then the N times and the
N x W values as raw float64; ``o`` (open: :class:`~cosim.log.stream.RunLog`'s arguments), ``a``
(arm poses), ``e`` (an event) and ``c`` (close, with its status) pickled (protocol 5). The child
answers on its stdout, one line each: ``ready`` once the log is open, ``closed`` once its file is
complete, ``user: MESSAGE`` or ``error: MESSAGE`` when it fails (it then closes the file and exits).

Failures
    The parent dies (kill -9, a crash in an FMU): the pipe ends, and the child writes what it
    received and closes the file, footer included (``rerun rrd verify`` passes).
    The child fails (disk full) or dies: the parent's next write finds the pipe closed, or its
    close reads the message; either raises :class:`~cosim.errors.CosimError` naming the file.
    A child that neither reads nor dies: a write waits for it at most :data:`STALL_S` seconds,
    the close :data:`CLOSE_S`; then the child is killed and the parent raises.
    The child reads the pipe in a thread of its own, so the parent does not wait while the
    child imports rerun; the thread holds at most :data:`QUEUE` messages (memory stays
    bounded when the disk is slower than the simulation: then the pipe fills and the parent
    waits, as it waited for its own flushes before).
    The child runs in a session of its own: a Ctrl-C at the terminal reaches the run's process
    only, which closes the log as it stops.

This module imports nothing beyond the standard library until a log is opened, so that the CLI
starts the writer before it imports numpy.
"""

from __future__ import annotations

import atexit
import fcntl
import os
import pickle
import select
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

STALL_S = 60.0      # longest wait for a child that does not read
CLOSE_S = 60.0      # longest wait for the child to finish the file after the close
QUEUE = 16          # messages the child's reader holds before the pipe fills
PIPE_BYTES = 1 << 20  # the pipe's buffer (Linux: F_SETPIPE_SZ, at most /proc/sys/fs/pipe-max-size)
_HEAD = struct.Struct("<cQ")
_CHUNK = struct.Struct("<QQ")

_pending: LogProcess | None = None
_leave_server = False   # prestart found no log server: cosim run leaves one behind
_session: LogProcess | None = None   # the Python API's writer, kept for the session's next runs


_OFF, _ON = ("0", "off", "false", "no"), ("1", "on", "true", "yes")


def server_possible() -> bool:
    """A log server (:mod:`cosim.log.server`) can run here: Linux, and ``COSIM_LOG_SERVER`` is
    not 0 (off, false, no)."""
    off = os.environ.get("COSIM_LOG_SERVER", "").strip().lower() in _OFF
    return not off and sys.platform.startswith("linux")


def server_wanted() -> bool:
    """Whether ``cosim run`` uses (and leaves behind) a log server: with ``COSIM_LOG_SERVER=1``,
    or by default when its stderr is a terminal and ``CI`` is not set (so that scripts, batch jobs
    and CI leave no resident process behind). Decided here, before :mod:`cosim.log.server` and
    its imports are loaded, so that a run without one pays nothing for it."""
    if not server_possible():
        return False
    if os.environ.get("COSIM_LOG_SERVER", "").strip().lower() in _ON:
        return True
    try:
        return "CI" not in os.environ and sys.stderr is not None and sys.stderr.isatty()
    except (OSError, ValueError):
        return False


def prestart() -> None:
    """Start a writer now (the CLI's first step), for :meth:`LogProcess.take_started` to use: the
    log server's spare, which has imported rerun already (:mod:`cosim.log.server`), if one is
    ready; else a fork of this process, which has no threads yet and has imported only the
    standard library and the CLI, so that the writer needs no interpreter start of its own (some
    0.1 s of the command's critical path: the writer's import of rerun is the longest thing a
    short run waits for)."""
    global _pending, _leave_server
    if _pending is None:
        proc, why = None, "off"
        if server_wanted():
            from . import server
            proc, why = server.writer()
        _leave_server = why in ("none", "stale")
        if proc is not None:
            _pending = LogProcess.start(proc=proc)
        else:
            _pending = LogProcess.start(fork=hasattr(os, "fork") and threading.active_count() == 1)


def leave_server() -> bool:
    """After a logged ``cosim run`` whose writer was its own fork because no log server answered:
    start one, so that the next run's writer has imported rerun before the run starts. Whether
    one was started."""
    global _leave_server
    if not _leave_server:
        return False
    _leave_server = False
    from . import server
    server.launch()
    return True


@atexit.register
def discard_pending() -> None:
    """End a started writer nobody will use (a run without log, or refused input)."""
    global _pending
    w, _pending = _pending, None
    if w is not None:
        w.close()


@atexit.register
def _end_session() -> None:
    """The session's writer ends with its input (at exit; it has no log open then)."""
    global _session
    w, _session = _session, None
    if w is not None and w._pid == os.getpid():
        w._end_input()


class LogProcess:
    """The parent's side of one writer process: start it, :meth:`open` the log, then use it as
    a sink (:meth:`write`, :meth:`event`, :meth:`close`, :attr:`t_last`), as a
    :class:`~cosim.log.stream.RunLog`."""

    def __init__(self, proc: subprocess.Popen, *, persistent: bool = False) -> None:
        self._proc = proc
        self._persistent = persistent   # one log after another (the session's writer)
        self._pid = os.getpid()
        self._fd = proc.stdin.fileno()
        self._closed = False
        self._opened = False
        self.path: Path | None = None
        self.enabled = False
        self.error: Exception | None = None   # the child's failure, found by close()
        self.t_last = float("nan")            # time of the last row written
        self.width = 0
        self._poses: Any = None
        self._answer = b""

    @classmethod
    def session(cls) -> LogProcess:
        """The writer for a run of the Python API: the session's, started on first use and kept
        for the next runs, so that rerun is imported once per session, in the writer, and a
        logged run costs this process what ``cosim run`` costs it. A new one if the last failed,
        is busy (a run in another thread) or belongs to the process this one was forked from."""
        global _session
        w = _session
        if (w is None or w._pid != os.getpid() or w._opened or w.error is not None
                or w._proc.poll() is not None):
            w = _session = cls.start(persistent=True)
        return w

    @classmethod
    def start(cls, *, persistent: bool = False, fork: bool = False, proc: Any = None) -> LogProcess:
        """A new writer: ``python -m cosim.log.process``, a fork of this process (``fork``), or
        ``proc``, a started one (the log server's, :func:`cosim.log.server.writer`)."""
        if proc is not None:
            pass
        elif fork:
            proc = _Forked()
        else:
            root = str(Path(__file__).resolve().parents[2])   # this checkout's cosim, in the child too
            env = dict(os.environ)
            env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
            proc = subprocess.Popen([sys.executable, "-m", "cosim.log.process"], stdin=subprocess.PIPE,
                                    stdout=subprocess.PIPE, env=env, start_new_session=True)
        if hasattr(fcntl, "F_SETPIPE_SZ"):   # fewer waits on a child that is busy writing
            try:
                fcntl.fcntl(proc.stdin.fileno(), fcntl.F_SETPIPE_SZ, PIPE_BYTES)
            except OSError:
                pass
        os.set_blocking(proc.stdin.fileno(), False)
        return cls(proc, persistent=persistent)

    @classmethod
    def take_started(cls) -> LogProcess | None:
        """The writer :func:`prestart` started, if it is alive; else None."""
        global _pending
        w, _pending = _pending, None
        if w is not None and w._proc.poll() is None:
            return w
        if w is not None:
            w.close()
        return None

    # -- opening -----------------------------------------------------------------------------------
    def open(self, signals, *, layout=None, path=None, spawn: bool = False, connect: str | None = None,
             arm_fps: float = 60.0, **kw: Any) -> LogProcess:
        """Open the log (the arguments of :class:`~cosim.log.stream.RunLog`). The signals and the
        layout are checked here; with ``spawn`` or ``connect`` this waits until the child has
        reached the viewer (a viewer that does not answer is refused, :class:`UserError`)."""
        from ..errors import UserError
        from .arm import ArmPoses, camera, check_fk
        from .spec import Arm, Layout, plan

        layout = layout or Layout()
        p = plan(list(signals), layout)   # a bad layout is refused here, before the run
        self.width = p.width
        self.path = Path(path) if path is not None else None
        self.enabled = bool(path is not None or spawn or connect)
        arm_view = None
        if p.arm_q is not None and layout.arm.fk is not None:
            base, reach, pts = check_fk(layout.arm, p.arm_q.stop - p.arm_q.start)
            arm_view = (camera(base, reach, pts), reach)
            if not arm_fps > 0:
                raise UserError(f"arm_fps must be > 0, got {arm_fps}")
            self._poses = ArmPoses(p, layout.arm, reach, float(arm_fps),
                                   lambda t, text: self.event(t, text, "WARN"))
            layout = Layout(layout.tracks, layout.effort, layout.estimates, layout.panels,
                            Arm(layout.arm.q, None, None, layout.arm.desired))
        args = dict(kw, signals=list(signals), layout=layout, arm_view=arm_view, arm_fps=arm_fps,
                    path=None if path is None else str(path), spawn=spawn, connect=connect)
        self._opened = True
        self._send(b"o", pickle.dumps(args, protocol=5))
        if spawn or connect:
            self._ready()
        return self

    def _ready(self) -> None:
        """Wait for the child's ``ready`` (it imports rerun, then reaches the viewer)."""
        if self._await(b"ready", STALL_S, "open the log") is not True:
            raise self.error or self._failure()

    def _await(self, word: bytes, timeout: float, what: str) -> bool | None:
        """Read the child's answers until the line ``word`` (True), a failure line or the end of
        its output (False), or ``timeout`` seconds (the child killed, :attr:`error` set: None)."""
        deadline = time.monotonic() + timeout
        while True:
            lines = self._answer.split(b"\n")[:-1]
            if word in lines:
                return True
            if any(ln.startswith((b"user: ", b"error: ")) for ln in lines):
                return False
            left = deadline - time.monotonic()
            if left <= 0:
                self._kill()
                self.error = self._failure(f"the log writer did not {what} within {timeout:.0f} s")
                return None
            r, _, _ = select.select([self._proc.stdout], [], [], min(left, 1.0))
            if r:
                data = os.read(self._proc.stdout.fileno(), 65536)
                if not data:
                    return False
                self._answer += data

    # -- the sink ------------------------------------------------------------------------------------
    def write(self, t, data) -> None:
        """Send a chunk: ``t`` (N,), ``data`` (N, width) with columns in signal order (the sink
        protocol of the master's recorder; the arrays may be reused once this returns)."""
        if not self.enabled:
            return
        import numpy as np

        from ..errors import CosimError
        if self.error is not None:    # the writer failed: every later write says why
            raise self.error
        if self._closed:
            raise CosimError(f"run log '{self.path}' is closed")
        t = np.ascontiguousarray(t, dtype=float).reshape(-1)
        n = t.size
        if not n:
            return
        d = np.asarray(data, dtype=float)
        if d.ndim != 2 or d.shape[0] != n or d.shape[1] < self.width:
            raise CosimError(f"run log: write() expects data of shape ({n}, {self.width}), got {d.shape}")
        d = np.ascontiguousarray(d[:, :self.width])
        self._send(b"w", _CHUNK.pack(n, self.width), memoryview(t).cast("B"), memoryview(d).cast("B"))
        self.t_last = float(t[-1])
        if self._poses is not None and (poses := self._poses.poses(t, d)) is not None:
            self._send(b"a", pickle.dumps(poses, protocol=5))

    def event(self, t: float, text: str, level: str = "INFO") -> None:
        """Log a text entry to ``/events`` at simulated time ``t``."""
        if self.error is not None:
            raise self.error
        if self.enabled and not self._closed:
            self._send(b"e", pickle.dumps((float(t), str(text), str(level)), protocol=5))

    def close(self, status: str | None = None) -> None:
        """Close the log (``status`` as for :meth:`RunLog.close <cosim.log.stream.RunLog.close>`)
        and wait until the child has closed the file. Never raises (it runs on every error
        path): a failure of the child is kept in :attr:`error`. Idempotent."""
        if self._closed:
            return
        if self._persistent and not self._opened:   # no log of this run: kept for the next
            return
        self._closed = True
        if not self._opened:      # never opened: the child ends at the end of its input
            self._end_input()
            return
        try:
            if self._poses is not None and (last := self._poses.last()) is not None:
                self._send(b"a", pickle.dumps(last, protocol=5))
            self._send(b"c", pickle.dumps(status, protocol=5))
        except Exception:  # noqa: BLE001 - the child failed: kept in self.error for the caller
            pass
        if self._persistent and self.error is None:
            self._wait_closed()
            if _session is not self:   # replaced while it was busy: nobody will use it again
                self._end_input()
            return
        self._end_input()
        try:
            self._proc.wait(timeout=CLOSE_S)
        except subprocess.TimeoutExpired:
            self._kill()
            self.error = self.error or self._failure(f"the log writer did not close the file within "
                                                     f"{CLOSE_S:.0f} s")
            return
        if self.error is None and self._proc.returncode != 0:
            self.error = self._failure()
        elif self.error is None and not self._told(b"closed"):   # (a served writer's code may be unknown)
            self.error = self._failure("the log writer ended before it closed the file")

    def _told(self, word: bytes) -> bool:
        """Whether the child, which has ended, answered the line ``word``."""
        self._answer += _read_all(self._proc.stdout)
        return word in self._answer.split(b"\n")

    def _wait_closed(self) -> None:
        """The session's writer: wait for its ``closed`` (the file is complete), then make it
        ready for the next log; a failure is kept in :attr:`error` and ends it."""
        done = self._await(b"closed", CLOSE_S, "close the file")
        if done:
            self._answer = b""
            self._closed = self._opened = False
            self.path, self._poses, self.enabled, self.t_last = None, None, False, float("nan")
        elif done is False:
            self._end_input()
            self.error = self.error or self._failure()

    # -- internals -----------------------------------------------------------------------------------
    def _send(self, kind: bytes, *parts: Any) -> None:
        size = sum(len(p) for p in parts)
        for p in (_HEAD.pack(kind, size), *parts):
            self._write_all(memoryview(p))

    def _write_all(self, view: memoryview) -> None:
        waited = None
        while view:
            try:
                k = os.write(self._fd, view)
                view = view[k:]
                waited = None
                continue
            except BlockingIOError:
                pass
            except (BrokenPipeError, ValueError, OSError):
                raise self._failure() from None
            if waited is None:
                waited = time.monotonic()
            _, w, _ = select.select([], [self._fd], [], 1.0)
            if not w:
                if self._proc.poll() is not None:
                    raise self._failure()
                if time.monotonic() - waited > STALL_S:
                    self._kill()
                    raise self._failure(f"the log writer read nothing for {STALL_S:.0f} s")

    def _end_input(self) -> None:
        try:
            self._proc.stdin.close()
        except OSError:
            pass

    def _kill(self) -> None:
        try:
            self._proc.kill()
            self._proc.wait(timeout=5)
        except (OSError, subprocess.TimeoutExpired):
            pass

    def _failure(self, what: str | None = None) -> Exception:
        """The error the parent raises: the child's own message if it gave one."""
        from ..errors import CosimError, UserError

        if what is None:
            try:
                self._proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pass
        # the child's own message first: it says why (a timeout here may be its consequence)
        self._answer += _read_all(self._proc.stdout)
        lines = self._answer.decode(errors="replace").splitlines()
        msg = next((ln for ln in lines if ln.startswith(("user: ", "error: "))), None)
        if msg is not None and msg.startswith("user: "):
            self._closed = True
            self.error = UserError(msg[6:])
            return self.error
        if msg is not None:
            what = msg[7:]
        elif what is None:
            code = self._proc.returncode
            what = "the log writer process ended " + (f"by signal {-code}" if code is not None and code < 0
                                                      else f"with exit code {code}")
        self._closed = True
        where = f"run log {self.path}" if self.path is not None else "run log"
        self.error = CosimError(what if what.startswith(where) else f"{where}: {what}")
        return self.error


class NotPopen:
    """A writer that is not a :class:`subprocess.Popen`, with the part of it that
    :class:`LogProcess` uses (pid, stdin, stdout, poll, wait, kill, returncode): ``wait`` and
    ``kill`` from the subclass's ``poll``."""

    pid: int
    returncode: int | None

    def poll(self) -> int | None:
        raise NotImplementedError

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if deadline is not None and time.monotonic() >= deadline:
                raise subprocess.TimeoutExpired(f"log writer {self.pid}", timeout)
            time.sleep(0.002)
        return self.returncode  # type: ignore[return-value]

    def kill(self) -> None:
        if self.poll() is None:
            try:
                os.kill(self.pid, 9)
            except ProcessLookupError:
                pass


class _Forked(NotPopen):
    """The writer as a fork of this process."""

    def __init__(self) -> None:
        r_in, w_in = os.pipe()
        r_out, w_out = os.pipe()
        pid = os.fork()
        if pid == 0:   # the child: its own session, the pipes as stdin and stdout; never returns
            try:
                os.setsid()
                os.dup2(r_in, 0)
                os.dup2(w_out, 1)
                for fd in (r_in, w_in, r_out, w_out):
                    os.close(fd)
                _child()
            finally:
                os._exit(1)
        os.close(r_in)
        os.close(w_out)
        self.pid = pid
        self.stdin = os.fdopen(w_in, "wb", buffering=0)
        self.stdout = os.fdopen(r_out, "rb", buffering=0)
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None:
            try:
                pid, status = os.waitpid(self.pid, os.WNOHANG)
            except ChildProcessError:   # reaped elsewhere: it has ended, how is not known
                self.returncode = 0
                return 0
            if pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode



def _read_all(f) -> bytes:
    if f is None:
        return b""
    out = b""
    try:
        os.set_blocking(f.fileno(), False)
        while chunk := os.read(f.fileno(), 65536):
            out += chunk
    except (BlockingIOError, OSError, ValueError):
        pass
    return out


# ----------------------------------------------------------------------------------------------
# The child


def writer_imports() -> None:
    """What a writer needs before it can open a log: rerun, its blueprint and our log."""
    import numpy  # noqa: F401

    from .stream import _rr
    _rr()
    import rerun.blueprint  # noqa: F401 - the layout needs it, at once when the log opens


def _child() -> None:
    import queue
    import signal
    import threading

    signal.signal(signal.SIGINT, signal.SIG_IGN)   # the run's process stops and closes the log
    # the pipes on private descriptors, which a spawned viewer does not inherit; what else
    # writes to stdout (the viewer, a library) goes to stderr, the terminal
    data_fd, answer_fd = os.dup(0), os.dup(1)
    null = os.open(os.devnull, os.O_RDONLY)
    os.dup2(null, 0)
    os.close(null)
    os.dup2(2, 1)
    sys.stdout = sys.stderr

    def answer(line: str) -> None:
        try:
            os.write(answer_fd, line.encode() + b"\n")
        except OSError:   # the run's process is gone (killed): the file still gets closed
            pass
    inbox: queue.Queue = queue.Queue(maxsize=QUEUE)
    opened = threading.Event()

    def reader() -> None:
        f = os.fdopen(data_fd, "rb", buffering=PIPE_BYTES)
        while True:
            head = f.read(_HEAD.size)
            if len(head) < _HEAD.size:
                break
            kind, size = _HEAD.unpack(head)
            payload = f.read(size)
            if len(payload) < size:
                break
            if kind == b"o":
                opened.set()
            inbox.put((kind, payload))
        if not opened.is_set():
            os._exit(0)       # never opened (a run without log, refused input): nothing to write
        inbox.put((None, b""))

    threading.Thread(target=reader, name="cosim-log-reader", daemon=True).start()

    from ..errors import UserError
    log = None
    code = 0
    try:
        writer_imports()   # while the run's process builds the scenario
        import numpy as np

        from .stream import RunLog

        while True:
            kind, payload = inbox.get()
            if kind == b"w":
                n, w = _CHUNK.unpack_from(payload)
                t = np.frombuffer(payload, float, n, _CHUNK.size)
                data = np.frombuffer(payload, float, n * w, _CHUNK.size + 8 * n).reshape(n, w)
                log.write(t, data)
            elif kind == b"a":
                log.draw(pickle.loads(payload))
            elif kind == b"e":
                log.event(*pickle.loads(payload))
            elif kind == b"o":
                log = RunLog(**pickle.loads(payload))
                answer("ready")
            elif kind == b"c":
                log.close(pickle.loads(payload))
                log = None
                answer("closed")   # the file is complete; a session's writer waits for the next log
            else:  # the run's process ended without closing the log
                if log is not None:
                    t = log.t_last
                    log.close("the run's process ended without closing the log"
                              + (f" (last row at t = {t:.6g} s)" if t == t else ""))
                break
    except BaseException as exc:  # noqa: BLE001 - told to the run's process, then the file is closed
        code = 2 if isinstance(exc, UserError) else 1
        text = " ".join(str(exc).split()) or type(exc).__name__
        answer(f"{'user' if code == 2 else 'error'}: {text}")
        if log is not None:   # closed if it can be within seconds (a broken sink may block)
            def close() -> None:
                try:
                    log.close(f"the log writer failed: {text}")
                except BaseException:  # noqa: BLE001 - the first failure is what counts
                    pass
            closer = threading.Thread(target=close, daemon=True)
            closer.start()
            closer.join(5.0)
    try:
        sys.stderr.flush()
    except OSError:
        pass
    os._exit(code)   # the file is closed; no interpreter teardown (rerun, pyarrow: 0.1 s)


if __name__ == "__main__":
    _child()
