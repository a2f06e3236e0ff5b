"""Scenario files: what is composed and how (TOML, data only; a scenario never runs code).

::

    # Slotine & Li, Example 9.2: adaptive tracking of a two-link arm      <- what it reproduces
    [scenario]
    name = "slotine_li_2link"

    [simulation]
    t_end = 10.0            # s
    step = 1e-3             # communication step h, s
    seed = 0                # random numbers of the blocks that draw them (cosim.seeding)

    [components.robot]      # a plant subsystem: an FMU ...
    fmu = "slotine_li_2link"          # a model of fmus/ (built on demand) or a path to a .fmu
    # fmu = "serial_arm"              # the n-DOF arm FMU, generated for
    # robot = "puma560"               #   a shipped robot or a description file (.toml, .urdf)
    # block = "slotine_li_2link"      # ... or a Python block from the registry (swap by editing this)
    params = { n_substeps = 10 }

    [controller]            # the block named "controller"
    block = "slotine_li"
    params = { Lambda = [20, 20], K_D = [100, 100], Gamma_inv = [0.03, 0.05, 0.1, 0.3] }

    [reference]             # the block named "reference": a trajectory generator
    generator = "cosine"
    params = { amplitude = [0.5236, 0.7854], frequency = 1.0 }

    connections = ["robot.q -> controller.q", ...]       # top level, before the tables

    [logging]
    dir = "runs"            # where the .rrd goes
    effort = ["controller.tau"]       # what the run compares, plots and summarises is declared:

    [[logging.track]]                 # e = actual - desired, its metrics and panels
    actual = "robot.q"                # (cosim.declared: track, effort, estimate, draw, panel)
    desired = "reference.q_d"

Every field is checked before anything runs; a problem raises :class:`ScenarioError` naming the
file, the field path and what was expected.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from . import declared, limits, registry
from .block import Block
from .errors import BuildError, RobotModelError, ScenarioError, UserError
from .master import Connection
from .params import convert, parse
from .seeding import Seeded

TOP_KEYS = {"scenario", "simulation", "components", "controller", "reference", "connections", "logging",
            "monitors"}
COMPONENT_KEYS = {"fmu", "ssp", "block", "generator", "params", "rate", "inputs", "ports", "fmi_version", "description",
                  "robot", "isolate", "timeout_s", "interface", "solver", "n_substeps", "rtol", "atol"}
#: The keys of an FMU run as Model Exchange (cosim.fmu.me): how the master integrates it.
ME_KEYS = ("solver", "n_substeps", "rtol", "atol")
INTERFACES = ("co_simulation", "model_exchange")
#: Seconds an isolated FMU may take for one call before the run gives up on it (``timeout_s``).
DEFAULT_TIMEOUT_S = 10.0
SIM_KEYS = {"t_end", "step", "t_start", "diverge_bound", "seed", "external", "realtime", "loop"}
LOOPS = ("auto", "python")   # simulation.loop: the compiled loop where it can run (cosim.cloop), or Python always
LOG_KEYS = {"enabled", "dir", "file", "every", "chunk_rows", "flush_interval"} | declared.KEYS


@dataclass
class ComponentSpec:
    name: str
    where: str                      # field path of its table, for messages
    kind: str                       # "fmu" | "block"
    ref: str                        # FMU path/model name, or registered block type
    params: dict[str, Any] = field(default_factory=dict)
    rate: int = 1
    inputs: dict[str, Any] = field(default_factory=dict)
    # inputs that keep the FMU's start value when nothing connects them (inputs = "start": None, all)
    start_inputs: frozenset[str] | None = frozenset()
    ports: dict[str, list[str]] = field(default_factory=dict)
    fmi_version: int = 2
    robot: str | None = None        # for an FMU generated per robot (fmu = "serial_arm")
    isolate: bool = False           # run the FMU in a child process (cosim.isolate)
    timeout_s: float = DEFAULT_TIMEOUT_S  # longest FMI call of an isolated FMU
    seed: int = 0                   # simulation.seed, for a block that draws random numbers
    interface: str | None = None    # "co_simulation" | "model_exchange"; None: CS if the FMU has it
    me: dict[str, Any] = field(default_factory=dict)   # solver, n_substeps, rtol, atol (ME only)


@dataclass
class LoggingSpec:
    enabled: bool = True
    dir: str = "runs"
    file: str | None = None
    every: int = 1
    chunk_rows: int | None = None  # rows per chunk sent to Rerun; None: from the run's length
    flush_interval: float = 0.5    # s of wall time at most between two sends to Rerun
    shows: declared.Declared = field(default_factory=declared.Declared)  # tracks, panels, 3D, ...


@dataclass
class Scenario:
    path: Path
    name: str
    description: str
    text: str
    t_end: float
    step: float
    t_start: float
    diverge_bound: float
    components: list[ComponentSpec]
    connections: list[Connection]
    logging: LoggingSpec
    # field paths set on the command line -> the option, so that their errors name it
    sources: dict[str, str] = field(default_factory=dict)
    defaults_from: dict[str, str] = field(default_factory=dict)  # simulation key -> FMU block it came from
    monitors: list = field(default_factory=list)   # cosim.monitors.MonitorSpec
    seed: int = 0                   # simulation.seed: the random numbers of the blocks (cosim.seeding)
    # simulation.external: inputs a stepping user sets (cosim.Simulation.set), as (block, port)
    external: list[tuple[str, str]] = field(default_factory=list)
    # simulation.realtime: steps paced to the wall clock at this factor (cosim.realtime); None: as fast as it goes
    realtime: float | None = None
    loop: str = "auto"              # simulation.loop (LOOPS)

    @property
    def file(self) -> str:
        return str(self.path)


def _err(msg: str, file: str, where: str) -> ScenarioError:
    return ScenarioError(msg, file=file, field=where)


def _table(v: Any, file: str, where: str) -> dict:
    if not isinstance(v, dict):
        raise _err(f"expected a table, got {type(v).__name__} {v!r}", file, where)
    return v


def _unknown(d: dict, allowed: set[str], file: str, where: str) -> None:
    extra = sorted(set(d) - allowed)
    if extra:
        raise _err(f"unknown key '{extra[0]}' (allowed: {', '.join(sorted(allowed))})", file,
                   f"{where}.{extra[0]}" if where else extra[0])


_KIND_KEYS = {"fmu", "block", "generator"}


def parse_value(text: str) -> Any:
    """A ``--set`` value: TOML syntax (``1e-3``, ``[20, 20]``, ``true``, ``"x"``), else a bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text
    except RecursionError:
        raise UserError(f"nested more than {limits.MAX_DEPTH} levels deep") from None


