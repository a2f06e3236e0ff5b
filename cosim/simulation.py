"""A run that its user steps: the one path :func:`cosim.run` is built on.

::

    sim = cosim.Simulation("scenarios/slotine_li_2link.toml", overrides={...})
    sim.start()
    sim.step()                  # one communication step; step(n) for n
    sim.advance_to(2.0)         # as many steps as reach t = 2.0 s
    sim.time, sim.get("robot.q")
    sim.set("robot.tau", tau)   # an input the scenario declares external
    s = sim.save(); sim.restore(s)
    res = sim.close()           # the Result that cosim.run returns

The run pauses before the exchange (io) of the step at :attr:`time`: state outputs (a plant's
``q``) are those at ``time``, a feedthrough output (a controller's ``tau``) is the one of the last
exchange. An input listed in ``[simulation] external`` is connected to nothing; its value is held
from one :meth:`set` to the next (zero, or its ``components.X.inputs`` value, before the first),
and the next step's exchange reads it. Logging, monitors and signals behave as in
:func:`cosim.run`; a run taken in steps gives the rows of the run taken at once, bit for bit.
"""

from __future__ import annotations

import copy
import os
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from . import guard
from .errors import RunInterrupted, ScenarioError, UserError
from .master import Recorder, Run, RunStats
from .results import Event, MemorySink, MetricsSink, Result
from .runner import (Built, _create_rrd, _first_true, build, chunk_rows, default_rrd_path, describe_block,
                     open_log, output_folder)
from .scenario import attribute, load

#: a call that takes more steps than this installs the SIGINT/SIGTERM handlers and the watchdog of
#: :mod:`cosim.guard` (some 0.1 ms: not for each step of a loop driven step by step from Python)
GUARDED_STEPS = 1000


@dataclass
class Saved:
    """What :meth:`Simulation.restore` returns to (from :meth:`Simulation.save`)."""

    time: float
    owner: int
    k: int
    states: list
    vals: list
    counters: tuple
    sinks: tuple


