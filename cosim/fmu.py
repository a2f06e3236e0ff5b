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
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from . import fmu_archive
from .block import Block, Port
from .errors import FMUError, FMUFileError, ScenarioError

_STATUS2 = {0: "fmi2OK", 1: "fmi2Warning", 2: "fmi2Discard", 3: "fmi2Error", 4: "fmi2Fatal", 5: "fmi2Pending"}
_STATUS3 = {0: "fmi3OK", 1: "fmi3Warning", 2: "fmi3Discard", 3: "fmi3Error", 4: "fmi3Fatal"}
_INDEXED = re.compile(r"^(.*)\[(\d+)\]$")
_REAL_TYPES = ("Real", "Float64")     # port types: what the fast path gets and sets
_INT_TYPES = ("Integer", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Int64", "UInt64",
              "Enumeration")


def check_archive(path: Path) -> list[str]:
    """Refuse a path that is not a regular file of bounded size, a file that is not an FMU, or an
    unsafe archive (see :mod:`cosim.fmu_archive`); returns the archive's entry names."""
    return fmu_archive.check(path)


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
        names = check_archive(self.path)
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
        fmu_archive.check_binary(self.path, names, self.fmi_version, md.coSimulation.modelIdentifier)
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
                                           f"ports must be Real (FMI 2.0) or Float64 (FMI 3.0)")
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
        self.feedthrough = {p.name: tuple(sorted(dep.get(p.name, ()))) for p in self.outputs}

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
            where = f"{self._where}.params.{key}"
            for v in vs:
                if v.causality == "output" or v.variability == "constant":
                    raise ScenarioError(f"'{v.name}' is a{'n' if v.causality == 'output' else ''} "
                                        f"{v.causality if v.causality == 'output' else 'constant'}; "
                                        f"it cannot be set", file=self._file, field=where)
                if v.type in _REAL_TYPES + ("Float32",):
                    ok, want = all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in vals), "a number"
                elif v.type in _INT_TYPES:
                    ok, want = all(isinstance(x, int) and not isinstance(x, bool) for x in vals), "an integer"
                elif v.type == "Boolean":
                    ok, want = all(isinstance(x, bool) for x in vals), "true or false"
                elif v.type == "String":
                    ok, want = all(isinstance(x, str) for x in vals), "a string"
                else:
                    ok, want = False, f"a type this framework can set (not {v.type})"
                if not ok:
                    raise ScenarioError(f"'{v.name}' is {v.type}: expected {want}"
                                        f"{' per entry' if len(vals) > 1 else ''}, got {value!r}",
                                        file=self._file, field=where)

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
                elif t == "Float32":
                    fmu.setFloat32(vr, [float(x) for x in chunk])
                elif t in _INT_TYPES:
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
            self._unzipdir = str(fmu_archive.unpack(self.path))  # shared, once per content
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
        except Exception as exc:
            if fn != "load binary" and not isinstance(exc, OSError):
                self.close()
                raise self._error(exc, fn) from None
            msg = str(exc).replace(self._unzipdir or "\0", f"{self.path.name}!")  # not the cache path
            self.close()
            raise FMUFileError(f"{self.path}: cannot load the FMU's binary for this platform: {msg}",
                               block=self.name, function=fn) from None
        try:
            self._bind_fast_calls()
            self.refresh(t0)  # feedthrough outputs are published at the first io()
        except BaseException:
            self.close()
            raise

    def _bind_fast_calls(self) -> None:
        """Bind refresh/io/advance as closures over preallocated ctypes buffers.

        The FMI functions are called through prototypes taking plain addresses (c_void_p), which
        ctypes converts faster than the typed pointers fmpy declares; the buffers are allocated
        once, and each port is a slice of one buffer.
        """
        v2 = self.fmi_version == 2
        lib = self._fmu.dll
        P = ctypes.c_void_p
        names = ("fmi2GetReal", "fmi2SetReal", "fmi2DoStep") if v2 else (
            "fmi3GetFloat64", "fmi3SetFloat64", "fmi3DoStep")

        def proto(fname, *argtypes):
            addr = ctypes.cast(getattr(lib, fname), P).value
            return ctypes.CFUNCTYPE(ctypes.c_int, *argtypes)(addr)

        if v2:
            get_f = proto(names[0], P, P, ctypes.c_size_t, P)
            set_f = proto(names[1], P, P, ctypes.c_size_t, P)
            step_f = proto(names[2], P, ctypes.c_double, ctypes.c_double, ctypes.c_int)
        else:
            get_f = proto(names[0], P, P, ctypes.c_size_t, P, ctypes.c_size_t)
            set_f = proto(names[1], P, P, ctypes.c_size_t, P, ctypes.c_size_t)
            step_f = proto(names[2], P, ctypes.c_double, ctypes.c_double, ctypes.c_bool, P, P, P, P)
        self._protos = (get_f, set_f, step_f)  # keep alive
        c = self._fmu.component
        c = c if isinstance(c, int) else ctypes.cast(c, P).value
        status = _STATUS2 if v2 else _STATUS3
        block = self.name

        def fail(function, st, t):
            raise FMUError("the FMU reported an error (its log messages, if any, are printed above)", block=block,
                           function=function, status=status.get(st, str(st)), time=t)

        def buffers(kind, ports, idx):
            vrs, sizes = [], []
            for i in idx:
                for v in self._port_vars[f"{kind}:{ports[i].name}"]:
                    vrs.append(v.valueReference)  # an FMI 3.0 array: one reference, many values
                sizes.append(ports[i].size)
            total = sum(sizes)
            vr_arr = (ctypes.c_uint32 * max(len(vrs), 1))(*vrs)
            val_arr = (ctypes.c_double * max(total, 1))()
            np_all = np.ctypeslib.as_array(val_arr)[:total]
            views, k = [], 0
            for n in sizes:
                views.append(np_all[k:k + n])
                k += n
            self._keep = getattr(self, "_keep", []) + [vr_arr, val_arr]
            return ctypes.addressof(vr_arr), len(vrs), ctypes.addressof(val_arr), total, np_all, views

        vals = self._vals

        def getter(idx, fname):
            vr, nvr, val, n, _, views = buffers("output", self.outputs, idx)
            pairs = list(zip([self._out_slots[i] for i in idx], views))
            if not nvr:
                return lambda t: None
            if v2:
                def get(t):
                    st = get_f(c, vr, nvr, val)
                    if st > 1:
                        fail(fname, st, t)
                    for s, view in pairs:
                        vals[s] = view.copy()  # a copy: held values must not change under readers
            else:
                def get(t):
                    st = get_f(c, vr, nvr, val, n)
                    if st > 1:
                        fail(fname, st, t)
                    for s, view in pairs:
                        vals[s] = view.copy()
            return get

        self.refresh = getter(self.state_outputs, names[0])  # type: ignore[method-assign]
        self.refresh.fmi_call = (block, names[0])  # for the watchdog's message (cosim.guard)
        get_ft = getter(self.feedthrough_outputs, names[0])
        has_ft = bool(self.feedthrough_outputs)

        vr_in, nvr_in, val_in, n_in, np_in, in_views = buffers("input", self.inputs, range(len(self.inputs)))
        in_pairs = list(zip(in_views, self._in_slots))
        if nvr_in:
            def io(t):
                for dst, s in in_pairs:
                    dst[:] = vals[s]
                st = set_f(c, vr_in, nvr_in, val_in) if v2 else set_f(c, vr_in, nvr_in, val_in, n_in)
                if st > 1:
                    fail(names[1], st, t)
                if has_ft:
                    get_ft(t)
        else:
            def io(t):
                if has_ft:
                    get_ft(t)
        self.io = io  # type: ignore[method-assign]
        io.fmi_call = (block, names[1] if nvr_in else names[0])

        if v2:
            def advance(t, H):
                st = step_f(c, t, H, 1)
                if st > 1:
                    self._t = t
                    fail(names[2], st, t)
        else:
            flags = [ctypes.c_bool(), ctypes.c_bool(), ctypes.c_bool(), ctypes.c_double()]
            self._keep.extend(flags)
            a1, a2, a3, a4 = (ctypes.addressof(x) for x in flags)

            terminate = flags[1]

            def advance(t, H):
                st = step_f(c, t, H, True, a1, a2, a3, a4)
                if st > 1 or terminate.value:
                    self._t = t
                    if st <= 1:
                        raise FMUError("the FMU asked to terminate the simulation "
                                       "(terminateSimulation = true)", block=block, function=names[2], time=t)
                    fail(names[2], st, t)
        self.advance = advance  # type: ignore[method-assign]
        advance.fmi_call = (block, names[2])

    def refresh(self, t: float) -> None:  # replaced per instance by _bind_fast_calls
        raise FMUError("the FMU is not started", block=self.name, function="refresh")

    def io(self, t: float) -> None:
        raise FMUError("the FMU is not started", block=self.name, function="io")

    def advance(self, t: float, H: float) -> None:
        raise FMUError("the FMU is not started", block=self.name, function="advance")

    def close(self) -> None:
        for k in ("refresh", "io", "advance"):
            self.__dict__.pop(k, None)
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
        self._unzipdir = None  # the unpacked folder is the cache's, shared by runs
