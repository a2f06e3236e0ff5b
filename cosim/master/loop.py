"""One run of a master: start, the per-step loop (which may pause between steps and resume), the
divergence checks, and the end (blocks and recorder closed, whatever happened).

:meth:`Master.run <cosim.master.Master.run>` is ``start()``, ``advance(n_steps)`` and ``finish()``
of a :class:`Run`; a stepping user pauses the same loop before the io of any step and resumes it,
so that a run taken in pieces gives the rows of a run taken at once, bit for bit.
"""

from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass
from operator import itemgetter
from typing import TYPE_CHECKING, Any, Callable, Sequence

import numpy as np

from .. import guard
from ..block import Block
from ..errors import CosimError, DivergedError, HaltedError, RunError, RunInterrupted, StepRejected
from ..results import Event
from .recorder import Recorder, _concatenate, beyond_text

if TYPE_CHECKING:
    from . import Master


@dataclass
class RunStats:
    steps: int = 0
    t_end: float = 0.0
    wall_time: float = 0.0
    status: str = "completed"          # completed | diverged | halted | failed | interrupted
    message: str = ""


class Run:
    """A run of ``master`` from ``t0`` to ``t_end`` (rounded to the step grid); the arguments are
    those of :meth:`Master.run <cosim.master.Master.run>`.

    ``k`` is the next step whose io is due (its time ``t0 + k h``); :attr:`ended` turns True when
    the run completed, diverged, halted or failed, after which the blocks and the recorder are
    closed and :attr:`stats` is final.
    """

    def __init__(self, master: "Master", t_end: float, *, t0: float = 0.0, recorder: Recorder | None = None,
                 record_every: int = 1, progress: Callable[[float], None] | None = None,
                 diverge_bound: float = 1e6, check_every: int = 100, flush_interval: float = 0.5,
                 on_event: Callable[[Event], None] | None = None) -> None:
        from ..errors import ScenarioError
        m = self.master = master
        h = m.h
        if not (t_end >= t0):
            raise ScenarioError(f"end time must be >= {t0}, got {t_end}", file=m.file, field="simulation.t_end")
        self.t0, self.h = float(t0), h
        self.n_steps = int(round((t_end - t0) / h))
        self.recorder, self.record_every, self.progress = recorder, int(record_every), progress
        self.bound, self.flush_interval = diverge_bound, flush_interval
        self.stats = RunStats()
        self.k, self.t = 0, self.t0
        self.started: list[Block] = []
        self.halted: HaltedError | None = None
        self.ended = False
        self._wall0 = _time.perf_counter()
        self.rec_get = None
        if recorder is not None:
            slots = [m.slot[tuple(n.split(".", 1))] for n in recorder.names]
            self.rec_get = itemgetter(*slots) if len(slots) > 1 else (lambda v, s=slots[0]: (v[s],))
            recorder.bound = diverge_bound
            free = [not m._port_of_slot(s).bounded for s in slots]
            if any(free):
                recorder.unbounded = np.repeat(free, recorder.sizes)
        self.check_slots = self._check_slots(diverge_bound)
        # stop a blown-up loop within 0.1 s of simulated time (the exact time comes from the rows)
        self.check_every = max(1, min(check_every, int(0.1 / h)))
        m.events = []
        m._on_event = on_event
        m._ckpt = None

    # ---------- the three phases ----------
    def start(self) -> None:
        """Start every block (sources first) and bind the per-step calls."""
        self._guarded(self._start)

    def advance(self, k_pause: int) -> None:
        """Run until step ``k_pause``: pause before its io if ``k_pause < n_steps``, else take the
        last row and end the run."""
        if not self.ended:
            self._guarded(self._loop, min(int(k_pause), self.n_steps))

    def finish(self) -> RunStats:
        """End the run where it is (a paused run ends at its last row) and return the stats."""
        if not self.ended:
            self._guarded(self._end)
        return self.stats

    def _guarded(self, fn: Callable[..., None], *args: Any) -> None:
        m, stats, recorder, bound = self.master, self.stats, self.recorder, self.bound
        errstate = np.errstate(over="ignore", invalid="ignore", divide="ignore")  # divergence is a result
        errstate.__enter__()
        try:
            fn(*args)
        except HaltedError as exc:
            self.halted, self.ended = exc, True
            stats.status, stats.message = "halted", str(exc)
        except DivergedError as exc:
            self.ended = True
            stats.status, stats.message = "diverged", self._earliest(str(exc))
            self.halted = self._halted_first(exc.time)
            if self.halted is not None:
                stats.status, stats.message = "halted", str(self.halted)
        except KeyboardInterrupt as exc:
            self.ended = True
            stats.status, stats.message = "interrupted", (
                str(exc) if isinstance(exc, RunInterrupted) else f"interrupted at t = {self.t:.6g} s")
            raise
        except Exception as exc:
            # A block that fails on a state that has blown up (an FMU refusing a non-finite state,
            # math.cos(inf) in a Python block) means the loop diverged: that is a result.
            self.ended = True
            t = self.t
            beyond = self._beyond(bound)
            hit = recorder.first_beyond(bound) if recorder is not None else None
            blk = _failing_block(exc, m.blocks)
            who = f"block '{blk.name}'" if blk else "the run"
            if beyond or hit or isinstance(exc, (OverflowError, FloatingPointError)):
                stats.status = "diverged"
                stats.message = (self._earliest(f"diverged at t = {t:.6g} s: {beyond or exc}")
                                 + (f" (then {exc})" if isinstance(exc, CosimError) else f" (then {who} failed: {exc})"))
                self.halted = self._halted_first(t)
                if self.halted is not None:
                    stats.status, stats.message = "halted", str(self.halted)
            elif isinstance(exc, CosimError):
                stats.status, stats.message = "failed", str(exc)
                raise
            else:  # a bug or a bad value in a Python block: say which block and when
                stats.status = "failed"
                stats.message = f"{who} failed at t = {t:.6g} s: {type(exc).__name__}: {exc}"
                raise RunError(stats.message) from exc
        finally:
            errstate.__exit__(None, None, None)
            stats.steps, stats.t_end = self.k, self.t
            if self.ended:
                self._close()

    def _close(self) -> None:
        stats, halted = self.stats, self.halted
        if halted is not None:  # the run ends at the violating row (the steps after it are dropped)
            stats.t_end, stats.steps = halted.time, int(round((halted.time - self.t0) / self.h))
        stats.wall_time = _time.perf_counter() - self._wall0
        try:
            if self.recorder is not None:
                self.recorder.bound = None  # checked; now just hand the last rows over
                self.recorder.halting = False
                self.recorder.close()
        finally:
            for b in reversed(self.started):
                b.close()

    def _start(self) -> None:
        m = self.master
        t = self.t0   # read by cosim.guard when a block's start does not return
        for b in m.order:  # sources first: a block may read its connected inputs at start
            self.started.append(b)  # closed even if its start fails halfway
            b.start(t)
        m._finish_start(t)
        self.refusal = next(((b, why) for b in m.blocks if (why := b.rollback_refusal())), None)
        m._refusal = self.refusal
        self.next_ckpt = 0 if self.refusal is None else self.n_steps + 1
        phases = m._schedule()  # bound after start: FMUs bind their per-step calls then
        self.P = len(phases)
        self.phase = phases.__getitem__ if self.P <= m.MAX_PHASES else m._phase
        self.next_check = 0
        # the steps recorded: every record_every-th and the last one
        self.next_rec = 0 if self.recorder is not None else self.n_steps + 1
        self.progress_every = (max(1, min(self.n_steps // 200 + 1, int(0.05 / self.h) + 1)) if self.progress
                               else self.n_steps + 1)
        self.next_progress = self.progress_every
        self.next_flush = _time.monotonic() + self.flush_interval
        self.pack = self.recorder.packer(self.rec_get(m.vals)) if self.recorder is not None else None
        # the compiled loop when every block has a C step (m._c_refusal says why not)
        from ..cloop import compile_run
        self.cl = compile_run(m, self) if m.loop == "auto" else None
        if m.loop != "auto":
            m._c_refusal = f"simulation.loop is '{m.loop}'"

    def _end(self) -> None:
        """A run ended before its last step (a stepping user's close): the exchange at the time it
        stands at is made and recorded as its last row (as a run's end records one), then checked."""
        k, recorder = self.k, self.recorder
        t = self.t0 + k * self.h
        for f in self.phase(k % self.P)[0]:
            f(t)
        if recorder is not None:   # a paused run has not recorded the row of its time yet
            recorder.record(t, self.rec_get(self.master.vals), self.pack)
        self._check(t, self.check_slots, self.bound)
        if recorder is not None:
            recorder.check_halt()
        self.ended = True

    # ---------- the loop ----------
    def _loop(self, k_pause: int) -> None:
        m = self.master
        h, t0, n_steps = self.h, self.t0, self.n_steps
        vals, recorder, record_every = m.vals, self.recorder, self.record_every
        rec_get, pack, progress = self.rec_get, self.pack, self.progress
        check_slots, bound, check_every = self.check_slots, self.bound, self.check_every
        ckpt_every, refusal = m.CHECKPOINT_EVERY, self.refusal
        phase, P = self.phase, self.P
        stop = guard.STOP
        clock = _time.monotonic
        k = self.k
        t = t0 + k * h
        next_rec, next_check, next_ckpt = self.next_rec, self.next_check, self.next_ckpt
        next_flush, progress_every, due = self.next_flush, self.progress_every, self.next_progress
        # the pause is taken where progress is reported: no test of its own in the loop
        pause = k_pause if k_pause < n_steps else n_steps + 1
        if k >= pause:
            return
        next_progress = min(due, pause)
        rec_stop = 0
        if recorder is not None:
            rec_times, rec_packed = recorder.times, recorder.packed
            rec_stop = recorder.stop
        cl = self.cl
        if cl is not None:
            CHUNK, MIN_CHUNK, PYTHON, limit, chunk = cl.CHUNK, cl.MIN_CHUNK, cl.PYTHON, cl.limit, cl.run
            # the steps where Python takes over: checkpoints (saved by a Python step)
            ck_at = self._ckpt_step(next_check, next_ckpt)
        try:
            while True:
                try:
                    while True:
                        if cl is not None and (not stop[0] or cl.resuming):
                            k_end = limit(k, min(next_progress, n_steps, ck_at, k + CHUNK))
                            if cl.resuming:   # the rest of step k, after a call its block finished
                                k_end = max(k_end, k + 1)
                            if k_end >= k + MIN_CHUNK or cl.resuming:   # a step or two cost less in Python
                                st, k, next_rec, next_check = chunk(k, k_end, next_rec, next_check, rec_stop)
                                t = t0 + k * h
                                if st and st != PYTHON:
                                    self._c_stopped(st, t)   # raises, or the step is Python's
                                elif k >= next_progress:
                                    if k >= due:
                                        progress(t)  # type: ignore[misc]
                                        due = k + progress_every
                                    if k == pause:
                                        return
                                    next_progress = min(due, pause)
                                if recorder is not None and clock() >= next_flush:
                                    next_flush = clock() + self.flush_interval
                                    rec_stop = recorder.send()
                                if cl.resuming or not st and k < ck_at and k < n_steps and not stop[0]:
                                    continue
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
                            self._check(t, check_slots, bound)
                            next_check = min(k + check_every, n_steps)
                            if recorder is not None and clock() >= next_flush:
                                next_flush = clock() + self.flush_interval  # from the send's start: no drift
                                rec_stop = recorder.send()
                            if k >= next_ckpt:  # where a rejected step rolls back to
                                m._save(k)
                                next_ckpt = k + ckpt_every
                                if cl is not None:
                                    ck_at = self._ckpt_step(next_check, next_ckpt)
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
                            if k >= due:
                                progress(t1)  # type: ignore[misc]
                                due = k + progress_every
                            if k == pause:
                                t = t1
                                return
                            next_progress = min(due, pause)
                    break
                except StepRejected as rej:  # retaken with substeps, or raised with the reason
                    k = m._retake(rej, k, phase, P, t0)
                    t = t0 + k * h
                    next_check = k  # checked, and saved for rollback, at the next step
                    if refusal is None:
                        next_ckpt = k
                        if cl is not None:
                            ck_at = self._ckpt_step(next_check, next_ckpt)
                    if k == pause:
                        return
            if recorder is not None:
                recorder.check_halt()  # the rows of the last chunk
            self.stats.status = "completed"
            self.ended = True
        finally:
            self.k, self.t = k, t
            self.next_rec, self.next_check, self.next_ckpt = next_rec, next_check, next_ckpt
            self.next_flush, self.next_progress = next_flush, due
            if recorder is not None:
                recorder.stop = rec_stop

    def _ckpt_step(self, next_check: int, next_ckpt: int) -> int:
        """The step at which the loop saves its next checkpoint (the first check step from
        ``next_check`` at or after ``next_ckpt``): a step the compiled loop leaves to Python."""
        if next_ckpt > self.n_steps:
            return self.n_steps + 1
        k = next_check
        if k < next_ckpt:
            k += -(-(next_ckpt - k) // self.check_every) * self.check_every
        return min(k, self.n_steps)

    def _c_stopped(self, st: int, t: float) -> None:
        """The compiled loop stopped at a failing call or a value beyond its bound (the signals
        are those of that moment): raise as the Python loop would have, or return to let
        Python take the step (or the compiled loop the rest of it: ``cl.resuming``)."""
        if st == self.cl.BEYOND:
            self._check(t, self.check_slots, self.bound)
            raise RunError(f"internal: the compiled loop found a value beyond the bound at t = {t:.6g} s "
                           f"that the Python check did not")
        self.cl.failed(t)

    # ---------- divergence ----------
    def _check_slots(self, bound: float) -> tuple[list[tuple[int, float]], Any, np.ndarray]:
        """What :meth:`_check` needs: (slot, bound) per output, the getter of every output and
        the bound per value (inf for a port exempt from it). The wires' outputs are copies of
        other outputs: not checked again."""
        m = self.master
        slots = [(i, bound if m._port_of_slot(i).bounded else math.inf) for i in range(m.n_outputs)
                 if not m._key_of_slot(i)[0].startswith("~")]
        if not slots:
            return slots, lambda vals: (), np.zeros(0)
        get = itemgetter(*(s for s, _ in slots)) if len(slots) > 1 else (lambda vals, s=slots[0][0]: (vals[s],))
        lims = np.concatenate([np.full(np.size(m.vals[s]), lim) for s, lim in slots])
        return slots, get, lims

    def _check(self, t: float, check, bound: float) -> None:
        slots, get, lims = check
        vals = self.master.vals
        try:  # every output at once; the loop below names the first one beyond the bound
            if (np.abs(_concatenate(get(vals))) < lims).all():
                return
        except ValueError:  # an output changed its size: the loop below looks at each one
            pass
        for s, lim in slots:
            mx = np.max(np.abs(vals[s]))
            if not mx < lim:
                b, p = self.master._key_of_slot(s)
                raise DivergedError(f"diverged at t = {t:.6g} s: {b}.{p} {beyond_text(mx, bound)}",
                                    time=t, block=b, port=p)

    def _beyond(self, bound: float) -> str:
        """'robot.q is not finite' for the first output beyond the bound now, else ''."""
        m = self.master
        for (b, p), i in m.slot.items():
            mx = np.max(np.abs(m.vals[i]))
            if not mx < (bound if m._port_of_slot(i).bounded else math.inf):
                return f"{b}.{p} {beyond_text(mx, bound)}"
        return ""

    def _halted_first(self, t_div: float) -> HaltedError | None:
        """After a divergence found between flushes: a halting monitor that fired earlier in the
        rows not yet checked is the result instead. Flushes those rows either way."""
        recorder = self.recorder
        if recorder is None or recorder.monitors is None:
            return None
        hit = recorder.first_beyond(self.bound)
        t_div = hit[0] if hit else t_div
        recorder.bound = None
        try:
            recorder.check_halt()
        except HaltedError as exc:
            return exc if exc.time < t_div else None
        return None

    def _earliest(self, message: str) -> str:
        """Report the first recorded time beyond the bound, if it is earlier than the detection."""
        hit = self.recorder.first_beyond(self.bound) if self.recorder is not None else None
        return f"diverged at t = {hit[0]:.6g} s: {hit[1]} {hit[2]}" if hit else message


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


#: The code of the functions in which blocks are called, for :func:`cosim.guard._where`.
LOOP_CODES = (Run._loop.__code__, Run._start.__code__)