class Simulation:
    """A scenario run step by step; the arguments are those of :func:`cosim.run`.

    Every input is checked here, before anything is built or written; :meth:`start` builds the
    blocks, opens the log and starts the run.
    """

    def __init__(self, path: str | Path, overrides: dict[str, Any] | None = None, *, t_end: float | None = None,
                 step: float | None = None, out_dir: str | Path | None = None, log: bool | None = None,
                 spawn: bool = False, connect: str | None = None, keep: bool = True,
                 progress: Callable[[float], None] | None = None,
                 on_start: Callable[[Built, Path | None], None] | None = None, isolate: bool = False,
                 realtime: float | None = None) -> None:
        self.scenario = scn = load(path, overrides, t_end=t_end, step=step)
        if realtime is not None:   # the caller's factor (cosim run --realtime) over simulation.realtime
            from .realtime import check_factor
            try:
                scn.realtime = check_factor(realtime, "realtime")
            except ValueError as exc:
                raise UserError(str(exc)) from None
        self.pacer = None
        if scn.realtime is not None:
            from .realtime import Pacer
            self.pacer = Pacer(scn.realtime, scn.step)
        self._log = scn.logging.enabled if log is None else log
        self._out = output_folder(scn, out_dir) if self._log else None
        self._rrd: Path | None = default_rrd_path(scn, self._out) if self._out is not None else None
        if connect:
            from .log import check_connect
            check_connect(connect)
        if spawn:
            from .log import check_spawn
            check_spawn()
        self._spawn, self._connect, self._keep = spawn, connect, keep
        self._progress, self._on_start, self._isolate = progress, on_start, isolate
        self._run: Run | None = None
        self._result: Result | None = None
        self._writer = None
        self.built: Built | None = None
        self.rlog = None   # opened by start(); a build that fails finds none to close
        self._created: list[Path] = []

    # ---------- the run ----------
    def start(self) -> "Simulation":
        """Build the blocks, open the log and start the run, paused before its first step."""
        with guard.signals():
            self._start()
        return self

    def _start(self) -> None:
        if self._run is not None or self._result is not None:
            raise UserError(f"{self.scenario.file}: the simulation is already started")
        guard.scratch_dir()  # made now, so that the folders of killed runs are removed at this start
        from .log import process
        # The log is written by a writer process (cosim.log.process), which imports rerun: a
        # session keeps one, so that a loop of runs imports rerun once. COSIM_LOG_IN_PROCESS=1
        # logs in this process instead.
        if self._log or self._spawn or self._connect:
            self._writer = process.LogProcess.take_started()
            if self._writer is None and os.environ.get("COSIM_LOG_IN_PROCESS", "") in ("", "0"):
                self._writer = process.LogProcess.session()
        process.discard_pending()
        try:
            self._guard(self._open)
        except BaseException:
            self._close_writer()
            raise

    def _open(self) -> None:
        scn = self.scenario
        self.built = built = build(scn, isolate=self._isolate)
        master = built.master
        self._slots: dict[str, int] = {}   # get()'s names resolved, for a loop that calls it each step
        sig = master.signals()
        sizes = [p.size for _, p in sig]
        self.recorder = rec = Recorder([n for n, _ in sig], sizes, [], chunk=chunk_rows(scn, sum(sizes)))
        col = self.columns = {n: rec.column(n) for n, _ in sig}
        sh = built.shows
        self.metrics = MetricsSink([(t.name, col[t.actual], col[t.desired]) for t in sh.tracks],
                                   [(e, col[e]) for e in sh.effort])
        self.memory = MemorySink() if self._keep else None
        rec.sinks += [self.metrics] + ([self.memory] if self.memory else [])
        self.events: list[Event] = []
        self.monitors = None
        if scn.monitors:
            from .monitors import HALT_SCAN_ROWS, Monitors
            self.monitors = Monitors(scn.monitors, col, self._emit)
            rec.set_monitors(self.monitors, HALT_SCAN_ROWS)
        if self._log or self._spawn or self._connect:
            if self._rrd is not None:
                self._rrd = _create_rrd(scn, self._out, self._rrd, self._created)
            self.rlog = open_log(built, self._rrd, spawn=self._spawn, connect=self._connect, writer=self._writer)
            rec.sinks.append(self.rlog)
            guard.note_log(self._rrd)
            guard.set_emergency(self._emergency)
        if self._on_start:
            self._on_start(built, self._rrd)
        try:
            self._run = master.start(scn.t_end, t0=scn.t_start, recorder=rec, record_every=scn.logging.every,
                                     progress=self._progress, diverge_bound=scn.diverge_bound,
                                     on_event=self._on_event, flush_interval=scn.logging.flush_interval)
        except ScenarioError as exc:   # an FMU's binary that does not load (FMULoadError), by field
            raise attribute(exc, scn.sources) from None

    def _emit(self, ev: Event, level: str) -> None:   # a monitor's event
        self.events.append(ev)
        if self.rlog is not None:
            self.rlog.event(ev.t, ev.message, level)

    def _on_event(self, ev: Event) -> None:           # the master's (a rejected step)
        if self.rlog is not None:
            self.rlog.event(ev.t, f"{ev.source}: {ev.kind}: {ev.message}", "WARN")

    def _emergency(self, status: str) -> None:  # the watchdog's thread, the main one stuck in an FMU
        try:
            self.recorder.bound = None
            self.recorder.flush()
        finally:
            self.rlog.close(status)
            guard.note_log(None)

    def _guard(self, fn: Callable[..., Any], *args: Any) -> Any:
        """Call fn; on any failure close the log (readable up to the failure) and the blocks."""
        try:
            return fn(*args)
        except KeyboardInterrupt as exc:
            guard.set_emergency(None)
            if self.rlog is not None:
                self.rlog.close(str(exc) if isinstance(exc, RunInterrupted)
                                else f"interrupted at t = {self.rlog.t_last:.6g} s")
                guard.note_log(None)
            self._abandon()
            exc.rrd = self._rrd  # type: ignore[attr-defined]  # for the CLI's message
            raise
        except BaseException as exc:
            guard.set_emergency(None)
            if self.rlog is not None:
                self.rlog.close(f"run failed at t = {self.rlog.t_last:.6g} s: {exc}")
                guard.note_log(None)
            self._abandon()
            if isinstance(exc, UserError) and self._rrd is not None and not self._stepped():
                self._rrd.unlink(missing_ok=True)  # invalid input (an FMU that cannot load): nothing written
                for d in self._created:
                    try:
                        d.rmdir()
                    except OSError:
                        break
            raise

    def _stepped(self) -> bool:
        return self._run is not None and self._run.k > 0

    def _abandon(self) -> None:
        if self.built is not None:
            self.built.close()
        self._run = None
        self._result = False  # type: ignore[assignment]  # failed: nothing more to do
        self._close_writer()

    def _close_writer(self) -> None:
        if self._writer is not None:
            self._writer.close()  # the log is closed by now; this ends a writer never opened
            self._writer = None

    def _running(self) -> Run:
        if self._run is None:
            if self._result is None:
                raise UserError(f"{self.scenario.file}: the simulation is not started (call start() first)")
            raise UserError(f"{self.scenario.file}: the simulation has ended (at t = {self.time:.6g} s)"
                            if self._result is not False else f"{self.scenario.file}: the simulation failed")
        return self._run

    def _advance(self, k: int) -> None:
        run = self._running()
        with guard.signals() if k - run.k > GUARDED_STEPS else nullcontext():
            self._steps(run, k)

    def _steps(self, run: Run, k: int) -> None:
        if self.pacer is None:
            self._guard(run.advance, k)
        else:
            self._guard(self._paced, run, k)

    def _paced(self, run: Run, k: int) -> None:
        """Steps to k one at a time, each at its slot of the wall clock."""
        pacer = self.pacer
        while run.k < k and not run.ended:
            if pacer.wait(run.k, run.t):
                self._late_event()
            run.advance(run.k + 1)

    # ---------- stepping ----------
    @property
    def time(self) -> float:
        """The time of the next step's exchange (the run's end once it completed)."""
        if self._run is not None:
            return self._run.t
        return self._t_end if hasattr(self, "_t_end") else self.scenario.t_start

    @property
    def ended(self) -> bool:
        """True once the run completed, diverged or halted (:meth:`close` returns its result)."""
        return self._run is not None and self._run.ended

    @property
    def status(self) -> str:
        """"running" until the run ends; then "completed", "diverged" or "halted" (with
        :attr:`message`), as the result will say."""
        if self._run is not None:
            return self._run.stats.status if self._run.ended else "running"
        return self._result.status if self._result else "running" if self._result is None else "failed"

    @property
    def message(self) -> str:
        """The one line that says why the run ended ("" while it runs or when it completed)."""
        if self._run is not None:
            return self._run.stats.message if self._run.ended else ""
        return self._result.message if self._result else ""

    def step(self, n: int = 1) -> None:
        """Take ``n`` communication steps (the last step of the run also records its final row)."""
        run = self._running()
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise UserError(f"step(n): expected a whole number of steps >= 1, got {n!r}")
        left = run.n_steps - run.k
        if run.ended or n > left:
            raise UserError(f"step({n}): the run ends at t = {self.scenario.t_end:g} s, {left} step(s) from "
                            f"t = {run.t:.6g} s" + (" (it has ended)" if run.ended else ""))
        self._advance(run.k + int(n))

    def advance_to(self, t: float) -> None:
        """Take as many steps as reach time ``t`` (on the step grid, up to the run's end)."""
        run = self._running()
        scn = self.scenario
        try:
            t = float(t)
        except (TypeError, ValueError):
            raise UserError(f"advance_to(t): expected a time in s, got {t!r}") from None
        k = (t - run.t0) / run.h
        if not np.isfinite(k) or abs(k - round(k)) > 1e-6 * max(1.0, abs(k)):
            raise UserError(f"advance_to({t:g}): not on the step grid t_start + k * {run.h:g} s")
        k = int(round(k))
        if k < run.k or k > run.n_steps:
            raise UserError(f"advance_to({t:g}): expected a time in [{run.t:.6g}, {scn.t_end:g}] s (now "
                            f"t = {run.t:.6g} s; a run does not go back: restore() a saved state)")
        if k > run.k or k == run.n_steps:
            self._advance(k)

    def get(self, name: str) -> np.ndarray:
        """The value of a port ``block.port`` now: an output, or an input (the value it reads)."""
        m = self._running().master
        s = self._slots.get(name)
        if s is None:
            s = self._slots[name] = self._slot(name, m)
        return np.array(m.vals[s], dtype=float, copy=True)

    def set(self, name: str, value: Any) -> None:
        """Set an external input ``block.port`` (held until the next set), or a parameter
        ``block.params.NAME`` that its block can change between steps."""
        run = self._running()
        m = run.master
        b, _, rest = str(name).partition(".")
        if rest.startswith("params."):
            blk = m.by_name.get(b)
            if blk is None:
                raise UserError(f"set({name!r}): no block named '{b}'")
            blk.set_param(rest[len("params."):], value)   # a refusal leaves the run as it was
            return
        key = (b, rest)
        if key not in self.scenario.external:
            ext = ", ".join(f"{x}.{y}" for x, y in self.scenario.external) or "none"
            raise UserError(f"set({name!r}): not an external input of {self.scenario.file} (simulation.external: "
                            f"{ext}); list it there to set it between steps")
        s = m.const_slot[key]
        size = np.size(m.vals[s])
        try:
            v = np.array(value, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise UserError(f"set({name!r}): expected {size} number(s), got {value!r}") from None
        if v.size != size:
            raise UserError(f"set({name!r}): expected {size} value(s), got {v.size}")
        if not np.isfinite(v).all():
            raise UserError(f"set({name!r}): expected finite values, got {v.tolist()}")
        m.vals[s] = v   # a new array: a saved state keeps the old one

    def _slot(self, name: str, m) -> int:
        b, _, p = str(name).partition(".")
        if (b, p) in m.slot and not b.startswith("~"):
            return m.slot[(b, p)]
        if (b, p) in m.const_slot:
            return m.const_slot[(b, p)]
        if (b, p) in m.source:
            return m.slot[m.source[(b, p)]]
        blk = m.by_name.get(b)
        if blk is None or b.startswith("~"):
            raise UserError(f"get({name!r}): no block named '{b}' (blocks: "
                            f"{', '.join(n for n in m.by_name if not n.startswith('~'))})")
        ports = ", ".join([q.name for q in blk.outputs] + [q.name for q in blk.inputs])
        raise UserError(f"get({name!r}): block '{b}' has no port '{p}' (its ports: {ports})")

    # ---------- saved states ----------
    def save(self) -> Saved:
        """The state of every block and signal now, which :meth:`restore` returns to (any number
        of times). The rows recorded after it are dropped from the result by a restore; the log
        keeps them and marks the restore with an event."""
        run = self._running()
        m = run.master
        if run.refusal is not None:
            b, why = run.refusal
            raise UserError(f"save(): block '{b.name}' cannot save its state ({why})")
        self._send(run)
        states = self._guard(lambda: [b.snapshot() for b in m.blocks])
        sinks = (len(self.memory.t) if self.memory else 0, copy.deepcopy(self.metrics),
                 copy.deepcopy(self.monitors.monitors) if self.monitors else None, len(self.events),
                 len(m.events))
        return Saved(time=run.t, owner=id(self), k=run.k, states=states, vals=list(m.vals),
                     counters=(run.next_rec,), sinks=sinks)

    def _send(self, run: Run) -> None:
        """Hand the buffered rows to the sinks, where a divergence or a halt they hold is found
        as in the loop (a result: the run ends)."""
        self._guard(run._guarded, self.recorder.send)
        if run.ended:
            raise UserError(f"the run has ended ({run.stats.status}: {run.stats.message})")

    def restore(self, saved: Saved) -> None:
        """Return to a state of :meth:`save`: the run goes on from its time as it did from there."""
        run = self._running()
        if not isinstance(saved, Saved) or saved.owner != id(self):
            raise UserError("restore(): expected a state saved by this simulation's save()")
        m = run.master
        self._send(run)   # the rows up to now go to the log
        self._guard(lambda: [b.restore_snapshot(st) for b, st in zip(m.blocks, saved.states)])
        m.vals[:] = saved.vals
        n_mem, metrics, mon, n_ev, n_mev = saved.sinks
        if self.memory is not None:
            del self.memory.t[n_mem:], self.memory.d[n_mem:]
        self.metrics.__dict__.update(copy.deepcopy(metrics).__dict__)
        if self.monitors is not None:
            self.monitors.monitors = copy.deepcopy(mon)
        del self.events[n_ev:], m.events[n_mev:]
        run.k, run.t = saved.k, saved.time
        run.next_rec, = saved.counters
        run.next_check = run.next_ckpt = saved.k if run.refusal is None else run.n_steps + 1
        if self.pacer is not None:
            self.pacer.reanchor()
        if self.rlog is not None:
            self.rlog.event(saved.time, f"restored the state saved at t = {saved.time:.6g} s", "INFO")

    # ---------- the end ----------
    def run(self) -> Result:
        """Start (if not yet), run to the end and close: what :func:`cosim.run` does."""
        with guard.signals():
            if self._run is None and self._result is None:
                self._start()
            self._steps(self._running(), self._running().n_steps)
            return self.close()

    def close(self) -> Result:
        """End the run where it is (its last row is the exchange at :attr:`time`), close the log
        and the blocks, and return the :class:`~cosim.results.Result` (again on a second call)."""
        if self._result:
            return self._result
        stats: RunStats = self._guard(self._running().finish)
        guard.set_emergency(None)
        self.built.close()
        if self.pacer is not None:
            self._pace_events()
        try:
            if self.rlog is not None:
                self.rlog.close(stats.message if stats.status != "completed" else None)
                guard.note_log(None)
                if getattr(self.rlog, "error", None) is not None:  # the writer failed (disk full): so did the run
                    raise self.rlog.error
        finally:
            self._close_writer()
        self._result = self._make_result(stats)
        self._t_end = stats.t_end
        self._run = None
        return self._result

    def _late_event(self) -> None:
        """A run of late steps has begun: an event, in the result and the log (the first
        MAX_EVENTS of them; the summary at the end counts them all)."""
        from .realtime import MAX_EVENTS
        p = self.pacer
        n = len(p.episodes)
        if n <= MAX_EVENTS:
            t, late = p.episodes[-1]
            self._pace_event(Event(t, "realtime", "late", f"step at t = {t:.6g} s started {late * 1e3:.3g} ms "
                                   f"after its slot" + (" (later runs of late steps: in the summary only)"
                                                        if n == MAX_EVENTS else "")))

    def _pace_events(self) -> None:
        """The paced run's summary, at its end."""
        from .realtime import summary
        self._pace_event(Event(self.time, "realtime", "summary", summary(self.pacer.report())))

    def _pace_event(self, ev: Event) -> None:
        self.events.append(ev)
        if self.rlog is not None:
            self.rlog.event(ev.t, ev.message, "WARN" if ev.kind == "late" else "INFO")

    def __enter__(self) -> "Simulation":
        return self.start() if self._run is None and self._result is None else self

    def __exit__(self, *exc) -> None:
        if self._run is not None:
            self.close()

    def _make_result(self, stats: RunStats) -> Result:
        scn, built, sh = self.scenario, self.built, self.built.shows
        rec = self.recorder
        m = self.metrics.metrics()
        sim_time = stats.t_end - scn.t_start
        wall = stats.wall_time  # the master's loop, including starting the blocks
        m["wall_time"] = wall
        m["sim_time"] = sim_time
        m["real_time_factor"] = sim_time / wall if wall > 0 else float("inf")
        m["steps"] = stats.steps
        why = built.master._c_refusal
        m["loop"] = "compiled" if why is None else "python"   # cosim.cloop
        if why is not None:
            m["loop_why"] = why
        if self.pacer is not None:
            m["realtime"] = self.pacer.report()
        t, data = self.memory.arrays(rec.width) if self.memory else (np.zeros(0), np.zeros((0, rec.width)))
        return Result(scenario=scn.name, time=t, data=data, columns=self.columns, metrics=m,
                      status=stats.status, message=stats.message, rrd=self._rrd,
                      tracks={t.name: (t.actual, t.desired, sh.units.get(t.actual, "")) for t in sh.tracks},
                      effort={e: sh.units.get(e, "") for e in sh.effort},
                      components={b.name: describe_block(b) for b in built.blocks},
                      events=sorted(built.master.events + self.events, key=lambda ev: ev.t),
                      monitors=self.monitors.report() if self.monitors is not None else {},
                      theta_true=_first_true(sh),
                      estimate=sh.estimates[0][0].estimate if sh.estimates else None)


def refuse_external(sim: Simulation) -> None:
    """``cosim run`` and :func:`cosim.run` cannot set inputs between steps."""
    scn = sim.scenario
    if scn.external:
        names = ", ".join(f"{b}.{p}" for b, p in scn.external)
        raise ScenarioError(f"{names}: external inputs are set between steps from Python (cosim.Simulation); "
                            f"a whole run has nothing to set them", file=scn.file, field="simulation.external")
