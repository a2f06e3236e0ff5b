"""MEBlock: an FMI 2.0 or 3.0 Model Exchange FMU integrated by the master over each communication step.

Ports, parameters, feedthrough and the input/output calls are :class:`FMUBlock`'s; ``advance``
integrates the continuous states from t to t + H, inputs held, by the classical Runge-Kutta method
(``solver = "rk4"``, ``n_substeps`` a step; in C where it can be built, fmus/common/fmi_me.c) or by
CVODE (``solver = "cvode"``, fmpy's SUNDIALS binding, ``rtol``, ``atol``), and does what the
standard asks of an importer within the step (docs/fmi.md, Model Exchange):

- time events (``nextEventTime``): integrated up to them; one at t + H is handled before the step
  returns (the outputs at t + H are those after it);
- state events (an indicator leaving its domain z > 0 or z <= 0): RK4 bisects the substep's length
  from its start state down to ``event_tol`` s and stops just after the crossing; CVODE finds roots;
  an input changed at a communication point that moves an indicator is an event there;
- step events (``CompletedIntegratorStep``) after every RK4 substep and CVODE return, if needed;
- the event iteration to the FMU's fixed point, the states read again;
- terminate requests end the run as a result (status "halted"), naming block, function and time;
- Discard from an integration call (states outside the FMU's domain) is a refused step, which the
  master retakes in substeps.

get/set state save the FMU state with what the integrator keeps between steps (the indicators'
domains, the next time event); CVODE restarts at a saved state and after a restore.
"""

from __future__ import annotations

import ctypes
import math
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import FMUError, HaltedError, StepRejected
from .block import FMUBlock
from .calls import _RK4Call, _rk4_library, bind_me_fast_advance, me_c_step
from .description import _HEALTH, _REAL_TYPES, _STATUS2, _STATUS3

SOLVERS = ("rk4", "cvode")
# The integration settings an ME block takes when a scenario leaves them out (the one place:
# MEBlock, integration_text and the scenario's checks read them here). atol None: rtol times
# each state's nominal, as fmpy's CVodeSolver.
DEFAULTS: dict[str, Any] = {"solver": "rk4", "n_substeps": 10, "rtol": 1e-6, "atol": None}
# MEBlock.events keeps the first MAX_EVENTS events (a long run with a time event a step would
# grow it without bound); n_events counts them all.
MAX_EVENTS = 1000


def integration_text(solver: str = DEFAULTS["solver"], n_substeps: int = DEFAULTS["n_substeps"],
                     rtol: float = DEFAULTS["rtol"], atol: float | None = DEFAULTS["atol"], **_: Any) -> str:
    """How the master integrates an ME block, for ``cosim check``."""
    if solver == "rk4":
        return f"Model Exchange, RK4 in {n_substeps} substep{'s' if n_substeps != 1 else ''} a step"
    return (f"Model Exchange, CVODE, rtol {rtol:g}, atol "
            f"{'rtol times each state' + chr(39) + 's nominal' if atol is None else format(atol, 'g')}")


# fmpy's CVodeSolver applies an input object in its root function; ours are set in io()
_NO_INPUT = type("_NoInput", (), {"apply": staticmethod(lambda *args, **kw: None)})()


