"""An SSP's system tree flattened: every FMU component by its path of names (``motor/gear``), and
every FMU input traced back through the systems' connectors to the FMU output that drives it,
with the linear transformations and unit conversions on the way composed into one
``factor * v + offset``, or to nothing (the input keeps its start value)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path, PurePosixPath

from .. import units as U
from ..fmu.description import _unit, is_relative
from .read import Extras, Source, err

SOURCE_KINDS = ("output", "calculatedParameter")


@dataclass
class Component:
    path: str
    fmu: Path
    obj: object               # fmpy.ssp.ssd.Component
    owner: str                # path of the system that holds it
    implementation: str = "any"   # the SSD's: any, CoSimulation or ModelExchange


@dataclass
class Drive:
    """What an FMU input connector gets: ``factor * (src's value) + offset``."""
    src: tuple[str, str] | None     # (component path, variable), None: nothing drives it
    factor: float = 1.0
    offset: float = 0.0


def components(ssd, src: Source, ex: Extras) -> dict[str, Component]:
    from fmpy.ssp.ssd import Component as FC, System as FS
    out: dict[str, Component] = {}

    def walk(system, path: str) -> None:
        for el in system.elements:
            p = f"{path}/{el.name}" if path else el.name
            bad = next((ch for ch in "./~[] " if ch in (el.name or "")), None)
            if bad is not None or not el.name:
                # a block's name is its path of element names joined by "/"; "." parts a block
                # from its port in a connection and in the results
                raise err(src, f"element name {el.name!r}: expected a name without '{bad}' (a block of "
                               "the run is named by the path of its elements, sub/motor)",
                          f"system {path or system.name}")
            if isinstance(el, FS):
                walk(el, p)
            elif isinstance(el, FC):
                where = f"component {p}"
                typ = el.type or "application/x-fmu-sharedlibrary"
                if typ != "application/x-fmu-sharedlibrary":
                    raise err(src, f"component type '{typ}' is not supported (FMUs only: "
                                   "application/x-fmu-sharedlibrary; a nested SSP is not)", where)
                impl = ex.implementation.get(p, "any")
                if p in out:
                    raise err(src, f"two components have the path '{p}'", where)
                out[p] = Component(p, _resource(el.source, src, where), el, path, impl)

    walk(ssd.system, "")
    if not out:
        raise err(src, "the system has no FMU components")
    return out


def _resource(uri: str | None, src: Source, where: str) -> Path:
    if not uri:
        raise err(src, "a component needs a source (the FMU's path in the SSP)", where)
    pp = PurePosixPath(uri.removeprefix("./"))
    if "://" in uri or uri.startswith("/") or ".." in pp.parts:
        raise err(src, f"source '{uri}': only relative paths inside the SSP are supported", where)
    p = src.root / Path(*pp.parts)
    if not p.is_file():
        raise err(src, f"source '{uri}': the SSP has no such file", where)
    return p


class Units:
    """Where an SSP's unit names are defined: a connector's or a parameter's by the SSD's
    ``ssd:Units``, an FMU variable's by its own FMU's UnitDefinitions (``Block.unit_of``); a name
    that neither defines is read from its spelling (``deg``, ``mN.m``), as for a scenario's ports
    (:mod:`cosim.units`). A unit is named by its scope, the component path or None for the SSD,
    and its name: one name defined two ways in two files is converted by each file's definition,
    as the master converts between two FMUs."""

    def __init__(self, ssd, probes: dict):
        self.ssd = {u.name: U.Unit(u.name, tuple(int(getattr(u, d, 0) or 0) for d in U.DIMS),
                                   float(u.factor), float(u.offset)) for u in ssd.units}
        self.probes = probes     # component path -> its FMU block (not instantiated)

    def of_var(self, comp: str, var: str) -> str:
        """An FMU variable's unit ("" for none)."""
        v = self.probes[comp]._vars.get(var)
        return _unit(v) if v is not None else ""

    def relative(self, comp: str, var: str) -> bool:
        """Whether an FMU variable is a difference (FMI relativeQuantity): converted without offsets."""
        v = self.probes[comp]._vars.get(var)
        return v is not None and is_relative(v)

    def define(self, scope: str | None, name: str) -> U.Unit | None:
        if scope is None:
            return self.ssd.get(name) or U.parse(name)
        return self.probes[scope].unit_of(name)

    def convert(self, src: tuple[str | None, str], dst: tuple[str | None, str],
                relative: bool = False) -> tuple[float, float]:
        """(a, b) with value_dst = a value_src + b between two (scope, name) units; raises
        :class:`cosim.units.UnitMismatch`."""
        a, b = U.conversion(src[1], self.define(*src), dst[1], self.define(*dst))
        return a, 0.0 if relative else b


def drives(ssd, src: Source, ex: Extras, comps: dict[str, Component],
           units: Units) -> tuple[dict[tuple[str, str], Drive], dict[str, Drive]]:
    """{(component, input variable): Drive} for every FMU input a connection reaches (directly or
    through system connectors; a Drive from ("", connector) comes from an input of the top
    system), and {output connector of the top system: Drive}."""
    from fmpy.ssp.ssd import System as FS
    kinds: dict[tuple[str, str], str] = {}      # (element path, connector) -> kind
    systems: dict[str, object] = {}

    def collect(system, path: str) -> None:
        systems[path] = system
        for c in system.connectors:
            kinds[(path, c.name)] = c.kind
        for el in system.elements:
            p = f"{path}/{el.name}" if path else el.name
            if isinstance(el, FS):
                collect(el, p)
            else:
                for c in el.connectors:
                    kinds[(p, c.name)] = c.kind

    collect(ssd.system, "")
    # one edge per connection, from the end that drives to the end that is driven
    incoming: dict[tuple[str, str], tuple[tuple[str, str], int, str]] = {}
    for spath, system in systems.items():
        for i, c in enumerate(system.connections):
            name = f"{c.startElement + '.' if c.startElement else ''}{c.startConnector} -> " \
                   f"{c.endElement + '.' if c.endElement else ''}{c.endConnector}"
            where = f"system {spath or system.name}, connection {name}"
            ends = []
            for el, con in ((c.startElement, c.startConnector), (c.endElement, c.endConnector)):
                node = ((f"{spath}/{el}" if spath else el) if el else spath, con)
                kind = kinds.get(node)
                if kind is None:
                    what = f"element '{el}'" if el else "the system"
                    raise err(src, f"{what} has no connector '{con}'", where)
                if kind in ("parameter", "calculatedParameter"):
                    raise err(src, "parameter connections (calculatedParameter -> parameter) are not "
                                   "supported", where)
                # inside this system, an element's output drives, and so does the system's own input
                ends.append((node, (kind in SOURCE_KINDS) == (el is not None)))
            (a, a_drives), (b, b_drives) = ends
            if a_drives == b_drives:
                raise err(src, f"cannot tell which end drives the other (kinds "
                               f"{kinds[a]} and {kinds[b]})", where)
            s, d = (a, b) if a_drives else (b, a)
            if d in incoming:
                raise err(src, f"connector {'.'.join(x for x in d if x)} is driven twice", where)
            incoming[d] = (s, i, spath)

    def unit(node: tuple[str, str]) -> tuple[str | None, str]:
        """(scope, name) of a connector's unit (:class:`Units`)."""
        declared = ex.connector.get(node, (None, ""))[1]
        if node[0] not in comps:
            return None, declared
        # an FMU reads and writes its variable in the variable's own unit, whatever its connector
        # says; the connector's unit counts where the FMU declares none
        own = units.of_var(node[0], node[1])
        if own and declared:
            try:
                units.convert((None, declared), (node[0], own))
            except U.UnitMismatch as exc:
                raise err(src, f"the connector's unit and its FMU variable's disagree: {exc}",
                          f"component {node[0]}, connector {node[1]}") from None
        return (node[0], own) if own else (None, declared)

    def trace(node: tuple[str, str]) -> Drive:
        chain, cur = [], node
        while cur in incoming and len(chain) <= len(incoming):
            s, i, spath = incoming[cur]
            chain.append((s, cur, i, spath))
            cur = s
        if cur in incoming:
            raise err(src, f"connector {'.'.join(x for x in node if x)} is driven through a cycle of "
                           "connections")
        f, o = 1.0, 0.0
        # a difference (relativeQuantity) at either FMU end: the units' offsets cancel
        rel = any(n[0] in comps and units.relative(*n) for n in (cur, node))
        # A top connector is a port of the SSP as a scenario's component: the master converts
        # between the scenario's port and the FMU variable behind it (cosim.units), so its unit
        # takes no part here (it is not converted twice).
        u = (None, "") if cur[0] == "" else unit(cur)
        for s, d, i, spath in reversed(chain):   # in the direction of the flow
            factor, offset, suppress = ex.transform.get((spath, i), (1.0, 0.0, False))
            ud = (None, "") if d[0] == "" else unit(d)
            if u[1] and ud[1] and not suppress:
                try:
                    a, b = units.convert(u, ud, rel)
                except U.UnitMismatch as exc:
                    raise err(src, f"connection {'.'.join(x for x in s if x)} -> "
                                   f"{'.'.join(x for x in d if x)}: {exc}",
                              f"system {spath or ssd.system.name}") from None
                f, o = a * f, a * o + b
            u = ud if ud[1] else u
            f, o = factor * f, factor * o + offset
        driven = cur[0] in comps and kinds.get(cur) in SOURCE_KINDS
        # the top system's own input: a port of the SSP when it is one component of a scenario
        external = cur[0] == "" and kinds.get(cur) in ("input", "inout")
        return Drive(cur if driven or external else None, f, o)

    out: dict[tuple[str, str], Drive] = {}
    for node, kind in kinds.items():
        if node[0] in comps and kind == "input" and node in incoming:
            out[node] = trace(node)
    top = {node[1]: trace(node) for node, kind in kinds.items()
           if node[0] == "" and kind == "output"}
    return out, top