def option_sources(overrides: dict[str, Any] | None, t_end: float | None = None,
                   step: float | None = None) -> dict[str, str]:
    """Which field paths the command line sets, and by which option (for messages):
    ``command line (--set PATH=VALUE)``, the option as it was given."""
    src = {k: f"command line (--set {_option_text(k, v)})" for k, v in (overrides or {}).items()}
    if t_end is not None:
        src["simulation.t_end"] = "command line (--t-end)"
    if step is not None:
        src["simulation.step"] = "command line (--step)"
    return src


def _option_text(path: str, value: Any) -> str:
    """``PATH=VALUE`` of a --set for a message: control characters escaped, long values cut."""
    text = f"{path}={value}"
    if not text.isprintable():
        text = text.encode("unicode_escape").decode("ascii")
    return text if len(text) <= 60 else f"{text[:50]}... ({len(text)} characters)"


def created_by_overrides(raw: dict, sources: dict[str, str], overrides: dict[str, Any] | None) -> None:
    """Add to ``sources`` the tables that a --set creates (``--set nosuch.x=1`` makes a table
    ``nosuch``): an error in such a table is the option's too, not the file's."""
    for path in overrides or {}:
        keys, d = path.split("."), raw
        for i, key in enumerate(keys[:-1]):
            if not isinstance(d, dict):
                break
            if key not in d:
                sources.setdefault(".".join(keys[:i + 1]), sources[path])
                break
            d = d[key]


def attribute(exc: ScenarioError, sources: dict[str, str]) -> ScenarioError:
    """The same error, naming the command-line option when its field was set there."""
    fld = exc.field or ""
    for path, label in sources.items():
        if fld == path or fld.startswith((path + ".", path + "[")):
            new = type(exc)(exc.reason, file=label, field=exc.field)
            for k, v in vars(exc).items():   # what a subclass carries (an FMU's block, function)
                if getattr(new, k, None) is None:
                    setattr(new, k, v)
            return new
    return exc


def apply_overrides(data: dict, overrides: dict[str, Any] | None, file: str) -> dict:
    """Set dotted paths (``controller.params.Lambda``) in the raw data before validation."""
    data = copy.deepcopy(data)
    for path, value in (overrides or {}).items():
        keys = path.split(".")
        if not all(keys):
            raise _err(f"bad override path {path!r}", file, path)
        if len(keys) > limits.MAX_DEPTH:
            raise _err(f"nested more than {limits.MAX_DEPTH} levels deep", file, path)
        d = data
        for k in keys[:-1]:
            nxt = d.setdefault(k, {})
            if not isinstance(nxt, dict):
                raise _err(f"cannot set {path!r}: '{k}' is not a table", file, path)
            d = nxt
        try:
            d[keys[-1]] = parse_value(value) if isinstance(value, str) else value
        except UserError as exc:
            raise _err(str(exc), file, path) from None
        if keys[-1] in _KIND_KEYS:  # swapping what a component is: the new kind replaces the old
            for other in _KIND_KEYS - {keys[-1]}:
                d.pop(other, None)
            if keys[-1] != "fmu":
                for fmu_only in ("ports", "fmi_version", "isolate", "timeout_s"):
                    d.pop(fmu_only, None)
    return data


