"""An SSP as a scenario: each FMU component an FMU block named by its path (``motor/gear``); each
FMU input port connected whole where one output port drives all of it in order and unchanged,
else element by element with the connection's linear transformation and unit conversion as the
master's ``factor`` and ``offset`` (:mod:`cosim.master.connection`); an input that nothing drives
keeps its start value (the FMU's, or a parameter binding's), given as a constant (a whole port)
or by a ``constant`` block (the undriven elements of a port partly driven)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .. import limits
from ..errors import FMUFileError, ScenarioError, UserError
from ..master import Connection
from ..scenario import ComponentSpec, LoggingSpec, Scenario, attribute, option_sources, runs_as_me
from . import bindings, flatten
from .read import err, extras, family, open_source, read_ssd, var_size

# an SSD component's implementation as a scenario's interface ("any": None, CS when the FMU has it)
_INTERFACES = {"ModelExchange": "model_exchange", "CoSimulation": "co_simulation"}
START_SUFFIX = "~start"    # the constant block holding the start values of port P of C: "C~P~start"


@dataclass
class Composition:
    """An SSP flattened into blocks and connections. ``ports_in`` maps each input connector of the
    top system to the element connections it makes (a Connection whose source is left to the
    caller: ``src`` "" and ``src_port`` the connector), ``ports_out`` each output connector to the
    element of an FMU output that drives it (a Connection whose destination is left to the caller)."""
    src: object
    ssd: object
    ex: object
    specs: list[ComponentSpec]
    connections: list[Connection]
    ports_in: dict[str, list[Connection]] = field(default_factory=dict)
    ports_out: dict[str, Connection] = field(default_factory=dict)


def load(path, overrides=None, *, t_end=None, step=None) -> Scenario:
    sources = option_sources(None, t_end, step)
    try:
        return _load(path, overrides, t_end, step, sources)
    except ScenarioError as exc:
        raise attribute(exc, sources) from None


def _load(path, overrides, t_end, step, sources) -> Scenario:
    src = open_source(path)
    if overrides:
        raise err(src, f"--set {next(iter(overrides))}: --set does not apply to an SSP (its values "
                       "are its parameter bindings); --t-end and --step do")
    comp = compose(src, external=False)
    t_start, t_stop, h, defaults_from = _experiment(src, comp.ex, comp.specs, t_end, step)
    name = limits.safe_stem(comp.ssd.name or Path(src.file).stem)
    return Scenario(path=Path(src.file), name=name, description=comp.ssd.system.description or "",
                    text=src.text, t_end=t_stop, step=h, t_start=t_start, diverge_bound=1e6,
                    components=comp.specs, connections=comp.connections, logging=LoggingSpec(),
                    sources=sources, defaults_from=defaults_from)


def compose(src, prefix: str = "", external: bool = True) -> Composition:
    """The blocks and connections of the SSP read from ``src`` (:func:`open_source`), every block
    named ``prefix`` + its path. ``external``: the top system's input connectors are ports that
    the caller drives (:attr:`Composition.ports_in`); else nothing drives them (an SSP run on
    its own), and the FMU inputs they reach keep their start values."""
    ssd = read_ssd(src)
    ex = extras(src)
    comps = flatten.components(ssd, src, ex)
    from ..fmu import FMUBlock
    from ..fmu.me import MEBlock
    probes: dict[str, FMUBlock] = {}
    me: set[str] = set()   # the components run as Model Exchange: as the SSD says, or ME only
    for p, c in comps.items():
        try:   # the block's own port layout (not instantiated: nothing is loaded yet)
            if runs_as_me(_INTERFACES.get(c.implementation), c.fmu):
                me.add(p)
            cls = MEBlock if p in me else FMUBlock
            probes[p] = cls(prefix + p, c.fmu, where=f"component {p}", file=src.file)
        except (FMUFileError, UserError) as exc:
            # named as the SSD names it: an .ssp's unpacked folder is the cache's, not the user's
            rel = c.fmu.relative_to(src.root).as_posix() if c.fmu.is_relative_to(src.root) else str(c.fmu)
            raise err(src, str(exc).replace(str(c.fmu), f"source '{rel}'"), f"component {p}") from None
    # variable -> (causality, port, offset in the port, size)
    layout: dict[str, dict[str, tuple[str, str, int, int]]] = {}
    for p, b in probes.items():
        lay = layout[p] = {}
        for key, vs in b._port_vars.items():
            cause, port = key.split(":", 1)
            off = 0
            for v in vs:
                lay[v.name] = (cause, port, off, var_size(v))
                off += var_size(v)
    variables = {p: b._vars for p, b in probes.items()}

    for p, c in comps.items():
        for con in c.obj.connectors:
            v = variables[p].get(con.name)
            where = f"component {p}, connector {con.name}"
            if v is None:
                raise err(src, f"the FMU {c.fmu.name} has no variable '{con.name}'", where)
            want = {"input": "input", "output": "output"}.get(con.kind, "parameter")
            if want != ("parameter" if v.causality in ("parameter", "calculatedParameter") else v.causality):
                raise err(src, f"connector kind '{con.kind}' but the FMU variable has causality "
                               f"'{v.causality}'", where)
            typ = ex.connector.get((p, con.name), (None, ""))[0]
            if typ is not None and typ != family(v.type):
                raise err(src, f"connector type {typ} but the FMU variable is of type {v.type}", where)
            if con.kind in ("input", "output") and con.name not in layout[p]:
                raise err(src, f"variable '{con.name}' cannot be a port: "
                               f"{probes[p].ignored.get(con.name, 'not a number')}", where)

    units = flatten.Units(ssd, probes)
    drives, top = flatten.drives(ssd, src, ex, comps, units)
    values = bindings.collect(ssd, src, comps, lambda c, v: v in variables[c], units)
    for p, vals in values.items():
        for var in vals:
            if (n := var_size(variables[p][var])) != 1:
                raise err(src, f"parameter '{var}': the FMU variable is an array "
                               f"({f'of {n} elements' if n else 'of variable size'}), and "
                               "SSP 1.0 parameter values are scalars", f"component {p}, parameter binding")
    out = Composition(src, ssd, ex, [], [])

    def source(sc: str, sv: str, n: int, dst: str):
        cause, sport, soff, sn = layout[sc][sv]
        if cause != "output" or sn != n:
            raise err(src, f"connector {sc}.{sv} (size {sn}) cannot drive {dst} (size {n})",
                      f"component {dst.rsplit('.', 1)[0]}")
        return sport, soff

    starts_blocks: list[ComponentSpec] = []
    for p, b in probes.items():
        constants: dict[str, Any] = {}
        for port in b.inputs:
            where = f"component {p}, input {port.name}"
            elems: list = []    # per element: (src block, port, element, factor, offset) or None
            starts: list = []
            for v in b._port_vars[f"input:{port.name}"]:
                n = var_size(v)
                start = values[p].get(v.name, _start(v, n))
                starts += start if isinstance(start, list) else [start]
                d = drives.get((p, v.name))
                if d is None or d.src is None or (d.src[0] == "" and not external):
                    elems += [None] * n
                elif d.src[0] == "":        # the top system's input connector
                    if n != 1:
                        raise err(src, f"connector '{d.src[1]}' of the system (a scalar) drives "
                                       f"{p}.{v.name} of size {n}", where)
                    elems.append(("", d.src[1], 0, d.factor, d.offset))
                else:
                    sport, soff = source(*d.src, n, f"{p}.{v.name}")
                    elems += [(prefix + d.src[0], sport, soff + j, d.factor, d.offset) for j in range(n)]
            dst = prefix + p
            if all(e is None for e in elems):
                constants[port.name] = starts if port.size > 1 else starts[0]
                continue
            srcs = {(e[0], e[1]) for e in elems if e is not None}
            if len(srcs) == 1 and None not in elems and "" not in {s for s, _ in srcs}:
                sc, sport = next(iter(srcs))
                sp = next(q for q in probes[sc[len(prefix):]].outputs if q.name == sport)
                if ([e[2] for e in elems] == list(range(port.size)) and sp.size == port.size
                        and all(e[3] == 1.0 and e[4] == 0.0 for e in elems)):
                    out.connections.append(Connection(sc, sport, dst, port.name, where, convert_units=False))
                    continue
            undriven = [k for k, e in enumerate(elems) if e is None]
            if undriven:
                cname = f"{dst}~{port.name.replace('.', '_')}{START_SUFFIX}"
                starts_blocks.append(ComponentSpec(name=cname, where=where, kind="block", ref="constant",
                                                   params={"value": [float(starts[k]) for k in undriven]}))
                for j, k in enumerate(undriven):
                    out.connections.append(Connection(cname, "y", dst, port.name, where, j, k, convert_units=False))
            for k, e in enumerate(elems):
                if e is None:
                    continue
                # converted as SSP says (flatten); a top connector's, rewired into the scenario, by the master
                c = Connection(e[0], e[1], dst, port.name, where, e[2], k, float(e[3]), float(e[4]),
                               convert_units=e[0] == "")
                if e[0] == "":
                    out.ports_in.setdefault(e[1], []).append(c)
                else:
                    out.connections.append(c)
        out.specs.append(ComponentSpec(name=prefix + p, where=f"component {p}", kind="fmu",
                                       ref=str(comps[p].fmu),
                                       params={k: v for k, v in values[p].items()
                                               if variables[p][k].causality != "input"},
                                       inputs=constants,
                                       interface="model_exchange" if p in me else None))
    for b in probes.values():
        b.close()
    for con, d in top.items():
        if d.src is None or d.src[0] == "":
            raise err(src, f"the system's output connector '{con}' is driven by no FMU output",
                      f"system {ssd.system.name}")
        sport, soff = source(*d.src, 1, con)
        out.ports_out[con] = Connection(prefix + d.src[0], sport, "", con, f"system {ssd.system.name}",
                                        soff, None, d.factor, d.offset)
    for con in ssd.system.connectors:
        if con.kind in ("input", "inout"):
            out.ports_in.setdefault(con.name, [])
    names = {s.name for s in out.specs}
    for s in starts_blocks:
        if s.name in names:
            raise err(src, f"a component is named '{s.name}', the name of the block that holds the "
                           f"start values of its input; rename it")
    out.specs += starts_blocks
    return out


def _start(v, n: int) -> Any:
    """The FMU variable's start value(s) (0 where it declares none)."""
    raw = getattr(v, "start", None)
    if raw is None:
        vals = [0.0] * n
    else:
        vals = [1.0 if x == "true" else 0.0 if x == "false" else float(x) for x in str(raw).split()]
    return vals if n > 1 else vals[0]


