"""The C steps of the small Python blocks (cosim/cblocks): a run gives the same bits in the
compiled loop as in the Python loop, for the shipped scenarios they make compiled (reduced to
1 s) and for small graphs written here (multi-rate, -0.0, a sensor with and without a delay, a
step the compiled loop leaves to Python after the sensor advanced in it, a paused run).
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np
import pytest

import cosim
from cosim.block import Port, PythonBlock, state_outputs
from cosim.master import Connection, Master, Recorder
from cosim.plants.flexible import FlexibleJointDamping
from cosim.plants.motors import TorqueDrive
from cosim.plants.sensor import Sensor
from cosim.results import MemorySink
from cosim.signals import Constant, Gain, Sum
from cosim.trajectories import Cosine

ROOT = Path(__file__).resolve().parents[1] / "scenarios"
BLOCKS_OF = {   # the shipped scenarios that took the Python loop for these blocks alone
    "slotine_li_2link_motor.toml": "torque_drive",
    "slotine_li_2link_motor_lag.toml": "torque_drive",
    "puma560_motors.toml": "torque_drive",
    "slotine_li_2link_flexible.toml": "fj_damping",
    "slotine_li_2link_flexible_arm.toml": "fj_damping",
    "slotine_li_2link_disturbance.toml": "sensor",
    "benchmark/sensor_2link.toml": "sensor",
}


def bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=float).view(np.int64)


@pytest.fixture
def loop(monkeypatch):
    """Set Master.loop for the test (restored after it)."""
    return lambda value: monkeypatch.setattr(Master, "loop", value)


@pytest.mark.parametrize("name", sorted(BLOCKS_OF))
def test_shipped_scenario_is_compiled_and_bit_identical(name, loop):
    res = {}
    for which in ("python", "auto"):
        loop(which)
        res[which] = cosim.run(ROOT / name, t_end=1.0, log=False)
    a, b = res["python"], res["auto"]
    assert a.metrics["loop"] == "python"
    assert b.metrics["loop"] == "compiled", b.metrics.get("loop_why")
    assert a.status == b.status == "completed"
    assert len(a.data) > 100 and np.array_equal(bits(a.data), bits(b.data))
    assert np.array_equal(a.time, b.time)


# ---------- small graphs ----------

def run_both(make, t_end, loop, pause=None):
    """Each loop's rows ({signal: array}), its refusal and its blocks: ``make()`` builds
    (blocks, connections, h) afresh; ``pause``: the run taken in two pieces, the state of every
    block taken at the pause."""
    out = {}
    for which in ("python", "auto"):
        loop(which)
        blocks, conns, h = make()
        m = Master(blocks, [Connection.parse(c) for c in conns], h)
        sig = m.signals()
        mem = MemorySink()
        rec = Recorder([n for n, _ in sig], [p.size for _, p in sig], [mem], chunk=300)
        run = m.start(t_end, recorder=rec)
        states = None
        if pause is not None:
            run.advance(pause)
            states = {b.name: b.get_state() for b in blocks}
        run.advance(run.n_steps)
        stats = run.finish()
        assert stats.status == "completed", stats.message
        t, d = mem.arrays(rec.width)
        out[which] = ({n: d[:, rec.column(n)] for n, _ in sig}, t, m._c_refusal, m, states)
    return out["python"], out["auto"]


def assert_same(py, c, min_rows=100):
    rows, t, why, _, _ = c
    assert why is None, why
    assert py[2] is not None                    # the Python loop ran Python
    assert np.array_equal(py[1], t) and len(t) >= min_rows
    for n, v in py[0].items():
        assert np.array_equal(bits(v), bits(rows[n])), n


def signals_chain(rates):
    """A source through gain, sum (with a constant), torque_drive and fj_damping, each at its
    rate: k = 0 on one element makes -0.0 of the negative half-waves (kept by the sum's +)."""
    r_g, r_s, r_d, r_f = rates
    blocks = [
        Cosine("ref", Cosine.Params(amplitude=np.array([0.7, -0.4]), frequency=np.array([1.3]))),
        Gain("g", Gain.Params(k=np.array([-2.5, 0.0])), rate=r_g),
        Constant("c", Constant.Params(value=np.array([0.25, -0.0]))),
        Sum("s", Sum.Params(n=2, signs=np.array([1.0, -1.0])), rate=r_s),
        TorqueDrive("drive", TorqueDrive.Params(R_a=np.array([1.16, 2.0]), G=np.array([100.0])), rate=r_d),
        FlexibleJointDamping("damp", FlexibleJointDamping.Params(K_fj=np.array([51.25, 3.0])), rate=r_f),
        Gain("g1", Gain.Params(k=np.array([1.5]), n=2)),   # a one-entry k broadcast
        Gain("g2", Gain.Params(k=np.array([-1.0, 1e-3]))),
    ]
    # the gains' ports have no unit: V into N.m through g1
    conns = ["ref.q_d -> g.u", "g.y -> s.u1", "c.y -> s.u2", "s.y -> drive.tau_cmd", "ref.dq_d -> drive.dq",
             "drive.u -> g1.u", "g1.y -> damp.tau_r", "ref.dq_d -> damp.dq", "g.y -> damp.dq_m",
             "damp.tau -> g2.u"]
    return blocks, conns, 1e-3


@pytest.mark.parametrize("rates", [(1, 1, 1, 1), (2, 1, 3, 2)])
def test_gain_sum_constant_drive_damping_are_bit_identical(rates, loop):
    py, c = run_both(lambda: signals_chain(rates), 2.5, loop)
    assert_same(py, c)
    g = py[0]["g.y"]
    assert np.any(bits(g[:, 1]) == bits(np.array([-0.0]))[0])   # 0 x (q_d <= 0): the -0.0 did occur
    if rates[0] > 1:   # held between the gain's steps
        assert np.array_equal(g[1::2], g[0:-1:2])
    # the C steps leave the held inputs where the Python io does
    gp, gc = py[3].by_name["damp"], c[3].by_name["damp"]
    assert all(np.array_equal(a, b) for a, b in zip(gp.u, gc.u))


class Flaky(PythonBlock):
    """x' = u summed per step (y = x); its C advance fails once at t_fail, where the loop leaves
    the step to Python (as a law twin that declines an instant: the blocks that advanced in C
    before it in that step must be taken back), or, ``handled``, the block takes that advance in
    Python and the loop the rest of the step (as a Model Exchange FMU's event: the blocks that
    advanced before it must stay advanced)."""

    def __init__(self, name, t_fail=None, rate=1, handled=False):
        super().__init__(name, rate=rate)
        self.inputs, self.outputs = (Port("u", 2),), (Port("y", 2),)
        self.feedthrough = state_outputs("y")
        self.t_fail, self.failures, self.handled = t_fail, 0, handled

    def initial_state(self):
        return np.zeros(2)

    def update(self, t, x, u, h):
        return x + u[0]

    def output(self, t, x, u):
        return (x.copy(),)

    def c_step(self):
        from cosim.cloop import CStep
        ub, xb = np.zeros(2), np.zeros(2)
        me = self

        def advance(_, t, H):
            if me.t_fail is not None and not me.failures and t >= me.t_fail:
                me.failures += 1
                return 1
            xb[:] = xb + ub
            return 0

        fn = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_double, ctypes.c_double)(advance)

        def before(k):
            xb[:] = self.x

        def after(k0, k1):
            self.x, self.u = xb.copy(), (ub.copy(),)

        def failed(where, rc, t, H):
            if self.handled:
                self.x = self.update(t, self.x, self.u, H)
                return True

        return CStep(io=[("in", self._in_slots[0], ub.ctypes.data, 2)],
                     advance=[("call", ctypes.cast(fn, ctypes.c_void_p).value, None)],
                     refresh=[("out", self._out_slots[0], xb.ctypes.data, 2)],
                     before=before, after=after, failed=failed, keep=(fn, ub, xb))


