"""Load a scenario, build its blocks and master, run it, and return a :class:`Result`.

This is what ``cosim run`` and :func:`cosim.run` call. A scenario that does not validate raises
:class:`ScenarioError` before any output file exists. A run that fails or diverges midway still
closes every FMU and flushes the Rerun log up to the failure.
"""

from __future__ import annotations

import datetime as _dt
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from . import declared
from .block import Block
from . import limits
from .errors import ScenarioError, UserError
from .master import Master
from .results import Result
from .declared import Shown
from .scenario import Scenario, attribute, build_block


@dataclass
class Built:
    scenario: Scenario
    blocks: list[Block]
    master: Master
    shows: Shown      # the scenario's declarations, checked against the ports

    def close(self) -> None:
        for b in self.blocks:
            b.close()


def build(scn: Scenario, *, isolate: bool = False) -> Built:
    """Instantiate every component and the master; validates ports, connections and loops.
    ``isolate`` runs every FMU in a child process (as ``isolate = true`` on a component does)."""
    try:
        return _build(scn, isolate)
    except ScenarioError as exc:
        raise attribute(exc, scn.sources) from None


def _build(scn: Scenario, isolate: bool) -> Built:
    blocks: list[Block] = []
    try:
        for spec in scn.components:
            blocks.append(build_block(spec, scn.file, isolate=isolate))
            if spec.start_inputs != frozenset():
                _keep_start_values(scn, spec, blocks[-1])
        _check_sizes(scn, blocks)
        constants = {(spec.name, k): v for spec in scn.components for k, v in spec.inputs.items()}
        constants.update(_external_inputs(scn, blocks, constants))
        master = Master(blocks, scn.connections, scn.step, constants=constants, file=scn.file)
        if scn.loop != "auto":   # else the class's default (Master.loop)
            master.loop = scn.loop
        if scn.monitors:
            from . import monitors
            monitors.check_ports(scn.monitors, [n for n, _ in master.signals()], scn.file)
        shows = declared.resolve(scn.logging.shows, master, scn.components, scn.file)
    except BaseException:
        for b in blocks:
            b.close()
        raise
    return Built(scn, blocks, master, shows)


def _check_sizes(scn: Scenario, blocks: list[Block]) -> None:
    """The limits on port sizes and the recorded row (:mod:`cosim.limits`), before the master,
    the recorder and the log allocate for them."""
    outs = []   # (size, "block.port", field of the block)
    for spec, b in zip(scn.components, blocks):
        for kind, ports in (("input", b.inputs), ("output", b.outputs)):
            for p in ports:
                if p.size > limits.MAX_PORT_SIZE:
                    raise ScenarioError(f"{kind} port '{p.name}' has {p.size} values, more than the limit "
                                        f"of {limits.MAX_PORT_SIZE} values per port",
                                        file=scn.file, field=spec.where)
        outs += [(p.size, f"{b.name}.{p.name}", spec.where) for p in b.outputs]
    width = sum(n for n, _, _ in outs)
    if width > limits.MAX_ROW_VALUES:
        outs.sort(key=lambda o: -o[0])
        top = ", ".join(f"{name} {n}" for n, name, _ in outs[:3])
        raise ScenarioError(f"the output ports record {width} values a step (largest: {top}), more than "
                            f"the limit of {limits.MAX_ROW_VALUES} values a step: each is a column of the "
                            f"results and of the log", file=scn.file, field=outs[0][2])
    rows = scn.logging.chunk_rows
    if rows and rows * max(width, 1) * 8 > limits.MAX_CHUNK_BYTES:
        raise ScenarioError(f"{rows} rows of the {width} values recorded a step buffer "
                            f"{rows * width * 8 / (1 << 20):.4g} MiB, more than the limit of "
                            f"{limits.MAX_CHUNK_BYTES >> 20} MiB per chunk: at most "
                            f"{limits.MAX_CHUNK_BYTES // (8 * width)} rows here", file=scn.file,
                            field="logging.chunk_rows")


def _keep_start_values(scn: Scenario, spec, block: Block) -> None:
    """components.X.inputs = "start" or { U = "start" }: the FMU's inputs that keep their start
    value when nothing connects them. An input named so and also connected is refused."""
    block.keep_start_values(None if spec.start_inputs is None else sorted(spec.start_inputs))
    for name in spec.start_inputs or ():
        for j, c in enumerate(scn.connections):
            if (c.dst, c.dst_port) == (spec.name, name):
                raise ScenarioError(f"{spec.name}.{name} is connected by connections[{j}] ({c}) and also "
                                    f"told to keep its start value", file=scn.file,
                                    field=f"{spec.where}.inputs.{name}")


