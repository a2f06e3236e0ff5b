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
    step, the inputs and the outputs. Each command is one byte on a pipe and each reply one
    byte on another (a blocking read: on a machine with more runnable processes than cores,
    spinning on the shared memory cost 50 times more than a pipe, and poll() with a timeout
    doubled the cost of a round trip), so a communication step costs one round trip: ``advance`` sends the step,
    and the child sets the inputs, steps, gets the state outputs and writes them to the shared
    memory, from which ``refresh`` copies them without a second round trip (nothing touches the
    FMU between its step and its refresh, so the FMI calls are those of the in-process block,
    in the same order). An FMU with direct-feedthrough outputs takes a second round trip in
    ``io``. The reply pipe also tells the death of the child at once (end of file). A monitor
    thread kills a child whose call has lasted longer than ``timeout_s``, or than one second
    after SIGINT/SIGTERM, which ends the master's blocked read the same way. Errors raised in
    the child (an FMI status above Warning) come back as the same exception.

Start-up and rollback
    The child enters initialization mode at ``start`` and leaves it at ``finish_start``, when
    the master sends the connected inputs at t0 (as in process). For a rejected step the child
    saves and restores the FMU's state (``fmi2GetFMUstate`` / ``fmi2SetFMUstate``) on the
    master's command; the state never crosses the process boundary.