def sensor_graph(delay, rate, counts, t_fail=None, handled=False):
    """A source measured by a sensor (noise on both, quantization of `counts`), summed by Flaky;
    the sensor before Flaky in the blocks' order, so it advances first in a step."""
    blocks = [
        Cosine("ref", Cosine.Params(amplitude=np.array([0.5, 0.8]), frequency=np.array([1.0]))),
        Sensor("sensor", Sensor.Params(noise_q=np.array([2e-4]), noise_dq=np.array([0.02, 0.0]),
                                       counts_per_rev=np.array(counts, float), delay_steps=delay), rate=rate),
        Flaky("sum", t_fail, handled=handled),
    ]
    conns = ["ref.q_d -> sensor.q", "ref.dq_d -> sensor.dq", "sensor.dq -> sum.u"]
    return blocks, conns, 1e-3


@pytest.mark.parametrize("delay,rate,counts", [(0, 1, [4096.0, 4096.0]), (0, 2, [4096.0, 0.0]),
                                               (2, 1, [0.0, 1024.0]), (3, 2, [4096.0, 4096.0])])
def test_sensor_is_bit_identical(delay, rate, counts, loop):
    py, c = run_both(lambda: sensor_graph(delay, rate, counts), 2.5, loop)
    assert_same(py, c)
    q = py[0]["sensor.q"]
    assert len(np.unique(q[:, 0])) > 50          # the noise and the source move it
    # the generator is where the Python loop left it: the same next numbers
    sp, sc = py[3].by_name["sensor"], c[3].by_name["sensor"]
    assert np.array_equal(sp.rng.standard_normal(4), sc.rng.standard_normal(4))
    assert np.array_equal(sp.x, sc.x)


