"""Crash and signal safety of a run: stop requests, the process's scratch folder, and a watchdog.

Stop requests
    :func:`signals` (a context manager, used by :func:`cosim.runner.run` in the main thread)
    turns SIGINT and SIGTERM into a request, :data:`STOP`, that the master checks once per
    step: the run stops at the next step, the log is flushed and closed, and
    :class:`~cosim.errors.RunInterrupted` carries the signal and the time to the CLI (exit 130
    or 143). A second SIGINT raises ``KeyboardInterrupt`` at once (for a Python block that
    loops). Python runs its signal handlers only between bytecodes of the main thread, so while
    an FMU call blocks that thread (an FMU that hangs) nothing would happen: a watchdog thread
    is woken by the signal (``signal.set_wakeup_fd``) and, if the main thread is still inside
    an FMU call one second later, flushes and closes the log itself, prints where the run
    stopped and ends the process with ``os._exit(128 + signal)``.

A crash in an FMU
    An FMU that crashes in this process (SIGSEGV, SIGBUS, SIGFPE, SIGILL, an abort) takes the
    process with it. While a run is in :func:`signals`, a handler of those signals (installed
    with ``sigaction`` through ctypes: Python's own handlers run only between bytecodes, never
    while an FMU's code runs) looks at the main thread: if it is inside an FMU call, the handler
    flushes and closes the log, prints one line, ``error: block 'plant' crashed (signal 11,
    SIGSEGV) in fmi2DoStep at t = 0.5 s; ...``, and removes the scratch folder. Then, and in
    every other case at once, the previous handlers are put back and the signal is raised again:
    the process ends as it would have (exit status 128 + signal). The FMU's call released the GIL,
    so the interpreter is consistent when the handler runs Python; nothing is done per step.

Scratch folder
    Every temporary file of the process goes under one folder, ``<tmp>/cosim-run-<pid>-*``
    (:func:`mkdtemp`), removed at exit and on every path above. The process holds an exclusive
    ``flock`` on its ``.lock`` file for its whole life; the kernel drops it when the process
    dies, however it dies, so the next process that makes a scratch folder removes the folders
    whose lock it can take (:func:`clean_stale`). A child process (an isolated FMU) makes its
    folder inside its parent's (``$COSIM_SCRATCH``), so the parent's cleanup covers it.
"""

from __future__ import annotations

import atexit
import ctypes
import fcntl
import os
import shutil
import signal as _signal
import sys
import tempfile
import threading
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterator

__all__ = ["STOP", "signals", "mkdtemp", "scratch_dir", "clean_stale", "cleanup",
           "set_emergency", "note_log", "GRACE_S"]

#: ``STOP[0]`` is the number of the signal that asked the run to stop (0: none), ``STOP[1]``
#: True once the master saw it. A list, so that the master's loop reads it with one subscript.
STOP: list = [0, False]
#: Seconds the watchdog waits for the main thread to reach the next step after a signal.
GRACE_S = 1.0

_PREFIX = "cosim-run-"
_scratch: Path | None = None
_lock_fd: int | None = None
_emergency: Callable[[str], None] | None = None
_stale_notes: list[str] = []


# ---------------------------------------------------------------------------------------------
# scratch folder


def scratch_dir() -> Path:
    """This process's scratch folder, made (and stale ones of dead processes removed) on first use."""
    global _scratch, _lock_fd
    if _scratch is not None and _scratch.is_dir():
        return _scratch
    parent = os.environ.get("COSIM_SCRATCH")
    base = Path(parent) if parent and Path(parent).is_dir() else Path(tempfile.gettempdir())
    if not parent:
        clean_stale(base)
    path = Path(tempfile.mkdtemp(prefix=f"{_PREFIX}{os.getpid()}-", dir=base))
    fd = os.open(path / ".lock", os.O_CREAT | os.O_RDWR | os.O_CLOEXEC, 0o600)
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    _scratch, _lock_fd = path, fd
    return path


def mkdtemp(prefix: str) -> str:
    """A fresh temporary folder inside the scratch folder (removed with it)."""
    return tempfile.mkdtemp(prefix=prefix, dir=scratch_dir())


def note_log(path: Path | None) -> None:
    """Remember the log this process writes, so that a later process can name it if this one
    dies before closing it (``None``: closed)."""
    if _scratch is None and path is None:
        return
    f = scratch_dir() / "log"
    if path is None:
        f.unlink(missing_ok=True)
    else:
        f.write_text(str(Path(path).resolve()))