The child ignores SIGINT and SIGTERM (Ctrl-C reaches the whole process group; the master stops
the run and closes the child), and dies with its parent (``PR_SET_PDEATHSIG``), so no FMU
process outlives a master killed with kill -9.
"""

from __future__ import annotations

import mmap
import os
import pickle
import subprocess
import sys
import threading
import time
from typing import Any

import numpy as np

from . import guard
from .errors import FMUCrashError, FMUError, RunInterrupted
from .fmu import FMUBlock

_OK, _ERR = b"K", b"E"
# Commands: start, finish start-up (inputs at t0, leave initialization mode), io,
# advance (+ refresh), io + advance (+ refresh), save and restore the FMU state, quit.
_START, _FINISH, _IO, _ADV, _IO_ADV, _SAVE, _RESTORE, _QUIT = b"S", b"F", b"I", b"A", b"B", b"G", b"R", b"Q"
# What the child is doing, written to the shared memory before each FMI call (slot 2).
_PHASES = {1: "set", 2: "step", 3: "get", 4: "io", 5: "init", 6: "save", 7: "restore"}
STARTUP_S = 60.0
_HEADER = 3  # t, H, phase


class IsolatedFMU(FMUBlock):
    """An FMU run in a child process; to the master, an FMUBlock like any other."""

    def c_step(self):
        return "has no C step (isolated: its calls go to another process)"

    def __init__(self, name: str, path, *, params: dict[str, Any] | None = None,
                 ports: dict[str, list[str]] | None = None, rate: int = 1,
                 where: str | None = None, file: str | None = None,
                 timeout_s: float = 10.0, interface: str = "co_simulation",
                 me: dict[str, Any] | None = None) -> None:
        self.interface = interface   # the child runs a cosim.fmu.me.MEBlock for "model_exchange"
        super().__init__(name, path, params=params, ports=ports, rate=rate, where=where, file=file)
        self.timeout_s = float(timeout_s)
        self._init = dict(name=name, path=str(path), params=params, ports=ports, rate=rate,
                          where=where, file=file, interface=interface, me=dict(me or {}))
        self._proc: subprocess.Popen | None = None
        self._mem: mmap.mmap | None = None
        self._fds: tuple[int, int] | None = None    # (command pipe, reply pipe)
        self._seq = [0, 0]        # calls sent, calls answered: read by the monitor thread
        self._limit = [self.timeout_s]
        self._killed: tuple | None = None           # why the monitor killed the child
        self._monitor: threading.Thread | None = None
        v2 = self.fmi_version == 2
        self._fn = {"set": "fmi2SetReal" if v2 else "fmi3SetFloat64",
                    "get": "fmi2GetReal" if v2 else "fmi3GetFloat64",
                    "step": "fmi2DoStep" if v2 else "fmi3DoStep",
                    "init": "fmi2ExitInitializationMode" if v2 else "fmi3ExitInitializationMode",
                    "save": "fmi2GetFMUstate" if v2 else "fmi3GetFMUState",
                    "restore": "fmi2SetFMUstate" if v2 else "fmi3SetFMUState"}
        self._fn["io"] = self._fn["set"] if self.inputs else self._fn["get"]
        if interface == "model_exchange":
            from .fmu.me import integration_text
            self._fn["step"] = "the Model Exchange integration of the step"
            self.integration = integration_text(**(me or {}))   # for cosim check

    def drop_inputs(self, names) -> None:
        """As in process; the child drops the same inputs, so that both see the same ports."""
        super().drop_inputs(names)
        self._dropped = sorted(set(getattr(self, "_dropped", ())) | set(names))

    # The FMU state stays in the child (one saved state, as in process); the master only says
    # when to save and when to restore it, one round trip each (a checkpoint every 1000 steps).
    def get_state(self):
        self._call(_SAVE, float(self._shm[0]), "save")
        return self._proc.pid

    def set_state(self, state) -> None:
        self._call(_RESTORE, float(self._shm[0]), "restore")

    def snapshot(self):
        from .errors import UserError
        raise UserError(f"block '{self.name}': an isolated FMU keeps one saved state (the master's); "
                        f"save() of a stepping run needs it in process (isolate = false)")

    def start(self, t0: float) -> None:
        n_in = sum(p.size for p in self.inputs)
        n_out = sum(p.size for p in self.outputs)
        size = 8 * (_HEADER + n_in + n_out)
        mfd = os.memfd_create(f"cosim-{self.name}", os.MFD_CLOEXEC)
        cmd_r, cmd_w = os.pipe2(os.O_CLOEXEC)
        rep_r, rep_w = os.pipe2(os.O_CLOEXEC)
        try:
            os.ftruncate(mfd, size)
            self._mem = mmap.mmap(mfd, size)
            env = {**os.environ, "COSIM_SCRATCH": str(guard.scratch_dir())}
            self._proc = subprocess.Popen(
                [sys.executable, "-m", "cosim.isolate", str(cmd_r), str(rep_w), str(mfd)],
                pass_fds=(cmd_r, rep_w, mfd), env=env, stdin=subprocess.DEVNULL)
        except BaseException:
            for fd in (cmd_w, rep_r):
                os.close(fd)
            raise
        finally:
            for fd in (mfd, cmd_r, rep_w):  # the child's ends: its death closes the reply pipe
                os.close(fd)
        self._fds = (cmd_w, rep_r)
        shm = np.frombuffer(self._mem, dtype=np.float64)
        self._shm = shm
        self._in = shm[_HEADER:_HEADER + n_in]
        self._out = shm[_HEADER + n_in:]
        self._monitor = threading.Thread(target=self._watch, name=f"cosim-isolate-{self.name}",
                                         daemon=True)
        self._monitor.start()
        msg = pickle.dumps({**self._init, "comm_step": self.comm_step, "t0": t0,
                            "dropped": getattr(self, "_dropped", [])})
        self._limit[0] = max(self.timeout_s, STARTUP_S)
        self._call(_START + len(msg).to_bytes(8, "little") + msg, t0, "start")
        self._limit[0] = self.timeout_s
        self._bind(t0)

    def finish_start(self, t0: float) -> None:
        """The connected inputs at t0 go to the child, which sets them in initialization mode and
        leaves it (as :meth:`FMUBlock.finish_start` in process); then the outputs at t0."""
        for (k, n), s in zip(self._in_offsets, self._in_slots):
            self._in[k:k + n] = self._vals[s]
        self._shm[0] = t0
        self._call(_FINISH, t0, "init")
        self._finish_refresh()

    def _call(self, cmd: bytes, t: float, what: str) -> None:
        seq = self._seq
        seq[0] += 1
        os.write(self._fds[0], cmd)
        r = os.read(self._fds[1], 1)
        seq[1] = seq[0]
        if r != _OK:
            self._failed(r, t, what)

    def _bind(self, t0: float) -> None:
        vals, shm, seq = self._vals, self._shm, self._seq
        (w, r), write, read = self._fds, os.write, os.read
        failed = self._failed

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

        def call(cmd: bytes, t: float, what: str) -> None:
            seq[0] += 1
            write(w, cmd)
            reply = read(r, 1)  # blocking: the monitor thread handles hangs and stop requests
            seq[1] = seq[0]
            if reply != _OK:
                failed(reply, t, what)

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

        def finish_refresh():
            refresh(t0)
            for s, view in ft:
                vals[s] = view.copy()

        io.fmi_call = (self.name, fn["io"])
        advance.fmi_call = (self.name, fn["step"])
        self.io, self.advance, self.refresh = io, advance, refresh  # type: ignore[method-assign]
        self._finish_refresh = finish_refresh
        offsets, k = [], 0
        for p in self.inputs:
            offsets.append((k, p.size))
            k += p.size
        self._in_offsets = offsets
        refresh(t0)

    def _watch(self) -> None:
        """Monitor thread: kill the child when a call takes longer than the limit, or than
        GRACE_S after a stop request; the master's blocked read then sees the end of file."""
        seq, last, since = self._seq, -1, 0.0
        while self._fds is not None and self._proc is not None:
            time.sleep(0.05)
            sent = seq[0]
            if sent == seq[1]:
                last = -1
                continue
            now = time.monotonic()
            if sent != last:
                last, since = sent, now
                continue
            waited = now - since
            if guard.STOP[0] and waited >= guard.GRACE_S:
                self._killed = ("stop", guard.STOP[0])
            elif waited >= self._limit[0]:
                self._killed = ("timeout", self._limit[0])
            else:
                continue
            proc = self._proc
            if proc is not None and proc.poll() is None:
                proc.kill()
            return

    def _failed(self, reply: bytes, t: float, what: str) -> None:
        """The reply to a call was not OK: raise the child's error, or say why it is gone."""
        if reply == _ERR:
            raise self._child_error()
        fn = self._what(what)
        proc = self._proc
        code = proc.wait(timeout=5) if proc is not None else None
        killed = self._killed
        if killed and killed[0] == "stop":
            guard.STOP[1] = True
            raise RunInterrupted(killed[1], t)
        if killed:
            raise FMUCrashError(f"block '{self.name}' did not return from {fn} within "
                                f"{killed[1]:g} s at t = {t:.6g} s",
                                block=self.name, function=fn, time=t)
        how = f"signal {-code}" if code is not None and code < 0 else f"exit code {code}"
        raise FMUCrashError(f"block '{self.name}' crashed ({how}) in {fn} at t = {t:.6g} s",
                            block=self.name, function=fn, time=t)

    def _what(self, what: str) -> str:
        if what == "start":
            return "start-up (unpack, load, instantiate, initialize)"
        if what in ("init", "save", "restore"):
            return self._fn[what]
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
            chunk = os.read(self._fds[1], n - len(buf))
            if not chunk:
                raise FMUCrashError(f"block '{self.name}': its process ended mid-reply",
                                    block=self.name)
            buf += chunk
        return buf

    def close(self) -> None:
        for k in ("refresh", "io", "advance"):
            self.__dict__.pop(k, None)
        proc, fds = self._proc, self._fds
        if proc is not None:
            try:
                if proc.poll() is None and fds is not None:
                    os.write(fds[0], _QUIT)
                    # freeing an FMU is quick; one that hangs there is killed
                    proc.wait(timeout=min(self.timeout_s, 10.0))
            except (OSError, subprocess.TimeoutExpired):
                proc.kill()
                proc.wait()
        self._proc, self._fds = None, None
        for fd in fds or ():
            os.close(fd)
        if self._monitor is not None:
            self._monitor.join(timeout=1)
            self._monitor = None
        self._shm = self._in = self._out = None  # type: ignore[assignment]
        if self._mem is not None:
            try:
                self._mem.close()
            except BufferError:  # a view still exported; the mapping goes with the object
                pass
            self._mem = None


