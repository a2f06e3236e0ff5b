"""Reading an SSP: the archive (or an .ssd beside its resources/) checked and unpacked, the SSD
read and validated by fmpy's SSP module, and what that module does not read taken from the same
XML (fmpy 0.3.32: the DefaultExperiment and our step annotation on it, a component's
``implementation``, connector types and units, a connection's ``ssc:LinearTransformation`` and ``suppressUnitConversion``, the top system's
FixedStepMaster step), with every feature this importer does not take refused by name.
"""

from __future__ import annotations

import io
import math
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

from .. import fmu_archive, limits
from ..errors import FMUFileError, ScenarioError, UserError

SSD = "SystemStructure.ssd"
NS = {"ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
      "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
      "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
      "ssm": "http://ssp-standard.org/SSP1/SystemStructureParameterMapping"}
MAX_SIDE_FILES = 1000        # .ssv/.ssm files gathered beside an .ssd
# SSP 1.0 has no communication step: ours is an annotation of the DefaultExperiment,
# <ssc:Annotation type="org.cosim.simulation"><cosim:Simulation step="0.001"/></ssc:Annotation>
STEP_ANNOTATION = "org.cosim.simulation"
STEP_NS = "urn:cosim:simulation"
TYPES = ("Real", "Integer", "Boolean", "String", "Enumeration", "Binary")


def family(fmi_type: str) -> str:
    """The SSP 1.0 type of an FMI 2.0 or 3.0 variable type: Float64 -> Real, UInt8 -> Integer;
    Boolean, String, Enumeration, Binary as they are."""
    if fmi_type.startswith("Float"):
        return "Real"
    if fmi_type.startswith(("Int", "UInt")):
        return "Integer"
    return fmi_type


def var_size(v) -> int | None:
    """The elements of an fmpy model variable (an FMI 3.0 array: the product of its dimensions),
    None for a variable-size array (a dimension given by a structural parameter)."""
    dims = getattr(v, "dimensions", None) or []
    if any(d.start is None for d in dims):
        return None
    return math.prod(int(d.start) for d in dims)


@dataclass
class Source:
    file: str                 # what messages name: the .ssp or the .ssd
    root: Path                # the folder the SSD's relative URIs resolve against
    archive: object           # what fmpy's readers open as a ZIP (a path, or bytes in memory)
    text: str                 # the SSD's XML


@dataclass
class Extras:
    """What fmpy's SSD reader leaves out, by element path ("motor/gear"; "" is the top system)."""
    implementation: dict[str, str] = field(default_factory=dict)
    connector: dict[tuple[str, str], tuple[str | None, str]] = field(default_factory=dict)  # (type, unit)
    transform: dict[tuple[str, int], tuple[float, float, bool]] = field(default_factory=dict)
    start: float | None = None
    stop: float | None = None
    step: float | None = None


def err(src: Source | str, msg: str, where: str | None = None) -> ScenarioError:
    return ScenarioError(msg, file=src if isinstance(src, str) else src.file, field=where)


def open_source(path: str | Path) -> Source:
    """An .ssp is unpacked once per content into the FMU cache; an .ssd is read where it is, its
    .ssv and .ssm files put into an archive in memory for fmpy's readers."""
    p = Path(path)
    f = str(p)
    if not p.exists():
        raise err(f, "no such file")
    if p.suffix.lower() == ".ssp":
        try:
            root = fmu_archive.unpack(p, required=SSD)
        except (FMUFileError, UserError) as exc:
            raise err(f, str(exc).removeprefix(f"{p}: ")) from None
        text = _text(root / SSD, f)
        return Source(f, root, str(p), text)
    if p.is_dir():
        raise err(f, "is a folder, expected an .ssp archive or an .ssd file")
    text = _text(p, f)
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr(SSD, text)
        n = 0
        for side in sorted(p.parent.rglob("*")):
            if side.suffix.lower() in (".ssv", ".ssm", ".ssb") and side.is_file():
                n += 1
                if n > MAX_SIDE_FILES:
                    raise err(f, f"more than {MAX_SIDE_FILES} .ssv/.ssm files beside the .ssd")
                z.writestr(side.relative_to(p.parent).as_posix(), _text(side, str(side)))
    return Source(f, p.parent, buf, text)


def _text(p: Path, f: str) -> str:
    try:
        with limits.open_regular(p, "an SSP file", limits.MAX_SCENARIO_BYTES * 16) as fh:
            return fh.read().decode("utf-8")
    except UserError as exc:
        raise err(f, str(exc)) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise err(f, f"cannot read {p.name}: {exc}") from None


def read_ssd(src: Source):
    """fmpy's reading of the SSD (schema-validated; its .ssv and .ssm files too)."""
    from fmpy.ssp import ssd as fssd
    try:
        return fssd.read_ssd(_archive(src), validate=True)
    except KeyError as exc:     # a parameter source the archive does not hold
        raise err(src, f"a file the SSD refers to is not in the SSP: {exc}") from None
    except Exception as exc:    # fmpy raises plain exceptions for XML and schema errors
        msg = " ".join(str(exc).split())
        raise err(src, f"not a valid SSP 1.0 system structure: {msg[:400]}") from None


def _archive(src: Source):
    if isinstance(src.archive, io.BytesIO):
        src.archive.seek(0)
    return src.archive


