"""Blocks and ports: the one interface the master sees.

A *block* has input and output ports. Each port has a name, a size and a unit. Each output
declares which inputs it depends on at the same instant (direct feedthrough); that is what orders
the blocks within a communication step and finds algebraic loops.

The master drives every block, Python or FMU, through five calls:

``start(t0)``
    initialise; publish the outputs that do not depend on the inputs (the *state outputs*).
``refresh(t)``
    publish the state outputs at ``t`` (after the block was advanced to ``t``).
``io(t)``
    read the inputs (held until the next ``io``) and publish the feedthrough outputs at ``t``.
``advance(t, H)``
    step from ``t`` to ``t + H`` with the inputs held (zero-order hold).
``close()``
    release everything; safe to call twice and after a failure.

Signals live in one flat list owned by the master (``vals``); a block reads its inputs from and
writes its outputs to the slots the master gave it in :meth:`Block.bind`. That keeps the per-step
path free of dictionaries and copies.

Python blocks are written as pure functions of time, state and inputs (see :class:`PythonBlock`),
so they can be tested alone, without a master.
"""

from __future__ import annotations

import ctypes
import dataclasses
from dataclasses import dataclass
from operator import itemgetter
from typing import Any, ClassVar, Sequence

import numpy as np

from .errors import CosimError


@dataclass(frozen=True)
class Port:
    """A named signal of fixed size and unit (SI, as in the unit strings of FMI: ``rad``, ``N.m``)."""

    name: str
    size: int = 1
    unit: str = ""
    description: str = ""
    bounded: bool = True   # False: exempt from the divergence bound (a Lyapunov function may be
                           # large); a value that is not finite still ends the run

    def __post_init__(self) -> None:
        if self.size < 1:
            raise CosimError(f"port '{self.name}': size must be >= 1, got {self.size}")