# ---------------------------------------------------------------------------------------------
# the child: python -m cosim.isolate COMMAND_FD REPLY_FD MEMFD


def _child(cmd_fd: int, rep_fd: int, mem_fd: int) -> int:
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
            chunk = os.read(cmd_fd, n - len(buf))
            if not chunk:
                raise EOFError
            buf += chunk
        return buf

    def reply_error(exc: BaseException) -> None:
        attrs = {k: v for k, v in vars(exc).items() if isinstance(v, (str, int, float, type(None)))}
        msg = pickle.dumps({"cls": type(exc).__name__, "msg": str(exc), "attrs": attrs})
        os.write(rep_fd, _ERR + len(msg).to_bytes(8, "little") + msg)

    block = None
    try:
        if read_exact(1) != _START:
            return 2
        init = pickle.loads(read_exact(int.from_bytes(read_exact(8), "little")))
        try:
            comm_step, t0, dropped = init.pop("comm_step"), init.pop("t0"), init.pop("dropped")
            interface, me = init.pop("interface"), init.pop("me")
            if interface == "model_exchange":
                from .fmu.me import MEBlock
                block = MEBlock(**init, **me)
            else:
                block = FMUBlock(**init)
            block.optional_inputs |= frozenset(dropped)   # inputs = "start" as well: checked in the parent
            block.drop_inputs(dropped)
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
            block.start(t0)  # in initialization mode until _FINISH brings the inputs at t0
        except BaseException as exc:  # noqa: BLE001 - sent to the master
            reply_error(exc)
            return 1
        io, advance, refresh = block.io, block.advance, block.refresh
        concat = np.concatenate

        def publish() -> None:
            concat([vals[s] for s in out_slots], out=out)

        publish()
        os.write(rep_fd, _OK)
        read, write = os.read, os.write
        saved = None  # the FMU state of the last _SAVE
        while True:
            cmd = read(cmd_fd, 1)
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
                elif cmd == _FINISH:
                    shm[2] = 5
                    block.finish_start(shm[0])  # the connected inputs at t0, then exit init mode
                    publish()
                elif cmd == _SAVE:
                    shm[2] = 6
                    saved = block.get_state()
                elif cmd == _RESTORE:
                    shm[2] = 7
                    block.set_state(saved)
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
            write(rep_fd, _OK)
    except (EOFError, BrokenPipeError, ConnectionResetError):
        pass
    finally:
        if block is not None:
            block.close()
    return 0


if __name__ == "__main__":
    sys.exit(_child(int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])))
