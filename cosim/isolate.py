"""FMUs out of process: ``isolate = true`` on an FMU component, or ``cosim run --isolate``.

:class:`IsolatedFMU` is an :class:`~cosim.fmu.FMUBlock` to the master (same ports, feedthrough,
parameters and checks, read from the FMU in this process), but the FMU's binary is loaded and
called by a child process (``python -m cosim.isolate``) running an ordinary ``FMUBlock``. A
segfault, an abort or an exit of the FMU then ends only the child; the master reports it
(``block 'plant' crashed (signal 11) in fmi2DoStep at t = 0.5 s``), keeps its log and closes
it. A call that does not return within ``timeout_s`` (default
:data:`cosim.scenario.DEFAULT_TIMEOUT_S`) kills the child and is reported the same way
(``block 'plant' did not return from fmi2DoStep within 10 s at t = 0.5 s``); start-up
(unpacking, loading, instantiation and initialization) may take ``max(timeout_s, 60 s)``.

Exchange
    Values go through one shared memory segment of float64 (an anonymous ``memfd`` mapped by
    both processes: nothing in ``/dev/shm`` to leak when a process is killed): the time, the
    step, the inputs and the outputs. Each command is one byte on a socket pair and each reply
    one byte back, so a communication step costs one round trip: ``advance`` sends the step,
    and the child sets the inputs, steps, gets the state outputs and writes them to the shared
    memory, from which ``refresh`` copies them without a second round trip (nothing touches the
    FMU between its step and its refresh, so the FMI calls are those of the in-process block,
    in the same order). An FMU with direct-feedthrough outputs takes a second round trip in
    ``io``. The socket also tells the death of the child at once (end of file). Errors raised
    in the child (an FMI status above Warning) come back as the same exception.

The child ignores SIGINT and SIGTERM (Ctrl-C reaches the whole process group; the master stops
the run and closes the child), and dies with its parent (``PR_SET_PDEATHSIG``), so no FMU
process outlives a master killed with kill -9.
"""

from __future__ import annotations

import mmap
import os
import pickle
import select
import socket
import subprocess
import sys
import time
from typing import Any

import numpy as np

from . import guard
from .errors import FMUCrashError, FMUError, RunInterrupted
from .fmu import FMUBlock

_OK, _ERR = b"K", b"E"
# Commands: start, io, advance (+ refresh), io + advance (+ refresh), quit.
_START, _IO, _ADV, _IO_ADV, _QUIT = b"S", b"I", b"A", b"B", b"Q"
# What the child is doing, written to the shared memory before each FMI call (slot 2).
_PHASES = {1: "set", 2: "step", 3: "get", 4: "io"}
STARTUP_S = 60.0
_HEADER = 3  # t, H, phase