def read(path: str | Path) -> tuple[dict, str]:
    p = Path(path)
    if not p.exists() and not p.is_symlink():
        raise ScenarioError("no such file", file=str(p))
    if p.is_dir():
        raise ScenarioError("is a folder, expected a scenario .toml file", file=str(p))
    try:
        with limits.open_regular(p, "a scenario file", limits.MAX_SCENARIO_BYTES) as fh:
            text = fh.read(limits.MAX_SCENARIO_BYTES + 1).decode("utf-8")
    except UserError as exc:
        raise ScenarioError(str(exc)) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"cannot read: {exc}", file=str(p)) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"not valid TOML: {exc}", file=str(p)) from None
    except RecursionError:
        raise ScenarioError(f"a value is nested more than {limits.MAX_DEPTH} levels deep",
                            file=str(p)) from None
    return data, text


def load(path: str | Path, overrides: dict[str, Any] | None = None, *,
         t_end: float | None = None, step: float | None = None) -> Scenario:
    """Read and validate a scenario file (structure only; blocks are built by :func:`build`).

    An error in a field set by ``overrides``, ``t_end`` or ``step`` names the command-line option.
    An ``.ssp`` archive (or an ``.ssd``) is read by :mod:`cosim.ssp` into the same structure.
    """
    from . import ssp
    if ssp.is_ssp(path):
        return ssp.load(path, overrides, t_end=t_end, step=step)
    sources = option_sources(overrides, t_end, step)
    try:
        scn = _load(Path(path), overrides, t_end, step, sources)
    except ScenarioError as exc:
        raise attribute(exc, sources) from None
    scn.sources = sources
    return scn


