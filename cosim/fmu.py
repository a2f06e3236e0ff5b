"""FMUs as blocks, through fmpy: FMI 2.0 and FMI 3.0 Co-Simulation from any tool.

Ports are formed from the FMU's inputs and outputs: FMI 2.0 scalars named ``q[1]``, ``q[2]``
become one port ``q`` of size 2; an FMI 3.0 array ``q`` with dimension 2 does too; other scalars are
ports of size 1. A scenario may also group variables explicitly (``ports = { q = ["j1.phi",
"j2.phi"] }``), for FMUs whose tool names things otherwise. Direct feedthrough comes from the
model structure's dependencies (no ``dependencies`` attribute means: depends on every input).

The lifecycle (instantiate, set up, initialisation mode, terminate, free) goes through fmpy, which
raises on a bad status; the per-step calls (set inputs, get outputs, do step) go straight to the
ctypes functions fmpy loaded, with preallocated buffers, so a step costs what the FMI calls cost.
Any status above Warning raises :class:`FMUError` naming the block, the function, the status and
the simulation time.
"""

from __future__ import annotations

import ctypes
import re
import shutil
import tempfile
import zipfile
from collections import defaultdict
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np

from .block import Block, Port
from .errors import FMUError, FMUFileError, ScenarioError

_STATUS2 = {0: "fmi2OK", 1: "fmi2Warning", 2: "fmi2Discard", 3: "fmi2Error", 4: "fmi2Fatal", 5: "fmi2Pending"}
_STATUS3 = {0: "fmi3OK", 1: "fmi3Warning", 2: "fmi3Discard", 3: "fmi3Error", 4: "fmi3Fatal"}
_INDEXED = re.compile(r"^(.*)\[(\d+)\]$")
_REAL_TYPES = ("Real", "Float64", "Float32")


def check_archive(path: Path) -> None:
    """Refuse a file that is not an FMU, or an archive whose entries point outside its folder."""
    if not path.exists():
        raise FMUFileError(f"{path}: no such file")
    if not zipfile.is_zipfile(path):
        raise FMUFileError(f"{path}: not an FMU (an FMU is a ZIP archive with a modelDescription.xml)")
    with zipfile.ZipFile(path) as z:
        names = z.namelist()
        for n in names:
            p = PurePosixPath(n.replace("\\", "/"))
            if p.is_absolute() or ".." in p.parts or (p.parts and p.parts[0].endswith(":")):
                raise FMUFileError(f"{path}: archive entry '{n}' points outside the FMU's folder; refused")
        if "modelDescription.xml" not in names:
            raise FMUFileError(f"{path}: not an FMU: the archive has no modelDescription.xml")


class _Var:
    __slots__ = ("name", "vr", "type", "causality", "unit", "start", "size", "var")

    def __init__(self, name, vr, type_, causality, unit, start, size, var):
        self.name, self.vr, self.type, self.causality = name, vr, type_, causality
        self.unit, self.start, self.size, self.var = unit, start, size, var


def _unit(v) -> str:
    if getattr(v, "unit", None):
        return v.unit
    dt = getattr(v, "declaredType", None)
    return getattr(dt, "unit", None) or ""


def _size(v) -> int:
    dims = getattr(v, "dimensions", None) or []
    n = 1
    for d in dims:
        if d.start is None:
            raise FMUFileError(f"variable '{v.name}' has a variable-size dimension, not supported")
        n *= int(d.start)
    return n