class Block:
    """Master-facing interface shared by Python blocks and FMUs.

    Subclasses set ``inputs``, ``outputs`` and ``feedthrough`` (output name -> names of the inputs it
    depends on at the same instant). An output that is not listed depends on *every* input: a block
    that forgets the declaration is ordered after its sources (safe), instead of silently reading
    its inputs one step late. A block with state outputs (a plant, a delay) declares them, e.g.
    ``feedthrough = {"q": (), "dq": ()}``, or with :func:`state_outputs`.
    """

    kind: ClassVar[str] = "block"

    def __init__(self, name: str, *, rate: int = 1) -> None:
        self.name = name
        self.rate = int(rate)
        self.comm_step: float | None = None  # the master's step h, set when it takes the block
        self._vals: list[Any] = []
        self._in_slots: tuple[int, ...] = ()
        self._out_slots: tuple[int, ...] = ()

    # -- declared by subclasses (instance or class attributes) --
    inputs: Sequence[Port] = ()
    outputs: Sequence[Port] = ()
    feedthrough: dict[str, tuple[str, ...]] = {}   # not listed: depends on every input

    # Inputs that may stay unconnected (a disturbance such as tau_ext): the master then calls
    # drop_inputs() with them, and feeds 0 to those that are still ports afterwards.
    optional_inputs: frozenset[str] = frozenset()

    def drop_inputs(self, names) -> None:
        """Optional inputs that nothing connects; by default they stay ports and read 0."""

    def unit_of(self, unit: str):
        """The definition of a unit of this block's ports (:class:`cosim.units.Unit`), or None
        when it has none: a Python block's units are read from their names."""
        from .units import parse
        return parse(unit) if unit else None

    def relative_quantity(self, port: str, output: bool) -> bool:
        """Whether a port's value is a difference (FMI ``relativeQuantity``: 10 degC of change
        are 10 K, not 283.15 K), converted without the units' offsets."""
        return False

    # True when io() publishes every output again (not only the feedthrough ones), so the master
    # may skip refresh() when no one reads the state outputs before this block's io().
    io_publishes_state: ClassVar[bool] = False

    # -- derived structure --
    def in_port(self, name: str) -> Port | None:
        return next((p for p in self.inputs if p.name == name), None)

    def out_port(self, name: str) -> Port | None:
        return next((p for p in self.outputs if p.name == name), None)

    def depends_on(self, output: str) -> tuple[str, ...]:
        """The inputs that ``output`` depends on at the same instant (every input unless declared)."""
        ft = self.feedthrough.get(output)
        return tuple(p.name for p in self.inputs) if ft is None else tuple(ft)

    @property
    def feedthrough_outputs(self) -> tuple[int, ...]:
        """Indices of outputs that depend on some input at the same instant."""
        return tuple(i for i, p in enumerate(self.outputs) if self.depends_on(p.name))

    @property
    def state_outputs(self) -> tuple[int, ...]:
        """Indices of outputs that depend on no input at the same instant."""
        return tuple(i for i, p in enumerate(self.outputs) if not self.depends_on(p.name))

    def bind(self, vals: list[Any], in_slots: Sequence[int], out_slots: Sequence[int]) -> None:
        """Called once by the master: where this block reads its inputs and writes its outputs."""
        self._vals = vals
        self._in_slots = tuple(in_slots)
        self._out_slots = tuple(out_slots)

    # -- the five calls of the master --
    def start(self, t0: float) -> None:
        raise NotImplementedError

    def refresh(self, t: float) -> None:
        raise NotImplementedError

    def io(self, t: float) -> None:
        raise NotImplementedError

    def advance(self, t: float, H: float) -> None:
        raise NotImplementedError

    def close(self) -> None:
        pass

    def finish_start(self, t0: float) -> None:
        """Optional: called once after every block started, in the order of a step, when the
        connected inputs at t0 can be read (``io`` semantics). A block that takes its inputs
        during initialisation (an FMU in initialization mode) overrides it."""

    # -- state, for retaking a rejected step --
    def c_step(self) -> Any:
        """This block's step in C for the compiled loop (a :class:`cosim.cloop.CStep`, asked at
        the start of a run), or why it has none (a phrase: "has no C step (...)")."""
        return f"has no C step (a {type(self).__name__})"

    def rollback_refusal(self) -> str | None:
        """None when :meth:`get_state`/:meth:`set_state` work, else why not (for messages)."""
        return f"{type(self).__name__} does not implement get_state and set_state"

    def get_state(self) -> Any:
        """Everything the block needs to take its next step again from here."""
        raise NotImplementedError

    def set_state(self, state: Any) -> None:
        raise NotImplementedError

    def snapshot(self) -> Any:
        """A state that :meth:`restore_snapshot` returns to, any number of times, independent of
        the master's own checkpoint (:meth:`get_state` may reuse one buffer); for
        :meth:`cosim.Simulation.save`."""
        return self.get_state()

    def restore_snapshot(self, state: Any) -> None:
        self.set_state(state)

    def set_param(self, name: str, value: Any) -> None:
        """Change parameter ``name`` between steps (:meth:`cosim.Simulation.set`); a block whose
        parameters can change overrides it."""
        from .errors import UserError
        raise UserError(f"block '{self.name}' ({type(self).__name__}) has no parameter that can change "
                        f"between steps ('{name}')")

    def needs_io(self) -> bool:
        """False when ``io`` would do nothing (asked by the master after ``start``)."""
        return True

    def needs_advance(self) -> bool:
        """False when ``advance`` would do nothing (asked by the master after ``start``)."""
        return True

    # -- optional extras --
    def true_parameters(self) -> dict[str, np.ndarray]:
        """Values a logger may show beside estimates (e.g. the plant's true theta)."""
        return {}

    def kinematics(self) -> Any:
        """A plant's :class:`cosim.declared.Kinematics` for the 3D view, or None."""
        return None

    def parameter_names(self, port: str) -> Sequence[str] | None:
        """The names of the entries of an estimates port (``theta_hat``: "a1", ...), or None."""
        return None

    def __repr__(self) -> str:
        return f"<{type(self).__name__} '{self.name}'>"


def _gather(slots: tuple[int, ...]):
    """A fast callable vals -> tuple of the values at ``slots`` (itemgetter returns a bare item for one slot)."""
    if not slots:
        return lambda vals: ()
    if len(slots) == 1:
        s = slots[0]
        return lambda vals: (vals[s],)
    return itemgetter(*slots)


