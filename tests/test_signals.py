"""The small signal blocks, tested alone through their pure functions, and the trajectories."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cosim.signals import Constant, Delay, Gain, Sine, Sum
from cosim.trajectories import Cosine, Quintic


def test_constant_gain_sum_sine():
    (y,) = Constant("c", Constant.Params(value=np.array([1.0, 2.0]))).output(0.0, None, ())
    np.testing.assert_array_equal(y, [1.0, 2.0])
    g = Gain("g", Gain.Params(k=np.array([2.0, -1.0])))
    np.testing.assert_array_equal(g.output(0, None, (np.array([3.0, 4.0]),))[0], [6.0, -4.0])
    s = Sum("s", Sum.Params(n=2, signs=np.array([1.0, -1.0])))
    np.testing.assert_array_equal(s.output(0, None, (np.array([3.0, 4.0]), np.array([1.0, 1.0])))[0], [2.0, 3.0])
    w = Sine("w", Sine.Params(amplitude=np.array([2.0]), frequency=0.5, phase=0.1))
    assert w.output(0.3, None, ())[0][0] == pytest.approx(2.0 * math.sin(2 * math.pi * 0.5 * 0.3 + 0.1))
    assert set(g.feedthrough["y"]) == {"u"} and set(s.feedthrough["y"]) == {"u1", "u2"}


def test_delay_is_one_step_and_has_no_feedthrough():
    d = Delay("d", Delay.Params(n=1, y0=np.array([7.0])))
    assert d.feedthrough_outputs == ()
    x = d.initial_state()
    seen = []
    for k in range(4):
        (y,) = d.output(k, x, (np.array([float(k)]),))
        seen.append(y[0])
        x = d.update(k, x, (np.array([float(k)]),), 1.0)
    assert seen == [7.0, 0.0, 1.0, 2.0]


def test_quintic_is_rest_to_rest_and_consistent():
    p = Quintic.Params(q_start=np.array([-60.0, 20.0]), q_end=np.array([60.0, -70.0]), duration=2.0,
                       t_start=0.5, unit="deg")
    tr = Quintic("r", p)
    q0, dq0, a0 = tr.output(0.5, None, ())
    q1, dq1, a1 = tr.output(2.5, None, ())
    np.testing.assert_allclose(q0, np.radians([-60, 20]))
    np.testing.assert_allclose(q1, np.radians([60, -70]))
    np.testing.assert_allclose(np.concatenate([dq0, dq1, a0, a1]), 0.0, atol=1e-12)
    # dq_d and ddq_d are the derivatives of q_d (central differences)
    for t in (0.9, 1.5, 2.2):
        eps = 1e-6
        qp, qm = tr.output(t + eps, None, ())[0], tr.output(t - eps, None, ())[0]
        dp, dm = tr.output(t + eps, None, ())[1], tr.output(t - eps, None, ())[1]
        np.testing.assert_allclose(tr.output(t, None, ())[1], (qp - qm) / (2 * eps), rtol=1e-6)
        np.testing.assert_allclose(tr.output(t, None, ())[2], (dp - dm) / (2 * eps), rtol=1e-5)


def test_cosine_is_example_9_2():
    c = Cosine("r")
    q, dq, ddq = c.output(0.25, None, ())
    np.testing.assert_allclose(q, np.array([math.pi / 6, math.pi / 4]) * (1 - math.cos(math.pi / 2)))
    eps = 1e-6
    np.testing.assert_allclose(dq, (c.output(0.25 + eps, None, ())[0] - c.output(0.25 - eps, None, ())[0]) / (2 * eps), rtol=1e-6)


@pytest.mark.parametrize("block", [
    Cosine("r", Cosine.Params(amplitude=np.array([0.3, -0.2, 0.1]), frequency=np.array([1.7]), offset=np.array([1.0, 0.0, -1.0]))),
    Quintic("r", Quintic.Params(q_start=np.array([0.0, 1.0]), q_end=np.array([1.0, -1.0]), duration=0.7, t_start=0.2)),
])
def test_batched_outputs_equal_the_per_step_outputs(block):
    t = np.linspace(0.0, 2.0, 401)
    batch = block.output_batch(t)
    for i in (0, 57, 200, 400):
        for yb, y in zip(batch, block.output(float(t[i]), None, ())):
            np.testing.assert_allclose(yb[i], y, rtol=1e-13, atol=1e-15)


def test_a_source_block_through_the_master_computes_ahead_and_stays_on_the_grid():
    from cosim.master import Master, Recorder
    from cosim.results import MemorySink
    for rate in (1, 3):
        blk = Cosine("r", rate=rate)
        blk.BATCH = 16  # several refills within the run
        m = Master([blk], [], 1e-3)
        mem = MemorySink()
        rec = Recorder(["r.q_d"], [2], [mem], chunk=50)
        m.run(0.1, recorder=rec)
        t, d = mem.arrays(2)
        held = np.array([blk.output(float(t[(i // rate) * rate]), None, ())[0] for i in range(len(t))])
        np.testing.assert_allclose(d, held, rtol=1e-13, atol=1e-15)