def clean_stale(base: Path | None = None) -> list[str]:
    """Remove the scratch folders of processes that are gone; returns notes on the logs they
    left unclosed (also kept for :func:`stale_notes`)."""
    base = Path(base) if base is not None else Path(tempfile.gettempdir())
    notes = []
    try:
        entries = list(base.glob(f"{_PREFIX}*"))
    except OSError:
        return notes
    for d in entries:
        if d == _scratch or not d.is_dir() or d.is_symlink():
            continue
        try:
            fd = os.open(d / ".lock", os.O_RDWR | os.O_CLOEXEC)
        except FileNotFoundError:  # between mkdtemp and the lock of a starting process
            try:
                if time.time() - d.stat().st_mtime < 60:
                    continue
            except OSError:
                continue
            fd = None
        except OSError:
            continue
        try:
            if fd is not None:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except OSError:
                    continue  # its process is alive
            log = d / "log"
            if log.is_file():
                rrd = log.read_text().strip()
                if rrd and Path(rrd).is_file():
                    notes.append(f"a previous run ended without closing its log {rrd}; it is "
                                 "readable up to about one second before that end, and "
                                 f"`rerun rrd migrate {rrd}` adds the footer `rerun rrd verify` asks for")
            shutil.rmtree(d, ignore_errors=True)
        finally:
            if fd is not None:
                os.close(fd)
    _stale_notes.extend(notes)
    return notes


def stale_notes() -> list[str]:
    """Notes of :func:`clean_stale` not yet shown (and forget them)."""
    out = list(_stale_notes)
    _stale_notes.clear()
    return out


def cleanup() -> None:
    """Remove this process's scratch folder (idempotent; registered with atexit)."""
    global _scratch, _lock_fd
    path, fd = _scratch, _lock_fd
    _scratch = _lock_fd = None
    if path is not None:
        shutil.rmtree(path, ignore_errors=True)
    if fd is not None:
        try:
            os.close(fd)
        except OSError:
            pass


atexit.register(cleanup)


# ---------------------------------------------------------------------------------------------
# signals


def set_emergency(fn: Callable[[str], None] | None) -> None:
    """What the watchdog calls, in its own thread, before ending the process while the main
    thread is stuck in an FMU: flush and close the run's log with the given status."""
    global _emergency
    _emergency = fn


def _handler(signum, frame) -> None:
    if STOP[0] and signum == _signal.SIGINT:
        raise KeyboardInterrupt  # the second Ctrl-C: at once, wherever the main thread is
    STOP[0] = signum


@contextmanager
def signals() -> Iterator[None]:
    """SIGINT and SIGTERM stop the run at the next step (see the module's docstring). Does
    nothing outside the main thread (where Python cannot install handlers)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    STOP[:] = [0, False]
    old = {s: _signal.signal(s, _handler) for s in (_signal.SIGINT, _signal.SIGTERM)}
    r, w = os.pipe2(os.O_NONBLOCK | os.O_CLOEXEC)
    old_fd = _signal.set_wakeup_fd(w, warn_on_full_buffer=False)
    dog = _Watchdog(r, w)
    dog.start()
    fatal = _install_fatal()
    try:
        yield
    finally:
        _restore_fatal(fatal)
        _signal.set_wakeup_fd(old_fd)
        for s, h in old.items():
            _signal.signal(s, h)
        dog.stop()
        STOP[:] = [0, False]


_FMU_FILES = (*(str(Path(__file__).with_name("fmu") / f) for f in ("block.py", "calls.py", "cstep.py", "me.py")),
              str(Path(__file__).with_name("cloop") / "__init__.py"))   # the compiled loop calls FMUs


def _in_fmu_call(frame) -> bool:
    """Whether the innermost Python frame of a thread is one that calls into an FMU's binary."""
    if frame is None:
        return False
    f = frame.f_code.co_filename
    return f in _FMU_FILES or f"{os.sep}fmpy{os.sep}" in f


def _call_at(frame) -> tuple[str, str, float | None] | None:
    """(block, FMI function, time) of the FMU call a thread is in, from the master's frame and
    the call's ``fmi_call`` (cosim.fmu.calls); None outside the master's loop."""
    from .cloop import Compiled
    from .master.loop import LOOP_CODES
    f = frame
    while f is not None:
        if f.f_code is Compiled.run.__code__:   # in the compiled loop: the call it is in, its rows
            return f.f_locals["self"].crashed_in()
        if f.f_code in LOOP_CODES:
            loc = f.f_locals
            fn, t = loc.get("f"), loc.get("t")
            call = getattr(fn, "fmi_call", None)
            if call is None and loc.get("b") is not None:
                call = (loc["b"].name, "its start-up")
            if call is None:
                return None
            return call[0], call[1], t if isinstance(t, float) else None
        f = f.f_back
    return None


def _where(frame) -> str:
    """'block 'plant' in fmi2DoStep at t = 0.5 s', from the master's frame and the FMU's call."""
    call = _call_at(frame)
    if call is None:
        return "while an FMU call did not return"
    where = f"while block '{call[0]}' was in {call[1]}"
    return where + (f" at t = {call[2]:.6g} s" if call[2] is not None else "")