def _experiment(src, ex, specs, t_end, step):
    """(t_start, t_end, step, defaults_from): the command line, then the SSD's DefaultExperiment
    (and FixedStepMaster step), then the first FMU's DefaultExperiment."""
    from ..scenario import _fmu_defaults
    fmu = _fmu_defaults(specs, src.file)
    defaults_from = {}

    def pick(key, given, own, what):
        if given is not None:
            return float(given)
        if own is not None:
            return own
        if key in fmu:
            defaults_from[key] = fmu[key][1]
            return fmu[key][0]
        if key == "t_start":
            return 0.0
        raise err(src, f"no {what}: give it with --{key.replace('_', '-')} (or in the SSD's "
                       f"DefaultExperiment, or a FixedStepMaster stepSize)", "DefaultExperiment")
    t0 = pick("t_start", None, ex.start, "start time")
    t1 = pick("t_end", t_end, ex.stop, "stop time")
    h = pick("step", step, ex.step, "communication step")
    field = "simulation.step" if step is not None else "SimulationInformation.FixedStepMaster.stepSize"
    if not (h >= limits.MIN_STEP):
        raise err(src, f"step {h:g} s must be at least {limits.MIN_STEP:g} s", field)
    if not t1 > t0:
        raise err(src, f"stop time {t1:g} must be after the start time {t0:g}",
                  "simulation.t_end" if t_end is not None else "DefaultExperiment.stopTime")
    n = (t1 - t0) / h
    if n > limits.MAX_STEPS or abs(n - round(n)) > 1e-6 * max(1.0, n):
        raise err(src, f"(stop - start) / step = {n:.6g}: expected a whole number of steps, at most "
                       f"{limits.MAX_STEPS:.0e}", field)
    return t0, t1, h, defaults_from