@pytest.mark.parametrize("delay", [0, 2])
@pytest.mark.parametrize("handled", [False, True])
def test_a_step_left_after_the_sensor_advanced_in_c(delay, handled, loop):
    """Flaky's C advance fails at t = 1.2345 after the sensor's advanced in that step: Python
    retakes the step (the sensor taken back: its state and its generator), or, handled, the loop
    takes the rest of it (the sensor advanced once); the bits hold either way."""
    py, c = run_both(lambda: sensor_graph(delay, 1, [4096.0, 4096.0], t_fail=1.2345, handled=handled), 2.5, loop)
    assert c[3].by_name["sum"].failures == 1
    assert_same(py, c)


def test_a_paused_run_has_the_python_loops_state(loop):
    """Paused mid-chunk, each block's state (the sensor's x, held inputs and generator) is the
    Python loop's, and the run taken in two pieces gives the same bits."""
    py, c = run_both(lambda: sensor_graph(1, 1, [4096.0, 4096.0]), 2.5, loop, pause=1377)
    assert_same(py, c)
    (xp, up, *_), gp = py[4]["sensor"]
    (xc, uc, *_), gc = c[4]["sensor"]
    assert np.array_equal(xp, xc) and gp == gc
    assert all(np.array_equal(a, b) for a, b in zip(up, uc))


def test_an_lti_block_keeps_the_python_loop_and_says_why(loop):
    from cosim.lti import LTI

    def make():
        return ([Cosine("ref"), LTI("filt", LTI.Params(num=(np.array([1.0]),), den=(np.array([0.01, 1.0]),), n=2))],
                ["ref.q_d -> filt.u"], 1e-3)
    py, c = run_both(make, 0.2, loop)
    assert "block 'filt' has no C step (an lti block" in c[2]
    assert all(np.array_equal(bits(v), bits(c[0][n])) for n, v in py[0].items())


def test_a_table_of_draws_is_the_draws_one_at_a_time():
    """What the sensor's C step stands on: K rows drawn at once from its generator are the K
    draws of one row each, and leave the generator in the same state."""
    for n2 in (2, 4, 12):
        one, table = Sensor("s").rng, Sensor("s").rng
        rows = np.array([one.standard_normal(n2) for _ in range(1000)])
        assert np.array_equal(bits(rows), bits(table.standard_normal((1000, n2))))
        assert one.bit_generator.state == table.bit_generator.state