class FMUBlock(Block):
    """An FMU seen by the master like any other block.

    ``params`` maps variable (or port-like vector) names to start values, set before
    initialisation. ``ports`` optionally groups variables into named ports.
    """

    kind = "fmu"

    def __init__(self, name: str, path: str | Path, *, params: dict[str, Any] | None = None,
                 ports: dict[str, list[str]] | None = None, rate: int = 1,
                 where: str | None = None, file: str | None = None) -> None:
        super().__init__(name, rate=rate)
        import fmpy

        self.path = Path(path)
        self._where = where or f"components.{name}"
        self._file = file
        check_archive(self.path)
        try:
            md = fmpy.read_model_description(str(self.path), validate=False)
        except Exception as exc:  # fmpy raises plain exceptions for broken XML
            raise FMUFileError(f"{self.path}: cannot read modelDescription.xml: {exc}") from None
        if md.coSimulation is None:
            raise FMUFileError(f"{self.path}: the FMU has no Co-Simulation interface "
                               f"(Model Exchange only is not supported)")
        self.md = md
        self.fmi_version = int(md.fmiVersion.split(".")[0])
        if self.fmi_version not in (2, 3):
            raise FMUFileError(f"{self.path}: FMI {md.fmiVersion} is not supported (2.0 and 3.0 are)")
        self._vars = {v.name: v for v in md.modelVariables}
        self._build_ports(ports or {})
        self._params = dict(params or {})
        self._check_params()
        self._fmu = None
        self._unzipdir: str | None = None
        self._instantiated = False
        self._t = 0.0

    # ---------- structure ----------
    def _build_ports(self, explicit: dict[str, list[str]]) -> None:
        groups: dict[str, dict[str, list]] = {"input": defaultdict(list), "output": defaultdict(list)}
        claimed: set[str] = set()
        for port, names in explicit.items():
            vs = []
            for n in names:
                v = self._vars.get(n)
                if v is None:
                    raise ScenarioError(f"FMU has no variable '{n}'", file=self._file,
                                        field=f"{self._where}.ports.{port}")
                if v.causality not in ("input", "output"):
                    raise ScenarioError(f"variable '{n}' has causality '{v.causality}'; a port needs "
                                        f"an input or output", file=self._file,
                                        field=f"{self._where}.ports.{port}")
                vs.append(v)
                claimed.add(n)
            causes = {v.causality for v in vs}
            if len(causes) != 1:
                raise ScenarioError("a port groups inputs or outputs, not both", file=self._file,
                                    field=f"{self._where}.ports.{port}")
            groups[causes.pop()][port] = [(0, v) for v in vs]
        for v in self.md.modelVariables:
            if v.causality not in ("input", "output") or v.name in claimed:
                continue
            m = _INDEXED.match(v.name)
            if m:
                groups[v.causality][m.group(1)].append((int(m.group(2)), v))
            else:
                groups[v.causality][v.name].append((0, v))
        self._port_vars: dict[str, list] = {}
        ports: dict[str, list[Port]] = {"input": [], "output": []}
        for cause in ("input", "output"):
            for pname, items in groups[cause].items():
                if not explicit.get(pname):
                    items.sort(key=lambda iv: iv[0])
                    idx = [i for i, _ in items]
                    if idx != [0] and idx != list(range(1, len(items) + 1)):
                        raise FMUFileError(f"{self.path}: {cause}s {pname}[...] are not numbered 1..{len(items)}")
                vs = [v for _, v in items]
                for v in vs:
                    if v.type not in _REAL_TYPES:
                        raise FMUFileError(f"{self.path}: {cause} '{v.name}' is of type {v.type}; "
                                           f"only real-valued ports are supported")
                units = {_unit(v) for v in vs}
                size = sum(_size(v) for v in vs)
                ports[cause].append(Port(pname, size, units.pop() if len(units) == 1 else "",
                                         vs[0].description or ""))
                self._port_vars[f"{cause}:{pname}"] = vs
        self.inputs = tuple(ports["input"])
        self.outputs = tuple(ports["output"])
        # direct feedthrough from the model structure
        in_of_var = {}
        for p in self.inputs:
            for v in self._port_vars[f"input:{p.name}"]:
                in_of_var[id(v)] = p.name
        all_inputs = tuple(p.name for p in self.inputs)
        dep: dict[str, set[str]] = {}
        for u in self.md.outputs:
            pname = next((p.name for p in self.outputs
                          if any(v is u.variable for v in self._port_vars[f"output:{p.name}"])), None)
            if pname is None:
                continue
            d = dep.setdefault(pname, set())
            if u.dependencies is None:
                d.update(all_inputs)
            else:
                d.update(in_of_var[id(v)] for v in u.dependencies if id(v) in in_of_var)
        self.feedthrough = {k: tuple(sorted(v)) for k, v in dep.items() if v}

    def _check_params(self) -> None:
        for key, value in self._params.items():
            vs = self._param_vars(key)
            if vs is None:
                raise ScenarioError(f"FMU '{self.path.name}' has no variable or vector '{key}'",
                                    file=self._file, field=f"{self._where}.params.{key}")
            n = sum(_size(v) for v in vs)
            vals = value if isinstance(value, list) else [value]
            if len(vals) != n:
                raise ScenarioError(f"'{key}' has {n} entries, got {len(vals)}", file=self._file,
                                    field=f"{self._where}.params.{key}")
            for v in vs:
                if v.causality == "output" or v.variability == "constant":
                    raise ScenarioError(f"'{v.name}' is a{'n' if v.causality == 'output' else ''} "
                                        f"{v.causality if v.causality == 'output' else 'constant'}; "
                                        f"it cannot be set", file=self._file, field=f"{self._where}.params.{key}")

    def _param_vars(self, key: str):
        if key in self._vars:
            return [self._vars[key]]
        vs = [v for n, v in self._vars.items() if (m := _INDEXED.match(n)) and m.group(1) == key]
        if vs:
            vs.sort(key=lambda v: int(_INDEXED.match(v.name).group(2)))
            return vs
        return None

    # ---------- lifecycle ----------
    def _error(self, exc: Exception, function: str) -> FMUError:
        status = getattr(exc, "status", None)
        table = _STATUS2 if self.fmi_version == 2 else _STATUS3
        return FMUError(str(exc) or "call failed", block=self.name, function=function,
                        status=table.get(status, str(status)) if status is not None else None, time=self._t)

    def _set_start(self, fmu) -> None:
        for key, value in self._params.items():
            vals = value if isinstance(value, list) else [value]
            i = 0
            for v in self._param_vars(key):
                n = _size(v)
                chunk, i = vals[i:i + n], i + n
                vr = [v.valueReference]
                t = v.type
                if t in _REAL_TYPES:
                    (fmu.setReal(vr, [float(x) for x in chunk]) if self.fmi_version == 2
                     else fmu.setFloat64(vr, [float(x) for x in chunk]))
                elif t in ("Integer", "Int32", "Int64", "Int16", "Int8", "UInt32", "UInt64", "Enumeration"):
                    if self.fmi_version == 2:
                        fmu.setInteger(vr, [int(x) for x in chunk])
                    else:
                        getattr(fmu, f"set{t if t != 'Enumeration' else 'Int64'}")(vr, [int(x) for x in chunk])
                elif t == "Boolean":
                    fmu.setBoolean(vr, [bool(x) for x in chunk])
                elif t == "String":
                    fmu.setString(vr, [str(x) for x in chunk])
                else:
                    raise FMUFileError(f"{self.path}: cannot set '{v.name}' of type {t}")

    def start(self, t0: float) -> None:
        import fmpy
        from fmpy.fmi2 import FMU2Slave
        from fmpy.fmi3 import FMU3Slave

        self._t = t0
        fn = "extract"
        try:
            self._unzipdir = tempfile.mkdtemp(prefix=f"cosim-{self.name}-")
            fmpy.extract(str(self.path), self._unzipdir)
            cls = FMU2Slave if self.fmi_version == 2 else FMU3Slave
            fn = "load binary"
            fmu = cls(guid=self.md.guid if self.fmi_version == 2 else self.md.instantiationToken,
                      unzipDirectory=self._unzipdir,
                      modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=self.name)
            self._fmu = fmu
            fn = "fmi2Instantiate" if self.fmi_version == 2 else "fmi3InstantiateCoSimulation"
            fmu.instantiate()
            self._instantiated = True
            fn = "set start values"
            self._set_start(fmu)
            if self.fmi_version == 2:
                fn = "fmi2SetupExperiment"
                fmu.setupExperiment(startTime=t0)
                fn = "fmi2EnterInitializationMode"
                fmu.enterInitializationMode()
                fn = "fmi2ExitInitializationMode"
                fmu.exitInitializationMode()
            else:
                fn = "fmi3EnterInitializationMode"
                fmu.enterInitializationMode(startTime=t0)
                fn = "fmi3ExitInitializationMode"
                fmu.exitInitializationMode()
        except FMUError:
            self.close()
            raise
        except OSError as exc:
            self.close()
            raise FMUFileError(f"{self.path}: cannot load the FMU's binary for this platform: {exc}",
                               block=self.name, function=fn) from None
        except Exception as exc:
            self.close()
            raise self._error(exc, fn) from None
        self._bind_fast_calls()
        self.refresh(t0)
        # feedthrough outputs are published at the first io()

    def _bind_fast_calls(self) -> None:
        f = self._fmu._functions
        c = self._fmu.component
        v2 = self.fmi_version == 2
        self._c = c
        self._doStep = f["fmi2DoStep" if v2 else "fmi3DoStep"]
        self._getF = f["fmi2GetReal" if v2 else "fmi3GetFloat64"]
        self._setF = f["fmi2SetReal" if v2 else "fmi3SetFloat64"]
        self._status = _STATUS2 if v2 else _STATUS3

        def buffers(kind, ports, idx):
            vrs, views = [], []
            total = sum(ports[i].size for i in idx)
            vr_arr = (ctypes.c_uint32 * max(total, 1))()
            val_arr = (ctypes.c_double * max(total, 1))()
            np_all = np.ctypeslib.as_array(val_arr)[:total]
            k = 0
            for i in idx:
                p = ports[i]
                for v in self._port_vars[f"{kind}:{p.name}"]:
                    vrs.append(v.valueReference)
                views.append(np_all[k:k + p.size])
                k += p.size
            # an FMI 3.0 array has one value reference for all its elements
            for j, vr in enumerate(vrs):
                vr_arr[j] = vr
            return vr_arr, len(vrs), val_arr, total, np_all, views

        ins = tuple(range(len(self.inputs)))
        (self._in_vr, self._in_nvr, self._in_val, self._in_n, self._in_np, _) = buffers("input", self.inputs, ins)
        self._state_idx = self.state_outputs
        self._ft_idx = self.feedthrough_outputs
        (self._so_vr, self._so_nvr, self._so_val, self._so_n, _, so_views) = buffers("output", self.outputs, self._state_idx)
        (self._fo_vr, self._fo_nvr, self._fo_val, self._fo_n, _, fo_views) = buffers("output", self.outputs, self._ft_idx)
        # The published values are copies, so that a held output keeps its value between steps
        # of a slower block and the logger never sees a buffer change under it.
        self._so_slots = [self._out_slots[i] for i in self._state_idx]
        self._fo_slots = [self._out_slots[i] for i in self._ft_idx]
        self._so_views = so_views
        self._fo_views = fo_views
        self._in_offsets = []
        k = 0
        for p in self.inputs:
            self._in_offsets.append((k, k + p.size))
            k += p.size
        if self.fmi_version == 3:
            self._ev = ctypes.c_bool()
            self._term = ctypes.c_bool()
            self._early = ctypes.c_bool()
            self._last = ctypes.c_double()
            self._step_extra = (ctypes.byref(self._ev), ctypes.byref(self._term),
                                ctypes.byref(self._early), ctypes.byref(self._last))
        # inputs: one slice copy per port into the ctypes buffer
        self._in_pairs = [(self._in_np[a:b], s) for (a, b), s in zip(self._in_offsets, self._in_slots)]

    def _fail(self, function: str, status: int, t: float):
        raise FMUError("the FMU reported an error (see its log messages above)", block=self.name,
                       function=function, status=self._status.get(status, str(status)), time=t)

    def _get(self, vr, nvr, val, n, slots, views, t):
        if not nvr:
            return
        if self.fmi_version == 2:
            st = self._getF(self._c, vr, nvr, val)
        else:
            st = self._getF(self._c, vr, nvr, val, n)
        if st > 1:
            self._fail("fmi2GetReal" if self.fmi_version == 2 else "fmi3GetFloat64", st, t)
        vals = self._vals
        for s, view in zip(slots, views):
            vals[s] = view.copy()

    def refresh(self, t: float) -> None:
        self._get(self._so_vr, self._so_nvr, self._so_val, self._so_n, self._so_slots, self._so_views, t)

    def io(self, t: float) -> None:
        if self._in_nvr:
            vals = self._vals
            for dst, s in self._in_pairs:
                dst[:] = vals[s]
            if self.fmi_version == 2:
                st = self._setF(self._c, self._in_vr, self._in_nvr, self._in_val)
            else:
                st = self._setF(self._c, self._in_vr, self._in_nvr, self._in_val, self._in_n)
            if st > 1:
                self._fail("fmi2SetReal" if self.fmi_version == 2 else "fmi3SetFloat64", st, t)
        if self._fo_nvr:
            self._get(self._fo_vr, self._fo_nvr, self._fo_val, self._fo_n, self._fo_slots, self._fo_views, t)

    def advance(self, t: float, H: float) -> None:
        if self.fmi_version == 2:
            st = self._doStep(self._c, t, H, 1)
        else:
            st = self._doStep(self._c, t, H, 1, *self._step_extra)
        if st > 1:
            self._t = t
            self._fail("fmi2DoStep" if self.fmi_version == 2 else "fmi3DoStep", st, t)

    def close(self) -> None:
        fmu, self._fmu = self._fmu, None
        if fmu is not None:
            if self._instantiated:
                try:
                    fmu.terminate()
                except Exception:
                    pass  # an FMU in error state may refuse to terminate; freeing is what matters
                try:
                    fmu.freeInstance()
                except Exception:
                    pass
            self._instantiated = False
            try:
                fmu.freeLibrary()
            except Exception:
                pass
        if self._unzipdir:
            shutil.rmtree(self._unzipdir, ignore_errors=True)
            self._unzipdir = None
