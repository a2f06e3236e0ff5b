"""What an FMU declares, read through fmpy after the archive checks: its model description (kept
per file), default experiment, optional inputs, and the FMI type tables the block's ports use."""

from __future__ import annotations

import ctypes
import os
import re
from pathlib import Path
from typing import Any

from .. import fmu_archive
from ..errors import FMUFileError


_STATUS2 = {0: "fmi2OK", 1: "fmi2Warning", 2: "fmi2Discard", 3: "fmi2Error", 4: "fmi2Fatal", 5: "fmi2Pending"}
_STATUS3 = {0: "fmi3OK", 1: "fmi3Warning", 2: "fmi3Discard", 3: "fmi3Error", 4: "fmi3Fatal"}
_HEALTH = {2: "discard", 3: "error", 4: "fatal"}   # what a status leaves the instance able to do
_INDEXED = re.compile(r"^(.*)\[(\d+)\]$")
_REAL_TYPES = ("Real", "Float64")     # the fast path's type
_INT_TYPES = ("Integer", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Int64", "UInt64",
              "Enumeration")
# Port types other than Real: the FMI get/set function family and the C type of its values. Their
# values are converted at the port: to float on the way out, and on the way in rounded to the
# nearest integer (integers) or compared with 0 (Boolean: any non-zero value is true).
_API2 = {"Real": ("Real", ctypes.c_double), "Integer": ("Integer", ctypes.c_int32),
         "Enumeration": ("Integer", ctypes.c_int32), "Boolean": ("Boolean", ctypes.c_int)}
_API3 = {"Float64": ("Float64", ctypes.c_double), "Float32": ("Float32", ctypes.c_float),
         "Int8": ("Int8", ctypes.c_int8), "UInt8": ("UInt8", ctypes.c_uint8),
         "Int16": ("Int16", ctypes.c_int16), "UInt16": ("UInt16", ctypes.c_uint16),
         "Int32": ("Int32", ctypes.c_int32), "UInt32": ("UInt32", ctypes.c_uint32),
         "Int64": ("Int64", ctypes.c_int64), "UInt64": ("UInt64", ctypes.c_uint64),
         "Enumeration": ("Int64", ctypes.c_int64), "Boolean": ("Boolean", ctypes.c_bool)}


def check_archive(path: Path) -> list[str]:
    """Refuse a path that is not a regular file of bounded size, a file that is not an FMU, or an
    unsafe archive (see :mod:`cosim.fmu_archive`); returns the archive's entry names."""
    return fmu_archive.check(path)


def read_description(path: Path):
    """The FMU's model description (fmpy), after the archive checks."""
    return _checked(path)[1]


def _checked(path: Path) -> tuple[list[str], Any]:
    """The archive's entry names (after its checks) and its model description, kept for the same
    file (path, size, times, inode): a run reads each FMU more than once, some 3 ms each."""
    try:
        st = os.stat(path)
        key = (os.fspath(path), st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino)
    except (OSError, ValueError):   # the checks below say what is wrong with the path
        key = None
    got = _CHECKED.get(key) if key is not None else None
    if got is None:
        got = (check_archive(path), _parse_description(path))
        if key is not None:
            _CHECKED[key] = got
    return got


_CHECKED: dict[tuple, tuple[list[str], Any]] = {}


def _parse_description(path: Path):
    import fmpy
    try:
        return fmpy.read_model_description(str(path), validate=False)
    except Exception as exc:  # fmpy raises plain exceptions for broken XML
        raise FMUFileError(f"{path}: cannot read modelDescription.xml: {exc}") from None


def _annotated_optional(path: Path) -> frozenset[str]:
    """The inputs that the FMU's own vendor annotation (tool ``cosim``, written by
    :mod:`cosim.fmu_build` for ``optional = true`` in model.toml) lets a master leave unconnected,
    e.g. a disturbance input with start value 0. Other FMUs have none."""
    import xml.etree.ElementTree as ET
    import zipfile
    try:
        with zipfile.ZipFile(path) as z:
            root = ET.fromstring(z.read("modelDescription.xml"))
    except Exception:   # unreadable archives are reported by the checks that read them first
        return frozenset()
    names: set[str] = set()
    for q in ("VendorAnnotations/Tool[@name='cosim']/OptionalInputs",        # FMI 2.0
              "Annotations/Annotation[@type='cosim']/OptionalInputs"):       # FMI 3.0
        for el in root.iterfind(q):
            names.update(el.get("names", "").split())
    return frozenset(names)


def default_experiment(path: str | Path) -> dict[str, float]:
    """The FMU's DefaultExperiment as {"t_start", "t_end", "step"} (only the attributes it gives)."""
    return experiment_of(read_description(Path(path)))


def experiment_of(md) -> dict[str, float]:
    """The DefaultExperiment of a model description, as :func:`default_experiment` gives it."""
    de = md.defaultExperiment
    out: dict[str, float] = {}
    for key, attr in (("t_start", "startTime"), ("t_end", "stopTime"), ("step", "stepSize")):
        v = getattr(de, attr, None) if de is not None else None
        if v is not None:
            out[key] = float(v)
    return out


def _unit(v) -> str:
    if getattr(v, "unit", None):
        return v.unit
    dt = getattr(v, "declaredType", None)
    return getattr(dt, "unit", None) or ""


def is_relative(v) -> bool:
    """FMI ``relativeQuantity`` of a variable, else of its declared type: a difference (10 degC
    of change are 10 K), converted without the units' offsets."""
    if getattr(v, "relativeQuantity", None) is not None:
        return bool(v.relativeQuantity)
    return bool(getattr(getattr(v, "declaredType", None), "relativeQuantity", False))


def _variable_size(v) -> bool:
    return any(d.start is None for d in (getattr(v, "dimensions", None) or []))


def _size(v) -> int:
    n = 1
    for d in getattr(v, "dimensions", None) or []:
        if d.start is None:
            ref = d.variable.name if getattr(d, "variable", None) is not None else d.valueReference
            raise FMUFileError(f"variable '{v.name}' is a variable-size array (its dimension is the "
                               f"structural parameter '{ref}'); variable-size arrays are not supported")
        n *= int(d.start)
    return n