def _load(path: Path, overrides: dict[str, Any] | None, t_end: float | None, step: float | None,
          sources: dict[str, str]) -> Scenario:
    raw, text = read(path)
    f = str(path)
    created_by_overrides(raw, sources, overrides)
    def fail(msg: str, where: str):
        raise _err(msg, f, where)

    limits.check_values(raw, "", fail)
    ov = dict(overrides or {})
    if t_end is not None:
        ov["simulation.t_end"] = t_end
    if step is not None:
        ov["simulation.step"] = step
    data = apply_overrides(raw, ov, f)
    for k in ov:  # values given on the command line: checked as the file's are
        v = data
        for key in k.split("."):
            if not isinstance(v, dict) or key not in v:
                break   # replaced by a later override (a component's kind: block, then fmu)
            v = v[key]
        else:
            limits.check_values(v, k, fail)
    _unknown(data, TOP_KEYS, f, "")

    meta = _table(data.get("scenario", {}), f, "scenario")
    _unknown(meta, {"name", "description"}, f, "scenario")
    name = convert(meta.get("name", limits.safe_stem(path.stem)), str, "scenario.name", f)
    if (why := limits.file_name_problem(name)) is not None:
        raise _err(f"{why} (the name of the .rrd file and of the recording)", f, "scenario.name")
    description = convert(meta.get("description", ""), str, "scenario.description", f)

    sim = _table(data.get("simulation", {}), f, "simulation")
    _unknown(sim, SIM_KEYS, f, "simulation")

    comps: list[ComponentSpec] = []
    comp_tables = _table(data.get("components", {}), f, "components")
    entries = [(n_, f"components.{n_}", t) for n_, t in comp_tables.items()]
    for role in ("controller", "reference"):
        if role in data:
            if role in comp_tables:
                raise _err(f"'{role}' is given both as [{role}] and [components.{role}]", f, role)
            entries.append((role, role, data[role]))
    if not entries:
        raise _err("no components: add [components.NAME] tables, [controller] and [reference]", f, "components")
    for cname, where, tbl in entries:
        comps.append(_component(cname, where, tbl, path, f))
    _check_rates(comps, f)

    # What the scenario does not say comes from the first FMU's DefaultExperiment.
    defaults_from: dict[str, str] = {}
    if any(k not in sim for k in ("t_end", "step", "t_start")):
        for key, (value, block) in _fmu_defaults(comps, f).items():
            if key not in sim:
                sim = {**sim, key: value}
                defaults_from[key] = block
    for k in ("t_end", "step"):
        if k not in sim and "simulation" not in data:
            raise _err("missing table [simulation] (with t_end and step; no FMU of the scenario gives "
                       "a DefaultExperiment)", f, "simulation")
        if k not in sim:
            attr = {"t_end": "stopTime", "step": "stepSize"}[k]
            raise _err(f"missing '{k}' (seconds), and no FMU of the scenario gives a DefaultExperiment "
                       f"{attr}", f, f"simulation.{k}")
    t_end_v = convert(sim["t_end"], float, "simulation.t_end", f)
    step_v = convert(sim["step"], float, "simulation.step", f)
    t_start = convert(sim.get("t_start", 0.0), float, "simulation.t_start", f)
    bound = convert(sim.get("diverge_bound", 1e6), float, "simulation.diverge_bound", f)
    if step_v <= 0:
        raise _err(f"step must be > 0, got {step_v}", f, "simulation.step")
    if step_v < limits.MIN_STEP:
        raise _err(f"step {step_v:g} s is below the limit of {limits.MIN_STEP:g} s", f, "simulation.step")
    if t_end_v < 0:
        raise _err(f"end time must be >= 0, got {t_end_v}", f, "simulation.t_end")
    for k, v in (("t_start", t_start), ("t_end", t_end_v)):
        if abs(v) > limits.MAX_TIME:
            raise _err(f"{k} = {v:g} s is beyond the limit of {limits.MAX_TIME:g} s", f, f"simulation.{k}")
    if t_end_v <= t_start:
        raise _err(f"end time {t_end_v:g} must be after the start time {t_start:g} (at least one step)",
                   f, "simulation.t_end")
    n = (t_end_v - t_start) / step_v
    if n > limits.MAX_STEPS:
        raise _err(f"(t_end - t_start) / step = {n:.3g} steps, more than the limit of "
                   f"{limits.MAX_STEPS:.0e}: shorten simulation.t_end or lengthen simulation.step",
                   f, "simulation.t_end")
    if abs(n - round(n)) > 1e-6 * max(1.0, n):
        raise _err(f"t_end - t_start = {t_end_v - t_start} is not a whole number of steps of {step_v}",
                   f, "simulation.t_end")
    if bound <= 0:
        raise _err("diverge_bound must be > 0", f, "simulation.diverge_bound")
    seed = convert(sim.get("seed", 0), int, "simulation.seed", f)
    if seed < 0:
        raise _err(f"seed must be an integer >= 0, got {seed}", f, "simulation.seed")
    for c in comps:
        c.seed = seed
    external = _external(sim.get("external", []), {c.name for c in comps}, f)
    realtime = None
    if sim.get("realtime", False) is not False:
        from .realtime import check_factor
        try:
            realtime = check_factor(sim["realtime"], "realtime")
        except ValueError as exc:
            raise _err(str(exc).partition(": ")[2], f, "simulation.realtime") from None
    loop = sim.get("loop", "auto")
    if loop not in LOOPS:
        raise _err(f"expected one of {', '.join(map(repr, LOOPS))}, got {loop!r}", f, "simulation.loop")

    conns_raw = data.get("connections", [])
    if not isinstance(conns_raw, list) or not all(isinstance(c, str) for c in conns_raw):
        raise _err('expected a list of strings "block.port -> block.port"', f, "connections")
    conns = [Connection.parse(c, f"connections[{i}]", f) for i, c in enumerate(conns_raw)]
    if any(c.kind == "ssp" for c in comps):
        from .ssp.component import expand
        comps, conns = expand(comps, conns, f)
    seen: dict[str, int] = {}
    for i, c in enumerate(conns):
        if str(c) in seen:
            raise ScenarioError(f"duplicate connection {c} (also connections[{seen[str(c)]}])",
                                file=f, field=f"connections[{i}]")
        seen[str(c)] = i

    lg = _table(data.get("logging", {}), f, "logging")
    for k in sorted(set(lg) & set(declared.REPLACED)):
        raise _err(f"'{k}' is no longer a logging key; declare it as "
                   f"{declared.REPLACED[k]} (see docs/scenarios.md, What a run shows)", f, f"logging.{k}")
    _unknown(lg, LOG_KEYS, f, "logging")
    log = LoggingSpec(shows=declared.parse(lg, f))
    for k, tp in (("enabled", bool), ("dir", str), ("file", str), ("every", int), ("chunk_rows", int),
                  ("flush_interval", float)):
        if k in lg:
            setattr(log, k, convert(lg[k], tp, f"logging.{k}", f))
    if log.every < 1:
        raise _err("every must be >= 1", f, "logging.every")
    if log.chunk_rows is not None and not 1 <= log.chunk_rows <= limits.MAX_CHUNK_ROWS:
        raise _err(f"chunk_rows must be between 1 and {limits.MAX_CHUNK_ROWS}, got {log.chunk_rows}",
                   f, "logging.chunk_rows")
    if (why := limits.relative_folder(log.dir)) is not None:
        raise _err(why, f, "logging.dir")
    if log.file is not None:
        if (why := limits.file_name_problem(log.file)) is not None:
            raise _err(f"{why}; the file is created in the output folder", f, "logging.file")
        if not log.file.endswith(".rrd"):
            raise _err(f"expected a file name ending in .rrd, got {log.file!r}", f, "logging.file")
    if not 0 <= log.flush_interval <= 3600:
        raise _err(f"flush_interval must be between 0 and 3600 (seconds of wall time between two "
                   f"sends of the log), got {log.flush_interval}", f, "logging.flush_interval")

    from . import monitors
    mons = monitors.parse(data.get("monitors"), f)

    return Scenario(path=path, name=name, description=description, text=text, t_end=t_end_v,
                    step=step_v, t_start=t_start, diverge_bound=bound, components=comps,
                    connections=conns, logging=log, defaults_from=defaults_from, monitors=mons,
                    seed=seed, external=external, realtime=realtime, loop=loop)


