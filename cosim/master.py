"""The fixed-step co-simulation master.

Every block sits on one time grid t_k = t0 + k h. A block of ``rate`` m is active every m-th
step and is advanced by m h; between its steps its outputs and inputs are held (zero-order hold).
One communication step k does, in this order:

1. ``io(t_k)`` of each active block, in an order derived from direct feedthrough (a block whose
   feedthrough output feeds another comes first): the block reads its inputs and publishes the
   outputs that depend on them. Outputs that do not (the state outputs) were published before.
2. record the signals at t_k;
3. ``advance(t_k, m h)`` of each active block, with its inputs held;
4. ``refresh(t_k+1)`` of each block whose step ends at t_k+1: it publishes its new state outputs.

Feedback through a block without feedthrough (a plant) is therefore a Gauss-Seidel sweep in
which the controller sees the plant's outputs at t_k, as on a real sampled loop. A cycle of
direct-feedthrough connections (an algebraic loop) has no such order and is refused before the run.
Results are deterministic: nothing depends on timing, threads or dictionary order.
"""

from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass
from operator import itemgetter
from typing import Any, Callable, Sequence

import numpy as np

from . import guard
from .block import Block, Port
from .errors import (AlgebraicLoopError, ConnectionError_, CosimError, DivergedError, FMUError, HaltedError,
                     RunError, RunInterrupted, ScenarioError, StepRejected)
from .results import Event


# np.concatenate without the __array_function__ dispatch (NEP 18): the recorder's one copy per
# step costs about 30 % less; the same function for plain arrays, which the outputs are.
_concatenate = getattr(np.concatenate, "_implementation", np.concatenate)


@dataclass(frozen=True)
class Connection:
    """``src.port -> dst.port``; ``where`` locates it in the scenario for messages."""

    src: str
    src_port: str
    dst: str
    dst_port: str
    where: str | None = None

    @classmethod
    def parse(cls, text: str, where: str | None = None, file: str | None = None) -> "Connection":
        parts = [p.strip() for p in text.split("->")]
        ends = [p.split(".") for p in parts]
        if len(parts) != 2 or any(len(e) != 2 or not all(e) for e in ends):
            raise ConnectionError_(f"expected \"block.port -> block.port\", got {text!r}",
                                   file=file, field=where)
        (a, ap), (b, bp) = ends
        return cls(a, ap, b, bp, where)

    def __str__(self) -> str:
        return f"{self.src}.{self.src_port} -> {self.dst}.{self.dst_port}"


@dataclass
class RunStats:
    steps: int = 0
    t_end: float = 0.0
    wall_time: float = 0.0
    status: str = "completed"          # completed | diverged | halted | failed | interrupted
    message: str = ""


