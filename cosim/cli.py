"""The ``cosim`` command.

    cosim run SCENARIO [--out DIR] [--t-end T] [--step H] [--set PATH=VALUE ...]
                       [--spawn | --connect URL] [--no-log] [--strict] [--isolate] [--quiet]
    cosim check SCENARIO [--set PATH=VALUE ...]
    cosim linearize SCENARIO --at T [--input BLOCK.PORT ...] [--output BLOCK.PORT ...] [--out FILE.npz]
                    [--step H] [--set PATH=VALUE ...]
    cosim fmu build [--out DIR] [--fmi 2|3]
    cosim blocks
    cosim report RESULTS_DIR [--out FILE]

Exit codes: 0 done (a diverged closed loop or a run halted by a monitor is a result and is
reported, unless --strict), 2 invalid input (nothing was run, no file written), 1 failure while
running, 130 / 143 stopped by SIGINT / SIGTERM (at the next step, with the log flushed and closed).
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
from pathlib import Path

from .errors import CosimError, RunInterrupted, UserError

EXIT_OK, EXIT_RUN, EXIT_INPUT = 0, 1, 2


class _ArgError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    """argparse, with a usage error as one line (exit 2) and no exit from inside main()."""

    def error(self, message: str):  # type: ignore[override]
        raise _ArgError(f"{self.prog}: {message} (see {self.prog} --help)")


def _number(text: str) -> float:
    """A float option; NaN and inf pass here and are refused with the field they set."""
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None


_VALUE_OPTIONS = ("--t-end", "--step", "--at")


def _join_negative(argv: list[str]) -> list[str]:
    """``--step -1e-3`` as ``--step=-1e-3``: argparse takes '-1e-3' for an option otherwise; a
    ``--realtime`` followed by no number is ``--realtime=1``."""
    out, i = [], 0
    while i < len(argv):
        a = argv[i]
        if a in _VALUE_OPTIONS and i + 1 < len(argv) and argv[i + 1].startswith("-"):
            try:
                float(argv[i + 1])
            except ValueError:
                pass
            else:
                out.append(f"{a}={argv[i + 1]}")
                i += 2
                continue
        if a == "--realtime" and i + 1 < len(argv):   # `--realtime s.toml`: the factor left out, not s.toml
            try:
                float(argv[i + 1])
            except ValueError:
                out.append("--realtime=1")
                i += 1
                continue
        out.append(a)
        i += 1
    return out


_CONTROL = re.compile(r"[\x00-\x08\x0b-\x1f\x7f]")


def _clean(msg: str) -> str:
    """A message safe for a terminal: control characters (from hostile names) escaped."""
    return _CONTROL.sub(lambda m: f"\\x{ord(m.group()):02x}", msg)


def _overrides(items: list[str]) -> dict[str, str]:
    out = {}
    for it in items or []:
        if "=" not in it:
            raise UserError(f"--set {it!r}: expected PATH=VALUE, e.g. --set controller.params.Lambda=[10,10]")
        k, v = it.split("=", 1)
        out[k.strip()] = v.strip()
    return out


def _summary(res, out) -> None:
    m = res.metrics
    w = out.write
    status = {"completed": "completed", "diverged": "DIVERGED", "halted": "HALTED",
              "failed": "FAILED"}.get(res.status, res.status)
    w(f"\n{res.scenario}: {status}" + (f": {res.message}" if res.message else "") + "\n")
    rows: list[tuple[str, list[float]]] = []
    for name, tr in m.get("tracks", {}).items():
        unit = res.tracks.get(name, ("", "", ""))[2]
        deg = unit == "rad"     # angles read better in degrees
        conv = math.degrees if deg else float
        u = "deg" if deg else unit
        rows.append((f"RMS error {name} {u}".rstrip(), [conv(x) for x in tr["rms"]]))
        rows.append((f"max |error| {name} {u}".rstrip(), [conv(x) for x in tr["max"]]))
    for port, mx in m.get("effort", {}).items():
        rows.append((f"max |{port.split('.', 1)[1]}| {res.effort.get(port, '')}".rstrip(), list(mx)))
    if rows:
        width = max(22, *(len(label) for label, _ in rows))
        n = max(len(v) for _, v in rows)
        w(f"  {'component':<{width}}" + "".join(f"{i + 1:>12}" for i in range(n)) + "\n")
        for label, vals in rows:
            w(f"  {label:<{width}}" + "".join(f"{x:12.4g}" for x in vals) + "\n")
    if res.monitors:
        _monitor_summary(res.monitors, w)
    w(f"  simulated {m['sim_time']:.6g} s in {m['wall_time']:.3f} s wall "
      f"({m['real_time_factor']:.1f}x real time, {m['steps']} steps, {m.get('loop', 'python')} loop)\n")
    if "realtime" in m:
        from .realtime import summary
        w(f"  {summary(m['realtime'])}\n")
    if res.rrd:
        w(f"  log: {res.rrd}   (view: rerun {res.rrd})\n")


def _monitor_summary(mons: dict, w) -> None:
    w("  monitors\n")
    width = max(len(n) for n in mons)
    for name, r in mons.items():
        if not r["violations"]:
            what = "ok"
        else:
            v = r["violations"]
            n = r["samples"]
            what = (f"{v} violation{'s' * (v != 1)} ({n} row{'s' * (n != 1)}), first at t = {r['first']:.6g} s, "
                    f"worst {r['worst']:.6g}" + (", still violated when the run ended" if r["open"] else ""))
        w(f"    {name:<{width}}  {r['what']}{' (halt)' if r['halt'] else ''}: {what}\n")


def cmd_run(a) -> int:
    if a.realtime is not None:
        from .realtime import check_factor
        try:
            check_factor(a.realtime, "--realtime")
        except ValueError as exc:
            raise UserError(str(exc)) from None
    if not a.no_log and "rerun" not in sys.modules:
        from .log import process   # first: the log's writer imports rerun while this one starts
        process.prestart()
    from . import runner

    bar = None
    quiet = a.quiet or not sys.stderr.isatty()

    def on_start(built, rrd):
        nonlocal bar
        warn = runner.log_size_warning(built) if rrd is not None else None
        if warn:
            print(warn, file=sys.stderr)
        if not quiet:
            from tqdm import tqdm
            scn = built.scenario
            bar = tqdm(total=scn.t_end - scn.t_start, unit="s sim", desc=scn.name, file=sys.stderr,
                       bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.3g}/{total:.3g} s [{elapsed}<{remaining}]")

    def progress(t):
        if bar is not None:
            bar.update(t - bar.n)

    try:
        res = runner.run(a.scenario, t_end=a.t_end, step=a.step, overrides=_overrides(a.set),
                         out_dir=a.out, log=False if a.no_log else None, spawn=a.spawn,
                         connect=a.connect, keep=False, progress=progress, on_start=on_start,
                         isolate=a.isolate, realtime=a.realtime)
        if bar is not None and res.status == "completed":
            bar.update(bar.total - bar.n)  # the last progress call comes a little before the end
    finally:
        if bar is not None:
            bar.close()
        if not a.no_log:   # refused input: the writer started above was not used
            from .log import process
            process.discard_pending()
    if res.rrd is not None:   # no log server answered: leave one, for the next run's writer
        from .log import process
        if process.leave_server() and not a.quiet:
            print("started the log server: the next runs start faster (`cosim log-server stop` ends it; "
                  "COSIM_LOG_SERVER=0 leaves none)", file=sys.stderr)
    _summary(res, sys.stdout)
    if res.status in ("diverged", "halted"):
        return EXIT_RUN if a.strict else EXIT_OK
    return EXIT_OK


def cmd_log_server(a) -> int:
    from .log import process, server

    if a.action == "stop":
        pid = server.stop()
        print(f"log server {pid} stopped" if pid else "no log server is running")
        return EXIT_OK
    if a.action == "start":
        if not process.server_possible():
            print("error: the log server is off here (COSIM_LOG_SERVER=0, or not Linux)", file=sys.stderr)
            return EXIT_INPUT
        server.launch()
        if server.wait_ready(60.0) is None:
            print("error: the log server did not get ready within 60 s", file=sys.stderr)
            return EXIT_RUN
    st = server.status()
    if st is None:
        print("no log server is running" + ("" if process.server_possible() else " (off: COSIM_LOG_SERVER=0, or not Linux)"))
        return EXIT_OK
    import time
    spare = {"ready": "ready", "starting": "starting (importing rerun)",
             "next": "to start when the writer it handed out ends"}.get(st["spare"], st["spare"])
    print(f"log server {st['pid']}: up {time.time() - st['started']:.0f} s, spare writer {spare}, "
          f"{st['served']} run{'s' * (st['served'] != 1)} served, {st['writers']} writing now; "
          f"ends after {st['idle_s']:.0f} s without a run")
    print(f"  for {st['executable']} and {st['root']}")
    return EXIT_OK


def _start_text(values: list, unit: str) -> str:
    """'25 degC' or '[0, 0] V': the start values an input keeps (for cosim check)."""
    def one(v):   # fmpy gives start values as the XML's text
        try:
            return f"{float(v):g}"
        except (TypeError, ValueError):
            return str(v)
    text = one(values[0]) if len(values) == 1 else "[" + ", ".join(one(v) for v in values) + "]"
    return f"{text} {unit}" if unit else text


def cmd_check(a) -> int:
    from . import runner, scenario

    if _is_sweep_file(a.scenario):   # a sweep or study file: every run checked, as cosim sweep does first
        if a.set:
            raise UserError(f"{a.scenario}: --set applies to a scenario; a sweep file sets its runs' fields itself")
        from .sweep import load as load_sweep
        from .sweep import validate
        spec = load_sweep(a.scenario)
        validate(spec)
        print(f"{a.scenario}: ok (a sweep of {len(spec.runs)} runs of {os.path.relpath(spec.base)}; run it with "
              f"cosim sweep {a.scenario})")
        return EXIT_OK
    scn = scenario.load(a.scenario, _overrides(a.set))
    built = runner.build(scn)
    try:
        m = built.master
        print(f"{a.scenario}: ok")
        src = {k: f" (DefaultExperiment of {v})" for k, v in scn.defaults_from.items()}
        print(f"  {len(m.blocks) - len(m.wires)} blocks, {len(m.connections)} connections, step {scn.step:g} s"
              f"{src.get('step', '')}, t_end {scn.t_end:g} s{src.get('t_end', '')}"
              + (f", t_start {scn.t_start:g} s{src['t_start']}" if "t_start" in src else ""))
        if scn.logging.enabled and (warn := runner.log_size_warning(built)):
            print(f"  {warn}")
        from .plants.flexible import split_warnings   # elastic joints split beyond the limit
        for warn in split_warnings(scn):
            print(f"  warning: {warn}")
        from .master.wires import WIRE_PREFIX, is_wire
        print("  order within a step: " + " -> ".join(b.name for b in m.order if not is_wire(b)))
        print(f"  loop: {_loop_of(m, scn)}")
        for w in (b for b in m.blocks if is_wire(b)):   # a port fed element by element, or scaled
            print(f"  {w.name.removeprefix(WIRE_PREFIX)} is fed by: " + "; ".join(w.element_map()))
        kept = [f"{b.name}.{n} = {_start_text(*v)}" for b in m.blocks for n, v in getattr(b, "on_start", {}).items()]
        if kept:   # inputs nothing connects, on the FMU's start value (optional, typed, or inputs = "start")
            print("  inputs left on their start value: " + ", ".join(kept))
        if scn.external:   # set from Python between steps (cosim.Simulation); `cosim run` refuses them
            print("  external inputs (cosim.Simulation.set): " + ", ".join(
                f"{bn}.{pn}[{m.by_name[bn].in_port(pn).size}]" for bn, pn in scn.external))
        for b in m.blocks:
            if is_wire(b):
                continue
            print(f"  {b.name:<12} {b.kind:<7} rate {b.rate}  in: "
                  f"{', '.join(f'{p.name}[{p.size}]' for p in b.inputs) or '-'}  out: "
                  f"{', '.join(f'{p.name}[{p.size}]' for p in b.outputs) or '-'}")
            de = getattr(b, "default_experiment", None)
            if de:
                names = {"t_start": "startTime", "t_end": "stopTime", "step": "stepSize"}
                print(f"  {'':<12} DefaultExperiment: " + ", ".join(f"{names[k]} {v:g}" for k, v in de.items()))
            if getattr(b, "integration", None):   # a Model Exchange FMU: how the master integrates it
                print(f"  {'':<12} {b.integration}")
            for var, why in getattr(b, "ignored", {}).items():
                if why != "not connected: keeps its start value":   # listed above
                    print(f"  {'':<12} not a port: {var}: {why}")
        for mon in scn.monitors:
            print(f"  monitor {mon.name}: {mon.describe()}{' (halts the run)' if mon.halt else ''}")
        sh = built.shows
        for t in sh.tracks:
            print(f"  track {t.name}: e = {t.actual} - {t.desired}")
        if sh.effort:
            print(f"  effort: {', '.join(sh.effort)}")
        for e, true, _ in sh.estimates:
            print(f"  estimate {e.estimate}" + (" beside its true values" if true is not None else ""))
        if sh.draw is not None:
            print(f"  drawn in 3D: {sh.draw.component}.{sh.draw.q}"
                  + (f", ghost at {sh.draw.desired}" if sh.draw.desired else ""))
        for pn in sh.panels:
            print(f"  panel '{pn.name}': {', '.join(pn.signals)}")
    finally:
        for b in built.blocks:
            b.close()
    return EXIT_OK


def _is_sweep_file(path: str) -> bool:
    """Whether ``path`` is a sweep file (a [sweep] table), read as the scenario loader reads a
    file (a regular file within the size limit); False if it does not read: the loader then
    says what is wrong with it."""
    from .errors import CosimError
    from .scenario import read
    try:
        return "sweep" in read(path)[0]
    except CosimError:
        return False


def _loop_of(m, scn) -> str:
    """Which loop a run takes and why: the blocks are started (as a run of no steps) and asked
    for their C steps (cosim.cloop). A block that does not start here (an FMU's binary for
    another platform) leaves it to the run to decide."""
    from .errors import CosimError
    try:
        run = m.start(scn.t_start, t0=scn.t_start)
        run.finish()
    except CosimError as exc:
        return f"decided when the run starts (the blocks did not start here: {exc})"
    why = m._c_refusal
    return "compiled (every block has a C step: cosim/cloop)" if why is None else f"python ({why})"


def cmd_linearize(a) -> int:
    from . import linearize as lin

    out = None
    if a.out is not None:   # checked before anything runs; never overwrites a file
        out = Path(a.out)
        if out.suffix != ".npz":
            raise UserError(f"--out {a.out}: expected a file name ending in .npz")
        if out.exists() or out.is_symlink():
            raise UserError(f"--out {a.out}: already exists; the model is never written over a file")
        if not out.parent.is_dir():
            raise UserError(f"--out {a.out}: no folder {out.parent}")
    L = lin.Linearizer(a.scenario, a.at, inputs=a.input, outputs=a.output, overrides=_overrides(a.set),
                       step=a.step, options=lin.CLI_OPTIONS)
    A, B, C, D = L.matrices()      # numpy only: python-control takes seconds to import
    states, ins, outs = L.names()
    w = sys.stdout.write
    w(f"{L.scenario.name} linearised at t = {L.at:g} s: {len(states)} states, {len(ins)} inputs, "
      f"{len(outs)} outputs\n")
    for note in L.notes:
        w(f"  {note}\n")
    w(f"  states: {', '.join(states) or '-'}\n")
    if ins or outs:
        w(f"  inputs: {', '.join(ins) or '-'}\n  outputs: {', '.join(outs) or '-'}\n")
    w(f"  {'pole':>34}  {'mult':>4}  {'natural frequency rad/s':>24}  {'damping':>8}\n")
    for p, k in lin.poles(A):
        wn, zeta = lin.damping(p)
        z = f"{zeta:8.4f}" if math.isfinite(zeta) else f"{'-':>8}"
        w(f"  {p.real:16.10g} {p.imag:+16.10g}j  {k:4d}  {wn:24.10g}  {z}\n")
    if out is not None:
        lin.save(out, A, B, C, D, states, ins, outs, at=L.at, scenario=L.scenario.name)
        w(f"  model: {out} (A, B, C, D, states, inputs, outputs)\n")
    return EXIT_OK


def cmd_sweep(a) -> int:
    from .sweep import sweep

    quiet = a.quiet or not sys.stderr.isatty()
    res = sweep(a.sweep, workers=a.workers, dask=a.dask, out=a.out, resume=a.resume, progress=not quiet,
                t_end=a.t_end)
    counts = ", ".join(f"{n} {s}" for s, n in sorted(res.counts.items()))
    print(f"sweep {res.spec.name}: {len(res.rows)} runs ({counts}); {res.ran} made now, "
          f"in {res.wall_time:.1f} s")
    print(f"  table   {res.folder / 'results.parquet'} (and results.csv)")
    if res.rrd is not None:
        print(f"  viewer  {res.rrd}")
    if res.figures:
        print(f"  figures {res.figures[0].parent} ({len(res.figures)} files)")
    return EXIT_OK


def cmd_benchmark(a) -> int:
    from .benchmark import run

    quiet = a.quiet or not sys.stderr.isatty()
    res = run(a.out, quick=a.quick, workers=a.workers, robot=a.robot, resume=a.resume, progress=not quiet,
              t_end=a.t_end)
    counts: dict[str, int] = {}
    for r in res.rows:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    print(f"benchmark: {len(res.rows)} cells ({', '.join(f'{n} {s}' for s, n in sorted(counts.items()))}) "
          f"in {res.wall_time:.1f} s")
    print(f"  tables   {res.folder / 'benchmark.md'} (and benchmark.csv)")
    print(f"  heatmaps {res.folder / 'heatmaps'}; sweeps (tables, sweep.rrd) {res.folder / 'sweeps'}")
    return EXIT_OK


def cmd_fmu_build(a) -> int:
    from . import fmu_build, limits

    out = limits.folder(a.out, "--out")  # a folder, or a path where one can be made
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--out {a.out}: cannot create the folder: {exc.strerror}") from None
    versions = (a.fmi,) if a.fmi else (2, 3)
    if not a.force and (taken := fmu_build.existing(out, versions)):
        raise UserError(f"--out {a.out}: {fmu_build.taken_message(taken)}: remove them, "
                        f"choose another folder, or pass --force")
    paths = fmu_build.build_all(out, fmi_versions=versions, overwrite=True)
    for p in paths:
        print(p)
    return EXIT_OK


def cmd_ssp_export(a) -> int:
    from .ssp.export import export

    print(export(a.scenario, a.out, fmus_only=a.fmus_only))
    return EXIT_OK


def _own_first(P: type, rows: list) -> list:
    """A block's own parameters before those its Params inherits (a law's gains before the options
    every adaptive law shares), ``model`` first."""
    mro = [c for c in P.__mro__ if c is not object]

    def depth(name: str) -> int:
        return max((i for i, c in enumerate(mro) if name in c.__dict__.get("__annotations__", {})), default=0)
    return sorted(rows, key=lambda r: (r[0] != "model", depth(r[0])))


def cmd_blocks(a) -> int:
    from . import params, registry

    for name in registry.names():
        cls = registry.get(name)
        doc = (cls.__doc__ or "").strip().splitlines()[0] if cls.__doc__ else ""
        print(f"{name}: {doc}")
        measures = getattr(cls, "measures", None)
        if measures:
            print(f"    measures: {', '.join(measures)} (inputs also q_d, dq_d, ddq_d)")
        twin = getattr(cls, "kernel", None)
        if twin is not None:
            print(f"    per step: its compiled twin controllers/kernels/{twin.name}.c, same numbers "
                  "(compiled = false runs the Python law)")
        units = getattr(cls, "units", {})
        for fname, tdesc, default in _own_first(cls.Params, params.describe(cls.Params)):
            shown = default if isinstance(default, str) and default.startswith(("(", "diagonal")) else repr(default)
            unit = f"  [{units[fname]}]" if fname in units else ""
            print(f"    {fname:<14} {tdesc:<36} {shown}{unit}")
    return EXIT_OK


def cmd_report(a) -> int:
    from .studies import report

    print(report.write(a.results, a.out))
    return EXIT_OK


def parser() -> argparse.ArgumentParser:
    p = _Parser(prog="cosim", description="Adaptive motion control of rigid robots, by co-simulation.",
                                epilog="Exit codes: 0 done, 2 invalid input, 1 failure while running, "
                                       "130 / 143 stopped by SIGINT / SIGTERM, 128 + N an FMU that crashed "
                                       "in process with signal N (139 SIGSEGV, 134 SIGABRT).")
    sub = p.add_subparsers(dest="cmd", required=True, metavar="COMMAND")

    r = sub.add_parser("run", help="run a scenario and log it to Rerun",
                       description="Run a scenario file; write a Rerun log (.rrd) and print a summary.")
    r.add_argument("scenario", help="scenario file (.toml), or an SSP (.ssp, or an .ssd beside its resources/)")
    r.add_argument("--out", metavar="DIR", help="folder for the .rrd (default: the scenario's logging.dir, 'runs')")
    r.add_argument("--t-end", type=_number, metavar="T", help="end time in s (overrides simulation.t_end)")
    r.add_argument("--step", type=_number, metavar="H", help="communication step in s (overrides simulation.step)")
    r.add_argument("--set", action="append", metavar="PATH=VALUE", default=[],
                   help="override a scenario field, e.g. --set controller.params.Lambda=[10,10] (repeatable)")
    g = r.add_mutually_exclusive_group()
    g.add_argument("--spawn", action="store_true", help="also open the Rerun viewer and stream to it")
    g.add_argument("--connect", metavar="URL", help="also stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy")
    r.add_argument("--no-log", action="store_true", help="write no .rrd file")
    r.add_argument("--strict", action="store_true",
                   help="exit 1 when the closed loop diverges or a monitor halts the run")
    r.add_argument("--isolate", action="store_true",
                   help="run every FMU in a child process (as isolate = true on each FMU component)")
    r.add_argument("--realtime", type=_number, nargs="?", const=1.0, metavar="FACTOR",
                   help="pace the steps to the wall clock, FACTOR times real time (default 1; overrides "
                        "simulation.realtime); the summary and the log report the steps that ran late")
    r.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=cmd_run)

    ls = sub.add_parser("log-server", help="the resident log writer that saves `cosim run` rerun's import",
                        description="The log server keeps a log writer that has imported rerun ready for the "
                                    "next `cosim run` (0.3-0.5 s less per run). A logged run in a terminal starts "
                                    "it (COSIM_LOG_SERVER=1: any run; 0: none); it ends after "
                                    "COSIM_LOG_SERVER_IDLE s (default 900) without a run.")
    ls.add_argument("action", nargs="?", choices=("status", "start", "stop"), default="status",
                    help="status (default), start (and wait until its writer is ready), or stop")
    ls.set_defaults(func=cmd_log_server)

    c = sub.add_parser("check", help="validate a scenario without running it")
    c.add_argument("scenario", help="scenario file (.toml), or an SSP (.ssp, .ssd)")
    c.add_argument("--set", action="append", metavar="PATH=VALUE", default=[])
    c.set_defaults(func=cmd_check)

    li = sub.add_parser("linearize", help="linearise the closed loop at a time T into python-control",
                        description="Run a scenario to T and linearise its closed loop there (numerical "
                                    "Jacobians through the blocks' states; an FMU through its Python twin); "
                                    "print the poles with their natural frequency and damping.")
    li.add_argument("scenario", help="scenario file (.toml)")
    li.add_argument("--at", type=_number, required=True, metavar="T",
                    help="time in s, in [t_start, t_end] and on the step grid")
    li.add_argument("--input", action="append", default=[], metavar="BLOCK.PORT",
                    help="cut the loop here and make the port an input of the model: an output port (every "
                         "reader) or an input port (that connection only) (repeatable; default none)")
    li.add_argument("--output", action="append", default=[], metavar="BLOCK.PORT",
                    help="a port measured as an output of the model (repeatable; default none)")
    li.add_argument("--out", metavar="FILE", help="also save the model to FILE, a new .npz (A, B, C, D and the names)")
    li.add_argument("--step", type=_number, metavar="H", help="communication step in s (overrides simulation.step)")
    li.add_argument("--set", action="append", metavar="PATH=VALUE", default=[],
                    help="override a scenario field, as in cosim run (repeatable)")
    li.set_defaults(func=cmd_linearize)

    f = sub.add_parser("fmu", help="FMU tools")
    fs = f.add_subparsers(dest="fmu_cmd", required=True, metavar="COMMAND")
    fb = fs.add_parser("build", help="build every FMU of fmus/ into .fmu files other FMI tools can load")
    fb.add_argument("--out", metavar="DIR", default="build/fmus", help="output folder (default build/fmus)")
    fb.add_argument("--fmi", type=int, choices=(2, 3), help="only this FMI version (default both)")
    fb.add_argument("--force", action="store_true", help="overwrite the .fmu files of the same names in DIR "
                                                           "(refused by default)")
    fb.set_defaults(func=cmd_fmu_build)

    sp = sub.add_parser("ssp", help="SSP (System Structure and Parameterization) tools")
    ss = sp.add_subparsers(dest="ssp_cmd", required=True, metavar="COMMAND")
    se = ss.add_parser("export", help="write a scenario as an SSP 1.0 archive (its FMUs, built, connections, "
                                      "parameter values, experiment)")
    se.add_argument("scenario", help="scenario file (.toml)")
    se.add_argument("out", metavar="OUT.ssp", help="the archive to write")
    se.add_argument("--fmus-only", action="store_true",
                    help="leave the Python blocks out: their ports become the system's connectors")
    se.set_defaults(func=cmd_ssp_export)

    sw = sub.add_parser("sweep", help="run a sweep file: many runs of one scenario, on all cores or Dask",
                        description="Run every run of a sweep file in child processes; write results.parquet, "
                                    "results.csv, sweep.rrd and figures/ in the output folder.")
    sw.add_argument("sweep", help="sweep file (.toml)")
    sw.add_argument("--workers", type=int, metavar="N", help="runs at a time (default: every core)")
    sw.add_argument("--dask", metavar="local|ADDRESS",
                    help="run on Dask: 'local' starts a LocalCluster, tcp://host:8786 an existing scheduler")
    sw.add_argument("--out", metavar="DIR", help="output folder (default sweeps/NAME)")
    sw.add_argument("--resume", action="store_true", help="keep the runs already in the folder's table")
    sw.add_argument("--t-end", type=float, metavar="SECONDS",
                    help="end every run at this time instead (a shortened sweep: does the file run?)")
    sw.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    sw.set_defaults(func=cmd_sweep)

    bm = sub.add_parser("benchmark", help="every law under every plant condition (section 5.2): tables and heat maps",
                        description="Run every law of controllers/ under every plant condition, one sweep per "
                                    "condition; write benchmark.md, benchmark.csv, heatmaps/ and sweeps/ in --out.")
    bm.add_argument("--quick", action="store_true", help="2 s runs, the two-link arm only")
    bm.add_argument("--out", metavar="DIR", default="benchmark", help="output folder (default benchmark)")
    bm.add_argument("--workers", type=int, metavar="N", help="runs at a time (default: every core)")
    bm.add_argument("--robot", choices=("2link", "puma560", "all"), default="2link",
                    help="which arm (default 2link; --quick: 2link)")
    bm.add_argument("--resume", action="store_true", help="keep the cells already in the folder's tables")
    bm.add_argument("--t-end", type=float, metavar="SECONDS",
                    help="end every run at this time (default: each base scenario's; --quick: 2 s)")
    bm.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    bm.set_defaults(func=cmd_benchmark)

    b = sub.add_parser("blocks", help="list the Python blocks a scenario can name, with their parameters")
    b.set_defaults(func=cmd_blocks)

    rp = sub.add_parser("report", help="write the Markdown report of a finished sweep (a study of section 5)",
                        description="Write RESULTS_DIR/report.md (table, figures, what the tutorial predicts, "
                                    "what the run shows) from the results table and the sweep file there.")
    rp.add_argument("results", metavar="RESULTS_DIR", help="the output folder of `cosim sweep`")
    rp.add_argument("--out", metavar="FILE", help="the report's path (default RESULTS_DIR/report.md)")
    rp.set_defaults(func=cmd_report)
    return p


def main(argv: list[str] | None = None) -> int:
    """Run one command; returns its exit code.

    Called without ``argv`` (the ``cosim`` console script, ``python -m cosim.cli``) it reads the
    process's command line and then ends the process itself: see :func:`_exit`.
    """
    rc = _main(argv)
    if argv is None:
        _exit(rc)
    return rc


def _exit(rc: int) -> None:
    """Flush the output, run the atexit handlers, and leave without the interpreter's teardown.

    Tearing down the modules of rerun, pyarrow and numpy costs about 0.1 s at every exit and does
    nothing useful here: every file (the .rrd log included) is closed before this point, and the
    atexit handlers (rerun's shutdown among them) still run.
    """
    import atexit

    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe (cosim run ... | head)
            pass
    atexit._run_exitfuncs()
    os._exit(rc)


def _main(argv: list[str] | None) -> int:
    try:
        a = parser().parse_args(_join_negative(list(sys.argv[1:] if argv is None else argv)))
    except _ArgError as exc:
        print(f"error: {_clean(str(exc))}", file=sys.stderr)
        return EXIT_INPUT
    try:
        return a.func(a)
    except UserError as exc:
        print(f"error: {_clean(str(exc))}", file=sys.stderr)
        return EXIT_INPUT
    except RunInterrupted as exc:
        rrd = getattr(exc, "rrd", None)
        print(f"\n{exc}; " + (f"the log was flushed and closed: {rrd}" if rrd else "no log"),
              file=sys.stderr)
        return 128 + exc.signal
    except KeyboardInterrupt:
        print("\ninterrupted; the log was flushed up to this point", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into head & co.
        sys.stderr.close()
        return EXIT_OK
    except CosimError as exc:
        print(f"error: {_clean(str(exc))}", file=sys.stderr)
        return EXIT_RUN
    finally:
        from . import guard
        for note in guard.stale_notes():
            print(f"note: {note}", file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