def _external(v: Any, names: set[str], f: str) -> list[tuple[str, str]]:
    """simulation.external: ["block.port", ...], the inputs a stepping user sets between steps."""
    where = "simulation.external"
    if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
        raise _err(f'expected a list of inputs "block.port", got {v!r}', f, where)
    out: list[tuple[str, str]] = []
    for i, x in enumerate(v):
        b, _, port = x.strip().partition(".")
        if not b or not port or "[" in port or " " in port:
            raise _err(f'expected "block.port" (a whole input port), got {x!r}', f, f"{where}[{i}]")
        if b not in names:
            raise _err(f"no component named '{b}' (components: {', '.join(sorted(names))})", f, f"{where}[{i}]")
        if (b, port) in out:
            raise _err(f"{x} is listed twice", f, f"{where}[{i}]")
        out.append((b, port))
    return out


def _component(name: str, where: str, tbl: Any, path: Path, f: str) -> ComponentSpec:
    tbl = _table(tbl, f, where)
    _unknown(tbl, COMPONENT_KEYS, f, where)
    if (why := limits.block_name_problem(name)) is not None:
        raise _err(f"block name: {why}", f, where)
    if "ssp" in tbl:   # an SSP as one component (cosim.ssp.component): its bindings are its params
        for k in sorted(set(tbl) - {"ssp", "description"}):
            raise _err(f"'{k}' does not apply to an SSP component (ssp = ...: its values are its "
                       "parameter bindings)", f, f"{where}.{k}")
        ref = convert(tbl["ssp"], str, f"{where}.ssp", f)
        if (why := limits.path_problem(ref)) is not None:
            raise _err(why, f, f"{where}.ssp")
        return ComponentSpec(name=name, where=where, kind="ssp",
                             ref=str(path.parent / ref) if not Path(ref).is_absolute() else ref)
    kinds = [k for k in ("fmu", "block", "generator") if k in tbl]
    if len(kinds) != 1:
        raise _err("give exactly one of 'fmu' (an FMU), 'block' (a Python block) or 'generator' "
                   f"(a trajectory){'; got ' + ', '.join(kinds) if kinds else ''}", f, where)
    kind = kinds[0]
    ref = convert(tbl[kind], str, f"{where}.{kind}", f)
    rate = tbl.get("rate", 1)
    if isinstance(rate, bool) or not isinstance(rate, int) or rate < 1:
        raise _err(f"rate must be a whole number >= 1 (the block steps every rate-th communication "
                   f"step), got {rate!r}", f, f"{where}.rate")
    params = _table(tbl.get("params", {}), f, f"{where}.params")
    inputs = tbl.get("inputs", {})
    start_inputs: frozenset[str] | None = frozenset()
    if inputs == "start":   # every input nothing connects keeps the FMU's start value
        inputs, start_inputs = {}, None
    elif isinstance(inputs, str):
        raise _err(f'expected "start" (every input nothing connects keeps the FMU\'s start value) or a '
                   f'table of inputs, got {inputs!r}', f, f"{where}.inputs")
    inputs = _table(inputs, f, f"{where}.inputs")
    if "start" in inputs.values():
        start_inputs = frozenset(k for k, v in inputs.items() if v == "start")
        inputs = {k: v for k, v in inputs.items() if v != "start"}
    if start_inputs != frozenset() and kind != "fmu":
        raise _err('"start" (keep the start value) applies to FMU inputs only; give a Python '
                   'block\'s input a number', f, f"{where}.inputs")
    ports = _table(tbl.get("ports", {}), f, f"{where}.ports")
    fmi_version = tbl.get("fmi_version", 2)
    isolate = tbl.get("isolate", False)
    if not isinstance(isolate, bool):
        raise _err(f"expected true or false, got {isolate!r}", f, f"{where}.isolate")
    timeout_s = tbl.get("timeout_s", DEFAULT_TIMEOUT_S)
    if (isinstance(timeout_s, bool) or not isinstance(timeout_s, (int, float))
            or not 0 < timeout_s <= 86400):
        raise _err(f"expected seconds between 0 and 86400 (the longest FMI call of an isolated "
                   f"FMU), got {timeout_s!r}", f, f"{where}.timeout_s")
    interface = tbl.get("interface")
    if interface is not None and interface not in INTERFACES:
        raise _err(f"interface must be \"co_simulation\" or \"model_exchange\", got {interface!r}",
                   f, f"{where}.interface")
    me = {k: tbl[k] for k in ME_KEYS if k in tbl}
    if me:   # the keys given, with the ME block's own defaults for the rest (cosim.fmu.me.DEFAULTS)
        from .fmu.me import DEFAULTS as ME_DEFAULTS
        solver = me.get("solver", ME_DEFAULTS["solver"])
        if solver not in ("rk4", "cvode"):
            raise _err(f"solver must be \"rk4\" (fixed step, n_substeps a step) or \"cvode\" (rtol, atol), "
                       f"got {me['solver']!r}", f, f"{where}.solver")
        n_sub = me.get("n_substeps", ME_DEFAULTS["n_substeps"])
        if isinstance(n_sub, bool) or not isinstance(n_sub, int) or not 1 <= n_sub <= 1_000_000:
            raise _err(f"n_substeps must be a whole number from 1 to 1000000 (RK4 steps a communication "
                       f"step), got {n_sub!r}", f, f"{where}.n_substeps")
        for k in ("rtol", "atol"):
            v = me.get(k, ME_DEFAULTS[k])
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v < 1):
                raise _err(f"{k} must be a number between 0 and 1 (CVODE's {'relative' if k == 'rtol' else 'absolute'} "
                           f"tolerance), got {v!r}", f, f"{where}.{k}")
        if solver == "rk4":
            for k in ("rtol", "atol"):
                if k in me:
                    raise _err(f"'{k}' applies to solver = \"cvode\" (the solver is rk4)", f, f"{where}.{k}")
        elif "n_substeps" in me:
            raise _err("'n_substeps' applies to solver = \"rk4\" (the solver is cvode)", f, f"{where}.n_substeps")
    if interface == "co_simulation" and me:
        k = next(iter(me))
        raise _err(f"'{k}' applies to Model Exchange (interface = \"model_exchange\")", f, f"{where}.{k}")
    if kind != "fmu":
        for k in ("ports", "fmi_version", "isolate", "timeout_s", "interface", *ME_KEYS):
            if k in tbl:
                raise _err(f"'{k}' applies to FMUs only", f, f"{where}.{k}")
    if fmi_version not in (2, 3):
        raise _err(f"fmi_version must be 2 or 3, got {fmi_version!r}", f, f"{where}.fmi_version")
    for pn, vs in ports.items():
        if (why := limits.block_name_problem(pn)) is not None:
            raise _err(f"port name: {why}", f, f"{where}.ports")
        if not isinstance(vs, list) or not vs or not all(isinstance(v, str) for v in vs):
            raise _err("expected a list of FMU variable names", f, f"{where}.ports.{pn}")
    for inp, v in inputs.items():
        ok = (isinstance(v, (int, float)) and not isinstance(v, bool)) or (
            isinstance(v, list) and v and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v))
        if not ok:
            raise _err('expected a number or a list of numbers (a constant input), or "start" (an FMU '
                       'input keeps its start value)', f, f"{where}.inputs.{inp}")
    if kind == "fmu":
        if (why := limits.path_problem(ref)) is not None:
            raise _err(why, f, f"{where}.fmu")
        if _is_path(ref):  # else a model name of fmus/, resolved (built) in build_block()
            ref = str((path.parent / ref).resolve()) if not Path(ref).is_absolute() else ref
    else:
        cls = registry.get(ref)
        if cls is None:
            raise _err(f"unknown {'generator' if kind == 'generator' else 'block type'} '{ref}' "
                       f"(known: {', '.join(registry.names())})", f, f"{where}.{kind}")
    robot = _robot(tbl, kind, ref, where, path, f)
    if kind != "fmu" or not _is_path(ref):
        # the component checks its own parameters (its block type's or its FMU model's hook),
        # before anything is built; an FMU given by path checks them when it runs
        try:
            params = registry.check_params("fmu" if kind == "fmu" else "block", ref, params,
                                           params.get("robot") if robot is None else robot)
        except ValueError as exc:
            field, _, msg = str(exc).partition(": ")
            raise _err(msg, f, f"{where}.params.{field}") from None
    model = params.get("model")
    if kind != "fmu" and isinstance(model, str) and Path(model).suffix.lower() in (".toml", ".urdf"):
        # a controller's robot model given as a description file: relative to the scenario
        params = {**params, "model": str(path.parent / model) if not Path(model).is_absolute() else model}
    if robot is not None and kind != "fmu":
        # the same key works for the Python block of the same plant: swapping is one edit
        if "robot" in params:
            raise _err("'robot' is given both here and in params", f, f"{where}.robot")
        params = {**params, "robot": robot}
        robot = None
    return ComponentSpec(name=name, where=where, kind="fmu" if kind == "fmu" else "block", ref=ref,
                         params=params, rate=rate, inputs=inputs, start_inputs=start_inputs,
                         ports=ports, fmi_version=fmi_version,
                         robot=robot, isolate=isolate, timeout_s=float(timeout_s), interface=interface, me=me)