class MEBlock(FMUBlock):
    """An FMI 2.0 or 3.0 Model Exchange FMU as a block (see the module's docstring).

    ``events``: the first :data:`MAX_EVENTS` (1000) events of the run, as (time, "time" | "state"
    | "step" | "input"); ``n_events``: how many there were, all counted."""

    interface = "model_exchange"
    one_call_step = False   # the C step helper makes fmi2DoStep calls; ME has none

    def c_step(self):
        return me_c_step(self)
    # RK4 substeps in C (fmus/common/fmi_me.c) where it can be built; False takes them in Python
    # (the tests compare the two)
    c_rk4: bool = True

    def __init__(self, name: str, path: str | Path, *, solver: str = DEFAULTS["solver"],
                 n_substeps: int = DEFAULTS["n_substeps"], rtol: float = DEFAULTS["rtol"],
                 atol: float | None = DEFAULTS["atol"], event_tol: float = 1e-12, **kw: Any) -> None:
        super().__init__(name, path, **kw)
        v2 = self.fmi_version == 2
        # the FMI functions of the two versions that this block names (calls and messages)
        self._fn = dict(zip(("time", "set_x", "get_x", "dx", "z", "nominals", "update", "step"),
                            [f"fmi{self.fmi_version}{n}" for n in (
                                "SetTime", "SetContinuousStates", "GetContinuousStates",
                                "GetDerivatives" if v2 else "GetContinuousStateDerivatives",
                                "GetEventIndicators", "GetNominalsOfContinuousStates",
                                "NewDiscreteStates" if v2 else "UpdateDiscreteStates",
                                "CompletedIntegratorStep")]))
        if solver not in SOLVERS:
            raise ValueError(f"solver must be one of {', '.join(SOLVERS)}, got {solver!r}")
        self.solver = solver
        self.n_substeps = int(n_substeps)
        self.rtol, self.atol, self.event_tol = float(rtol), atol, float(event_tol)
        self.nx = int(self.md.numberOfContinuousStates)
        self.nz = int(self.md.numberOfEventIndicators)
        self.needs_step_call = bool(self._iface.needsCompletedIntegratorStep)
        self.events: list[tuple[float, str]] = []   # the first MAX_EVENTS (see the class)
        self.n_events = 0
        self._x = np.zeros(self.nx)
        self._dx = np.zeros(self.nx)
        self._z = np.zeros(self.nz)
        self._zpos = np.zeros(self.nz, dtype=bool)   # each indicator's domain: z > 0
        self._next_event = math.inf
        self._cvode = None
        self._cvode_stale = True   # CVODE restarts from the FMU's states at the next advance
        self._u_last = None        # the Real inputs of the last CVODE step
        self._H = 0.0              # the step being taken (for a refused one)

    # ---------- the FMI calls of the integration, straight to the library ----------
    @property
    def integration(self) -> str:
        return integration_text(self.solver, self.n_substeps, self.rtol, self.atol)

    def _bind_me_calls(self) -> None:
        lib, P, N = self._fmu.dll, ctypes.c_void_p, ctypes.c_size_t
        c = self._fmu.component
        c = c if isinstance(c, int) else ctypes.cast(c, P).value
        self._me_protos = []

        def proto(fname, *argtypes):
            f = ctypes.CFUNCTYPE(ctypes.c_int, P, *argtypes)(ctypes.cast(getattr(lib, fname), P).value)
            self._me_protos.append(f)

            def call(*args):
                st = f(c, *args)
                if st == 2:
                    self._refused(fname, st)
                if st > 1:
                    self._health = _HEALTH.get(st, self._health)
                    raise FMUError("the FMU reported an error (its log messages, if any, are printed "
                                   "above)", block=self.name, function=fname,
                                   status=table.get(st, str(st)), time=self._t)
            return call

        table = _STATUS2 if self.fmi_version == 2 else _STATUS3
        fn = self._fn
        self._c_set_time = proto(fn["time"], ctypes.c_double)
        self._c_set_x = proto(fn["set_x"], P, N)
        self._c_get_x = proto(fn["get_x"], P, N)
        self._c_get_dx = proto(fn["dx"], P, N)
        self._c_get_z = proto(fn["z"], P, N)
        self._c_nominals = proto(fn["nominals"], P, N)
        self._px, self._pdx, self._pz = (a.ctypes.data for a in (self._x, self._dx, self._z))
        self._rk4_c = None
        lib = _rk4_library() if self.c_rk4 and self.solver == "rk4" else None
        if lib is not None:
            addr = lambda n: ctypes.cast(getattr(self._fmu.dll, n), P).value
            self._rk4_work = np.zeros(6 * self.nx)
            self._rk4_x0 = np.zeros(self.nx)
            self._rk4_zpos = np.zeros(self.nz, dtype=np.uint8)
            call = _RK4Call(addr(fn["time"]), addr(fn["set_x"]), addr(fn["dx"]), addr(fn["z"]),
                            addr(fn["step"]) if self.needs_step_call else None, c,
                            int(self.fmi_version == 3), self.nx, self.nz, self._px,
                            self._rk4_work.ctypes.data, self._pz, self._rk4_zpos.ctypes.data,
                            0, 0, 0.0, 0.0, self._rk4_x0.ctypes.data)
            pre, real = ("fmi2", "Real") if self.fmi_version == 2 else ("fmi3", "Float64")
            self._rk4_c = (lib.cosim_me_rk4, call, ctypes.addressof(call), table,
                           [fn["time"], fn["set_x"], fn["dx"], fn["z"], fn["step"], f"{pre}Set{real}",
                            f"{pre}Get{real}"])

    def _f(self, t: float, x: np.ndarray) -> np.ndarray:
        """The derivatives at (t, x), with the inputs held."""
        self._c_set_time(t)
        self._c_set_x(x.ctypes.data, self.nx)
        self._c_get_dx(self._pdx, self.nx)
        return self._dx.copy()

    def _set(self, t: float, x: np.ndarray) -> None:
        self._t = t
        self._c_set_time(t)
        if self.nx:
            self._x[:] = x
            self._c_set_x(self._px, self.nx)

    def _indicators(self) -> np.ndarray:
        self.nz and self._c_get_z(self._pz, self.nz)
        return self._z > 0

    def _read_x(self) -> None:
        self.nx and self._c_get_x(self._px, self.nx)

    # ---------- lifecycle ----------
    def start(self, t0: float) -> None:
        """FMUBlock's start (instantiate, start values, initialization mode), then this block's
        integration calls and advance in place of the Co-Simulation step."""
        super().start(t0)
        try:
            self._bind_me_calls()
        except BaseException:
            self.close()
            raise
        self.advance = self._advance  # type: ignore[method-assign]
        if self._rk4_c is not None and not self.nz:
            self._bind_fast_advance()

    _bind_fast_advance = bind_me_fast_advance

    def finish_start(self, t0: float) -> None:
        """Leave initialization mode (FMUBlock's), then the initial event iteration, and enter
        continuous-time mode."""
        if not self._in_init:
            return
        super().finish_start(t0)
        try:
            self._t = t0
            self._iterate(t0, "init", enter=False)
            self._fetch(t0)
        except BaseException:
            self.close()
            raise

    def _iterate(self, t: float, why: str, *, enter: bool = True) -> None:
        """The event iteration at t (from continuous-time mode unless ``enter`` is False, i.e. right
        after initialization mode), then back to continuous-time mode, the states and the
        indicators' domains read again."""
        fmu = self._fmu
        pre = f"fmi{self.fmi_version}"
        fn = f"{pre}EnterEventMode"
        update = fmu.newDiscreteStates if self.fmi_version == 2 else fmu.updateDiscreteStates
        try:
            if enter:
                fmu.enterEventMode()
                self.n_events += 1
                if len(self.events) < MAX_EVENTS:
                    self.events.append((t, why))
            fn = self._fn["update"]
            needed = True
            for _ in range(1000):
                needed, terminate, _, changed, defined, t_next = update()
                if terminate:
                    self._terminated(t, fn)
                if not needed:
                    break
            if needed:
                raise FMUError(f"no event fixed point after 1000 iterations of {fn}",
                               block=self.name, function=fn, time=t)
            fn = f"{pre}EnterContinuousTimeMode"
            fmu.enterContinuousTimeMode()
        except (FMUError, HaltedError):
            raise
        except Exception as exc:
            raise self._error(exc, fn) from None
        self._next_event = float(t_next) if defined else math.inf
        self._read_x()
        self._zpos = self._indicators().copy()
        self._cvode_stale = True

    def _refused(self, fn: str, st: int):
        """Discard from the integration (states outside the FMU's domain): retaken in substeps."""
        self._health = "discard"
        raise StepRejected("the FMU refused the states of the integration (Discard)", block=self.name,
                           function=fn, status=(_STATUS2 if self.fmi_version == 2 else _STATUS3)[st],
                           time=self._t, step=self._H)

    def _terminated(self, t: float, fn: str):
        self._health = "discard"   # terminate is still allowed, no more steps
        raise HaltedError(f"block '{self.name}' ({self.path.name}) asked to terminate the simulation "
                          f"({fn} returned terminateSimulation = true) at t = {t:.6g} s",
                          time=t, monitor=self.name)

    def _completed(self, t: float) -> bool:
        """fmi2CompletedIntegratorStep after an accepted step, if the FMU needs it: True when the
        FMU asks for an event (a step event)."""
        if not self.needs_step_call:
            return False
        try:
            enter, terminate = self._fmu.completedIntegratorStep(True)
        except Exception as exc:
            raise self._error(exc, self._fn["step"]) from None
        if terminate:
            self._terminated(t, self._fn["step"])
        return bool(enter)

    # ---------- one communication step ----------
    def _advance(self, t: float, H: float) -> None:
        self._H = H
        t_end = t + H
        eps = 1e-9 * H
        self._t = t
        if self.nz and (self._indicators() != self._zpos).any():
            self._iterate(t, "input")   # the inputs set by io() moved an indicator
        elif self._next_event > t_end + eps and self._integrate(t, t_end, H):
            self._t = t_end   # the common step: no event in it (one pass of the loop below)
            return
        self._rest(self._t, t_end, H)

    def _rest(self, time: float, t_end: float, H: float) -> None:
        """The communication step ending at t_end, from ``time`` on: events, integration."""
        eps = 1e-9 * H
        for _ in range(100000):
            if self._next_event <= time + eps:
                time = self._at_time_event(time)
                self._iterate(time, "time")
                if self._next_event <= time + eps:
                    raise FMUError(f"the FMU's next time event ({self._next_event:.17g} s) is not after "
                                   f"the event it just had", block=self.name,
                                   function=self._fn["update"], time=time)
            if time >= t_end - eps:
                break
            t_stop = min(t_end, self._next_event)
            if t_stop > t_end - eps:
                t_stop = t_end
            reached = self._integrate(time, t_stop)
            time = self._t
            if reached and self._next_event <= t_stop + eps:
                time = self._at_time_event(time)
                self._iterate(time, "time")
        else:
            raise FMUError(f"more than 100000 events in the step of {H:g} s (a Zeno behaviour?)",
                           block=self.name, function=self._fn["update"], time=self._t)
        self._t = t_end

    def _at_time_event(self, time: float) -> float:
        """The time of a time event due within the tolerance after ``time`` (a communication
        point that rounding put a few ulps before it: 10 x 0.37 is 3.7000000000000002): the
        FMU's time is set to the event's, at which the FMU fires it (the states move by less
        than the tolerance); the time of the event iteration."""
        t_ev = self._next_event
        if t_ev > time:
            self._c_set_time(t_ev)
            self._t = time = t_ev
        return time

    def _integrate(self, t: float, t_stop: float, whole: float = 0.0) -> bool:
        """Integrate from t towards t_stop; stops early (False) at a state or step event, after
        its event iteration. The FMU is left at the time reached (self._t). ``whole``: t_stop
        is t + whole, a whole communication step (n_substeps substeps)."""
        if self.nx == 0 and self.nz == 0:
            self._set(t_stop, self._x)
            if self._completed(t_stop):
                self._iterate(t_stop, "step")
                return False
            return True
        if self.solver == "cvode":
            return self._integrate_cvode(t, t_stop)
        H = self.comm_step or (t_stop - t)
        n = self.n_substeps if whole == H else max(1, math.ceil((t_stop - t) / (H / self.n_substeps) - 1e-9))
        if self._rk4_c is not None:
            return self._integrate_c(t, t_stop, n)
        dt = (t_stop - t) / n
        x = self._x.copy()
        time = t
        for k in range(n):
            t1 = t_stop if k == n - 1 else t + (k + 1) * dt
            h = t1 - time
            x1 = self._rk4(time, x, h)
            self._set(t1, x1)
            zpos = self._indicators()
            if (zpos != self._zpos).any():
                self._locate(time, x, h)
                self._completed(self._t)
                self._iterate(self._t, "state")
                return False
            step_event = self._completed(t1)
            time, x = t1, x1
            if step_event:
                self._iterate(t1, "step")
                return False
        return True

    def _integrate_c(self, t: float, t_stop: float, n: int) -> bool:
        """The n substeps of _integrate in one ctypes call (fmus/common/fmi_me.c)."""
        rk4, call, p_call, table, names = self._rk4_c
        if self.nz:
            self._rk4_zpos[:] = self._zpos
        return self._c_result(rk4(p_call, t, t_stop, n))

    def _c_result(self, st: int, call=None) -> bool:
        """After fmi_me.c's substeps (of ``call``, default the block's): raise for a failed call,
        handle the event it stopped at; True when it reached the end without one."""
        _, call0, _, table, names = self._rk4_c
        call = call or call0
        self._t = call.t_reached
        if st == 2:
            self._refused(names[call.failed], st)
        if st > 1:
            self._health = _HEALTH.get(st, self._health)
            raise FMUError("the FMU reported an error (its log messages, if any, are printed above)",
                           block=self.name, function=names[call.failed],
                           status=table.get(st, str(st)), time=self._t)
        ev = call.event
        if ev == 1:   # an indicator left its domain in the substep from t_before
            self._locate(call.t_before, self._rk4_x0.copy(), call.t_reached - call.t_before)
            self._completed(self._t)
            self._iterate(self._t, "state")
            return False
        if ev == 3:
            self._terminated(self._t, names[4])
        if ev == 2:
            self._iterate(self._t, "step")
            return False
        return True

    def _rk4(self, t: float, x: np.ndarray, h: float) -> np.ndarray:
        f = self._f
        k1 = f(t, x)
        k2 = f(t + h / 2, x + h / 2 * k1)
        k3 = f(t + h / 2, x + h / 2 * k2)
        k4 = f(t + h, x + h * k3)
        return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

    def _locate(self, t: float, x: np.ndarray, h: float) -> None:
        """An indicator left its domain within the RK4 step (t, x) -> t + h: bisect on the step's
        length down to event_tol and leave the FMU just after the crossing."""
        lo, hi = 0.0, h
        while hi - lo > self.event_tol and hi - lo > 4 * np.spacing(t + hi):
            mid = 0.5 * (lo + hi)
            self._set(t + mid, self._rk4(t, x, mid))
            if (self._indicators() != self._zpos).any():
                hi = mid
            else:
                lo = mid
        self._set(t + hi, self._rk4(t, x, hi))
        self._indicators()

    def _integrate_cvode(self, t: float, t_stop: float) -> bool:
        from fmpy.sundials.cvode import CVodeReInit
        if self._cvode is None:
            self._cvode = self._make_cvode(t)
            self._inputs_changed()
        elif self._cvode_stale or self._inputs_changed():
            # restart after an event, a restore, or new inputs (the right-hand side jumped)
            self._read_x()
            if self.nx:
                self._cv_x[:] = self._x
            CVodeReInit(self._cvode.cvode_mem, t, self._cvode.x)
        self._cvode_stale = False
        cv = self._cvode
        try:
            root, _, t_ret = cv.step(t, t_stop)
        except RuntimeError as exc:
            raise FMUError(f"CVODE failed: {exc}", block=self.name, function="CVode", time=t) from None
        finally:
            exc, self._cv_exc = self._cv_exc, None
            if exc is not None:   # a failed or refused FMI call in a callback
                self._cvode_stale = True
                raise exc
        self._t = t_ret
        self._c_set_time(t_ret)
        self._read_x()
        if root:
            self._indicators()
            self._completed(t_ret)
            self._iterate(t_ret, "state")
            return False
        if self._completed(t_ret):
            self._iterate(t_ret, "step")
            return False
        return t_ret >= t_stop - 1e-9 * (t_stop - t)

    def _inputs_changed(self) -> bool:
        """The inputs io() set differ from those of the last CVODE step (any non-Real input
        counts as changed: only the Real ones are kept in one buffer)."""
        u = self._in_buffer
        if any(t not in _REAL_TYPES for k, t in self._port_types.items() if k.startswith("input:")):
            return True
        changed = self._u_last is None or not np.array_equal(u, self._u_last)
        self._u_last = u.copy()
        return changed

    def _make_cvode(self, t: float):
        from fmpy.sundials import CVodeSolver
        from fmpy.sundials.cvode import CVodeSVtolerances
        nx, nz = self.nx, self.nz

        def guarded(f, vector=True):
            """An exception cannot leave a callback of CVODE (ctypes would print and go on): the
            first one is kept, raised after CVode returns, and no more FMI calls are made."""
            def g(*args):
                if self._cv_exc is None:
                    try:
                        f(ctypes.cast(args[0], ctypes.c_void_p).value, args[1]) if vector else f(*args)
                    except Exception as exc:   # noqa: BLE001 - raised after CVode returns
                        self._cv_exc = exc
            return g
        self._cv_exc = None
        cv = CVodeSolver(nx=nx, nz=nz, get_x=guarded(self._c_get_x), set_x=guarded(self._c_set_x),
                         get_dx=guarded(self._c_get_dx), get_z=guarded(self._c_get_z),
                         get_nominals=guarded(self._c_nominals),
                         set_time=guarded(self._c_set_time, False), input=_NO_INPUT, startTime=t,
                         relativeTolerance=self.rtol, maxNumSteps=100000)
        if self.atol is not None and nx:
            cv.npabstol[:] = self.atol   # fmpy's default is rtol times each state's nominal
            CVodeSVtolerances(cv.cvode_mem, self.rtol, cv.abstol)
        self._cv_x = np.ctypeslib.as_array(cv.px, (cv.nx,))
        return cv

    # ---------- state ----------
    def _me_extras(self):
        # CVODE restarts here, in the run that saved as in the one restored: a replay from this
        # state (the master's rollback) gives the same numbers
        self._cvode_stale = True
        return self._zpos.copy(), self._next_event, self.n_events

    def get_state(self):
        return super().get_state(), self._me_extras()

    def set_state(self, state) -> None:
        fmu_state, (zpos, next_event, n_events) = state
        super().set_state(fmu_state)
        self._zpos, self._next_event = zpos.copy(), next_event
        self.n_events = n_events
        del self.events[n_events:]
        self._read_x()
        self._cvode_stale = True

    def snapshot(self):
        extras = self._me_extras()
        state, u = super().snapshot()
        return (state, extras), u

    def close(self) -> None:
        self._cvode = None
        self.__dict__.pop("advance", None)
        super().close()

