"""A joint sensor between an arm and its controller: noise, encoder quantization, delay.

The laws of the tutorial assume exact q and q'. This block measures them as a real drive does:

    q_m  = Q(q + noise_q w_q),   Q(x) = delta round(x / delta),  delta = 2 pi / counts_per_rev
    dq_m = dq + noise_dq w_dq

with w_q, w_dq independent standard normal samples, new at every step of the block (so
``noise_q`` and ``noise_dq`` are standard deviations, rad and rad/s), Q the encoder's
quantization to the nearest count (error within +-delta/2; ``counts_per_rev = 0``: none; give
the counts per revolution of the joint, i.e. the motor encoder's times the gear ratio), and the
measurement published ``delay_steps`` steps of the block later. With ``delay_steps = 0`` the
outputs depend on the inputs at the same instant (direct feedthrough); with a delay they depend
on the block's state only, so the sensor also breaks an algebraic loop. Before the first
``delay_steps`` steps have passed the outputs are the measurement at t0 (the arm was at rest
there before the run).

Random numbers come from the block's generator (:mod:`cosim.seeding`).
"""

from __future__ import annotations

import ctypes
import math
from dataclasses import field

import numpy as np

from ..block import Port, PythonBlock, params_dataclass, state_outputs
from ..params import Vector
from ..registry import register
from ..seeding import Seeded, check_seed


def _zero():
    return field(default_factory=lambda: np.array([0.0]))


