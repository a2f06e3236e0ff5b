"""A scenario written as an SSP 1.0 archive: ``cosim ssp export SCENARIO OUT.ssp``.

The archive holds SystemStructure.ssd and the scenario's FMUs, built, under ``resources/``. Each
FMU is a component named as in the scenario; each connection one SSD connection per element
(SSP 1.0 connectors are scalars), with its factor and offset as a LinearTransformation; the
FMU's parameters and the constant inputs of the scenario are an inline parameter set of the
component (a binding on an input is its start value); the experiment is the DefaultExperiment,
its step in an annotation (:data:`cosim.ssp.read.STEP_ANNOTATION`; SSP 1.0 has no step).

Python blocks cannot go into an SSP. They are refused by name, or with ``fmus_only`` left out:
an FMU input fed by a Python block then reads a connector of the system, and an FMU output that
feeds one drives a connector of the system, named ``block.port[k]`` after the Python end (so
that a scenario taking the SSP as a component wires the blocks back: ``plant.controller.tau[1]``).
"""

from __future__ import annotations

import shutil
import tempfile
import zipfile
from pathlib import Path
from xml.sax.saxutils import quoteattr

from ..errors import ScenarioError, UserError
from ..fmu.description import _unit
from .read import NS, SSD, STEP_ANNOTATION, STEP_NS, family, var_size

def export(scenario_path, out, *, fmus_only: bool = False) -> Path:
    """Write the SSP of the scenario file to ``out`` (an .ssp path); returns it."""
    from ..fmu import FMUBlock
    from ..scenario import _fmu_path, load
    scn = load(scenario_path)
    f = scn.file
    out = Path(out)
    if out.suffix.lower() != ".ssp":
        raise UserError(f"{out}: expected an output file ending in .ssp")
    fmus = [c for c in scn.components if c.kind == "fmu"]
    python = [c for c in scn.components if c.kind != "fmu"]
    if python and not fmus_only:
        names = ", ".join(f"{c.name} ({c.ref})" for c in python)
        raise ScenarioError(f"Python blocks cannot go into an SSP: {names}; export the FMUs alone with "
                            "--fmus-only (the blocks' ports become the system's connectors)", file=f,
                            field=python[0].where)
    if not fmus:
        raise ScenarioError("the scenario has no FMU component: an SSP of nothing", file=f, field="components")
    probes: dict[str, FMUBlock] = {}
    files: dict[str, Path] = {}
    for c in fmus:
        if c.rate != 1:
            raise ScenarioError(f"rate = {c.rate}: an SSP 1.0 system has one communication step; "
                                "multirate components are not exported", file=f, field=f"{c.where}.rate")
        path = Path(_fmu_path(c, f))
        probes[c.name] = FMUBlock(c.name, path, params=c.params, ports=c.ports, where=c.where, file=f)
        files[c.name] = path
    try:
        # variable names of each port's elements, in order
        elements: dict[tuple[str, str], list[str]] = {}
        for name, b in probes.items():
            for key, vs in b._port_vars.items():
                port = key.split(":", 1)[1]
                for v in vs:
                    if var_size(v) != 1:
                        raise ScenarioError(f"port {port}: the FMI 3.0 array variable '{v.name}' cannot be an "
                                            "SSP 1.0 connector (connectors are scalars); build the FMU as "
                                            "FMI 2.0", file=f, field=probes[name]._where)
                elements[(name, port)] = [v.name for v in vs]
        from ..runner import build
        built = build(scn)    # the scenario checked as `cosim check` does: ports, sizes, units, loops
        for blk in built.blocks:
            blk.close()
        others = {blk.name: blk for blk in built.blocks}   # for the Python blocks' port sizes
        used: dict[str, set[tuple[str, str]]] = {n: set() for n in probes}   # (variable, kind)
        sys_conns: dict[str, str] = {}          # system connector -> kind
        lines: list[str] = []

        def ends(c, which: str) -> list[str]:
            block, port, idx = ((c.src, c.src_port, c.src_index) if which == "src"
                                else (c.dst, c.dst_port, c.dst_index))
            if block in probes:
                names = elements[(block, port)]
                return [names[idx]] if idx is not None else names
            size = _port_size(others, block, port, c)
            ks = [idx] if idx is not None else range(size)
            return [f"{block}.{port}" + (f"[{k + 1}]" if size > 1 else "") for k in ks]

        for c in scn.connections:
            if c.src not in probes and c.dst not in probes:
                continue    # between two Python blocks: not the FMU subsystem's
            a, b = ends(c, "src"), ends(c, "dst")
            for x, y in zip(a, b):
                lt = (f'<ssc:LinearTransformation factor="{c.factor!r}" offset="{c.offset!r}"/>'
                      if c.factor != 1.0 or c.offset != 0.0 else "")
                if c.src in probes:
                    used[c.src].add((x, "output"))
                    s_attr = f'startElement={quoteattr(c.src)} startConnector={quoteattr(x)}'
                else:
                    sys_conns[x] = "input"
                    s_attr = f'startConnector={quoteattr(x)}'
                if c.dst in probes:
                    used[c.dst].add((y, "input"))
                    e_attr = f'endElement={quoteattr(c.dst)} endConnector={quoteattr(y)}'
                else:
                    sys_conns[y] = "output"
                    e_attr = f'endConnector={quoteattr(y)}'
                lines.append(f"<ssd:Connection {s_attr} {e_attr}>{lt}</ssd:Connection>")
        resources = _resource_names(files)
        comps = []
        for c in fmus:
            b = probes[c.name]
            values = {}
            for key, val in c.params.items():
                vs = b._param_vars(key)
                for v, x in zip(vs, val if isinstance(val, list) else [val]):
                    values[v.name] = (v, x)
            for port, val in c.inputs.items():
                for name, x in zip(elements[(c.name, port)], val if isinstance(val, list) else [val]):
                    values[name] = (b._vars[name], x)
            conns = "".join(_connector(n, k, b._vars[n]) for n, k in sorted(used[c.name]))
            binds = ""
            if values:
                ps = "".join(_parameter(n, v, x) for n, (v, x) in values.items())
                binds = (f'<ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>'
                         f'<ssv:ParameterSet version="1.0" name="{c.name}"><ssv:Parameters>{ps}'
                         f'</ssv:Parameters></ssv:ParameterSet></ssd:ParameterValues></ssd:ParameterBinding>'
                         f'</ssd:ParameterBindings>')
            comps.append(f'<ssd:Component name={quoteattr(c.name)} source="resources/{resources[c.name]}" '
                         f'type="application/x-fmu-sharedlibrary">'
                         f'{f"<ssd:Connectors>{conns}</ssd:Connectors>" if conns else ""}{binds}</ssd:Component>')
        top_conns = "".join(f'<ssd:Connector name={quoteattr(n)} kind="{k}"><ssc:Real/></ssd:Connector>'
                            for n, k in sys_conns.items())
        ns = " ".join(f'xmlns:{k}="{v}"' for k, v in NS.items())
        text = (f'<?xml version="1.0" encoding="UTF-8"?>\n'
                f'<ssd:SystemStructureDescription {ns} version="1.0" name={quoteattr(scn.name)} '
                f'generationTool="cosim ssp export">'
                f'<ssd:System name={quoteattr(scn.name)} description={quoteattr(scn.description)}>'
                f'{f"<ssd:Connectors>{top_conns}</ssd:Connectors>" if top_conns else ""}'
                f'<ssd:Elements>{"".join(comps)}</ssd:Elements>'
                f'{f"<ssd:Connections>{chr(10).join(lines)}</ssd:Connections>" if lines else ""}'
                f'</ssd:System>'
                f'<ssd:DefaultExperiment startTime="{scn.t_start!r}" stopTime="{scn.t_end!r}">'
                f'<ssd:Annotations><ssc:Annotation type="{STEP_ANNOTATION}">'
                f'<c:Simulation xmlns:c="{STEP_NS}" step="{scn.step!r}"/></ssc:Annotation></ssd:Annotations>'
                f'</ssd:DefaultExperiment></ssd:SystemStructureDescription>\n')
    finally:
        for b in probes.values():
            b.close()
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.NamedTemporaryFile(dir=out.parent, suffix=".ssp.tmp", delete=False) as tmp:
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr(SSD, text)
            done = set()
            for name, res in resources.items():
                if res not in done:
                    done.add(res)
                    z.write(files[name], f"resources/{res}")
    shutil.move(tmp.name, out)
    return out