def extras(src: Source) -> Extras:
    """Read what fmpy does not, and refuse what we do not support, naming the element."""
    from lxml import etree
    root = etree.fromstring(src.text.encode())
    ex = Extras()
    de = root.find("ssd:DefaultExperiment", NS)
    if de is not None:
        ex.start = _float(de.get("startTime"), src, "DefaultExperiment.startTime")
        ex.stop = _float(de.get("stopTime"), src, "DefaultExperiment.stopTime")
        for a in de.iterfind("ssd:Annotations/ssc:Annotation", NS):
            if a.get("type") == STEP_ANNOTATION and len(a):
                ex.step = _float(a[0].get("step"), src, f"DefaultExperiment annotation {STEP_ANNOTATION}")
    top = root.find("ssd:System", NS)
    fsm = top.find("ssd:SimulationInformation/ssd:FixedStepMaster", NS) if top is not None else None
    if fsm is not None:
        ex.step = _float(fsm.get("stepSize"), src, "SimulationInformation.FixedStepMaster.stepSize")
    for u in root.iterfind("ssd:Enumerations", NS):
        raise err(src, "enumerations (ssd:Enumerations) are not supported")
    if top is not None:
        _system(top, "", src, ex)
    return ex


def _float(v, src, where) -> float | None:
    if v is None:
        return None
    try:
        return float(v)
    except ValueError:
        raise err(src, f"expected a number, got {v!r}", where) from None


def _system(el, path: str, src: Source, ex: Extras) -> None:
    where = f"system {path or el.get('name')}"
    if el.find("ssd:SignalDictionaries", NS) is not None:
        raise err(src, "signal dictionaries (ssd:SignalDictionaries) are not supported", where)
    if el.find("ssd:Elements/ssd:SignalDictionaryReference", NS) is not None:
        raise err(src, "signal dictionary references (ssd:SignalDictionaryReference) are not supported",
                  where)
    _connectors(el, path, src, ex)
    _bindings(el, src, where)
    for c in el.iterfind("ssd:Elements/ssd:Component", NS):
        cp = f"{path}/{c.get('name')}" if path else c.get("name")
        ex.implementation[cp] = c.get("implementation", "any")
        _connectors(c, cp, src, ex)
        _bindings(c, src, f"component {cp}")
    for i, c in enumerate(el.iterfind("ssd:Connections/ssd:Connection", NS)):
        lt = c.find("ssc:LinearTransformation", NS)
        if lt is None:
            lt = c.find("ssd:LinearTransformation", NS)   # as fmpy reads it
        for other in ("BooleanMappingTransformation", "IntegerMappingTransformation",
                      "EnumerationMappingTransformation"):
            if c.find(f"ssc:{other}", NS) is not None:
                raise err(src, f"{other} is not supported (only LinearTransformation)",
                          f"{where}, connection {_conn_name(c)}")
        factor = _float(lt.get("factor", "1"), src, f"{where}, connection {_conn_name(c)}") if lt is not None else 1.0
        offset = _float(lt.get("offset", "0"), src, f"{where}, connection {_conn_name(c)}") if lt is not None else 0.0
        suppress = c.get("suppressUnitConversion", "false") in ("true", "1")
        ex.transform[(path, i)] = (factor, offset, suppress)
    for s in el.iterfind("ssd:Elements/ssd:System", NS):
        _system(s, f"{path}/{s.get('name')}" if path else s.get("name"), src, ex)


def _conn_name(c) -> str:
    a = ".".join(x for x in (c.get("startElement"), c.get("startConnector")) if x)
    b = ".".join(x for x in (c.get("endElement"), c.get("endConnector")) if x)
    return f"{a} -> {b}"


def _connectors(el, path: str, src: Source, ex: Extras) -> None:
    for c in el.iterfind("ssd:Connectors/ssd:Connector", NS):
        typ, unit = None, ""
        for t in TYPES:
            te = c.find(f"ssc:{t}", NS)
            if te is not None:
                typ, unit = t, te.get("unit", "") or ""
        if typ in ("Enumeration", "Binary"):
            raise err(src, f"connector '{c.get('name')}' is of type {typ}, which is not supported",
                      f"element {path}")
        ex.connector[(path, c.get("name"))] = (typ, unit)


def _bindings(el, src: Source, where: str) -> None:
    for b in el.iterfind("ssd:ParameterBindings/ssd:ParameterBinding", NS):
        if b.get("sourceBase", "SSD") != "SSD":
            raise err(src, "a parameter binding with sourceBase = 'component' is not supported", where)
        t = b.get("type", "application/x-ssp-parameter-set")
        if t != "application/x-ssp-parameter-set":
            raise err(src, f"parameter source type '{t}' is not supported "
                           "(only application/x-ssp-parameter-set)", where)
        src_uri = b.get("source")
        if src_uri is not None and ("://" in src_uri or src_uri.startswith("/") or ".." in src_uri.split("/")):
            raise err(src, f"parameter source '{src_uri}': only relative paths inside the SSP are supported",
                      where)
        for m in b.iterfind("ssd:ParameterMapping", NS):
            if m.get("source") is None:
                raise err(src, "an inline parameter mapping is not supported (give it as an .ssm file "
                               "with source = ...)", where)
            if m.get("type", "application/x-ssp-parameter-mapping") != "application/x-ssp-parameter-mapping":
                raise err(src, f"parameter mapping type '{m.get('type')}' is not supported", where)