class _Watchdog(threading.Thread):
    def __init__(self, r: int, w: int) -> None:
        super().__init__(name="cosim-watchdog", daemon=True)
        self.fd, self.w = r, w
        self._quit = False

    def stop(self) -> None:
        self._quit = True
        try:
            os.write(self.w, b"\0")  # wakes the select below
        except OSError:
            pass
        self.join(timeout=2)
        os.close(self.fd)
        os.close(self.w)

    def run(self) -> None:
        import select
        while not self._quit:
            try:
                select.select([self.fd], [], [])
                data = os.read(self.fd, 64)
            except (OSError, ValueError):
                return
            sigs = [b for b in data if b in (_signal.SIGINT, _signal.SIGTERM)]
            if not sigs or self._quit:
                continue
            deadline = time.monotonic() + GRACE_S
            while time.monotonic() < deadline and not self._quit:
                time.sleep(0.05)
            # The master saw the request (STOP[1]): the main thread is closing the run itself.
            if self._quit or STOP[1]:
                continue
            main = sys._current_frames().get(threading.main_thread().ident)
            if _in_fmu_call(main):
                self._emergency(sigs[-1], main)

    def _emergency(self, signum: int, frame) -> None:
        name = _signal.Signals(signum).name
        msg = f"interrupted by {name} {_where(frame)} (the call did not return)"
        try:
            if _emergency is not None:
                _emergency(msg)
            print(f"\n{msg}; the log was flushed and closed", file=sys.stderr, flush=True)
        finally:
            cleanup()
            os._exit(128 + signum)


# ---------------------------------------------------------------------------------------------
# fatal signals: an FMU that crashes in process (see the module's docstring)

_FATAL = tuple(getattr(_signal, n) for n in ("SIGSEGV", "SIGBUS", "SIGFPE", "SIGILL", "SIGABRT"))


class _Sigaction(ctypes.Structure):
    """struct sigaction of Linux's C libraries (glibc, musl; x86_64 and aarch64 alike)."""
    _fields_ = [("handler", ctypes.c_void_p), ("mask", ctypes.c_ulong * 16), ("flags", ctypes.c_int),
                ("restorer", ctypes.c_void_p)]


_libc = None
_fatal_cb = None     # the ctypes callback: kept alive while installed
_fatal_old: dict[int, _Sigaction] = {}


def _install_fatal() -> bool:
    """Install :func:`_on_fatal` for the fatal signals (Linux, main thread); False if not."""
    global _libc, _fatal_cb
    if sys.platform != "linux" or _fatal_old:
        return False
    try:
        if _libc is None:
            _libc = ctypes.CDLL(None, use_errno=True)
            _fatal_cb = ctypes.CFUNCTYPE(None, ctypes.c_int)(_on_fatal)
        new = _Sigaction()
        new.handler = ctypes.cast(_fatal_cb, ctypes.c_void_p).value
        for s in _FATAL:
            old = _Sigaction()
            if _libc.sigaction(s, ctypes.byref(new), ctypes.byref(old)) != 0:
                raise OSError(ctypes.get_errno(), "sigaction")
            _fatal_old[s] = old
    except (OSError, AttributeError, TypeError):
        _restore_fatal(True)
        return False
    return True


def _restore_fatal(installed: bool) -> None:
    """Put the handlers that were there before :func:`_install_fatal` back."""
    if not installed:
        return
    for s, old in list(_fatal_old.items()):
        _libc.sigaction(s, ctypes.byref(old), None)
        del _fatal_old[s]


def _on_fatal(signum: int) -> None:
    """The fatal signal's handler, in the thread that caused it: one line and a closed log if it
    is the main thread inside an FMU call; then the signal again, to the previous handlers."""
    try:
        if threading.current_thread() is threading.main_thread():
            frame = sys._getframe(1)   # what the thread was running: the frame of the FMU call
            if _in_fmu_call(frame):
                _crashed(signum, _call_at(frame))
    except BaseException:  # noqa: BLE001 - the process ends below in any case
        pass
    finally:
        _restore_fatal(True)
        # blocked while this handler runs: delivered when it returns, to the handler restored
        _signal.pthread_kill(threading.get_ident(), signum)


def _crashed(signum: int, call: tuple[str, str, float | None] | None) -> None:
    name = _signal.Signals(signum).name
    if call is None:
        what = f"an FMU crashed (signal {signum}, {name})"
    else:
        what = f"block '{call[0]}' crashed (signal {signum}, {name}) in {call[1]}"
        what += f" at t = {call[2]:.6g} s" if call[2] is not None else ""
    msg = f"{what}; the process ends with it (with isolate = true only the run fails)"
    try:
        if _emergency is not None:
            _emergency(what)
            msg += "; the log was flushed and closed"
    except BaseException as exc:  # noqa: BLE001 - the line is printed whatever the log does
        msg += f"; the log could not be closed: {exc}"
    finally:
        try:
            print(f"error: {msg}", file=sys.stderr, flush=True)
        finally:
            cleanup()
