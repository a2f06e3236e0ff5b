"""Small signal blocks: constants, sums, gains and test signals (disturbances, sensor noise).

Their ports have no unit, so they connect to ports of any unit.
"""

from __future__ import annotations

import math
from dataclasses import field

import numpy as np

from .block import Port, PythonBlock, params_dataclass
from .params import Vector
from .registry import register


@register("constant")
class Constant(PythonBlock):
    """y = value."""

    @params_dataclass
    class Params:
        value: Vector

    def __init__(self, name, params=None, *, rate=1):
        super().__init__(name, params, rate=rate)
        self.outputs = (Port("y", self.params.value.size),)

    def output(self, t, x, u):
        return (self.params.value,)

    def c_step(self):
        """For the compiled loop: its refresh copies the value into its slot, no call."""
        from .cloop import CStep
        value = np.array(self.params.value, dtype=float)
        return CStep(refresh=[("out", self._out_slots[0], value.ctypes.data, value.size)], keep=(value,))


@register("gain")
class Gain(PythonBlock):
    """y = k u, elementwise (direct feedthrough)."""

    @params_dataclass
    class Params:
        k: Vector
        n: int | None = None   # port size; default: the size of k

    def __init__(self, name, params=None, *, rate=1):
        super().__init__(name, params, rate=rate)
        n = self.params.n or self.params.k.size
        if self.params.k.size not in (1, n):
            raise ValueError(f"k has {self.params.k.size} entries, expected 1 or {n}")
        self.inputs = (Port("u", n),)
        self.outputs = (Port("y", n),)
        self.feedthrough = {"y": ("u",)}

    def output(self, t, x, u):
        return (self.params.k * u[0],)

    def c_step(self):
        """For the compiled loop: the products in C (cosim/cblocks), k broadcast as numpy does."""
        from .cblocks import simple
        return simple(self, "cb_gain", (np.broadcast_to(np.asarray(self.params.k, float), (self.outputs[0].size,)),))


@register("sum")
class Sum(PythonBlock):
    """y = u1 + u2 (direct feedthrough): e.g. a torque plus a disturbance."""

    @params_dataclass
    class Params:
        n: int = 1
        signs: Vector = field(default_factory=lambda: np.array([1.0, 1.0]))

    def __init__(self, name, params=None, *, rate=1):
        super().__init__(name, params, rate=rate)
        n = self.params.n
        if n < 1:
            raise ValueError("n must be >= 1")
        if self.params.signs.size != 2:
            raise ValueError("signs must have 2 entries")
        self.inputs = (Port("u1", n), Port("u2", n))
        self.outputs = (Port("y", n),)
        self.feedthrough = {"y": ("u1", "u2")}
        self._s1, self._s2 = float(self.params.signs[0]), float(self.params.signs[1])

    def output(self, t, x, u):
        return (self._s1 * u[0] + self._s2 * u[1],)

    def c_step(self):
        """For the compiled loop: the same products and sum in C (cosim/cblocks)."""
        from .cblocks import simple
        return simple(self, "cb_sum", (self._s1, self._s2))


@register("sine")
class Sine(PythonBlock):
    """y = offset + amplitude sin(2 pi frequency t + phase): a bounded disturbance."""

    @params_dataclass
    class Params:
        amplitude: Vector
        frequency: float = 1.0
        phase: float = 0.0
        offset: Vector | None = None

    def __init__(self, name, params=None, *, rate=1):
        super().__init__(name, params, rate=rate)
        p = self.params
        if p.offset is not None and p.offset.shape != p.amplitude.shape:
            raise ValueError("offset and amplitude must have the same number of entries")
        self.outputs = (Port("y", p.amplitude.size),)

    def output(self, t, x, u):
        p = self.params
        y = p.amplitude * math.sin(2.0 * math.pi * p.frequency * t + p.phase)
        return (y if p.offset is None else y + p.offset,)


@register("delay")
class Delay(PythonBlock):
    """y(t_k) = u(t_k-1): a one-step delay (no direct feedthrough), e.g. to break an algebraic loop
    or to model a transport delay of one control period."""

    @params_dataclass
    class Params:
        n: int = 1
        y0: Vector | None = None

    def __init__(self, name, params=None, *, rate=1):
        super().__init__(name, params, rate=rate)
        n = self.params.n
        if self.params.y0 is not None and self.params.y0.size != n:
            raise ValueError(f"y0 must have {n} entries")
        self.inputs = (Port("u", n),)
        self.outputs = (Port("y", n),)
        self.feedthrough = {"y": ()}

    def initial_state(self):
        return np.zeros(self.params.n) if self.params.y0 is None else self.params.y0.copy()

    def update(self, t, x, u, h):
        return u[0].copy()

    def output(self, t, x, u):
        return (x,)