def _robot(tbl: dict, kind: str, ref: str, where: str, path: Path, f: str) -> str | None:
    """The ``robot`` key: a shipped robot name or a description file (relative to the scenario),
    for an FMU generated per robot (``fmu = "serial_arm"``) and only there; checked here."""
    from . import fmu_build
    per_robot = kind == "fmu" and ref in fmu_build.robot_models()
    if kind != "fmu" and "robot" in tbl:
        cls = registry.get(ref)
        per_robot = cls is not None and "robot" in {fl.name for fl in dataclasses.fields(cls.Params)}
    if "robot" not in tbl:
        if per_robot:
            from .robots import shipped
            raise _err(f"fmu = '{ref}' is generated per robot: add robot = a shipped robot "
                       f"({', '.join(shipped())}) or a description file (.toml, .urdf)",
                       f, f"{where}.robot")
        return None
    if not per_robot:
        models = ", ".join(f"fmu = '{m}'" for m in fmu_build.robot_models()) or "none"
        raise _err(f"'robot' applies only to a plant generated per robot ({models}, or a block "
                   "with a robot parameter such as block = 'serial_arm')", f, f"{where}.robot")
    robot = convert(tbl["robot"], str, f"{where}.robot", f)
    if (why := limits.path_problem(robot)) is not None:
        raise _err(why, f, f"{where}.robot")
    if Path(robot).suffix.lower() in (".toml", ".urdf") or "/" in robot or "\\" in robot:
        robot = str(path.parent / robot) if not Path(robot).is_absolute() else robot
        try:
            limits.regular_file(robot, "a robot description", limits.MAX_DESCRIPTION_BYTES)
        except UserError as exc:
            raise _err(str(exc), f, f"{where}.robot") from None
    try:
        fmu_build.robot_description(robot)
    except UserError as exc:
        raise _err(str(exc), f, f"{where}.robot") from None
    return robot


