"""The compiled inner loop (loop.c here; README.md): a run whose every block has a C step takes its
steps in chunks in C, and comes back to Python between chunks and for the steps that need it.

A block offers its C step with :meth:`Block.c_step <cosim.block.Block.c_step>`, a :class:`CStep`:
the ops of its io, advance and refresh, in terms of the master's slots and its own buffers, and
the Python hooks around a chunk (before: how far it can go, its Python state into its buffers;
after: back; failed: the error its Python call would have raised). :func:`compile_run` turns the
schedule of a started run into the program; :class:`Compiled` runs it. Nothing here knows what
the blocks are.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..errors import BuildError, RunError

HERE = Path(__file__).resolve().parent
CHUNK = 1000          # steps a chunk at most: the wall time between the log's flushes stays short
MIN_CHUNK = 4         # fewer steps are taken in Python (a chunk's copies in and out cost about 3 steps)

COPY, AXPB, CALL, ROW = 0, 1, 2, 3
DONE, PYTHON, FAILED, BEYOND = 0, 1, 2, 3

_P, _D, _L = ctypes.c_void_p, ctypes.c_double, ctypes.c_long


class Op(ctypes.Structure):
    """Mirror of ``cl_op`` (loop.c)."""
    _fields_ = [("kind", ctypes.c_int), ("n", ctypes.c_int), ("dst", _P), ("src", _P), ("f", _D), ("o", _D),
                ("fn", _P), ("self", _P), ("table", _P), ("row", _P)]


class Loop(ctypes.Structure):
    """Mirror of ``cl_loop`` (loop.c)."""
    _fields_ = [("ops", _P), ("start", _P), ("P", _L), ("t0", _D), ("h", _D), ("n_steps", _L), ("bus", _P),
                ("rec_idx", _P), ("rec_w", _L), ("rec_stride", _L), ("rec_t", _P), ("rec_data", _P),
                ("rows", _L), ("rows_stop", _L), ("next_rec", _L), ("record_every", _L),
                ("chk_idx", _P), ("chk_lim", _P), ("n_chk", _L), ("next_check", _L), ("check_every", _L),
                ("k", _L), ("op", _L), ("rc", ctypes.c_int), ("resume", _L)]


@dataclass
class CStep:
    """A block's step in C. ``io``, ``advance``, ``refresh``: its ops, in order, each a tuple:

    - ``("in", slot, address, n)``: the slot's n values into the block's buffer;
    - ``("out", slot, address, n)``: the block's buffer into the slot;
    - ``("bus", dst_slot, dst_elem, src_slot, src_elem, n, factor, offset)``: slot to slot,
      ``factor * x + offset``, or a plain copy for factor None;
    - ``("call", function, self[, label])``: ``int function(void *self, double t, double H)``, 0
      or failed; the label names what it calls (an FMI function) in a crash report;
    - ``("move", dst, src, n)``: between the block's own buffers;
    - ``("row", slot, n, table_cell, row_counter)``: row ``*row_counter`` of the table whose
      address is in the ``void *`` at ``table_cell`` into the slot (and the counter up by one).

    ``before(k)``: called before a chunk from step k; brings the block's Python state into its
    buffers and returns the step the chunk may go to at most (None: any). ``after(k0, k1)``:
    called after it with the steps taken. ``failed(where, rc, t, H)``: raises the error the
    block's Python call would have raised for return code rc of its call in ``where``
    ("io", "advance", "refresh"); returning means the step is to be taken in Python.
    """

    io: list = field(default_factory=list)
    advance: list = field(default_factory=list)
    refresh: list = field(default_factory=list)
    before: Callable[[int], int | None] | None = None
    after: Callable[[int, int], None] | None = None
    failed: Callable[[str, int, float, float], None] | None = None
    keep: tuple = ()


@lru_cache(maxsize=None)
def library() -> ctypes.CDLL:
    """loop.c compiled (cached like the FMUs, without contraction: cosim.cbuild.EXACT_CFLAGS) and
    loaded; BuildError without a C compiler."""
    from ..cbuild import exact_library
    lib = ctypes.CDLL(str(exact_library("cloop", HERE / "loop.c", "the compiled loop")))
    lib.cl_run.argtypes = (_P, _L, _L)
    lib.cl_run.restype = ctypes.c_int
    return lib


def refusal(master: Any) -> str | None:
    """Why the run of ``master`` (started) takes the Python loop, or None when it can take the C
    loop. Asks every block for its C step (kept for :func:`compile_run`)."""
    reasons = []
    steps = {}
    for b in master.blocks:
        got = b.c_step()
        if isinstance(got, str):
            reasons.append(f"block '{b.name}' {got}")
        else:
            steps[b.name] = got
    master._c_steps = steps
    if reasons:
        return "; ".join(reasons)
    try:
        library()
    except (BuildError, OSError) as exc:
        return f"the compiled loop did not build ({exc})"
    return None


class Compiled:
    """The program of a started run and its state between chunks."""

    CHUNK, MIN_CHUNK, DONE, PYTHON, FAILED, BEYOND = CHUNK, MIN_CHUNK, DONE, PYTHON, FAILED, BEYOND

    def __init__(self, master: Any, steps: dict[str, CStep], run: Any) -> None:
        m = self.master = master
        self.steps = steps
        self.lib = library()
        self.vals = m.vals
        sizes = [np.size(v) for v in m.vals]
        self.off = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        self.sizes = sizes
        self.bus = np.zeros(max(int(self.off[-1]), 1))
        base = self.bus.ctypes.data
        self._addr = lambda s, i=0: base + 8 * (int(self.off[s]) + i)
        self.spans = [(s, int(self.off[s]), int(self.off[s + 1])) for s in range(len(sizes))]
        h = m.h
        P = run.P   # the phases of the run's schedule (Schedule._phase_blocks)
        ops: list[tuple] = []
        owners: list[tuple[Any, str]] = []
        self.owners, self.labels = owners, {}   # per op: (block, where); per call op: what it calls
        start: list[int] = []
        for j in range(P):
            for where, blocks in zip(("io", "advance", "refresh"), m._phase_blocks(j)):
                start.append(len(ops))
                for b in blocks:
                    for spec in getattr(steps[b.name], where):
                        ops.append(self._op(spec, b.rate * h if where == "advance" else 0.0, b, where))
                        owners.append((b, where))
        start.append(len(ops))
        self.ops = (Op * max(len(ops), 1))(*ops)
        self.start = np.asarray(start, dtype=np.int64)
        L = self.L = Loop()
        L.ops, L.start, L.P = ctypes.addressof(self.ops), self.start.ctypes.data, P
        L.t0, L.h, L.n_steps, L.bus = run.t0, h, run.n_steps, base
        rec = run.recorder
        self.recorder = rec
        if rec is not None:
            slots = [m.slot[tuple(n.split(".", 1))] for n in rec.names]
            self.rec_idx = np.asarray([i for s in slots for i in range(self.off[s], self.off[s + 1])], np.int64)
            L.rec_idx, L.rec_w = self.rec_idx.ctypes.data, len(self.rec_idx)
            L.rec_stride = rec.data.shape[1]
            L.rec_t, L.rec_data = rec.t.ctypes.data, rec.data.ctypes.data
            L.record_every = run.record_every
        slots, _, lims = run.check_slots
        self.chk_idx = np.asarray([i for s, _ in slots for i in range(self.off[s], self.off[s + 1])], np.int64)
        self.chk_lim = np.ascontiguousarray(lims, dtype=float)
        if len(self.chk_idx) != len(self.chk_lim):
            raise RunError("internal: compiled check sizes")
        L.chk_idx, L.chk_lim, L.n_chk = self.chk_idx.ctypes.data, self.chk_lim.ctypes.data, len(self.chk_idx)
        L.check_every = run.check_every
        L.resume = -1
        self.resuming = False   # the next chunk takes the rest of a step (L.resume)
        self.pL = ctypes.addressof(L)
        self.befores = [s.before for s in steps.values() if s.before is not None]
        self.afters = [s.after for s in steps.values() if s.after is not None]
        self.run_c = self.lib.cl_run

    def _op(self, spec: tuple, H: float, b: Any, where: str) -> Op:
        kind = spec[0]
        op = Op()
        if kind == "in":
            _, s, addr, n = spec
            self._size(b, s, n)
            op.kind, op.n, op.dst, op.src = COPY, n, addr, self._addr(s)
        elif kind == "out":
            _, s, addr, n = spec
            self._size(b, s, n)
            op.kind, op.n, op.dst, op.src = COPY, n, self._addr(s), addr
        elif kind == "bus":
            _, ds, di, ss, si, n, f, o = spec
            op.kind, op.n, op.dst, op.src = (COPY if f is None else AXPB), n, self._addr(ds, di), self._addr(ss, si)
            if f is not None:
                op.f, op.o = f, o
        elif kind == "call":
            _, fn, obj, *label = spec
            op.kind, op.fn, op.self, op.f = CALL, fn, obj, H
            self.labels[len(self.owners)] = label[0] if label else f"its C {where}"
        elif kind == "move":
            _, dst, src, n = spec
            op.kind, op.n, op.dst, op.src = COPY, n, dst, src
        elif kind == "row":
            _, s, n, cell, counter = spec
            self._size(b, s, n)
            op.kind, op.n, op.dst, op.table, op.row = ROW, n, self._addr(s), cell, counter
        else:
            raise RunError(f"internal: block '{b.name}' gave an unknown C op {kind!r}")
        return op

    def _size(self, b: Any, s: int, n: int) -> None:
        """n values from slot s stay within the block's slots (a row spans all of its outputs)."""
        last = max((j for j in b._out_slots if j >= s), default=s)
        if self.off[last + 1] - self.off[s] < n or (s not in b._out_slots and self.sizes[s] < n):
            raise RunError(f"internal: block '{b.name}' copies {n} values to or from a slot of {self.sizes[s]}")

    # ---------- a chunk ----------
    def limit(self, k: int, k_end: int) -> int:
        """The last step a chunk from k may go to: k_end, or less where a block says so."""
        for f in self.befores:
            lim = f(k)
            if lim is not None and lim < k_end:
                k_end = lim
        return k_end

    def run(self, k: int, k_end: int, next_rec: int, next_check: int, rec_stop: int) -> tuple[int, int, int, int]:
        """Steps k .. k_end - 1 in C (the blocks' ``before`` hooks already called by
        :meth:`limit`). Returns (status, the step reached, next_rec, next_check)."""
        bus, vals = self.bus, self.vals
        for s, a, e in self.spans:   # the values Python gave since the last chunk
            bus[a:e] = vals[s]
        L = self.L
        rec = self.recorder
        if rec is not None:
            rec._unpack()   # rows packed by Python steps into the buffer the loop writes to
            L.rows, L.rows_stop = rec.n, rec_stop
        L.next_rec, L.next_check = next_rec, next_check
        self.resuming = False
        st = self.run_c(self.pL, k, k_end)
        k1 = L.k
        if rec is not None:
            rec.n = rec.unpacked = L.rows
        out = bus.copy()    # a copy per chunk: held and saved values do not change under readers
        for s, a, e in self.spans:
            vals[s] = out[a:e]
        for f in self.afters:
            f(k, k1)
        return st, k1, L.next_rec, L.next_check

    def crashed_in(self) -> tuple[str, str, float]:
        """(block, what it called, time) of the call the loop is in, when the process crashes
        in it (for cosim.guard's line); the rows the loop recorded are then the recorder's, for
        the log it closes."""
        L = self.L
        if self.recorder is not None:
            self.recorder.n = self.recorder.unpacked = L.rows
        b, where = self.owners[L.op]
        k = L.k + (where == "refresh")
        return b.name, self.labels.get(L.op, f"its C {where}"), L.t0 + k * L.h

    def failed(self, t: float) -> None:
        """After a chunk stopped at a failing call: the error its block's Python call would have
        raised; or, when the block handled the call in Python (its ``failed`` returned True), the
        next chunk takes the rest of the step (:attr:`resuming`); else the step is to be taken in
        Python."""
        L = self.L
        b, where = self.owners[L.op]
        step = self.steps[b.name]
        H = b.rate * self.master.h if where == "advance" else 0.0
        if step.failed is None:
            raise RunError(f"block '{b.name}' failed in its C {where} at t = {t:.6g} s (code {L.rc})")
        if step.failed(where, int(L.rc), t, H) and where in ("io", "advance"):
            end = L.op + 1   # after the block's ops of this section
            while end < len(self.owners) and self.owners[end] == (b, where):
                end += 1
            L.resume, self.resuming = end, True


