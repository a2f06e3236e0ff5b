"""Small Python blocks for master tests, written like any user block."""

from __future__ import annotations

import numpy as np

from cosim.block import Port, PythonBlock, params_dataclass


class Clock(PythonBlock):
    """Output t (no inputs, no state)."""

    outputs = (Port("t", 1, "s"),)

    def output(self, t, x, u):
        return (np.array([t]),)


class Gain(PythonBlock):
    """y = k u (direct feedthrough)."""

    inputs = (Port("u", 1),)
    outputs = (Port("y", 1),)
    feedthrough = {"y": ("u",)}

    @params_dataclass
    class Params:
        k: float = 1.0

    def output(self, t, x, u):
        return (self.params.k * u[0],)


class Integrator(PythonBlock):
    """x' = u, y = x (no feedthrough); integrated with RK4 by the base class."""

    inputs = (Port("u", 1),)
    outputs = (Port("y", 1),)
    feedthrough = {"y": ()}

    @params_dataclass
    class Params:
        x0: float = 0.0

    def initial_state(self):
        return np.array([self.params.x0])

    def derivative(self, t, x, u):
        return u[0].copy()

    def output(self, t, x, u):
        return (x.copy(),)


class Sampler(PythonBlock):
    """Discrete: remembers the input it saw at its last step (y = x, x_next = u)."""

    inputs = (Port("u", 1),)
    outputs = (Port("y", 1),)
    feedthrough = {"y": ()}

    def initial_state(self):
        return np.array([-1.0])

    def update(self, t, x, u, h):
        return u[0].copy()

    def output(self, t, x, u):
        return (x.copy(),)


class Log(PythonBlock):
    """Records (t, u) at each io: to see what a block was given and when."""

    inputs = (Port("u", 1),)
    outputs = ()

    def __init__(self, name, params=None, *, rate=1):
        super().__init__(name, params, rate=rate)
        self.seen: list[tuple[float, float]] = []

    def output(self, t, x, u):
        return ()

    def io(self, t):
        super().io(t)
        self.seen.append((t, float(self.u[0][0])))