def _check_rates(comps: list[ComponentSpec], f: str) -> None:
    """The schedule repeats every lcm(rates) steps and is built per phase: bound it."""
    lcm = 1
    for c in comps:
        lcm = math.lcm(lcm, c.rate)
        if lcm > limits.MAX_RATE_LCM:
            raise _err(f"the least common multiple of the rates so far is {lcm}, more than the "
                       f"limit of {limits.MAX_RATE_LCM}: choose rates with common factors "
                       f"(e.g. 10 and 100, not 9973 and 10007)", f, f"{c.where}.rate")


def _fmu_path(spec: ComponentSpec, file: str) -> str:
    """The FMU file of an fmu component (a project model is built on first use)."""
    if _is_path(spec.ref):
        return spec.ref
    from . import fmu_build
    sizes = _fmu_sizes(spec, file)
    try:
        return str(fmu_build.resolve(spec.ref, spec.fmi_version, robot=spec.robot, sizes=sizes))
    except BuildError:
        raise
    except RobotModelError as exc:
        raise _err(str(exc), file, f"{spec.where}.robot") from None
    except UserError as exc:
        raise _err(str(exc), file, f"{spec.where}.fmu") from None


def _fmu_sizes(spec: ComponentSpec, file: str) -> dict[str, int] | None:
    """The named sizes (``[model] sizes`` of its model.toml) of a project FMU, from the lengths of
    the vectors given in ``params`` (``R_a = [1.16, 1.16, 1.16]`` builds ``dc_motor`` with n = 3);
    None for a model without named sizes."""
    from . import fmu_build
    if spec.robot is not None or spec.ref not in fmu_build.available_models():
        return None
    model = fmu_build.load_model(fmu_build.FMUS_DIR / spec.ref)
    if not model.sized:
        return None
    sizes: dict[str, tuple[int, str]] = {}
    for key, value in spec.params.items():
        size = model.sized.get(key)
        if size is None or not isinstance(value, list) or not value:
            continue
        if size in sizes and sizes[size][0] != len(value):
            n, other = sizes[size]
            raise _err(f"'{key}' has {len(value)} entries but '{other}' has {n}: the vectors of "
                       f"size {size} must have the same length", file, f"{spec.where}.params.{key}")
        sizes.setdefault(size, (len(value), key))
    return {k: n for k, (n, _) in sizes.items()} or None


