"""Reference trajectory generators: blocks with no inputs and outputs q_d, dq_d, ddq_d.

``cosine``   q_d(t) = offset + amplitude (1 - cos(2 pi f t)), f one frequency or one per joint:
             Example 9.2 of Slotine & Li (Applied Nonlinear Control, 1991) with amplitude =
             [pi/6, pi/4], f = 1 Hz; two frequencies give a persistently exciting trajectory.
``quintic``  a point-to-point move from q_start to q_end in ``duration`` seconds starting at
             ``t_start``: s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 with zero velocity and acceleration
             at both ends; held at the ends outside the move.
"""

from __future__ import annotations

import math
from dataclasses import field

import numpy as np

from .block import Port, PythonBlock, params_dataclass
from .params import Vector
from .registry import register


def _outputs(n: int) -> tuple[Port, ...]:
    return (Port("q_d", n, "rad", "desired joint angles"),
            Port("dq_d", n, "rad/s", "desired joint velocities"),
            Port("ddq_d", n, "rad/s2", "desired joint accelerations"))


class Trajectory(PythonBlock):
    """Base: the sizes of the outputs follow the parameters."""

    def __init__(self, name, params=None, *, rate=1):
        super().__init__(name, params, rate=rate)
        self.outputs = _outputs(self.size())

    def size(self) -> int:
        raise NotImplementedError


@register("cosine")
class Cosine(Trajectory):
    """q_d = offset + amplitude (1 - cos(2 pi frequency t)), per joint (one frequency, or one per joint)."""

    @params_dataclass
    class Params:
        amplitude: Vector = field(default_factory=lambda: np.array([math.pi / 6, math.pi / 4]))
        frequency: Vector = field(default_factory=lambda: np.array([1.0]))   # Hz
        offset: Vector | None = None

        def __post_init__(self):
            if self.offset is not None and self.offset.shape != self.amplitude.shape:
                raise ValueError(f"offset has {self.offset.size} entries, amplitude has "
                                 f"{self.amplitude.size}")
            if self.frequency.size not in (1, self.amplitude.size):
                raise ValueError(f"frequency has {self.frequency.size} entries: give one, or one per "
                                 f"joint ({self.amplitude.size})")
            if np.any(self.frequency <= 0):
                raise ValueError(f"frequency must be > 0, got {self.frequency.tolist()}")

    def size(self) -> int:
        return self.params.amplitude.size

    def output(self, t, x, u):
        return tuple(y[0] for y in self.output_batch(np.array([t])))

    def output_batch(self, t):
        p = self.params
        w = 2.0 * math.pi * p.frequency
        c, s = np.cos(w * t[:, None]), np.sin(w * t[:, None])
        A = p.amplitude
        q_d = A * (1.0 - c) + (p.offset if p.offset is not None else 0.0)
        return (q_d, A * w * s, A * w * w * c)


@register("quintic")
class Quintic(Trajectory):
    """Quintic point-to-point move, rest to rest."""

    @params_dataclass
    class Params:
        q_start: Vector
        q_end: Vector
        duration: float
        t_start: float = 0.0
        unit: str = "rad"

        def __post_init__(self):
            if self.q_start.shape != self.q_end.shape:
                raise ValueError(f"q_start has {self.q_start.size} entries, q_end has {self.q_end.size}")
            if self.duration <= 0:
                raise ValueError(f"duration must be > 0, got {self.duration}")
            if self.unit not in ("rad", "deg"):
                raise ValueError(f"unit must be 'rad' or 'deg', got {self.unit!r}")

    def __init__(self, name, params=None, *, rate=1):
        super().__init__(name, params, rate=rate)
        k = math.pi / 180.0 if self.params.unit == "deg" else 1.0
        self._q0 = self.params.q_start * k
        self._dq = (self.params.q_end - self.params.q_start) * k

    def size(self) -> int:
        return self.params.q_start.size

    def output(self, t, x, u):
        T = self.params.duration
        s = min(max((t - self.params.t_start) / T, 0.0), 1.0)
        s3 = s * s * s
        pos = s3 * (10.0 - 15.0 * s + 6.0 * s * s)
        vel = 30.0 * s * s * (1.0 - s) ** 2 / T
        acc = 60.0 * s * (1.0 - s) * (1.0 - 2.0 * s) / (T * T)
        return (self._q0 + pos * self._dq, vel * self._dq, acc * self._dq)

    def output_batch(self, t):
        T = self.params.duration
        s = np.clip((t - self.params.t_start) / T, 0.0, 1.0)[:, None]
        pos = s ** 3 * (10.0 - 15.0 * s + 6.0 * s * s)
        vel = 30.0 * s * s * (1.0 - s) ** 2 / T
        acc = 60.0 * s * (1.0 - s) * (1.0 - 2.0 * s) / (T * T)
        return (self._q0 + pos * self._dq, vel * self._dq, acc * self._dq)