def _external_inputs(scn: Scenario, blocks: list[Block], constants: dict) -> dict:
    """The inputs of simulation.external, held at zero (or their components.X.inputs value)
    until the stepping user sets them: constants to the master, which they are between sets."""
    out = {}
    by_name = {b.name: b for b in blocks}
    for i, (bn, pn) in enumerate(scn.external):
        where = f"simulation.external[{i}]"
        p = by_name[bn].in_port(pn)
        if p is None:
            names = ", ".join(q.name for q in by_name[bn].inputs) or "none"
            raise ScenarioError(f"block '{bn}' has no input '{pn}' (its inputs: {names})", file=scn.file,
                                field=where)
        for j, c in enumerate(scn.connections):
            if (c.dst, c.dst_port) == (bn, pn):
                raise ScenarioError(f"{bn}.{pn} is connected by connections[{j}] ({c}); an external input "
                                    f"is set by the stepping user instead", file=scn.file, field=where)
        if (bn, pn) not in constants:
            out[(bn, pn)] = np.zeros(p.size)
    return out


def open_log(built: Built, rrd: Path | None, *, spawn: bool = False, connect: str | None = None,
             writer=None):
    """The Rerun log of a run: every output port, and the layout the scenario declares, written
    by ``writer`` (a started :class:`~cosim.log.process.LogProcess`), so that this process never
    imports rerun; or, without one, in this process (:class:`~cosim.log.stream.RunLog`)."""
    from .log.spec import Arm, Estimate, Layout, Panel, Signal, Track

    scn, sh = built.scenario, built.shows
    signals = [Signal(n, p.size, p.unit, p.description) for n, p in built.master.signals()]
    arm = None
    if sh.kinematics is not None and sh.draw is not None:
        arm = Arm(q=f"{sh.draw.component}.{sh.draw.q}", fk=sh.kinematics.points, frames=sh.kinematics.frames,
                  desired=sh.draw.desired)
    layout = Layout(tracks=[Track(t.actual, t.desired, t.name) for t in sh.tracks], effort=list(sh.effort),
                    estimates=[Estimate(e.estimate, true, names) for e, true, names in sh.estimates],
                    panels=[Panel(p.name, p.signals) for p in sh.panels], arm=arm)
    meta = {"scenario": scn.name, "file": scn.file, "t_end": scn.t_end, "step": scn.step,
            "blocks": {s.name: s.ref for s in scn.components}}
    if writer is not None:
        make = writer.open
    else:
        from .log.stream import RunLog as make
    return make(signals, layout=layout, path=rrd, spawn=spawn, connect=connect,
                recording_name=scn.name, chunk_rows=chunk_rows(scn, sum(s.size for s in signals)), metadata=meta,
                scenario_text=scn.text, scenario_file=scn.file, t_span=scn.t_end - scn.t_start)


def describe_block(b: Block) -> str:
    """'fmu slotine_li_2link.fmu (FMI 2.0)' or 'python slotine_li': what a component was, for
    results, summaries and tests."""
    if b.kind == "fmu":
        return f"fmu {b.path.name} (FMI {b.md.fmiVersion})"  # type: ignore[attr-defined]
    return f"python {getattr(type(b), 'type_name', type(b).__name__)}"