def compile_run(master: Any, run: Any) -> Compiled | None:
    """The program of a started run, or None when it takes the Python loop (master._c_refusal says why)."""
    if run.P > master.MAX_PHASES:   # the program holds every phase; the Python loop makes them as it goes
        master._c_refusal = (f"the rates make {run.P} phases (the least common multiple), more than the "
                             f"compiled loop lays out ({master.MAX_PHASES})")
        return None
    master._c_refusal = refusal(master)
    if master._c_refusal is not None:
        return None
    return Compiled(master, master._c_steps, run)


def inputs_in(block: Any, buf: np.ndarray) -> tuple[list[tuple], list[tuple[int, int]]]:
    """The "in" ops of the block's inputs, one after the other into ``buf``, and their spans."""
    ops, spans, off = [], [], 0
    for slot, p in zip(block._in_slots, block.inputs):
        ops.append(("in", slot, buf.ctypes.data + 8 * off, p.size))
        spans.append((off, off + p.size))
        off += p.size
    return ops, spans


def outputs_out(block: Any, buf: np.ndarray) -> list[tuple]:
    """The "out" ops of the block's outputs, one after the other from ``buf``."""
    ops, off = [], 0
    for slot, p in zip(block._out_slots, block.outputs):
        ops.append(("out", slot, buf.ctypes.data + 8 * off, p.size))
        off += p.size
    return ops


def counts(k0: int, k1: int, rate: int, shift: int = 0) -> int:
    """How many steps j in [k0, k1) have (j + shift) % rate == 0: a block's calls in a chunk."""
    r = (-shift) % rate
    upto = lambda n: max(0, (n - r + rate - 1) // rate)   # such j in [0, n)
    return upto(k1) - upto(k0)