class IsolatedFMU(FMUBlock):
    """An FMU run in a child process; to the master, an FMUBlock like any other."""

    def __init__(self, name: str, path, *, params: dict[str, Any] | None = None,
                 ports: dict[str, list[str]] | None = None, rate: int = 1,
                 where: str | None = None, file: str | None = None,
                 timeout_s: float = 10.0) -> None:
        super().__init__(name, path, params=params, ports=ports, rate=rate, where=where, file=file)
        self.timeout_s = float(timeout_s)
        self._init = dict(name=name, path=str(path), params=params, ports=ports, rate=rate,
                          where=where, file=file)
        self._proc: subprocess.Popen | None = None
        self._sock: socket.socket | None = None
        self._mem: mmap.mmap | None = None
        v2 = self.fmi_version == 2
        self._fn = {"set": "fmi2SetReal" if v2 else "fmi3SetFloat64",
                    "get": "fmi2GetReal" if v2 else "fmi3GetFloat64",
                    "step": "fmi2DoStep" if v2 else "fmi3DoStep"}
        self._fn["io"] = self._fn["set"] if self.inputs else self._fn["get"]

    # ---------- the child ----------
    def start(self, t0: float) -> None:
        n_in = sum(p.size for p in self.inputs)
        n_out = sum(p.size for p in self.outputs)
        size = 8 * (_HEADER + n_in + n_out)
        mfd = os.memfd_create(f"cosim-{self.name}", os.MFD_CLOEXEC)
        parent, child = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            os.ftruncate(mfd, size)
            self._mem = mmap.mmap(mfd, size)
            env = {**os.environ, "COSIM_SCRATCH": str(guard.scratch_dir())}
            self._proc = subprocess.Popen(
                [sys.executable, "-m", "cosim.isolate", str(child.fileno()), str(mfd)],
                pass_fds=(child.fileno(), mfd), env=env, stdin=subprocess.DEVNULL)
        finally:
            child.close()
            os.close(mfd)
        self._sock = parent
        self._fd = parent.fileno()
        self._poll = select.poll()
        self._poll.register(self._fd, select.POLLIN)
        shm = np.frombuffer(self._mem, dtype=np.float64)
        self._shm = shm
        self._in = shm[_HEADER:_HEADER + n_in]
        self._out = shm[_HEADER + n_in:]
        msg = pickle.dumps({**self._init, "comm_step": self.comm_step, "t0": t0})
        os.write(self._fd, _START + len(msg).to_bytes(8, "little") + msg)
        self._wait(t0, "start", max(self.timeout_s, STARTUP_S))
        self._bind(t0)

    def _bind(self, t0: float) -> None:
        vals, shm, fd, wait = self._vals, self._shm, self._fd, self._wait
        write, poll, read = os.write, self._poll.poll, os.read
        slice_ms = 250

        def views(ports, base):
            out, k = [], 0
            for p in ports:
                out.append(base[k:k + p.size])
                k += p.size
            return out

        in_pairs = list(zip(views(self.inputs, self._in), self._in_slots))
        out_views = views(self.outputs, self._out)
        state = [(self._out_slots[i], out_views[i]) for i in self.state_outputs]
        ft = [(self._out_slots[i], out_views[i]) for i in self.feedthrough_outputs]
        fn = self._fn

        timeout = self.timeout_s

        def call(cmd: bytes, t: float, what: str) -> None:
            write(fd, cmd)
            if poll(slice_ms):
                r = read(fd, 1)
                if r != _OK:
                    wait(t, what, timeout, r)
            else:
                wait(t, what, timeout, None, slice_ms / 1000)

        def copy_in() -> None:
            for dst, s in in_pairs:
                dst[:] = vals[s]

        if ft:
            def io(t):
                copy_in()
                shm[0] = t
                call(_IO, t, "io")
                for s, view in ft:
                    vals[s] = view.copy()
            adv_cmd = _ADV
        elif in_pairs:
            def io(t):
                copy_in()  # set in the child with the step: nothing reads them before
            adv_cmd = _IO_ADV
        else:
            def io(t):
                pass
            adv_cmd = _ADV

        def advance(t, H):
            shm[0] = t
            shm[1] = H
            call(adv_cmd, t, "step")

        def refresh(t):
            for s, view in state:
                vals[s] = view.copy()  # a copy: held values must not change under readers

        io.fmi_call = (self.name, fn["io"])
        advance.fmi_call = (self.name, fn["step"])
        self.io, self.advance, self.refresh = io, advance, refresh  # type: ignore[method-assign]
        refresh(t0)

    def _wait(self, t: float, what: str, timeout: float, reply: bytes | None = None,
              waited: float = 0.0) -> None:
        """The child's reply to the last command: ``reply`` if the fast path read one, else
        wait for it in slices (to see stop requests) for up to ``timeout`` (``waited``
        already). Returns on OK; raises the child's error, or on its death, a timeout or a stop."""
        t_start = time.monotonic() - waited
        while reply is None:
            if self._poll.poll(250):
                reply = os.read(self._fd, 1)
                break
            waited = time.monotonic() - t_start
            if guard.STOP[0] and waited >= guard.GRACE_S:
                self._kill()
                guard.STOP[1] = True
                raise RunInterrupted(guard.STOP[0], t)
            if waited >= timeout:
                fn = self._what(what)
                self._kill()
                raise FMUCrashError(f"block '{self.name}' did not return from {fn} within "
                                    f"{timeout:g} s at t = {t:.6g} s",
                                    block=self.name, function=fn, time=t)
        if reply == _OK:
            return
        if reply == _ERR:
            raise self._child_error()
        self._crashed(t, what)  # end of file: the child is gone

    def _what(self, what: str) -> str:
        if what == "start":
            return "start-up (unpack, load, instantiate, initialize)"
        phase = _PHASES.get(int(self._shm[2]), what)
        return self._fn.get(phase, phase)

    def _child_error(self) -> BaseException:
        n = int.from_bytes(self._read_exact(8), "little")
        info = pickle.loads(self._read_exact(n))
        from . import errors
        cls = getattr(errors, info["cls"], None)
        if not (isinstance(cls, type) and issubclass(cls, BaseException)):
            cls = FMUError
        exc = cls.__new__(cls)
        BaseException.__init__(exc, info["msg"])
        exc.__dict__.update(info["attrs"])
        return exc

    def _read_exact(self, n: int) -> bytes:
        buf = b""
        while len(buf) < n:
            chunk = os.read(self._fd, n - len(buf))
            if not chunk:
                raise FMUCrashError(f"block '{self.name}': its process ended mid-reply",
                                    block=self.name)
            buf += chunk
        return buf

    def _crashed(self, t: float, what: str) -> None:
        proc = self._proc
        code = proc.wait(timeout=5) if proc is not None else None
        how = f"signal {-code}" if code is not None and code < 0 else f"exit code {code}"
        fn = self._what(what)
        raise FMUCrashError(f"block '{self.name}' crashed ({how}) in {fn} at t = {t:.6g} s",
                            block=self.name, function=fn, time=t)

    def _kill(self) -> None:
        if self._proc is not None and self._proc.poll() is None:
            self._proc.kill()
            self._proc.wait()

    def close(self) -> None:
        for k in ("refresh", "io", "advance"):
            self.__dict__.pop(k, None)
        proc, self._proc = self._proc, None
        if proc is not None:
            try:
                if proc.poll() is None:
                    os.write(self._fd, _QUIT)
                    # freeing an FMU is quick; one that hangs there is killed
                    proc.wait(timeout=min(self.timeout_s, 10.0))
            except (OSError, subprocess.TimeoutExpired):
                proc.kill()
                proc.wait()
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        self._shm = self._in = self._out = None  # type: ignore[assignment]
        if self._mem is not None:
            try:
                self._mem.close()
            except BufferError:  # a view still exported; the mapping goes with the object
                pass
            self._mem = None