def chunk_rows(scn: Scenario, width: int) -> int:
    """Rows per chunk: about 200 chunks per run, between 4096 and 16384 rows. Sending costs about
    0.1 ms per chunk and entity whatever its length, and Rerun keeps a small index entry per chunk
    and entity until the file is closed, so long chunks are cheaper and keep memory flat. A row of
    ``width`` values that would make the buffer larger than :data:`limits.MAX_CHUNK_BYTES` gets
    shorter chunks (an explicit ``logging.chunk_rows`` beyond it was refused by :func:`build`)."""
    if scn.logging.chunk_rows:
        return scn.logging.chunk_rows
    rows = (scn.t_end - scn.t_start) / scn.step / scn.logging.every
    fit = max(1, limits.MAX_CHUNK_BYTES // (8 * max(int(width), 1)))
    return int(min(16384, max(4096, rows // 200), fit))


def log_bytes(built: Built) -> float:
    """A rough size of the run's .rrd (bytes), from the logged columns and rows."""
    scn = built.scenario
    width = sum(p.size for _, p in built.master.signals())
    rows = (scn.t_end - scn.t_start) / scn.step / scn.logging.every
    return rows * width * limits.LOG_BYTES_PER_VALUE


def log_size_warning(built: Built) -> str | None:
    """A warning line when the log would be larger than :data:`limits.LOG_WARN_BYTES`."""
    b = log_bytes(built)
    if b <= limits.LOG_WARN_BYTES:
        return None
    scn = built.scenario
    return (f"warning: this run logs about {b / 1e9:.3g} GB ({(scn.t_end - scn.t_start) / scn.step:.3g} "
            f"steps); log every N-th step with logging.every = N, or run with --no-log")


def output_folder(scn: Scenario, out_dir: str | Path | None) -> Path:
    """The run's output folder, checked (not created): ``out_dir`` (--out) or logging.dir."""
    if out_dir is not None:
        return limits.folder(out_dir, "--out")
    try:
        return limits.folder(scn.logging.dir, "logging.dir")
    except UserError as exc:
        raise attribute(ScenarioError(str(exc), file=scn.file, field="logging.dir"), scn.sources) from None


def default_rrd_path(scn: Scenario, out_dir: str | Path | None) -> Path:
    """The .rrd of a run: ``logging.file``, which must not exist (a log never overwrites a
    file), or a fresh ``NAME_STAMP[_i].rrd`` in the output folder."""
    base = Path(out_dir) if out_dir is not None else Path(scn.logging.dir)
    if scn.logging.file:
        p = base / scn.logging.file
        if p.exists() or p.is_symlink():
            raise attribute(ScenarioError(
                f"{p} already exists; a run never overwrites a file: remove it or choose another "
                f"name", file=scn.file, field="logging.file"), scn.sources)
        return p
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    p = base / f"{scn.name}_{stamp}.rrd"
    i = 1
    while p.exists() or p.is_symlink():
        p = base / f"{scn.name}_{stamp}_{i}.rrd"
        i += 1
    return p


def _create_rrd(scn: Scenario, out: Path, rrd: Path, created: list[Path]) -> Path:
    """Create the output folder and the .rrd exclusively (O_EXCL: never an existing file, even
    one created since the check); a fresh name again if a concurrent run took this one.
    ``created`` receives the folders made, to remove them again if the input proves invalid."""
    p = out
    while not p.exists():
        created.append(p)
        p = p.parent
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--out {out}: cannot create the output folder: {exc.strerror}") from None
    while True:
        try:
            os.close(os.open(rrd, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0), 0o644))
            return rrd
        except FileExistsError:
            rrd = default_rrd_path(scn, out)  # raises for an explicit logging.file
        except OSError as exc:
            raise UserError(f"--out {out}: cannot create {rrd.name}: {exc.strerror}") from None


def run(path: str | Path, t_end: float | None = None, step: float | None = None,
        overrides: dict[str, Any] | None = None, *, out_dir: str | Path | None = None,
        log: bool | None = None, spawn: bool = False, connect: str | None = None,
        keep: bool = True, progress: Callable[[float], None] | None = None,
        on_start: Callable[[Built, Path | None], None] | None = None,
        isolate: bool = False, realtime: float | None = None) -> Result:
    """Run a scenario file: :class:`cosim.Simulation` started, run to its end and closed.

    ``overrides`` maps dotted field paths to values (``{"controller.params.Lambda": [10, 10]}``);
    ``log=False`` writes no .rrd (``None``: as the scenario's ``logging.enabled`` says);
    ``keep=False`` keeps no signals in memory (only metrics), for long runs; ``isolate`` runs
    every FMU in a child process; ``realtime`` paces the steps to the wall clock at that factor
    (over ``simulation.realtime``; :mod:`cosim.realtime`). A scenario with ``simulation.external``
    inputs is refused.

    Called from the main thread, SIGINT and SIGTERM stop the run at the next step with the log
    flushed and closed (:class:`~cosim.errors.RunInterrupted`; see :mod:`cosim.guard`).
    """
    from .simulation import Simulation, refuse_external
    sim = Simulation(path, overrides, t_end=t_end, step=step, out_dir=out_dir, log=log, spawn=spawn,
                     connect=connect, keep=keep, progress=progress, on_start=on_start, isolate=isolate,
                     realtime=realtime)
    refuse_external(sim)
    return sim.run()


def _first_true(shown: Shown) -> np.ndarray | None:
    """The true values of the first declared estimate (for metrics such as a parameter error)."""
    for _, true, _ in shown.estimates:
        if true is not None:
            return np.asarray(true, float)
    return None