class Recorder:
    """Collects rows of recorded signals into a fixed chunk buffer and hands full chunks to sinks.

    A sink has ``write(t: (N,), data: (N, W))``; memory does not grow with the
    run unless a sink keeps the chunks (the in-memory result does; the Rerun log and the metrics do
    not).

    The master records a row as its time in ``times`` and its values, packed by :meth:`packer`,
    in ``packed``; they are unpacked into ``t`` and ``data`` only when something reads them (a
    scan of the monitors, the bound, a flush). Packing the row's float arrays into one bytes
    object costs about half of one np.concatenate into a row of ``data``, and it copies the
    values at once, like the concatenate: a block may reuse its arrays after the row.
    """

    def __init__(self, names: Sequence[str], sizes: Sequence[int], sinks: Sequence[Any], *,
                 chunk: int = 1000) -> None:
        self.names, self.sizes = list(names), list(sizes)
        self.width = int(sum(sizes))
        self.offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
        self.sinks = list(sinks)
        self.chunk = int(chunk)
        self.t = np.empty(self.chunk)
        self.data = np.empty((self.chunk, max(self.width, 1)))
        self.times: list[float] = [0.0] * self.chunk
        self.packed: list[bytes | None] = [None] * self.chunk
        self.n = 0
        self.unpacked = 0   # rows [0, unpacked) of the buffer are in t and data
        self.rows = 0
        # Monitors (cosim.monitors.Monitors) are checked on the rows as they are flushed, and
        # every scan_rows rows when one of them may halt the run; the master calls reached()
        # whenever n reaches stop.
        self.monitors: Any = None
        self.halting = True
        self.scan_rows = self.chunk
        self.scanned = 0
        self.stop = self.chunk

    def set_monitors(self, monitors: Any, scan_rows: int) -> None:
        self.monitors = monitors
        self.scan_rows = max(1, min(int(scan_rows), self.chunk)) if monitors.halts else self.chunk
        self.stop = self.scan_rows

    def packer(self, values: Sequence[Any]) -> Callable[[Sequence[Any]], bytes]:
        """The function that packs a row of ``values`` (one per signal, as they are now): the
        bytes of float64 arrays joined, or, when one is not a contiguous float64 array of its
        signal's size (a list, a view with strides, integers), :meth:`pack_any`."""
        f8 = np.dtype(float)
        exact = len(values) == len(self.sizes) and all(
            isinstance(v, np.ndarray) and v.dtype == f8 and v.shape == (size,) and v.flags.c_contiguous
            for v, size in zip(values, self.sizes))
        return b"".join if exact else self.pack_any

    def pack_any(self, values: Sequence[Any]) -> bytes:
        """A row of any array-likes, converted to float as np.concatenate converts them."""
        row = np.empty(self.width)
        _concatenate(values, out=row)
        return row.tobytes()

    def _unpack(self) -> None:
        """Copy the rows packed since the last call into ``t`` and ``data``."""
        a, n = self.unpacked, self.n
        if a >= n:
            return
        blob = b"".join(self.packed[a:n])
        if len(blob) != (n - a) * 8 * self.width:  # an output changed its size or type midway
            i = next(i for i in range(a, n) if len(self.packed[i]) != 8 * self.width)
            raise CosimError(f"the row recorded at t = {self.times[i]:.6g} s has "
                             f"{len(self.packed[i]) / 8:g} values instead of {self.width} "
                             f"({', '.join(self.names)}): every output must stay a float array of its "
                             f"port's size")
        if self.width:
            self.data[a:n].reshape(-1)[:] = np.frombuffer(blob)
        self.t[a:n] = self.times[a:n]
        self.unpacked = n

    def _scan(self) -> HaltedError | None:
        """Check the monitors on the rows not checked yet; a halt drops the rows after its row."""
        m, a, n = self.monitors, self.scanned, self.n
        if m is None or a >= n:
            return None
        self._unpack()
        halt = m.scan(self.t[a:n], self.data[a:n, :self.width], self.halting)
        if halt is not None:
            self.n = self.unpacked = n = a + halt.row + 1
        self.scanned = n
        return halt

    def reached(self) -> int:
        """Called by the master when ``n`` reaches ``stop``: a full chunk is flushed, else the
        monitors check the new rows. Returns the next ``stop``."""
        if self.n >= self.chunk:
            self.flush()
        else:
            halt = self._scan()
            if halt is not None:
                self.flush(halt)
        self.stop = min(self.n + self.scan_rows, self.chunk)
        return self.stop

    def send(self) -> int:
        """Hand the buffered rows to the sinks now (the wall-time bound on a log's delay);
        returns the next ``stop``."""
        self.flush()
        self.stop = min(self.n + self.scan_rows, self.chunk)
        return self.stop

    def check_halt(self) -> None:
        """Check the monitors on the rows buffered; raise (after flushing) if one halts the run."""
        halt = self._scan()
        if halt is not None:
            self.flush(halt)

    def column(self, name: str) -> slice:
        i = self.names.index(name)
        return slice(int(self.offsets[i]), int(self.offsets[i + 1]))

    bound: float | None = None   # set by the master: a row beyond it means the loop diverged
    unbounded: np.ndarray | None = None   # per column: exempt from the bound (Port.bounded False)

    def first_beyond(self, bound: float) -> tuple[float, str, str] | None:
        """(time, signal, what) of the first buffered row with a value beyond ``bound`` or not finite."""
        n = self.n
        if not n or not self.width:
            return None
        self._unpack()
        d = self.data[:n, :self.width]
        lim = bound if self.unbounded is None else np.where(self.unbounded, np.inf, bound)
        with np.errstate(invalid="ignore"):
            bad = ~(np.abs(d) < lim)
        rows = np.flatnonzero(bad.any(1))
        if not rows.size:
            return None
        i = int(rows[0])
        col = int(np.flatnonzero(bad[i])[0])
        sig = self.names[int(np.searchsorted(self.offsets, col, side="right")) - 1]
        return float(self.t[i]), sig, _beyond_text(d[i, col], bound)

    def flush(self, halt: HaltedError | None = None) -> None:
        if halt is None:
            halt = self._scan()
        n = self.n
        if n:
            self._unpack()
            t, d = self.t[:n], self.data[:n, :self.width]
            hit = self.first_beyond(self.bound) if self.bound is not None else None
            if hit and halt is not None and hit[0] <= halt.time:
                halt = None  # it diverged first (or at the same row): that is the result
            for s in self.sinks:
                s.write(t, d)
            self.rows += n
            self.n = self.scanned = self.unpacked = 0
            if hit:
                tb, sig, what = hit
                b, p = sig.split(".", 1)
                raise DivergedError(f"diverged at t = {tb:.6g} s: {sig} {what}", time=tb, block=b, port=p)
        if halt is not None:
            raise halt

    def close(self) -> None:
        """Flush what is buffered; the sinks are closed by whoever opened them."""
        self.flush()


