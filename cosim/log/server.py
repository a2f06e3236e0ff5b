"""The log server: a resident process that keeps a log writer ready for the next ``cosim run``.

A log writer (:mod:`cosim.log.process`) must import rerun before it can write a row: 0.6-1 s,
longer than building and simulating the default scenario, so it is what a short ``cosim run``
waits for. The first logged ``cosim run`` therefore leaves this server behind (with
``COSIM_LOG_SERVER=0`` it does not). The server keeps one *spare*: a process that has imported
rerun and the writer, and waits. The next ``cosim run`` hands the spare its pipes (file
descriptors over a Unix socket, ``SCM_RIGHTS``), and the spare becomes that run's writer exactly
as a fork of the run would be: the same messages and answers, its lines on the run's stderr, the
run's working folder, environment, umask, niceness and file-size and open-file limits. The
server then starts the next spare. When no spare is ready (the server is starting one, or none
runs) ``cosim run`` forks a writer of its own, as it would without a server: the server can
only save time, never lose a log.

One server per user, Python interpreter and checkout, on a Linux abstract socket (nothing is left
on disk). Both ends check that the other is the same user (``SO_PEERCRED``): a run tells nothing to
a server of another user who took the name first (it then forks its own writer). It ends

- after :data:`IDLE_S` seconds without a run (``COSIM_LOG_SERVER_IDLE``),
- on ``cosim log-server stop``,
- as soon as a file its spare imported (ours, or rerun, numpy, pyarrow) has changed, or is asked
  for by another interpreter or checkout: that run forks its own writer, and leaves a new server.

The server imports only the standard library and starts no thread, so that each spare can be a
fork of it (rerun starts threads when it is imported: a fork of a process that has imported it
would not be safe).

Messages are pickled tuples on a ``SOCK_SEQPACKET`` socket: ``("job", {...})`` with three
descriptors (the writer's input, its answers, the run's stderr), answered ``("ok", pid)``,
``("busy",)`` or ``("stale",)``, then ``("exit", code)`` when that writer has ended;
``("status",)`` and ``("stop",)``.

    cosim log-server start | status | stop
"""

from __future__ import annotations

import os
import pickle
import select
import signal
import socket
import struct
import sys
import time

from .process import NotPopen

IDLE_S = 900.0      # a server without a run for this long ends (COSIM_LOG_SERVER_IDLE)
ANSWER_S = 0.5      # longest wait for the server's answer before a run forks its own writer
FAILURES = 3        # spares that die before they are ready, in a row, before the server gives up
NEXT_S = 5.0        # the next spare starts when the writer handed out ends, or this long after
_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
_LIMITS = ("RLIMIT_FSIZE", "RLIMIT_NOFILE", "RLIMIT_CORE")   # a run's limits its writer takes


def enabled() -> bool:
    """Whether ``cosim run`` uses (and leaves behind) a log server: on Linux, unless
    ``COSIM_LOG_SERVER`` is 0, off, false or no."""
    off = os.environ.get("COSIM_LOG_SERVER", "1").strip().lower() in ("0", "off", "false", "no")
    return not off and sys.platform.startswith("linux") and hasattr(socket, "send_fds")


def _key() -> tuple[str, str]:
    return os.path.realpath(sys.executable), _ROOT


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


# ----------------------------------------------------------------------------------------------
# The run's side


def _request(msg: tuple, fds: tuple[int, ...] = (), timeout: float = ANSWER_S):
    """(socket, answer) of one request; (None, None) when no server answers."""
    s = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    s.settimeout(timeout)
    try:
        s.connect(address())
        if _peer_uid(s) != os.getuid():   # an abstract name anyone may bind: not ours, told nothing
            raise ConnectionRefusedError
        socket.send_fds(s, [pickle.dumps(msg, protocol=5)], list(fds))
        answer = s.recv(1 << 16)
        return s, pickle.loads(answer)
    except (OSError, pickle.UnpicklingError, EOFError):
        s.close()
        return None, None


