"""The log server: a resident process that keeps a log writer ready for the next ``cosim run``.

A log writer (:mod:`cosim.log.process`) must import rerun before it can write a row: 0.6-1 s,
longer than building and simulating the default scenario, so it is what a short ``cosim run``
waits for. A logged ``cosim run`` in a terminal therefore leaves this server behind (see
:func:`~cosim.log.process.server_wanted`). The server keeps one *spare*: a process that has imported rerun and the writer,
and waits. The next ``cosim run`` hands the spare its pipes (file descriptors over a Unix socket,
``SCM_RIGHTS``), and the spare becomes that run's writer as a fork of the run would be: the same
messages and answers, its lines on the run's stderr, the run's working folder (a descriptor of
it), environment, umask, CPU affinity, niceness and file-size, open-file and core limits. The
server starts the next spare once that writer has ended (or :data:`NEXT_S` later), so that it does
not compete with a short run for the CPU. When no spare is ready, or the run is one the spare
cannot become (another interpreter, checkout, user, group set, interpreter flags; a niceness or
limit the spare could not take), ``cosim run`` forks a writer of its own, as without a server: the
server can only save time, never lose a log.

One server per user, interpreter (``sys.executable``, ``sys.prefix``) and checkout, on a Linux
abstract socket (nothing is left on disk). Both ends check that the other is the same user
(``SO_PEERCRED``): a run tells nothing to a server of another user who took the name first. It
ends

- after :data:`IDLE_S` seconds without a run (``COSIM_LOG_SERVER_IDLE``),
- on ``cosim log-server stop`` (a writer it handed out finishes its log),
- as soon as a file it or its spare imported (ours, or rerun, numpy, pyarrow) has changed: that
  run forks its own writer and leaves a new server.

The server imports only the standard library and starts no thread, so that each spare can be a
fork of it (rerun starts threads when it is imported: a fork of a process that has imported it
would not be safe).

Messages are JSON lists on a ``SOCK_SEQPACKET`` socket: ``["job", {...}]`` with four descriptors
(the writer's input, its answers, the run's stderr, the run's working folder), answered
``["ok", pid]``, ``["busy"]`` (no spare ready), ``["unfit", why]`` or ``["stale"]``, then
``["exit", code]`` when that writer has ended; ``["status"]`` and ``["stop"]``.

    cosim log-server start | status | stop
"""

from __future__ import annotations

import json
import os
import select
import signal
import socket
import struct
import sys
import time

from .process import NotPopen

IDLE_S = 900.0      # a server without a run for this long ends (COSIM_LOG_SERVER_IDLE)
ANSWER_S = 0.5      # longest wait for the server's answer before a run forks its own writer
READ_S = 0.1        # longest wait of the server for a request once connected (well under ANSWER_S)
FAILURES = 3        # spares that die before they are ready, in a row, before the server gives up
NEXT_S = 5.0        # the next spare starts when the writer handed out ends, or this long after
_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
_LIMITS = ("RLIMIT_FSIZE", "RLIMIT_NOFILE", "RLIMIT_CORE")   # a run's limits its writer takes


def _key() -> list[str]:
    return [sys.executable, sys.prefix, _ROOT]


def _fit() -> dict:
    """What a run and the spare must share: who runs it and how the interpreter was started."""
    return {"ids": [os.getuid(), os.getgid(), sorted(os.getgroups())],
            "flags": [repr(sys.flags), sys.warnoptions, sorted(sys._xoptions.items())]}


def address() -> str:
    """This user's, interpreter's and checkout's server (``COSIM_LOG_SERVER_NAME`` names another,
    as tests do)."""
    import zlib
    name = os.environ.get("COSIM_LOG_SERVER_NAME") or format(zlib.crc32("\0".join(_key()).encode()), "08x")
    return f"\0cosim-log-{os.getuid()}-{name}"


def _idle_s() -> float:
    try:
        return max(0.1, float(os.environ.get("COSIM_LOG_SERVER_IDLE", IDLE_S)))
    except ValueError:
        return IDLE_S