class Master:
    """Runs blocks connected by ``connections`` with communication step ``h``.

    ``constants`` gives values for inputs that are not connected ({(block, port): value}); every
    other input must be connected exactly once.
    """

    def __init__(self, blocks: Sequence[Block], connections: Sequence[Connection], h: float, *,
                 constants: dict[tuple[str, str], Any] | None = None, file: str | None = None) -> None:
        if not (h > 0 and math.isfinite(h)):
            raise ScenarioError(f"step must be > 0, got {h}", file=file, field="simulation.step")
        self.h = float(h)
        self.file = file
        self.blocks = list(blocks)
        self.by_name: dict[str, Block] = {}
        for b in self.blocks:
            if b.name in self.by_name:
                raise ScenarioError(f"two blocks are named '{b.name}'", file=file, field=f"components.{b.name}")
            if not (isinstance(b.rate, int) and b.rate >= 1):
                raise ScenarioError(f"rate must be a whole number >= 1 (a multiple of the step), got {b.rate}",
                                    file=file, field=f"components.{b.name}.rate")
            self.by_name[b.name] = b
            b.comm_step = self.h
        self.connections = list(connections)
        self.constants = dict(constants or {})
        self.events: list[Event] = []
        used = {(c.dst, c.dst_port) for c in self.connections} | set(self.constants)
        for b in self.blocks:  # optional inputs nothing connects keep the block's own value
            unused = {n for n in getattr(b, "optional_inputs", ()) if (b.name, n) not in used}
            if unused:
                b.drop_inputs(unused)
                for n in unused:  # a port the block keeps (a Python block's) reads 0
                    if (p := b.in_port(n)) is not None:
                        self.constants[(b.name, n)] = np.zeros(p.size)
        self._check_connections()
        self.order = self._order()
        self._allocate()

    # ---------- structure ----------
    def _port(self, c: Connection, end: str) -> Port:
        bname, pname = (c.src, c.src_port) if end == "src" else (c.dst, c.dst_port)
        b = self.by_name.get(bname)
        if b is None:
            raise ConnectionError_(f"{c}: no block named '{bname}' (blocks: {', '.join(self.by_name)})",
                                   file=self.file, field=c.where)
        p = b.out_port(pname) if end == "src" else b.in_port(pname)
        if p is None:
            kind, have = ("output", b.outputs) if end == "src" else ("input", b.inputs)
            other = b.in_port(pname) if end == "src" else b.out_port(pname)
            hint = f" ('{pname}' is an {'input' if end == 'src' else 'output'})" if other else ""
            raise ConnectionError_(f"{c}: block '{bname}' has no {kind} '{pname}'{hint} "
                                   f"({kind}s: {', '.join(q.name for q in have) or 'none'})",
                                   file=self.file, field=c.where)
        return p

    def _check_connections(self) -> None:
        self.source: dict[tuple[str, str], tuple[str, str]] = {}
        for c in self.connections:
            sp, dp = self._port(c, "src"), self._port(c, "dst")
            if sp.size != dp.size:
                hint = ""
                model = getattr(self.by_name[c.dst], "params", None)
                if isinstance(getattr(model, "model", None), str):
                    hint = f" (block '{c.dst}' is sized by its model '{model.model}': set params.model to match)"
                raise ConnectionError_(f"{c}: size mismatch: {c.src}.{c.src_port} has size {sp.size}, "
                                       f"{c.dst}.{c.dst_port} expects {dp.size}{hint}", file=self.file, field=c.where)
            if sp.unit and dp.unit and sp.unit != dp.unit:
                raise ConnectionError_(f"{c}: unit mismatch: {c.src}.{c.src_port} is in '{sp.unit}', "
                                       f"{c.dst}.{c.dst_port} expects '{dp.unit}'", file=self.file, field=c.where)
            key = (c.dst, c.dst_port)
            if key in self.source:
                prev = self.source[key]
                raise ConnectionError_(f"{c}: input {c.dst}.{c.dst_port} is already connected to "
                                       f"{prev[0]}.{prev[1]}", file=self.file, field=c.where)
            if key in self.constants:
                raise ConnectionError_(f"{c}: input {c.dst}.{c.dst_port} is connected and also given a "
                                       f"constant value", file=self.file, field=c.where)
            self.source[key] = (c.src, c.src_port)
        for b in self.blocks:
            for p in b.inputs:
                key = (b.name, p.name)
                if key not in self.source and key not in self.constants:
                    what = f", {p.description}" if p.description else ""
                    raise ConnectionError_(
                        f"input {b.name}.{p.name} (size {p.size}{what}) is not connected; connect it "
                        f"(\"block.port -> {b.name}.{p.name}\") or give it a value in "
                        f"components.{b.name}.inputs", file=self.file, field="connections")
        for (bn, pn), v in self.constants.items():
            b = self.by_name.get(bn)
            p = b.in_port(pn) if b else None
            if p is None:
                raise ConnectionError_(f"block '{bn}' has no input '{pn}'", file=self.file,
                                       field=f"components.{bn}.inputs.{pn}")
            arr = np.atleast_1d(np.asarray(v, dtype=float))
            if arr.shape != (p.size,):
                raise ConnectionError_(f"expected {p.size} values, got {arr.size}", file=self.file,
                                       field=f"components.{bn}.inputs.{pn}")
            self.constants[(bn, pn)] = arr

    def _order(self) -> list[Block]:
        # Port graph: output -> connected inputs; input -> outputs of the same block that depend on it.
        def deps(b: Block, out: str) -> tuple[str, ...]:
            return b.depends_on(out)

        # Find an algebraic loop (a cycle through feedthrough) and name it.
        # An input node carries a marker: a block may have an input and an output of one name
        # (a sensor's q in and q out), which are different nodes.
        succ: dict[str, list[str]] = {}
        for (dst, dport), (src, sport) in self.source.items():
            succ.setdefault(f"{src}.{sport}", []).append(f"{dst}.{dport}{_IN}")
        for b in self.blocks:
            for p in b.outputs:
                for u in deps(b, p.name):
                    succ.setdefault(f"{b.name}.{u}{_IN}", []).append(f"{b.name}.{p.name}")
        cycle = _find_cycle(succ)
        if cycle:
            cycle = [n.removesuffix(_IN) for n in cycle]
            blocks = list(dict.fromkeys(n.split(".")[0] for n in cycle))
            raise AlgebraicLoopError(
                f"algebraic loop: {' -> '.join(cycle + [cycle[0]])}; every block on it "
                f"({', '.join(blocks)}) passes its input to its output at the same instant. Break it "
                f"with a block without direct feedthrough (a plant, or a 'delay' block)",
                file=self.file, field="connections")
        # Block order: A before B when a feedthrough output of A feeds B.
        edges: dict[str, set[str]] = {b.name: set() for b in self.blocks}
        for (dst, dport), (src, sport) in self.source.items():
            if deps(self.by_name[src], sport) and src != dst:
                edges[src].add(dst)
        order: list[Block] = []
        indeg = {n: 0 for n in edges}
        for a, bs in edges.items():
            for b in bs:
                indeg[b] += 1
        ready = [b.name for b in self.blocks if indeg[b.name] == 0]  # stable: scenario order
        while ready:
            n = ready.pop(0)
            order.append(self.by_name[n])
            for m in sorted(edges[n], key=[b.name for b in self.blocks].index):
                indeg[m] -= 1
                if indeg[m] == 0:
                    ready.append(m)
        if len(order) != len(self.blocks):
            left = [n for n, d in indeg.items() if d > 0]
            raise AlgebraicLoopError(
                f"blocks {', '.join(left)} feed each other's feedthrough outputs and cannot be "
                f"ordered within a step", file=self.file, field="connections")
        return order

    def _allocate(self) -> None:
        vals: list[Any] = []
        self.slot: dict[tuple[str, str], int] = {}
        for b in self.blocks:
            for p in b.outputs:
                self.slot[(b.name, p.name)] = len(vals)
                vals.append(np.zeros(p.size))
        self.n_outputs = len(vals)
        const_slot: dict[tuple[str, str], int] = {}
        for key, v in self.constants.items():
            const_slot[key] = len(vals)
            vals.append(v)
        self.vals = vals
        for b in self.blocks:
            ins = []
            for p in b.inputs:
                key = (b.name, p.name)
                ins.append(self.slot[self.source[key]] if key in self.source else const_slot[key])
            b.bind(vals, ins, [self.slot[(b.name, p.name)] for p in b.outputs])

    def signals(self) -> list[tuple[str, Port]]:
        """Every output port as ("block.port", Port), in block order."""
        return [(f"{b.name}.{p.name}", p) for b in self.blocks for p in b.outputs]

    # ---------- running ----------
    def run(self, t_end: float, *, t0: float = 0.0, recorder: Recorder | None = None,
            record_every: int = 1, progress: Callable[[float], None] | None = None,
            diverge_bound: float = 1e6, check_every: int = 100,
            flush_interval: float = 0.5,
            on_event: Callable[[Event], None] | None = None) -> RunStats:
        """Run from t0 to t_end (rounded to the step grid). Always closes the blocks and the
        recorder; a diverged loop is reported in the returned stats, not raised. Rejected steps
        are retaken (:meth:`_retake`) and recorded in :attr:`events`, each also passed to
        ``on_event``.

        The recorder hands its rows to the sinks when its chunk is full and at least every
        ``flush_interval`` seconds of wall time, so that a process killed midway loses no more.
        A stop request (:data:`cosim.guard.STOP`, set by SIGINT/SIGTERM) ends the run after
        the row of the current step, raising :class:`RunInterrupted`."""
        h = self.h
        if not (t_end >= t0):
            raise ScenarioError(f"end time must be >= {t0}, got {t_end}", file=self.file, field="simulation.t_end")
        n_steps = int(round((t_end - t0) / h))
        stats = RunStats()
        vals = self.vals
        rec_get = None
        if recorder is not None:
            slots = [self.slot[tuple(n.split(".", 1))] for n in recorder.names]
            rec_get = itemgetter(*slots) if len(slots) > 1 else (lambda v, s=slots[0]: (v[s],))
        check_slots = self._check_slots(diverge_bound)
        stop = guard.STOP
        clock = _time.monotonic
        wall0 = _time.perf_counter()
        k = 0
        t = t0
        started: list[Block] = []
        halted: HaltedError | None = None
        if recorder is not None:
            recorder.bound = diverge_bound
            free = [not self._port_of_slot(s).bounded for s in slots]
            if any(free):
                recorder.unbounded = np.repeat(free, recorder.sizes)
        errstate = np.errstate(over="ignore", invalid="ignore", divide="ignore")  # divergence is a result
        errstate.__enter__()
        self.events = []
        self._on_event = on_event
        self._ckpt = None
        try:
            for b in self.order:  # sources first: a block may read its connected inputs at start
                started.append(b)  # closed even if its start fails halfway
                b.start(t0)
            self._finish_start(t0)
            refusal = next(((b, why) for b in self.blocks if (why := b.rollback_refusal())), None)
            self._refusal = refusal
            ckpt_every = self.CHECKPOINT_EVERY
            next_ckpt = 0 if refusal is None else n_steps + 1
            phases = self._schedule()  # bound after start: FMUs bind their per-step calls then
            P = len(phases)
            phase = phases.__getitem__ if P <= self.MAX_PHASES else self._phase
            if recorder is not None:
                rec_times, rec_packed = recorder.times, recorder.packed
                pack = recorder.packer(rec_get(vals))
                rec_stop = recorder.stop
            # stop a blown-up loop within 0.1 s of simulated time (the exact time comes from the rows)
            check_every = max(1, min(check_every, int(0.1 / h)))
            next_check = 0
            # the steps recorded: every record_every-th and the last one
            next_rec = 0 if recorder is not None else n_steps + 1
            progress_every = (max(1, min(n_steps // 200 + 1, int(0.05 / h) + 1)) if progress
                              else n_steps + 1)
            next_progress = progress_every
            next_flush = clock() + flush_interval
            while True:
                try:
                    while True:
                        t = t0 + k * h
                        io_j, adv_j, ref_j = phase(k % P)
                        for f in io_j:
                            f(t)
                        if k >= next_rec:
                            next_rec = min(k + record_every - k % record_every, n_steps)
                            i = recorder.n
                            rec_times[i] = t
                            try:
                                rec_packed[i] = pack(rec_get(vals))
                            except (TypeError, ValueError, BufferError):  # an output became a list, a strided view
                                rec_packed[i] = recorder.pack_any(rec_get(vals))
                            recorder.n = i = i + 1
                            if i == rec_stop:
                                rec_stop = recorder.reached()
                        if k >= next_check:
                            self._check(t, check_slots, diverge_bound)
                            next_check = min(k + check_every, n_steps)
                            if recorder is not None and clock() >= next_flush:
                                next_flush = clock() + flush_interval  # from the send's start: no drift
                                rec_stop = recorder.send()
                            if k >= next_ckpt:  # where a rejected step rolls back to
                                self._save(k)
                                next_ckpt = k + ckpt_every
                        if k == n_steps:
                            break
                        if stop[0]:
                            stop[1] = True
                            raise RunInterrupted(stop[0], t)
                        for f, H in adv_j:
                            f(t, H)
                        k += 1
                        t1 = t0 + k * h
                        for f in ref_j:
                            f(t1)
                        if k >= next_progress:
                            progress(t1)  # type: ignore[misc]
                            next_progress = k + progress_every
                    break
                except StepRejected as rej:  # retaken with substeps, or raised with the reason
                    k = self._retake(rej, k, phase, P, t0)
                    next_check = k  # checked, and saved for rollback, at the next step
                    if refusal is None:
                        next_ckpt = k
            if recorder is not None:
                recorder.check_halt()  # the rows of the last chunk
            stats.status = "completed"
        except HaltedError as exc:
            halted = exc
            stats.status, stats.message = "halted", str(exc)
        except DivergedError as exc:
            stats.status, stats.message = "diverged", self._earliest(recorder, diverge_bound, str(exc))
            halted = self._halted_first(recorder, diverge_bound, exc.time)
            if halted is not None:
                stats.status, stats.message = "halted", str(halted)
        except KeyboardInterrupt as exc:
            stats.status, stats.message = "interrupted", (
                str(exc) if isinstance(exc, RunInterrupted) else f"interrupted at t = {t:.6g} s")
            raise
        except Exception as exc:
            # A block that fails on a state that has blown up (an FMU refusing a non-finite state,
            # math.cos(inf) in a Python block) means the loop diverged: that is a result.
            beyond = self._beyond(diverge_bound)
            hit = recorder.first_beyond(diverge_bound) if recorder is not None else None
            blk = _failing_block(exc, self.blocks)
            who = f"block '{blk.name}'" if blk else "the run"
            if beyond or hit or isinstance(exc, (OverflowError, FloatingPointError)):
                stats.status = "diverged"
                stats.message = (self._earliest(recorder, diverge_bound,
                                                f"diverged at t = {t:.6g} s: {beyond or exc}")
                                 + (f" (then {exc})" if isinstance(exc, CosimError) else f" (then {who} failed: {exc})"))
                halted = self._halted_first(recorder, diverge_bound, t)
                if halted is not None:
                    stats.status, stats.message = "halted", str(halted)
            elif isinstance(exc, CosimError):
                stats.status, stats.message = "failed", str(exc)
                raise
            else:  # a bug or a bad value in a Python block: say which block and when
                stats.status = "failed"
                stats.message = f"{who} failed at t = {t:.6g} s: {type(exc).__name__}: {exc}"
                raise RunError(stats.message) from exc
        finally:
            errstate.__exit__(None, None, None)
            stats.steps, stats.t_end = k, t
            if halted is not None:  # the run ends at the violating row (the steps after it are dropped)
                stats.t_end, stats.steps = halted.time, int(round((halted.time - t0) / h))
            stats.wall_time = _time.perf_counter() - wall0
            try:
                if recorder is not None:
                    recorder.bound = None  # checked above; now just hand the last rows over
                    recorder.halting = False
                    recorder.close()
            finally:
                for b in reversed(started):
                    b.close()
        return stats

    # ---------- start and step rejection ----------
    CHECKPOINT_EVERY = 1000  # steps between saved states (a rejected step replays at most this many)
    MAX_SUBSTEPS = 64        # a rejected step is retaken as 2, 4, ... up to this many substeps

    def _finish_start(self, t0: float) -> None:
        """After every block started (and published its state outputs), in the order of a step:
        blocks that take their inputs during initialisation (FMUs in initialization mode) read
        them here, and the blocks before them publish their feedthrough outputs at t0, so that
        the outputs at t0 use the connected values."""
        pending = [i for i, b in enumerate(self.order) if type(b).finish_start is not Block.finish_start]
        if not pending:
            return
        for b in self.order[:pending[-1] + 1]:
            if type(b).finish_start is not Block.finish_start:
                b.finish_start(t0)
            elif b.feedthrough_outputs and b.needs_io():
                b.io(t0)

    def _save(self, k: int) -> None:
        """Save every block's state and the signals, after the io of step k."""
        self._ckpt = (k, [b.get_state() for b in self.blocks], list(self.vals))

    def _restore(self) -> int:
        k, states, vals = self._ckpt
        for b, st in zip(self.blocks, states):
            b.set_state(st)
        self.vals[:] = vals
        return k

    def _event(self, t: float, block: str, kind: str, message: str) -> None:
        ev = Event(t, block, kind, message)
        self.events.append(ev)
        if self._on_event is not None:
            self._on_event(ev)

    def _retake(self, rej: StepRejected, k: int, phase, P: int, t0: float) -> int:
        """Step k was refused by a block: roll every block back to the start of the step and take
        it again as 2, 4, ... substeps (all blocks of rate 1 exchange values at each substep; a
        slower block takes its own step in as many substeps with its inputs held). Returns k + 1.
        Without state access, or beyond MAX_SUBSTEPS, raises FMUError naming the block, function,
        status and time."""
        h = self.h
        if self._refusal is not None or self._ckpt is None:
            b, why = self._refusal or (self.by_name.get(rej.block), "no state was saved")
            who = "it" if b is not None and b.name == rej.block else f"block '{b.name}'"
            raise FMUError(f"{rej.args[0].split(': ', 1)[-1]}; the step cannot be retaken with substeps "
                           f"because {who} cannot roll back to the start of the step ({why})",
                           block=rej.block, function=rej.function, status=rej.status, time=rej.time) from None
        c = self._restore()
        try:
            self._replay(c, k, phase, P, t0)
        except StepRejected as again:
            raise FMUError(f"refused again while replaying from t = {t0 + c * h:.6g} s (a step it took "
                           "before; the block is not deterministic)", block=again.block,
                           function=again.function, status=again.status, time=again.time) from None
        self._save(k)
        n = 2
        while True:
            self._event(rej.time, rej.block or "", "step rejected",
                        f"{rej.function} returned {rej.status} for a step of {rej.step:g} s "
                        f"({rej.args[0].split(': ', 1)[-1]}); retaking the step at t = {t0 + k * h:.6g} s "
                        f"as {n} substeps")
            try:
                self._substeps(k, n, phase, P, t0)
                break
            except StepRejected as again:
                if 2 * n > self.MAX_SUBSTEPS:
                    raise FMUError(f"still refused with {n} substeps of {h / n:g} s (the limit is "
                                   f"{self.MAX_SUBSTEPS} substeps, Master.MAX_SUBSTEPS)", block=again.block,
                                   function=again.function, status=again.status, time=again.time) from None
                self._restore()
                rej, n = again, 2 * n
        k += 1
        for f in phase((k - 1) % P)[2]:
            f(t0 + k * h)
        return k

    def _replay(self, c: int, k: int, phase, P: int, t0: float) -> None:
        """From the state saved after the io of step c, take steps c .. k-1 again (they give the
        same values: the run is deterministic) and the io of step k; nothing is recorded."""
        h = self.h
        for j in range(c, k):
            io_j, adv_j, ref_j = phase(j % P)
            t = t0 + j * h
            if j > c:
                for f in io_j:
                    f(t)
            for f, H in adv_j:
                f(t, H)
            for f in ref_j:
                f(t0 + (j + 1) * h)
        if k > c:
            for f in phase(k % P)[0]:
                f(t0 + k * h)

    def _substeps(self, k: int, n: int, phase, P: int, t0: float) -> None:
        """Advance step k (after its io) as n substeps."""
        h = self.h
        t = t0 + k * h
        adv_j = phase(k % P)[1]
        fast = [(f, H) for f, H in adv_j if H == h]
        slow = [(f, H) for f, H in adv_j if H != h]
        io1 = [b.io for b in self._io_blocks if b.rate == 1]
        ref1 = [b.refresh for b in self.blocks if b.rate == 1 and b.state_outputs]
        dt = h / n
        for j in range(n):
            tj = t + j * dt
            if j:
                for f in ref1:
                    f(tj)
                for f in io1:
                    f(tj)
            for f, _ in fast:
                f(tj, dt)
            for f, H in slow:
                f(t + j * H / n, H / n)

    MAX_PHASES = 4096

    def _schedule(self) -> list[tuple[list, list, list]]:
        """Per-step call lists for each phase k mod P, P the least common multiple of the rates:
        which blocks do io and advance at step k, and which publish their state at step k + 1.
        Blocks that have nothing to do in a call (no inputs, no state) are left out. For rates
        whose P is huge, only the placeholder list is returned and :meth:`_phase` computes each
        step's lists on the fly."""
        P = math.lcm(*(b.rate for b in self.blocks)) if self.blocks else 1
        self._refreshers = [b for b in self.blocks if self._needs_refresh(b)]
        self._io_blocks = [b for b in self.order if b.needs_io()]
        self._adv_blocks = [b for b in self.blocks if b.needs_advance()]
        if P > self.MAX_PHASES:
            return [None] * P  # type: ignore[list-item]
        return [self._phase(j) for j in range(P)]

    def _phase(self, j: int) -> tuple[list, list, list]:
        return ([b.io for b in self._io_blocks if j % b.rate == 0],
                [(b.advance, b.rate * self.h) for b in self._adv_blocks if j % b.rate == 0],
                [b.refresh for b in self._refreshers if (j + 1) % b.rate == 0])

    def _needs_refresh(self, b: Block) -> bool:
        """A block's state outputs must be published after its step, unless the block also has
        feedthrough outputs and every reader of its state outputs runs after its ``io`` (which
        publishes all of its outputs again)."""
        if not b.state_outputs:
            return False
        if not b.feedthrough_outputs or not b.io_publishes_state:
            return True
        pos = {blk.name: i for i, blk in enumerate(self.order)}
        state = {b.outputs[i].name for i in b.state_outputs}
        for (dst, _), (src, sport) in self.source.items():
            if src == b.name and sport in state and pos[dst] <= pos[b.name]:
                return True
        return False

    def _beyond(self, bound: float) -> str:
        """'robot.q is not finite' for the first output beyond the bound now, else ''."""
        for (b, p), i in self.slot.items():
            m = np.max(np.abs(self.vals[i]))
            if not m < (bound if self._port_of_slot(i).bounded else math.inf):
                return f"{b}.{p} {_beyond_text(m, bound)}"
        return ""

    @staticmethod
    def _halted_first(recorder: Recorder | None, bound: float, t_div: float) -> HaltedError | None:
        """After a divergence found between flushes: a halting monitor that fired earlier in the
        rows not yet checked is the result instead. Flushes those rows either way."""
        if recorder is None or recorder.monitors is None:
            return None
        hit = recorder.first_beyond(bound)
        t_div = hit[0] if hit else t_div
        recorder.bound = None
        try:
            recorder.check_halt()
        except HaltedError as exc:
            return exc if exc.time < t_div else None
        return None

    @staticmethod
    def _earliest(recorder: Recorder | None, bound: float, message: str) -> str:
        """Report the first recorded time beyond the bound, if it is earlier than the detection."""
        hit = recorder.first_beyond(bound) if recorder is not None else None
        return f"diverged at t = {hit[0]:.6g} s: {hit[1]} {hit[2]}" if hit else message

    def _key_of_slot(self, i: int) -> tuple[str, str]:
        return next(key for key, j in self.slot.items() if j == i)

    def _port_of_slot(self, i: int) -> Port:
        b, p = self._key_of_slot(i)
        return self.by_name[b].out_port(p)

    def _check_slots(self, bound: float) -> tuple[list[tuple[int, float]], Any, np.ndarray]:
        """What :meth:`_check` needs: (slot, bound) per output, the getter of every output and
        the bound per value (inf for a port exempt from it)."""
        slots = [(i, bound if self._port_of_slot(i).bounded else math.inf) for i in range(self.n_outputs)]
        if not slots:
            return slots, lambda vals: (), np.zeros(0)
        get = itemgetter(*(s for s, _ in slots)) if len(slots) > 1 else (lambda vals: (vals[0],))
        lims = np.concatenate([np.full(np.size(self.vals[s]), lim) for s, lim in slots])
        return slots, get, lims

    def _check(self, t: float, check, bound: float) -> None:
        slots, get, lims = check
        vals = self.vals
        try:  # every output at once; the loop below names the first one beyond the bound
            if (np.abs(_concatenate(get(vals))) < lims).all():
                return
        except ValueError:  # an output changed its size: the loop below looks at each one
            pass
        for s, lim in slots:
            m = np.max(np.abs(vals[s]))
            if not m < lim:
                b, p = self._key_of_slot(s)
                raise DivergedError(f"diverged at t = {t:.6g} s: {b}.{p} {_beyond_text(m, bound)}",
                                    time=t, block=b, port=p)


_IN = "\x00in"   # the suffix of an input's node in the port graph of Master._order


def _beyond_text(value: float, bound: float) -> str:
    return "is not finite" if not math.isfinite(value) else f"exceeds {bound:g} in magnitude"


def _find_cycle(succ: dict[str, list[str]]) -> list[str] | None:
    color: dict[str, int] = {}
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        color[n] = 1
        stack.append(n)
        for m in succ.get(n, ()):
            c = color.get(m, 0)
            if c == 1:
                return stack[stack.index(m):]
            if c == 0:
                found = visit(m)
                if found:
                    return found
        stack.pop()
        color[n] = 2
        return None

    for n in sorted(succ):
        if color.get(n, 0) == 0:
            found = visit(n)
            if found:
                return found
    return None


def _failing_block(exc: BaseException, blocks: Sequence[Block]) -> Block | None:
    tb = exc.__traceback__
    found = None
    ids = {id(b) for b in blocks}
    while tb is not None:
        s = tb.tb_frame.f_locals.get("self")
        if s is not None and id(s) in ids:
            found = s
        tb = tb.tb_next
    return found