@register("sensor")
class Sensor(Seeded, PythonBlock):
    """q, dq measured with Gaussian noise, encoder quantization and a delay of whole steps.

    Ports: inputs ``q`` (n, rad), ``dq`` (n, rad/s); outputs ``q``, ``dq`` (the measurements).
    n is ``n``, else the longest parameter, else 2; a one-entry parameter applies to every joint.
    """

    units = {"noise_q": "rad", "noise_dq": "rad/s", "counts_per_rev": "1/rev"}

    @params_dataclass
    class Params:
        noise_q: Vector = _zero()          # standard deviation of the angle noise
        noise_dq: Vector = _zero()         # standard deviation of the velocity noise
        counts_per_rev: Vector = _zero()   # encoder counts per joint revolution; 0: no quantization
        delay_steps: int = 0               # outputs delayed by this many steps of the block
        n: int | None = None               # number of joints (default: see the class)
        seed: int | None = None            # overrides simulation.seed for this block

        def __post_init__(self):
            names = ("noise_q", "noise_dq", "counts_per_rev")
            n = _joints(self)
            if n < 1:
                raise ValueError(f"n = {n}: expected the number of joints, >= 1")
            for k in names:
                m = getattr(self, k).size
                if m not in (1, n):
                    raise ValueError(f"{k} has {m} entries, expected 1 or n = {n}")
            for k in ("noise_q", "noise_dq"):
                if np.any(getattr(self, k) < 0):
                    raise ValueError(f"{k} = {getattr(self, k).tolist()}: expected standard "
                                     "deviations >= 0")
            c = self.counts_per_rev
            if np.any(c < 0) or np.any(c != np.round(c)):
                raise ValueError(f"counts_per_rev = {c.tolist()}: expected whole numbers >= 0 "
                                 "(0: no quantization)")
            if self.delay_steps < 0:
                raise ValueError(f"delay_steps = {self.delay_steps}: expected an integer >= 0")
            check_seed(self.seed, "seed")

    def __init__(self, name, params=None, *, rate=1):
        super().__init__(name, params, rate=rate)
        p = self.params
        self.n = n = _joints(p)
        self.inputs = (Port("q", n, "rad", "joint angles"), Port("dq", n, "rad/s", "joint velocities"))
        self.outputs = (Port("q", n, "rad", "measured joint angles"),
                        Port("dq", n, "rad/s", "measured joint velocities"))
        self.d = p.delay_steps
        self.feedthrough = ({"q": ("q",), "dq": ("dq",)} if self.d == 0
                            else state_outputs("q", "dq"))
        self._sigma = np.concatenate([np.broadcast_to(p.noise_q, (n,)), np.broadcast_to(p.noise_dq, (n,))])
        counts = np.broadcast_to(p.counts_per_rev, (n,))
        self._qidx = np.flatnonzero(counts > 0)            # the joints with an encoder
        self._delta = 2.0 * math.pi / counts[self._qidx]
        self._all_q = self._qidx.size == n                 # the usual case: one fancy index less

    # The state: the noise samples of the current step (2n), then the delay line, oldest first
    # (delay_steps x 2n): the outputs are a pure function of it and of the inputs.
    def initial_state(self):
        return np.concatenate([self.rng.standard_normal(2 * self.n), np.zeros(2 * self.n * self.d)])

    def measure(self, q, dq, w) -> np.ndarray:
        """(q_m, dq_m) of the inputs with the noise samples w (2n standard normal)."""
        m = np.concatenate((q, dq))
        m += self._sigma * w
        if self._all_q:
            n = self.n
            m[:n] = self._delta * np.round(m[:n] / self._delta)
        elif self._qidx.size:
            i = self._qidx
            m[i] = self._delta * np.round(m[i] / self._delta)
        return m

    def output(self, t, x, u):
        n = self.n
        if self.d == 0:
            m = self.measure(u[0], u[1], x[:2 * n])   # a new array: its halves need no copy
            return (m[:n], m[n:])
        m = x[2 * n:4 * n]
        return (m[:n].copy(), m[n:].copy())

    def update(self, t, x, u, h):
        n2 = 2 * self.n
        w = self.rng.standard_normal(n2)   # the next step's noise
        if not self.d:
            return w
        # the line moves on by one: the oldest measurement (x[n2:2 n2]) leaves, this one enters
        return np.concatenate([w, x[2 * n2:], self.measure(u[0], u[1], x[:n2])])

    def finish_start(self, t0):
        """With a delay, the line starts full of the measurement at t0 (the arm read at rest)."""
        self.u = self._get_u(self._vals)
        if self.d:
            n2 = 2 * self.n
            self.x[n2:] = np.tile(self.measure(self.u[0], self.u[1], self.x[:n2]), self.d)
        self._vals[self._out_slice] = self.output(t0, self.x, self.u)

    def c_step(self):
        """For the compiled loop: measure and update in C (cosim/cblocks/blocks.c, the operations
        of :meth:`measure` in order). The noise is still numpy's: before a chunk the block draws
        the rows of its advances in it at once (the same numbers as one draw per step, the same
        generator state after them: tests/test_cloop_blocks.py), and after it moves the generator
        on by the rows it used. A step the loop leaves after the sensor's advance in it (another
        block's call failed) is given back as it was before that advance."""
        from ..cblocks import SensorC, function
        from ..cloop import inputs_in, outputs_out
        from ..cloop import CHUNK, CStep, counts
        fns = [function(f) for f in ("cb_sensor_io", "cb_sensor_advance")]
        if any(isinstance(f, str) for f in fns):
            return next(f for f in fns if isinstance(f, str))
        n, n2, m = self.n, 2 * self.n, self.rate
        u, y = np.zeros(n2), np.zeros(n2)
        x, xprev = np.zeros(n2 * (1 + self.d)), np.zeros(n2 * (1 + self.d))
        sigma = np.ascontiguousarray(self._sigma, dtype=float)
        delta = np.ascontiguousarray(self._delta, dtype=float)
        qidx = np.ascontiguousarray(self._qidx, dtype=np.int64)
        S = SensorC(u.ctypes.data, y.ctypes.data, x.ctypes.data, xprev.ctypes.data, sigma.ctypes.data,
                    delta.ctypes.data, qidx.ctypes.data, None, 0, 0, n, self.d, qidx.size)
        me, keep = ctypes.addressof(S), [S, u, y, x, xprev, sigma, delta, qidx, None]
        ins, _ = inputs_in(self, u)

        # the steps a table covers: the last chunk's twice (a run that reports its progress
        # takes chunks of some 50 steps: a table of CHUNK rows would be mostly drawn for nothing)
        span = [CHUNK]
        drawn: list = [None, 0]   # the generator's state after the table, its rows

        # a step the loop left after the sensor advanced in it: (step, the x after() gave, the x
        # of the advance); the loop either retakes the step in Python (from the x before the
        # advance) or takes the rest of it in C (the failing call handled in Python: cloop's
        # resume), which skips the advance: then the chunk starts at that step with x untouched
        left: list = [None]

        def before(k: int) -> int:
            p, left[0] = left[0], None
            if p is not None and p[0] == k and self.x is p[1]:   # the rest of step k in C
                self.x = p[2]
                self.rng.standard_normal(n2)   # the row its advance took
            u[:n], u[n:] = self.u
            x[:] = self.x
            rows = counts(k, k + span[0], m)
            # the generator stays where it is: the loop may not take the chunk (limit() asks
            # every block before it knows); after() moves it on by the rows used
            bits = self.rng.bit_generator
            state = bits.state
            keep[-1] = table = np.ascontiguousarray(self.rng.standard_normal((rows, n2)))
            drawn[:] = bits.state, rows
            bits.state = state
            S.table, S.row, S.rows = table.ctypes.data, 0, rows
            return k + span[0]

        def after(k0: int, k1: int) -> None:
            used = S.row
            advanced = x.copy() if used > counts(k0, k1, m) else None
            if advanced is not None:   # in step k1, which the loop left: as before its advance
                x[:] = xprev
                used -= 1
            self.x = x.copy()
            left[0] = None if advanced is None else (k1, self.x, advanced)
            self.u = (u[:n].copy(), u[n:].copy())
            if used == drawn[1]:
                self.rng.bit_generator.state = drawn[0]
            elif used:
                self.rng.standard_normal((used, n2))
            span[0] = min(CHUNK, max(64, 2 * (k1 - k0)))

        io = ins if self.d else [*ins, ("call", fns[0], me, "its C io (cb_sensor_io)"), *outputs_out(self, y)]
        # with a delay the outputs are the oldest measurement of the line: copied from x
        refresh = [("out", s, x.ctypes.data + 8 * (n2 + i * n), n) for i, s in enumerate(self._out_slots)]
        return CStep(io=io, advance=[("call", fns[1], me, "its C advance (cb_sensor_advance)")],
                     refresh=refresh if self.d else [], before=before, after=after, keep=tuple(keep))


def _joints(p) -> int:
    if p.n is not None:
        return p.n
    longest = max(getattr(p, k).size for k in ("noise_q", "noise_dq", "counts_per_rev"))
    return longest if longest > 1 else 2