class PythonBlock(Block):
    """A block written as pure functions of (t, x, u).

    Subclasses declare ``inputs``, ``outputs``, ``feedthrough`` (by default every output depends
    on every input) and a frozen dataclass ``Params``,
    and implement:

    ``initial_state(self) -> np.ndarray``
        the state at t0 (an empty array for a stateless block; the default).
    ``output(self, t, x, u) -> tuple[np.ndarray, ...]``
        every output, in declared order; ``u`` is a tuple of the inputs in declared order.
        Outputs not declared as feedthrough may use ``u`` only as the input held over the last
        step (as the arms' ``ddq`` does), never the input of the current instant.
    ``derivative(self, t, x, u) -> np.ndarray``
        for continuous state: dx/dt. The block is integrated with classic RK4, ``substeps`` per
        step, with ``u`` held (zero-order hold).
    or ``update(self, t, x, u, h) -> np.ndarray``
        for discrete state: x at t + h.

    Everything a block needs is in ``self.params`` (typed, immutable); the state ``x`` is owned by
    the caller, so ``output``/``derivative`` can be called alone in tests.
    """

    kind: ClassVar[str] = "python"
    io_publishes_state: ClassVar[bool] = True

    @dataclass(frozen=True)
    class Params:
        pass

    substeps: int = 1

    def __init__(self, name: str, params: Any = None, *, rate: int = 1) -> None:
        super().__init__(name, rate=rate)
        self.params = params if params is not None else type(self).Params()
        self.x: np.ndarray = np.zeros(0)
        self.u: tuple = ()

    @classmethod
    def check_params(cls, params: dict[str, Any], robot: str | None = None) -> dict[str, Any]:
        """The scenario loader's hook (:func:`cosim.registry.check_params`): refuse, before
        anything is built, what the block's Params cannot say (a sign, a length against the robot),
        raising ValueError "FIELD: problem"; return the params to build with. None by default: the
        Params dataclass checks types and the constructor the rest."""
        return params

    # -- model functions, overridden by subclasses --
    def initial_state(self) -> np.ndarray:
        return np.zeros(0)

    def output(self, t: float, x: np.ndarray, u: tuple) -> tuple:  # type: ignore[override]
        raise NotImplementedError(f"{type(self).__name__}.output")

    def derivative(self, t: float, x: np.ndarray, u: tuple) -> np.ndarray:
        raise NotImplementedError

    def output_batch(self, t: np.ndarray) -> tuple | None:
        """Optional, for a block with no inputs and no state (a source such as a trajectory):
        every output at the times ``t`` (N,) at once, as arrays (N, size) in declared order. The
        block then computes its outputs a few thousand steps ahead in one vectorised call instead
        of one call per step; the values must equal those of ``output``."""
        return None

    def update(self, t: float, x: np.ndarray, u: tuple, h: float) -> np.ndarray:
        """Default: RK4 of ``derivative`` over h with ``substeps`` substeps and u held."""
        n = self.substeps
        dt = h / n
        f = self.derivative
        for i in range(n):
            ti = t + i * dt
            k1 = f(ti, x, u)
            k2 = f(ti + 0.5 * dt, x + (0.5 * dt) * k1, u)
            k3 = f(ti + 0.5 * dt, x + (0.5 * dt) * k2, u)
            k4 = f(ti + dt, x + dt * k3, u)
            x = x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return x

    # -- the master's calls --
    def bind(self, vals, in_slots, out_slots) -> None:
        super().bind(vals, in_slots, out_slots)
        self._get_u = _gather(self._in_slots)
        ft = self.feedthrough_outputs
        self._has_ft = bool(ft)
        self._has_state = len(ft) < len(self.outputs)
        self._has_x = None  # decided at start
        o0 = self._out_slots[0] if self._out_slots else 0
        self._out_slice = slice(o0, o0 + len(self._out_slots))
        # The master allocates a block's output slots contiguously (checked here).
        if self._out_slots and self._out_slots != tuple(range(o0, o0 + len(self._out_slots))):
            raise CosimError(f"block '{self.name}': output slots must be contiguous")

    BATCH = 2048  # steps a source block computes ahead

    def start(self, t0: float) -> None:
        self.x = np.asarray(self.initial_state(), dtype=float)
        self._has_x = self.x.size > 0
        self.u = tuple(np.zeros(p.size) for p in self.inputs)
        self._t0 = t0
        self._rows: list | None = []
        self._row_t: list[float] = []
        self._batch: list = []
        self._table = np.zeros((0, 0))
        self._c_rows = False   # the compiled loop reads the rows from _table
        self._i = 0
        self._batched = (not self.inputs and not self._has_x and self.comm_step is not None
                         and type(self).output_batch is not PythonBlock.output_batch)
        if self._batched and type(self).refresh is PythonBlock.refresh:
            self.refresh = self._refresh_batched  # type: ignore[method-assign]
        self._write(t0)

    def _fill(self, t: float) -> bool:
        """Compute the outputs of the next BATCH steps of this block from t (on the master's
        grid t0 + k h, computed as the master does, so the times compare equal)."""
        h, m = self.comm_step, self.rate
        k = round((t - self._t0) / h)
        times = self._t0 + (k + m * np.arange(self.BATCH, dtype=float)) * h
        if times[0] != t:
            return False
        ys = self.output_batch(times)
        if ys is None or len(ys) != len(self.outputs):
            self._batched = False
            return False
        self._batch = [np.ascontiguousarray(y, dtype=float).reshape(len(times), -1) for y in ys]
        self._table = np.hstack(self._batch)   # the same rows as one array, for the C loop
        self._rows = None   # the rows as tuples of outputs: made when a Python refresh reads them
        self._row_t = times.tolist()  # floats: compared with the master's t at every step
        self._i = 0
        return True

    def _write(self, t: float) -> None:
        """The first outputs, checked once: a wrong count or shape would corrupt the master's slots."""
        y = self.output(t, self.x, self.u)
        if not isinstance(y, tuple) or len(y) != len(self.outputs):
            raise CosimError(f"block '{self.name}': output() must return a tuple of {len(self.outputs)} "
                             f"arrays ({', '.join(p.name for p in self.outputs)}), got {y!r:.80}")
        for p, v in zip(self.outputs, y):
            if not isinstance(v, np.ndarray) or v.shape != (p.size,):
                raise CosimError(f"block '{self.name}': output '{p.name}' must be a 1-D array of "
                                 f"{p.size} values, got {type(v).__name__} of shape {np.shape(v)}")
        self._vals[self._out_slice] = y

    def needs_io(self) -> bool:
        return bool(self.inputs) or self._has_ft

    def finish_start(self, t0: float) -> None:
        """The outputs at t0 computed with the connected inputs at t0 (as an FMU computes them in
        initialization mode), not with zeros: at t0 there is no held input yet."""
        if self.inputs:
            self.u = self._get_u(self._vals)
            self._vals[self._out_slice] = self.output(t0, self.x, self.u)

    def rollback_refusal(self) -> str | None:
        return None

    def get_state(self) -> Any:
        """The explicit state x (a copy), the held inputs and the position in a batch of outputs;
        a subclass that keeps other state between steps must extend this."""
        return (self.x.copy(), self.u, self._i, self._rows, self._row_t, self._batch, self._table)

    def set_state(self, state: Any) -> None:
        x, self.u, self._i, self._rows, self._row_t, self._batch, self._table = state
        self.x = x.copy()

    def needs_advance(self) -> bool:
        return bool(self._has_x)

    def refresh(self, t: float) -> None:
        if self._has_state:
            self._vals[self._out_slice] = self.output(t, self.x, self.u)

    def _refresh_batched(self, t: float) -> None:
        """refresh() of a source that computes its outputs BATCH steps ahead (set at start)."""
        i = self._i
        if self._batched and (i < len(self._row_t) and self._row_t[i] == t or self._fill(t)):
            i = self._i
            rows = self._rows
            if rows is None:
                if self._c_rows:   # the compiled loop takes most rows: this one alone
                    self._vals[self._out_slice] = [y[i] for y in self._batch]
                    self._i = i + 1
                    return
                rows = self._rows = list(zip(*(list(y) for y in self._batch)))
            self._vals[self._out_slice] = rows[i]
            self._i = i + 1
        elif self._has_state:
            self._vals[self._out_slice] = self.output(t, self.x, self.u)

    def c_step(self) -> Any:
        """A source that computes its outputs ahead (:meth:`output_batch`) has a C step: its
        rows, copied from the batch it computed in Python; other Python blocks have none."""
        if not (self._batched and self.refresh == self._refresh_batched):
            return f"has no C step (a Python block, {type(self).__name__})"
        from .cloop import CStep
        cell, counter = ctypes.c_void_p(), ctypes.c_long()
        width = sum(p.size for p in self.outputs)
        h, m, slot = self.comm_step, self.rate, self._out_slots[0]

        def before(k: int) -> int:
            """The rows of the refreshes after step k, computed now if the batch has run out
            (as refresh would at the first of them); the last step they cover."""
            r1 = (k // m + 1) * m            # the next refresh publishes the row of step r1
            t1 = self._t0 + r1 * h
            i = self._i
            if not (self._batched and (i < len(self._row_t) and self._row_t[i] == t1 or self._fill(t1))):
                return k
            cell.value, counter.value = self._table.ctypes.data, self._i
            self._c_rows = True
            return r1 + (len(self._row_t) - self._i) * m - 1

        def after(k0: int, k1: int) -> None:
            self._i = counter.value

        return CStep(refresh=[("row", slot, width, ctypes.addressof(cell), ctypes.addressof(counter))],
                     before=before, after=after, keep=(cell, counter))

    def io(self, t: float) -> None:
        self.u = self._get_u(self._vals)
        if self._has_ft:
            self._vals[self._out_slice] = self.output(t, self.x, self.u)

    def advance(self, t: float, H: float) -> None:
        if self._has_x:
            self.x = self.update(t, self.x, self.u, H)


def state_outputs(*names: str) -> dict[str, tuple[str, ...]]:
    """A ``feedthrough`` declaration for outputs that depend on no input at the same instant."""
    return {n: () for n in names}


def params_dataclass(cls: type) -> type:
    """Decorator: a frozen, keyword-only dataclass for block parameters."""
    return dataclass(frozen=True, kw_only=True)(cls)


def fields(params_cls: type) -> tuple[dataclasses.Field, ...]:
    return dataclasses.fields(params_cls)
