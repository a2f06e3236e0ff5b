"""FMUBlock: an FMU seen by the master like any other block (ports, feedthrough, lifecycle, state)."""

from __future__ import annotations

import ctypes
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from .. import fmu_archive
from ..block import Block, Port
from ..errors import FMUError, FMUFileError, FMULoadError, ScenarioError
from .calls import bind_fast_calls, c_step
from .description import (_API2, _API3, _HEALTH, _INDEXED, _INT_TYPES, _REAL_TYPES, _STATUS2, _STATUS3,
                          _annotated_optional, _checked, _size, _unit, _variable_size, experiment_of,
                          is_relative)


class FMUBlock(Block):
    """An FMU seen by the master like any other block.

    ``params`` maps variable (or port-like vector) names to start values, set before
    initialisation. ``ports`` optionally groups variables into named ports. Inputs of a type other
    than Real/Float64 (Integer, Boolean, Float32, ...) that nothing connects keep the FMU's start
    value (:attr:`optional_inputs`), and so do the inputs that the FMU's ``cosim`` vendor annotation
    marks optional (a disturbance input such as ``tau_ext``); variables that cannot be ports (String, Binary, variable-size
    arrays) are left out unless a port names them, and then refused by name.
    ``fmi_call_logger`` is passed to fmpy (every lifecycle call is logged; the per-step calls
    bypass fmpy and are not).
    """

    kind = "fmu"
    # One ctypes call per step where the FMU allows it (see _bind_step_call); False keeps the
    # three FMI calls of a step separate (the tests compare the two).
    one_call_step: bool = True
    # The interface this block runs (cosim.fmu.me.MEBlock runs "model_exchange").
    interface: str = "co_simulation"

    def __init__(self, name: str, path: str | Path, *, params: dict[str, Any] | None = None,
                 ports: dict[str, list[str]] | None = None, rate: int = 1,
                 where: str | None = None, file: str | None = None, fmi_call_logger=None) -> None:
        super().__init__(name, rate=rate)
        self.path = Path(path)
        self._where = where or f"components.{name}"
        self._file = file
        self._call_logger = fmi_call_logger
        names, md = _checked(self.path)
        self.fmi_version = int(md.fmiVersion.split(".")[0]) if md.fmiVersion[:1].isdigit() else 0
        if self.fmi_version not in (2, 3):
            raise FMUFileError(f"{self.path}: FMI {md.fmiVersion} is not supported (2.0 and 3.0 are)")
        iface = md.coSimulation if self.interface == "co_simulation" else md.modelExchange
        if iface is None and self.interface == "model_exchange":
            raise FMUFileError(f"{self.path}: the FMU has no Model Exchange interface "
                               f"(interface = \"model_exchange\" needs one)")
        if iface is None:
            if getattr(md, "scheduledExecution", None) is not None:
                raise FMUFileError(f"{self.path}: the FMU offers Scheduled Execution (FMI 3.0) and no "
                                   f"Co-Simulation interface; Scheduled Execution is not supported")
            raise FMUFileError(f"{self.path}: the FMU has no Co-Simulation interface "
                               f"(it has Model Exchange only)")
        clocks = [v.name for v in md.modelVariables if v.type == "Clock"]
        if clocks:
            raise FMUFileError(f"{self.path}: the FMU has clocks (Clock variable '{clocks[0]}'); "
                               f"clocks (FMI 3.0 synchronous clocks and event mode) are not supported")
        self.md = md
        self._iface = iface
        fmu_archive.check_binary(self.path, names, self.fmi_version, iface.modelIdentifier)
        self._api = _API2 if self.fmi_version == 2 else _API3
        self._vars = {v.name: v for v in md.modelVariables}
        self._units = None   # UnitDefinitions by name, read when a connection asks (unit_of)
        self.ignored: dict[str, str] = {}   # variable -> why no port uses it
        self.on_start: dict[str, tuple[list, str]] = {}   # input nothing connects -> (start values, unit)
        self._build_ports(ports or {})
        self._params = dict(params or {})
        self._check_params()
        self._fmu = None
        self._unzipdir: str | None = None
        self._instantiated = False
        self._in_init = False       # in initialization mode (between start and finish_start)
        self._initialized = False   # initialization mode left: Terminate is allowed
        self._health = "ok"         # "discard", "error" or "fatal" after such a status
        self._ckpt = None           # the FMU state saved by get_state (one, overwritten)
        self._ckpt_u = None         # and the Real inputs io() had copied, not yet set (see _bind_step_call)
        self._snapshots: list = []   # the FMU states of snapshot() (cosim.Simulation.save), freed at close
        self._in_buffer = np.zeros(0)
        self._t = 0.0

    # ---------- structure ----------
    def _port_type(self, port: str, vs: list, cause: str, explicit: bool) -> str | None:
        """The FMI type shared by a port's variables, or None (with the reason in self.ignored)
        for an automatic port that cannot be one. An explicit port that cannot be one is refused."""
        def refuse(why: str):
            if explicit:
                raise ScenarioError(why, file=self._file, field=f"{self._where}.ports.{port}")
            for v in vs:
                self.ignored[v.name] = why
            return None
        types = {v.type for v in vs}
        if len(types) != 1:
            return refuse(f"a port groups variables of one type, got {', '.join(sorted(types))}")
        t = types.pop()
        if t not in self._api:
            return refuse(f"{cause} '{vs[0].name}' is of type {t}, which cannot be a port (ports are "
                          f"numbers: {', '.join(self._api)})")
        vsize = next((v for v in vs if _variable_size(v)), None)
        if vsize is not None:
            try:
                _size(vsize)
            except FMUFileError as exc:
                return refuse(str(exc))
        return t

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
        self._port_types: dict[str, str] = {}
        ports: dict[str, list[Port]] = {"input": [], "output": []}
        for cause in ("input", "output"):
            for pname, items in groups[cause].items():
                is_explicit = bool(explicit.get(pname))
                if not is_explicit:
                    items.sort(key=lambda iv: iv[0])
                    idx = [i for i, _ in items]
                    if idx != [0] and idx != list(range(1, len(items) + 1)):
                        raise FMUFileError(f"{self.path}: {cause}s {pname}[...] are not numbered 1..{len(items)}")
                vs = [v for _, v in items]
                t = self._port_type(pname, vs, cause, is_explicit)
                if t is None:
                    continue
                units = {_unit(v) for v in vs}
                size = sum(_size(v) for v in vs)
                desc = vs[0].description or ""
                if t not in _REAL_TYPES:
                    desc = f"{desc} ({t}, as float at the port)" if desc else f"{t}, as float at the port"
                ports[cause].append(Port(pname, size, units.pop() if len(units) == 1 else "", desc))
                self._port_vars[f"{cause}:{pname}"] = vs
                self._port_types[f"{cause}:{pname}"] = t
        self.inputs = tuple(ports["input"])
        self.outputs = tuple(ports["output"])
        annotated = _annotated_optional(self.path)
        self.optional_inputs = frozenset(p.name for p in self.inputs
                                         if self._port_types[f"input:{p.name}"] not in _REAL_TYPES
                                         or (p.name in annotated and not explicit.get(p.name)))
        self._set_feedthrough()

    def _set_feedthrough(self) -> None:
        """Direct feedthrough from the model structure, over the inputs that are ports."""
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

    def unit_of(self, unit: str):
        """The FMU's own definition of ``unit`` (its UnitDefinitions), else the unit its name spells."""
        if self._units is None:
            from ..units import fmu_units
            self._units = fmu_units(self.md)
        return self._units.get(unit) or super().unit_of(unit)

    def relative_quantity(self, port: str, output: bool) -> bool:
        vs = self._port_vars.get(f"{'output' if output else 'input'}:{port}", [])
        return bool(vs) and all(is_relative(v) for v in vs)

    def keep_start_values(self, names=None) -> None:
        """``inputs = "start"`` (``names`` None: every input) or ``inputs = { U = "start" }``: these
        inputs, when nothing connects them, keep the FMU's start value (:meth:`drop_inputs`)."""
        where = f"{self._where}.inputs"
        ports = [p.name for p in self.inputs]
        for n in (ports if names is None else names):
            if n not in ports:
                what = ("an output" if self.out_port(n) else "a variable that is not an input port"
                        if n in self._vars else "no such port")
                raise ScenarioError(f"FMU '{self.path.name}' has no input '{n}' ({what}; inputs: "
                                    f"{', '.join(ports) or 'none'})", file=self._file, field=f"{where}.{n}")
            missing = [v.name for v in self._port_vars[f"input:{n}"] if v.start is None]
            if missing:
                raise ScenarioError(f"input '{missing[0]}' of FMU '{self.path.name}' declares no start "
                                    f"value to keep; connect it or give it a value", file=self._file,
                                    field=where if names is None else f"{where}.{n}")
        self.optional_inputs = self.optional_inputs | frozenset(ports if names is None else names)

    def drop_inputs(self, names) -> None:
        """Called by the master for optional inputs that nothing connects: they keep the FMU's
        start value and are no longer ports."""
        names = set(names) & self.optional_inputs
        if not names:
            return
        for n in names:
            vs = self._port_vars.pop(f"input:{n}")
            for v in vs:
                self.ignored[v.name] = "not connected: keeps its start value"
            units = {_unit(v) for v in vs}
            self.on_start[n] = ([v.start for v in vs], units.pop() if len(units) == 1 else "")
            self._port_types.pop(f"input:{n}")
        self.inputs = tuple(p for p in self.inputs if p.name not in names)
        self.optional_inputs = self.optional_inputs - names
        self._set_feedthrough()

    @property
    def default_experiment(self) -> dict[str, float]:
        return experiment_of(self.md)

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
        self._health = _HEALTH.get(status, self._health)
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
        """Instantiate, set the start values and enter initialization mode; publish the outputs
        that depend on no input, as the FMU computes them in initialization mode. The inputs are
        set, and initialization mode left, by :meth:`finish_start`."""
        from fmpy.fmi2 import FMU2Model, FMU2Slave
        from fmpy.fmi3 import FMU3Model, FMU3Slave

        self._t = t0
        fn = "extract"
        try:
            self._unzipdir = str(fmu_archive.unpack(self.path))  # shared, once per content
            me = self.interface == "model_exchange"
            cls = (FMU2Model if me else FMU2Slave) if self.fmi_version == 2 else (FMU3Model if me else FMU3Slave)
            fn = "load binary"
            kw = {"fmiCallLogger": self._call_logger} if self._call_logger else {}
            fmu = cls(guid=self.md.guid if self.fmi_version == 2 else self.md.instantiationToken,
                      unzipDirectory=self._unzipdir,
                      modelIdentifier=self._iface.modelIdentifier, instanceName=self.name, **kw)
            self._fmu = fmu
            fn = ("fmi2Instantiate" if self.fmi_version == 2 else
                  "fmi3InstantiateModelExchange" if me else "fmi3InstantiateCoSimulation")
            fmu.instantiate()
            self._instantiated = True
            fn = "set start values"
            self._set_start(fmu)
            if self.fmi_version == 2:
                fn = "fmi2SetupExperiment"
                fmu.setupExperiment(startTime=t0)
                fn = "fmi2EnterInitializationMode"
                fmu.enterInitializationMode()
            else:
                fn = "fmi3EnterInitializationMode"
                fmu.enterInitializationMode(startTime=t0)
            self._in_init = True
        except FMUFileError as exc:   # the archive does not unpack (a CRC error): by field too
            self.close()
            raise FMULoadError(str(exc), file=self._file, field=f"{self._where}.fmu", block=self.name,
                               function=fn) from None
        except FMUError:
            self.close()
            raise
        except Exception as exc:
            if fn != "load binary" and not isinstance(exc, OSError):
                self.close()
                raise self._error(exc, fn) from None
            msg = str(exc).replace(self._unzipdir or "\0", f"{self.path.name}!")  # not the cache path
            self.close()
            raise FMULoadError(f"{self.path}: cannot load the FMU's binary for this platform: {msg}",
                               file=self._file, field=f"{self._where}.fmu", block=self.name,
                               function=fn) from None
        try:
            self._bind_fast_calls()
            self._fetch(t0)  # the state outputs, computed in initialization mode
        except BaseException:
            self.close()
            raise

    def finish_start(self, t0: float) -> None:
        """Set the inputs (connected values at t0) in initialization mode, leave it, and publish
        the outputs at t0, so that they are computed with those inputs."""
        if not self._in_init:
            return
        fn = "fmi2ExitInitializationMode" if self.fmi_version == 2 else "fmi3ExitInitializationMode"
        try:
            self._set_inputs(t0)
            self._in_init = False
            self._fmu.exitInitializationMode()
            self._initialized = True
        except FMUError:
            self.close()
            raise
        except Exception as exc:
            err = self._error(exc, fn)
            self.close()
            raise err from None
        try:
            self._fetch(t0)  # feedthrough outputs are published at the first io()
        except BaseException:
            self.close()
            raise

    c_step = c_step   # the compiled loop's step (cosim/fmu/calls.py)

    # ---------- state, for the master's rollback ----------
    def rollback_refusal(self) -> str | None:
        if not self._iface.canGetAndSetFMUstate:
            return "its modelDescription.xml does not declare canGetAndSetFMUstate"
        return None

    def get_state(self):
        """Save the FMU state (in the one buffer this block keeps; fmi2GetFMUstate overwrites it)."""
        fmu = self._fmu
        fn = "fmi2GetFMUstate" if self.fmi_version == 2 else "fmi3GetFMUState"
        if self._ckpt is None:
            self._ckpt = ctypes.c_void_p()
        try:
            getattr(fmu, fn)(fmu.component, ctypes.byref(self._ckpt))
        except Exception as exc:
            raise self._error(exc, fn) from None
        self._ckpt_u = self._in_buffer.copy()  # inputs that io() left for the next step call
        return self._ckpt

    def set_state(self, state) -> None:
        fmu = self._fmu
        fn = "fmi2SetFMUstate" if self.fmi_version == 2 else "fmi3SetFMUState"
        try:
            getattr(fmu, fn)(fmu.component, state)
        except Exception as exc:
            raise self._error(exc, fn) from None
        self._health = "ok"
        if self._ckpt_u is not None:
            self._in_buffer[:] = self._ckpt_u
        self._fetch(self._t)  # the restored outputs, in the buffer refresh() publishes

    def snapshot(self):
        """A new FMU state of its own (freed at close) and the inputs held for the next step."""
        fmu = self._fmu
        fn = "fmi2GetFMUstate" if self.fmi_version == 2 else "fmi3GetFMUState"
        state = ctypes.c_void_p()
        try:
            getattr(fmu, fn)(fmu.component, ctypes.byref(state))
        except Exception as exc:
            raise self._error(exc, fn) from None
        self._snapshots.append(state)
        return state, self._in_buffer.copy()

    def restore_snapshot(self, saved) -> None:
        state, u = saved
        ckpt_u, self._ckpt_u = self._ckpt_u, u
        try:
            self.set_state(state)
        finally:
            self._ckpt_u = ckpt_u

    def set_param(self, name: str, value: Any) -> None:
        """Set a tunable parameter (causality parameter, variability tunable) between steps."""
        from ..errors import UserError
        vs = self._param_vars(name)
        tunable = [n for n, v in self._vars.items() if v.causality == "parameter" and v.variability == "tunable"]
        if not vs or any(v.causality != "parameter" or v.variability != "tunable" for v in vs):
            what = "is not a tunable parameter" if vs else "has no parameter"
            raise UserError(f"block '{self.name}' ({self.path.name}) {what} '{name}' (tunable: "
                            f"{', '.join(tunable) or 'none'})")
        n = sum(_size(v) for v in vs)
        x = np.array(value, dtype=float).reshape(-1)
        if x.size != n or not np.isfinite(x).all() or any(v.type not in _REAL_TYPES for v in vs):
            raise UserError(f"block '{self.name}': parameter '{name}' takes {n} finite real value(s), "
                            f"got {value!r}")
        fmu = self._fmu
        fn = "setReal" if self.fmi_version == 2 else "setFloat64"
        try:
            i = 0
            for v in vs:
                k = _size(v)
                getattr(fmu, fn)([v.valueReference], x[i:i + k].tolist())
                i += k
        except Exception as exc:
            raise self._error(exc, f"fmi{self.fmi_version}Set{'Real' if self.fmi_version == 2 else 'Float64'}") from None

    _bind_fast_calls = bind_fast_calls

    def refresh(self, t: float) -> None:  # replaced per instance by _bind_fast_calls
        raise FMUError("the FMU is not started", block=self.name, function="refresh")

    def io(self, t: float) -> None:
        raise FMUError("the FMU is not started", block=self.name, function="io")

    def advance(self, t: float, H: float) -> None:
        raise FMUError("the FMU is not started", block=self.name, function="advance")

    def close(self) -> None:
        """End the instance as the standard allows after what it returned: after Error only
        FreeInstance; after Fatal no call at all (the library stays loaded); otherwise Terminate
        (once initialized) and FreeInstance."""
        for k in ("refresh", "io", "advance"):
            self.__dict__.pop(k, None)
        fmu, self._fmu = self._fmu, None
        health = self._health
        if fmu is not None and health != "fatal":
            if self._instantiated:
                if health in ("ok", "discard"):
                    for st in [self._ckpt, *self._snapshots]:
                        if st is not None and st.value:
                            try:
                                (fmu.freeFMUstate if self.fmi_version == 2 else fmu.freeFMUState)(st)
                            except Exception:
                                pass
                if health in ("ok", "discard") and self._initialized:
                    try:
                        fmu.terminate()
                    except Exception:
                        pass  # freeing is what matters
                try:
                    fmu.freeInstance()   # fmpy's unloads the library too (one dlclose)
                except Exception:
                    pass
            else:
                # One dlclose per load: a second would unload the library that another instance
                # of the same FMU in this process still runs (a segfault at its next call).
                try:
                    fmu.freeLibrary()
                except Exception:
                    pass
        self._instantiated = self._initialized = self._in_init = False
        self._ckpt = None
        self._snapshots = []
        self._unzipdir = None  # the unpacked folder is the cache's, shared by runs