# ---------------------------------------------------------------------------------------------
# the child: python -m cosim.isolate SOCKET_FD MEMFD


def _child(sock_fd: int, mem_fd: int) -> int:
    import ctypes
    import signal as sig
    sig.signal(sig.SIGINT, sig.SIG_IGN)   # the master decides when the run stops
    sig.signal(sig.SIGTERM, sig.SIG_IGN)
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, sig.SIGKILL)  # PR_SET_PDEATHSIG: die with the master
    except (OSError, AttributeError):
        pass
    if os.getppid() == 1:
        return 0  # the master died before we could ask to die with it
    mem = mmap.mmap(mem_fd, 0)
    shm = np.frombuffer(mem, dtype=np.float64)

    def read_exact(n: int) -> bytes:
        buf = b""
        while len(buf) < n:
            chunk = os.read(sock_fd, n - len(buf))
            if not chunk:
                raise EOFError
            buf += chunk
        return buf

    def reply_error(exc: BaseException) -> None:
        attrs = {k: v for k, v in vars(exc).items() if isinstance(v, (str, int, float, type(None)))}
        msg = pickle.dumps({"cls": type(exc).__name__, "msg": str(exc), "attrs": attrs})
        os.write(sock_fd, _ERR + len(msg).to_bytes(8, "little") + msg)

    block = None
    try:
        if read_exact(1) != _START:
            return 2
        init = pickle.loads(read_exact(int.from_bytes(read_exact(8), "little")))
        try:
            comm_step, t0 = init.pop("comm_step"), init.pop("t0")
            block = FMUBlock(**init)
            block.comm_step = comm_step
            n_in = sum(p.size for p in block.inputs)
            ins, k = [], _HEADER
            for p in block.inputs:
                ins.append(shm[k:k + p.size])
                k += p.size
            out = shm[_HEADER + n_in:]
            vals = ins + [np.zeros(p.size) for p in block.outputs]
            n_i = len(ins)
            out_slots = list(range(n_i, len(vals)))
            block.bind(vals, list(range(n_i)), out_slots)
            block.start(t0)
        except BaseException as exc:  # noqa: BLE001 - sent to the master
            reply_error(exc)
            return 1
        io, advance, refresh = block.io, block.advance, block.refresh
        concat = np.concatenate

        def publish() -> None:
            concat([vals[s] for s in out_slots], out=out)

        publish()
        os.write(sock_fd, _OK)
        read, write = os.read, os.write
        while True:
            cmd = read(sock_fd, 1)
            try:
                if cmd == _ADV or cmd == _IO_ADV:
                    t, H = shm[0], shm[1]
                    if cmd == _IO_ADV:
                        shm[2] = 1
                        io(t)
                    shm[2] = 2
                    advance(t, H)
                    shm[2] = 3
                    refresh(t + H)
                    publish()
                elif cmd == _IO:
                    shm[2] = 4
                    io(shm[0])
                    publish()
                elif cmd == _QUIT or not cmd:
                    break
                else:
                    return 2
            except BaseException as exc:  # noqa: BLE001 - sent to the master
                reply_error(exc)
                continue
            write(sock_fd, _OK)
    except (EOFError, BrokenPipeError, ConnectionResetError):
        pass
    finally:
        if block is not None:
            block.close()
    return 0


if __name__ == "__main__":
    sys.exit(_child(int(sys.argv[1]), int(sys.argv[2])))