def _port_size(blocks, block: str, port: str, c) -> int:
    """The size of a Python block's port."""
    b = blocks.get(block)
    p = next((q for q in (b.inputs + b.outputs) if q.name == port), None) if b is not None else None
    if p is None:
        raise ScenarioError(f"{c}: block {block} has no port '{port}'", field=c.where)
    return p.size


def _resource_names(files: dict[str, Path]) -> dict[str, str]:
    """resources/<file name> per component; one file per FMU, two FMUs of one name told apart."""
    by_path: dict[Path, str] = {}
    taken: set[str] = set()
    out = {}
    for comp, p in files.items():
        if p not in by_path:
            name = p.name if p.name not in taken else f"{comp}_{p.name}"
            taken.add(name)
            by_path[p] = name
        out[comp] = by_path[p]
    return out


def _type(v) -> str:
    """The SSP type written for an FMU variable: Real, Integer, Boolean or String (an
    enumeration's value is written as a number)."""
    t = family(v.type)
    return t if t in ("Integer", "Boolean", "String") else "Real"


def _connector(name: str, kind: str, v) -> str:
    t = _type(v)
    unit = _unit(v)
    u = f" unit={quoteattr(unit)}" if unit and t == "Real" else ""
    return f'<ssd:Connector name={quoteattr(name)} kind="{kind}"><ssc:{t}{u}/></ssd:Connector>'


def _parameter(name: str, v, x) -> str:
    t = _type(v)
    if t == "Boolean":
        val = "true" if x else "false"
    elif t == "Integer":
        val = str(int(x))
    elif t == "String":
        val = str(x)
    else:
        val = repr(float(x))
    return f'<ssv:Parameter name={quoteattr(name)}><ssv:{t} value={quoteattr(val)}/></ssv:Parameter>'
