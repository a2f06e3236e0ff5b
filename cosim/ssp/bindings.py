"""Parameter bindings: the values of an SSP's parameter sets (inline or ``.ssv``), renamed and
transformed by their parameter mappings (``.ssm``), bound to FMU variables.

A binding on a component names the component's variables; one on a system names them by their
path below that system (``gear.ratio``, as the standard writes it), after its ``prefix``.
Bindings of an outer system are applied after those of the elements inside it, so the system
that holds a component has the last word (as the standard lets an integrator override a
supplier's values); within one element, later bindings override earlier ones.
"""

from __future__ import annotations

from typing import Any, Callable

from ..units import UnitMismatch
from .read import Source, err


def collect(ssd, src: Source, comps: dict, has_var: Callable[[str, str], bool],
            units) -> dict[str, dict[str, Any]]:
    """{component path: {variable: value}}; a Real value in its parameter's unit (the SSD's, or
    read from its name) converted to its variable's (``units``: :class:`cosim.ssp.flatten.Units`)."""
    from fmpy.ssp.ssd import System as FS
    found: list[tuple[int, str, object, bool]] = []   # (depth, element path, binding, is a system)

    def walk(el, path: str, depth: int, is_system: bool) -> None:
        for b in el.parameterBindings:
            found.append((depth, path, b, is_system))
        if is_system:
            for child in el.elements:
                p = f"{path}/{child.name}" if path else child.name
                walk(child, p, depth + 1, isinstance(child, FS))

    walk(ssd.system, "", 0, True)
    found.sort(key=lambda x: -x[0])          # innermost first: outer systems override
    out: dict[str, dict[str, Any]] = {p: {} for p in comps}
    for _, path, b, is_system in found:
        where = f"{'system' if is_system else 'component'} {path or ssd.system.name}, parameter binding"
        rename: dict[str, tuple[str, float, float]] = {}
        for m in b.parameterMapping:
            for e in m.mappingEntries:
                t = e.transformation
                rename[e.source] = (e.target, float(getattr(t, "factor", 1.0) or 1.0) if t else 1.0,
                                    float(getattr(t, "offset", 0.0) or 0.0) if t else 0.0)
        for ps in b.parameterValues:
            for prm in ps.parameters:
                name = (b.prefix or "") + prm.name
                target, factor, offset = rename.get(name, (name, 1.0, 0.0))
                comp, var = (path, target) if not is_system else _resolve(path, target, comps, has_var)
                if comp is None:
                    raise err(src, f"parameter '{prm.name}' names no variable of a component"
                                   + (f" (after the mapping: '{target}')" if target != name else ""), where)
                if not has_var(comp, var):
                    raise err(src, f"parameter '{prm.name}': the FMU of component {comp} has no "
                                   f"variable '{var}'", where)
                value = _value(prm, src, where)
                if prm.type == "Real":
                    want = units.of_var(comp, var)
                    if prm.unit and want:
                        try:
                            a, c = units.convert((None, prm.unit), (comp, want), units.relative(comp, var))
                        except UnitMismatch as exc:
                            raise err(src, f"parameter '{prm.name}': {exc}", where) from None
                        value = a * value + c
                    value = factor * value + offset
                out[comp][var] = value
    return out


def _resolve(system: str, name: str, comps: dict, has_var) -> tuple[str | None, str | None]:
    """In system 'motor', 'gear.ratio' -> ('motor/gear', 'ratio'): the component whose path is the
    longest prefix and whose FMU has the rest as a variable (FMU variable names may hold dots)."""
    parts = name.split(".")

    def comp_of(i: int) -> str:
        return "/".join(([system] if system else []) + parts[:i])
    for i in range(len(parts) - 1, 0, -1):
        comp, var = comp_of(i), ".".join(parts[i:])
        if comp in comps and has_var(comp, var):
            return comp, var
    for i in range(len(parts) - 1, 0, -1):   # a component, without that variable: say so
        if comp_of(i) in comps:
            return comp_of(i), ".".join(parts[i:])
    return None, None


def _value(prm, src: Source, where: str) -> Any:
    t, v = prm.type, prm.value
    try:
        if t == "Real":
            return float(v)
        if t == "Integer":
            return int(v)
        if t == "Boolean":
            if v not in ("true", "false", "1", "0"):
                raise ValueError(v)
            return v in ("true", "1")
        if t == "String":
            return str(v)
    except (TypeError, ValueError):
        raise err(src, f"parameter '{prm.name}': {v!r} is not a valid {t}", where) from None
    raise err(src, f"parameter '{prm.name}' is of type {t}, which is not supported", where)