def _fmu_defaults(comps: list[ComponentSpec], file: str) -> dict[str, tuple[float, str]]:
    """{"t_end" | "step" | "t_start": (value, block)} from the DefaultExperiment of the first FMU
    that gives each."""
    from .errors import FMUFileError
    from .fmu import default_experiment
    out: dict[str, tuple[float, str]] = {}
    for spec in comps:
        if spec.kind != "fmu":
            continue
        try:
            de = default_experiment(_fmu_path(spec, file))
        except FMUFileError as exc:
            raise _err(str(exc), file, f"{spec.where}.fmu") from None
        for k, v in de.items():
            out.setdefault(k, (v, spec.name))
    return out


def runs_as_me(interface: str | None, path) -> bool:
    """Model Exchange when ``interface`` says so, or, without one (None; an SSP's implementation
    "any"), when the FMU has no Co-Simulation interface: an FMU with both runs as CS by default.
    The one rule of scenario files and SSPs."""
    if interface is not None:
        return interface == "model_exchange"
    from .fmu import read_description
    md = read_description(Path(path))
    return md.coSimulation is None and md.modelExchange is not None


def _runs_as_me(spec: ComponentSpec, path, file: str) -> bool:
    """:func:`runs_as_me` for a component; the ME keys of an FMU run as CS are refused by name."""
    if runs_as_me(spec.interface, path):
        return True
    if spec.me:
        k = next(iter(spec.me))
        raise _err(f"'{k}' applies to Model Exchange, and the FMU runs as Co-Simulation (interface = "
                   f"\"model_exchange\" runs it as Model Exchange)", file, f"{spec.where}.{k}")
    return False


def _is_path(ref: str) -> bool:
    """An FMU given by path (anything ending in .fmu or with a folder), not a model of fmus/."""
    return ref.endswith(".fmu") or "/" in ref or "\\" in ref


def build_block(spec: ComponentSpec, file: str, *, isolate: bool = False) -> Block:
    """Instantiate one component (building a project FMU from ``fmus/`` if needed); an FMU with
    ``isolate`` (or any FMU when ``isolate`` is given) runs in a child process."""
    if spec.kind == "fmu":
        from .fmu import FMUBlock
        path = _fmu_path(spec, file)
        from .errors import FMUFileError
        try:
            me = _runs_as_me(spec, path, file)
            if spec.isolate or isolate:
                from .isolate import IsolatedFMU
                return IsolatedFMU(spec.name, path, params=spec.params, ports=spec.ports,
                                   rate=spec.rate, where=spec.where, file=file,
                                   timeout_s=spec.timeout_s,
                                   interface="model_exchange" if me else "co_simulation", me=spec.me)
            if me:
                from .fmu.me import MEBlock
                return MEBlock(spec.name, path, params=spec.params, ports=spec.ports, rate=spec.rate,
                               where=spec.where, file=file, **spec.me)
            return FMUBlock(spec.name, path, params=spec.params, ports=spec.ports, rate=spec.rate,
                            where=spec.where, file=file)
        except FMUFileError as exc:
            raise _err(str(exc), file, f"{spec.where}.fmu") from None
    cls = registry.get(spec.ref)
    assert cls is not None
    params = parse(cls.Params, spec.params, f"{spec.where}.params", file)
    try:
        block = cls(spec.name, params, rate=spec.rate)
        if isinstance(block, Seeded):
            block.seed(spec.seed)
        return block
    except (UserError, ValueError, TypeError) as exc:
        # a block's check names its parameter first ("Lambda must be 2 x 2"): point at that field
        msg = str(exc)
        first = msg.split(" ", 1)[0]
        names = {fl.name for fl in dataclasses.fields(cls.Params)}
        if first.endswith(":") and first[:-1] in names:   # "L_s: ..." -> the field path says it
            first, msg = first[:-1], msg.split(" ", 1)[1]
        where = f"{spec.where}.params" + (f".{first}" if first in names else "")
        raise _err(msg, file, where) from None