def _peer_uid(s: socket.socket) -> int:
    """The user of the process at the other end of a connected Unix socket (SO_PEERCRED)."""
    return struct.unpack("3i", s.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i")))[1]


def _send(s: socket.socket, *msg, fds: tuple[int, ...] | list[int] = ()) -> None:
    data = json.dumps(msg).encode()
    if fds:
        socket.send_fds(s, [data], list(fds))
    else:
        s.send(data)


# ----------------------------------------------------------------------------------------------
# The run's side


def _request(*msg, fds: tuple[int, ...] = (), timeout: float = ANSWER_S):
    """(socket, answer: a non-empty list) of one request; (None, None) when no server answers."""
    s = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    s.settimeout(timeout)
    try:
        s.connect(address())
        if _peer_uid(s) != os.getuid():   # an abstract name anyone may bind: not ours, told nothing
            raise ConnectionRefusedError
        _send(s, *msg, fds=fds)
        answer = json.loads(s.recv(1 << 16))
        if not isinstance(answer, list) or not answer or not isinstance(answer[0], str):
            raise ValueError(answer)
        return s, answer
    except (OSError, ValueError):
        s.close()
        return None, None


def writer():
    """(the server's spare as this run's writer, a Popen-like object; ``"ok"``) or (None, why:
    ``"none"`` no server answered, ``"busy"`` its spare is not ready, ``"unfit"`` the spare
    cannot be this run's writer, ``"stale"`` the server has ended because its files changed)."""
    import resource
    try:
        here = os.open(".", os.O_PATH | os.O_DIRECTORY | os.O_CLOEXEC)
    except OSError:
        return None, "unfit"
    limits = {n: list(resource.getrlimit(getattr(resource, n))) for n in _LIMITS if hasattr(resource, n)}
    umask = os.umask(0o022)
    os.umask(umask)
    job = {"key": _key(), **_fit(), "env": dict(os.environ), "umask": umask, "nice": os.nice(0),
           "limits": limits, "affinity": sorted(os.sched_getaffinity(0))}
    r_in, w_in = os.pipe()
    r_out, w_out = os.pipe()
    s, answer = _request("job", job, fds=(r_in, w_out, 2, here))
    for fd in (r_in, w_out, here):
        os.close(fd)
    if s is not None and answer[0] == "ok" and len(answer) == 2 and isinstance(answer[1], int):
        s.setblocking(False)
        return _Served(s, answer[1], w_in, r_out), "ok"
    os.close(w_in)
    os.close(r_out)
    if s is not None:
        s.close()
    return None, ("none" if answer is None else answer[0])


def launch() -> None:
    """Start a server in the background (it ends at once if one runs), detached from this
    process, its terminal and its output."""
    import subprocess
    env = dict(os.environ)
    env["PYTHONPATH"] = _ROOT + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    subprocess.Popen([sys.executable, "-m", "cosim.log.server"], stdin=subprocess.DEVNULL,
                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, cwd="/",
                     start_new_session=True, close_fds=True)


def status() -> dict | None:
    """The running server's state (pid, spare, runs served, ...), or None."""
    s, answer = _request("status")
    if s is not None:
        s.close()
    return answer[1] if answer and answer[0] == "status" and len(answer) == 2 else None


def stop() -> int | None:
    """Stop the running server (a writer it handed out finishes its log); its pid, or None."""
    s, answer = _request("stop", timeout=5.0)
    if s is not None:
        s.close()
    return answer[1] if answer and answer[0] == "stopped" and len(answer) == 2 else None


def wait_ready(timeout: float = 60.0) -> dict | None:
    """Wait until a server has its spare ready; its status, or None after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        st = status()
        if st is not None and st["spare"] == "ready":
            return st
        time.sleep(0.05)
    return None


def _running(pid: int) -> bool:
    """Whether a process that is not our child still runs (a zombie nobody reaps has ended)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:      # the pid is another user's now: ours has ended
        return False
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            return f.read().rsplit(b")", 1)[1].split()[0] not in (b"Z", b"X")
    except (OSError, IndexError):
        return True


class _Served(NotPopen):
    """A writer handed out by the server, as :class:`~cosim.log.process.LogProcess` uses it. It is
    the server's child, not ours: the server tells its exit code; if the server has gone, a pidfd
    (taken at once, so that a reused pid is never mistaken for it) tells whether it still runs.
    :class:`~cosim.log.process.LogProcess` counts its log closed only once it answered ``closed``."""

    def __init__(self, conn: socket.socket, pid: int, w_in: int, r_out: int) -> None:
        self._conn = conn
        self.pid = pid
        try:
            self._pidfd: int | None = os.pidfd_open(pid)
        except (OSError, AttributeError):
            self._pidfd = None
        self.stdin = os.fdopen(w_in, "wb", buffering=0)
        self.stdout = os.fdopen(r_out, "rb", buffering=0)
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is not None:
            return self.returncode
        try:
            msg = self._conn.recv(256)
        except BlockingIOError:
            return None
        except OSError:
            msg = b""
        try:
            kind, code = json.loads(msg) if msg else (None, None)
        except ValueError:
            kind, code = None, None
        if kind == "exit" and isinstance(code, int):
            return self._ended(code)
        # the server has gone first: the writer runs on, or has ended, how is not known
        if self._pidfd is not None:
            gone = bool(select.select([self._pidfd], [], [], 0)[0])
        else:
            gone = not _running(self.pid)
        return self._ended(0) if gone else None

    def _ended(self, code: int) -> int:
        self.returncode = code
        self._conn.close()
        if self._pidfd is not None:
            os.close(self._pidfd)
            self._pidfd = None
        return code

    def kill(self) -> None:
        if self.poll() is None:
            try:
                if self._pidfd is not None:
                    signal.pidfd_send_signal(self._pidfd, signal.SIGKILL)
                else:
                    os.kill(self.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


# ----------------------------------------------------------------------------------------------
# The server


def _imported_files() -> dict[str, list[int]]:
    """[mtime, size] of the files a writer runs: ours, and the packages whose upgrade matters."""
    out = {}
    for name, mod in list(sys.modules.items()):
        f = getattr(mod, "__file__", None)
        if f and (f.startswith(_ROOT + os.sep) or name in ("rerun", "rerun_bindings", "numpy", "pyarrow")):
            try:
                st = os.stat(f)
            except OSError:
                continue
            out[f] = [st.st_mtime_ns, st.st_size]
    return out


def _changed(files: dict[str, list[int]]) -> bool:
    for path, stamp in files.items():
        try:
            st = os.stat(path)
        except OSError:
            return True
        if [st.st_mtime_ns, st.st_size] != stamp:
            return True
    return False


class _Spare:
    """A fork of the server that imports what a writer needs, says ``ready`` with the files it
    imported, and waits for a job."""

    def __init__(self, own: dict[str, list[int]]) -> None:
        self.ctl, child = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self.own = own      # the server's files, which the spare runs as the server read them
        self.files: dict[str, list[int]] | None = None   # set once ready
        self.pid = os.fork()
        if self.pid == 0:
            try:
                keep = child.fileno()
                os.closerange(3, keep)     # the server's sockets: a spare holds none of them
                os.closerange(keep + 1, 1 << 16)
                signal.set_wakeup_fd(-1)
                signal.signal(signal.SIGCHLD, signal.SIG_DFL)
                _spare(child)
            finally:
                os._exit(1)
        child.close()

    def ready(self, files: dict[str, list[int]]) -> None:
        self.files = {**files, **self.own}   # the server's stamps: older, from before the fork

    def stale(self) -> bool:
        return _changed(self.files or self.own)


def _spare(ctl: socket.socket) -> None:
    from . import process
    process.writer_imports()      # the writer's slow part, done before any run asks
    ctl.send(json.dumps(["ready", _imported_files()]).encode())
    try:
        msg, fds, _, _ = socket.recv_fds(ctl, 1 << 20, 4)
    except OSError:
        os._exit(0)
    if not msg or len(fds) != 4:  # the server ended: nobody will use this spare
        os._exit(0)
    job = json.loads(msg)[1]
    ctl.close()
    sys.stderr.flush()
    for i, fd in enumerate(fds[:3]):  # the run's pipes and stderr in place of the server's /dev/null
        os.dup2(fd, i)
        os.close(fd)
    try:
        _take(job, fds[3])
    except Exception as exc:  # noqa: BLE001 - told on the run's stderr; the run sees the writer end
        print(f"cosim log server: the writer cannot take the run's place: {exc}", file=sys.stderr)
        os._exit(1)
    process._child()


def _take(job: dict, here: int) -> None:
    """This process as the run would have made its writer: folder, environment, umask, limits,
    affinity and niceness (the last two per thread: rerun's threads exist already)."""
    import contextlib
    import resource
    os.fchdir(here)
    os.close(here)
    os.environ.clear()
    os.environ.update(job["env"])
    os.umask(job["umask"])
    for name, (soft, hard) in job["limits"].items():   # lower or equal: the server checked
        resource.setrlimit(getattr(resource, name), (soft, hard))
    done: set[int] = set()
    while tids := {int(t) for t in os.listdir("/proc/self/task")} - done:   # until none is new: a
        for tid in tids:                          # thread started meanwhile by one not yet set
            with contextlib.suppress(OSError):    # (a thread that has ended meanwhile)
                os.sched_setaffinity(tid, job["affinity"])
            with contextlib.suppress(OSError):
                os.setpriority(os.PRIO_PROCESS, tid, job["nice"])
        done |= tids


def _unfit(job: dict) -> str | None:
    """Why the spare (this server's fork) cannot be the writer of the run that sent ``job``."""
    import resource
    if job.get("key") != _key():
        return "another interpreter or checkout"
    fit = _fit()
    if job.get("ids") != fit["ids"]:
        return "another user or group set"
    if job.get("flags") != fit["flags"]:
        return "other interpreter flags"
    if job["nice"] < os.nice(0):
        return "a niceness below the server's"
    for name, (soft, hard) in job["limits"].items():
        if _above(hard, resource.getrlimit(getattr(resource, name))[1]):
            return f"{name} above the server's"
    return None


def _above(a: int, b: int) -> bool:
    """a > b for resource limits, RLIM_INFINITY (-1) the largest."""
    import resource
    inf = resource.RLIM_INFINITY
    return b != inf and (a == inf or a > b)


def serve() -> int:
    """The server's loop (``python -m cosim.log.server``). Returns at once if one runs."""
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    try:
        listener.bind(address())
    except OSError:
        return 0
    listener.listen(16)
    own = _imported_files()
    wake_r, wake_w = os.pipe()
    for fd in (wake_r, wake_w):
        os.set_blocking(fd, False)
    signal.set_wakeup_fd(wake_w)
    signal.signal(signal.SIGCHLD, lambda *_: None)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    st = {"pid": os.getpid(), "started": time.time(), "served": 0, "idle_s": _idle_s()}
    served: dict[int, socket.socket] = {}   # pid of a writer handed out -> its run's socket
    failures = 0
    spare: _Spare | None = _Spare(own)
    next_at = None   # when to start the next spare: not while a short run's writer is busy
    last = time.monotonic()
    running = True
    while running:
        now = time.monotonic()
        if spare is None and next_at is not None and (not served or now >= next_at):
            if _changed(own):     # the code a new spare would run has changed: end
                break
            spare, next_at = _Spare(own), None
        if not served and now - last >= st["idle_s"]:
            break
        # while a writer is out, its end (SIGCHLD) wakes the loop; the idle time counts from then
        waits = ([] if served else [st["idle_s"] - (now - last)]) + ([next_at - now] if next_at else [])
        watch = [listener, wake_r] + ([spare.ctl] if spare is not None and spare.files is None else [])
        ready, _, _ = select.select(watch, [], [], max(0.05, min(waits)) if waits else None)
        if wake_r in ready:
            try:
                while os.read(wake_r, 512):
                    pass
            except BlockingIOError:
                pass
        # children that ended: a writer handed out (tell its run), or a spare that died unused
        while True:
            try:
                pid, status_ = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                break
            if not pid:
                break
            if pid in served:
                conn = served.pop(pid)
                try:
                    _send(conn, "exit", os.waitstatus_to_exitcode(status_))
                except OSError:
                    pass
                conn.close()
                last = time.monotonic()
            elif spare is not None and pid == spare.pid:
                spare.ctl.close()
                failures += 1
                spare = _Spare(own) if failures < FAILURES else None
                running = spare is not None
        if spare is not None and spare.files is None and spare.ctl in ready:
            try:
                kind, files = json.loads(spare.ctl.recv(1 << 20))
                spare.ready(files)
                failures = 0
            except (OSError, ValueError, TypeError):
                pass
        if listener in ready:
            try:
                conn, _ = listener.accept()
            except OSError:
                continue
            spare, handed, running = _answer(conn, spare, served, st)
            if handed:
                st["served"] += 1
                next_at = time.monotonic() + NEXT_S
            last = time.monotonic()
    listener.close()
    if spare is not None:
        spare.ctl.close()     # it reads the end of its socket and exits; killed if importing
        try:
            os.kill(spare.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    return 0


def _answer(conn: socket.socket, spare: _Spare | None, served: dict, st: dict
            ) -> tuple[_Spare | None, bool, bool]:
    """One request: (the spare now, whether a writer was handed out, whether to go on). A request
    that is not understood is dropped; the server goes on."""
    fds: list[int] = []
    handed, going = False, True
    try:
        if _peer_uid(conn) != os.getuid():
            return spare, False, True
        conn.settimeout(READ_S)
        msg, fds, _, _ = socket.recv_fds(conn, 1 << 20, 4)
        kind, *body = json.loads(msg)
        if kind == "status":
            _send(conn, "status", {**st, "writers": len(served), "root": _ROOT, "executable": sys.executable,
                                   "spare_pid": None if spare is None else spare.pid,
                                   "spare": "next" if spare is None else
                                   ("ready" if spare.files is not None else "starting")})
        elif kind == "stop":
            _send(conn, "stopped", os.getpid())
            going = False
        elif kind == "job" and len(body) == 1 and isinstance(body[0], dict) and len(fds) == 4:
            why = _unfit(body[0])
            if why is not None:
                _send(conn, "unfit", why)
            elif spare is not None and spare.stale():
                _send(conn, "stale")      # the run forks its own writer and starts a new server
                going = False
            elif spare is None or spare.files is None:
                _send(conn, "busy")
            else:
                socket.send_fds(spare.ctl, [msg], fds)
                pid, served[spare.pid] = spare.pid, conn
                spare.ctl.close()
                spare, handed = None, True
                _send(conn, "ok", pid)   # a run that has given up meanwhile: its pipes end the writer
    except (OSError, ValueError, TypeError, KeyError, AttributeError):
        pass
    for fd in fds:
        os.close(fd)
    if not handed:
        conn.close()
    return spare, handed, going


if __name__ == "__main__":
    sys.exit(serve())