def _peer_uid(s: socket.socket) -> int:
    """The user of the process at the other end of a connected Unix socket (SO_PEERCRED)."""
    return struct.unpack("3i", s.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i")))[1]


def writer():
    """(the server's spare as this run's writer, a Popen-like object; ``"ok"``) or (None, why:
    ``"none"`` no server answered, ``"busy"`` its spare is not ready, ``"stale"`` it has ended
    because its files changed)."""
    r_in, w_in = os.pipe()
    r_out, w_out = os.pipe()
    umask = os.umask(0o022)
    os.umask(umask)
    import resource
    limits = {n: resource.getrlimit(getattr(resource, n)) for n in _LIMITS if hasattr(resource, n)}
    job = {"key": _key(), "cwd": os.getcwd(), "env": dict(os.environ), "umask": umask,
           "nice": os.nice(0), "limits": limits}
    s, answer = _request(("job", job), fds=(r_in, w_out, 2))
    os.close(r_in)
    os.close(w_out)
    if s is not None and answer[0] == "ok":
        s.setblocking(False)
        return _Served(s, int(answer[1]), w_in, r_out), "ok"
    os.close(w_in)
    os.close(r_out)
    if s is not None:
        s.close()
    return None, ("none" if answer is None else str(answer[0]))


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
    s, answer = _request(("status",))
    if s is not None:
        s.close()
    return answer[1] if answer and answer[0] == "status" else None


def stop() -> int | None:
    """Stop the running server (a writer it handed out finishes its log); its pid, or None."""
    s, answer = _request(("stop",), timeout=5.0)
    if s is not None:
        s.close()
    return answer[1] if answer and answer[0] == "stopped" else None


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
    the server's child, not ours: the server tells its exit code; if the server has gone, the
    kernel tells whether it still runs."""

    def __init__(self, conn: socket.socket, pid: int, w_in: int, r_out: int) -> None:
        self._conn = conn
        self.pid = pid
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
        if msg:
            self.returncode = int(pickle.loads(msg)[1])
            self._conn.close()
            return self.returncode
        if _running(self.pid):   # the server ended first: the writer runs on, or has ended
            return None
        self.returncode = 0          # how it ended is not known; its answers said
        return self.returncode


# ----------------------------------------------------------------------------------------------
# The server


class _Spare:
    """A fork of the server that imports what a writer needs, says ``ready`` with the files it
    imported, and waits for a job."""

    def __init__(self) -> None:
        self.ctl, child = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self.files: dict[str, tuple[int, int]] | None = None   # set once ready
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

    def stale(self) -> bool:
        for path, (mtime, size) in (self.files or {}).items():
            try:
                st = os.stat(path)
            except OSError:
                return True
            if (st.st_mtime_ns, st.st_size) != (mtime, size):
                return True
        return False


def _imported_files() -> dict[str, tuple[int, int]]:
    """(mtime, size) of the files a writer runs: ours, and the packages whose upgrade matters."""
    out = {}
    for name, mod in list(sys.modules.items()):
        f = getattr(mod, "__file__", None)
        if f and (f.startswith(_ROOT + os.sep) or name in ("rerun", "rerun_bindings", "numpy", "pyarrow")):
            try:
                st = os.stat(f)
            except OSError:
                continue
            out[f] = (st.st_mtime_ns, st.st_size)
    return out


def _spare(ctl: socket.socket) -> None:
    from . import process
    process.writer_imports()      # the writer's slow part, done before any run asks
    ctl.send(pickle.dumps(("ready", _imported_files()), protocol=5))
    try:
        msg, fds, _, _ = socket.recv_fds(ctl, 1 << 20, 3)
    except OSError:
        os._exit(0)
    if not msg or len(fds) != 3:  # the server ended: nobody will use this spare
        os._exit(0)
    job = pickle.loads(msg)[1]
    ctl.close()
    sys.stderr.flush()
    for i, fd in enumerate(fds):  # the run's pipes and stderr in place of the server's /dev/null
        os.dup2(fd, i)
        os.close(fd)
    _take(job)
    process._child()


def _take(job: dict) -> None:
    """This process as the run would have made its writer: folder, environment, umask, limits."""
    import resource
    try:
        os.chdir(job["cwd"])
    except OSError:
        pass
    os.environ.clear()
    os.environ.update(job["env"])
    os.umask(job["umask"])
    for name, (soft, hard) in job["limits"].items():
        try:
            resource.setrlimit(getattr(resource, name), (soft, hard))
        except (OSError, ValueError, AttributeError):   # a limit above ours: kept as it is
            pass
    if job["nice"] > os.nice(0):
        os.nice(job["nice"] - os.nice(0))


def serve() -> int:
    """The server's loop (``python -m cosim.log.server``). Returns at once if one runs."""
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    try:
        listener.bind(address())
    except OSError:
        return 0
    listener.listen(16)
    wake_r, wake_w = os.pipe()
    for fd in (wake_r, wake_w):
        os.set_blocking(fd, False)
    signal.set_wakeup_fd(wake_w)
    signal.signal(signal.SIGCHLD, lambda *_: None)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    idle_s = _idle_s()
    started = time.time()
    served: dict[int, socket.socket] = {}   # pid of a writer handed out -> its run's socket
    count = failures = 0
    spare: _Spare | None = _Spare()
    next_at = None   # when to start the next spare: not while a short run's writer is busy
    last = time.monotonic()
    running = True
    while running:
        now = time.monotonic()
        if spare is None and next_at is not None and (not served or now >= next_at):
            spare, next_at = _Spare(), None
        left = idle_s - (now - last)
        if left <= 0 and not served:
            break
        wait = left if next_at is None else min(left, next_at - now)
        watch = [listener, wake_r] + ([spare.ctl] if spare is not None and spare.files is None else [])
        ready, _, _ = select.select(watch, [], [], max(0.05, wait))
        if wake_r in ready:
            try:
                while os.read(wake_r, 512):
                    pass
            except BlockingIOError:
                pass
        # children that ended: a writer handed out (tell its run), or a spare that died unused
        while True:
            try:
                pid, st = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                break
            if not pid:
                break
            if pid in served:
                conn = served.pop(pid)
                try:
                    conn.send(pickle.dumps(("exit", os.waitstatus_to_exitcode(st)), protocol=5))
                except OSError:
                    pass
                conn.close()
                last = time.monotonic()
            elif spare is not None and pid == spare.pid:
                spare.ctl.close()
                failures += 1
                spare = _Spare() if failures < FAILURES else None
                running = spare is not None
        if spare is not None and spare.files is None and spare.ctl in ready:
            try:
                msg = spare.ctl.recv(1 << 20)
                spare.files = pickle.loads(msg)[1] if msg else None
                failures = 0
            except (OSError, pickle.UnpicklingError, EOFError, IndexError):
                pass
        if listener in ready:
            try:
                conn, _ = listener.accept()
            except OSError:
                continue
            spare, handed, running = _answer(conn, spare, served, count, started, idle_s)
            count += handed
            if handed:
                next_at = time.monotonic() + NEXT_S
            last = time.monotonic()
    listener.close()
    if spare is not None:
        _end_spare(spare)
    return 0


def _end_spare(spare: _Spare) -> None:
    spare.ctl.close()     # it reads the end of its socket and exits
    try:
        os.kill(spare.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def _answer(conn: socket.socket, spare: _Spare | None, served: dict, count: int, started: float,
            idle_s: float) -> tuple[_Spare | None, int, bool]:
    """One request: (the spare now, 1 if a writer was handed out, whether to go on)."""
    fds: list[int] = []
    try:
        if _peer_uid(conn) != os.getuid():
            conn.close()
            return spare, 0, True
        conn.settimeout(1.0)
        msg, fds, _, _ = socket.recv_fds(conn, 1 << 20, 3)
        kind, *body = pickle.loads(msg)
    except Exception:  # noqa: BLE001 - a malformed request is dropped, the server goes on
        for fd in fds:
            os.close(fd)
        conn.close()
        return spare, 0, True

    def reply(*answer) -> None:
        try:
            conn.send(pickle.dumps(answer, protocol=5))
        except OSError:
            pass

    handed, going = 0, True
    if kind == "status":
        reply("status", {"pid": os.getpid(), "started": started, "served": count, "idle_s": idle_s,
                         "writers": len(served), "root": _ROOT, "executable": _key()[0],
                         "spare_pid": None if spare is None else spare.pid,
                         "spare": "next" if spare is None else ("ready" if spare.files is not None
                                                                else "starting")})
    elif kind == "stop":
        reply("stopped", os.getpid())
        going = False
    elif kind == "job" and (body[0].get("key") != _key() or (spare is not None and spare.stale())):
        reply("stale")        # the run forks its own writer and starts a new server
        going = False
    elif kind == "job" and spare is not None and spare.files is not None and len(fds) == 3:
        try:
            socket.send_fds(spare.ctl, [msg], fds)
        except OSError:
            reply("busy")
        else:
            served[spare.pid] = conn
            reply("ok", spare.pid)
            spare.ctl.close()
            spare, handed = None, 1
    else:
        reply("busy")
    for fd in fds:
        os.close(fd)
    if not handed:
        conn.close()
    return spare, handed, going


if __name__ == "__main__":
    sys.exit(serve())
