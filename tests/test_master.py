"""The master: ordering from feedthrough, zero-order hold, multi-rate, loops, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cosim.errors import AlgebraicLoopError, ConnectionError_, CosimError, ScenarioError
from cosim.block import Port, PythonBlock
from cosim.master import Connection, Master, Recorder
from cosim.results import MemorySink

from blocks import Clock, Gain, Integrator, Log, Sampler


def C(*texts):
    return [Connection.parse(t) for t in texts]


def record(master, t_end):
    sig = master.signals()
    mem = MemorySink()
    rec = Recorder([n for n, _ in sig], [p.size for _, p in sig], [mem], chunk=7)
    stats = master.run(t_end, recorder=rec)
    t, d = mem.arrays(rec.width)
    return stats, t, {n: d[:, rec.column(n)] for n, _ in sig}


def test_feedthrough_chain_is_ordered_whatever_the_listing_order():
    # listed backwards: g2 needs g1's output at the same instant, g1 needs the clock's
    blocks = [Gain("g2", Gain.Params(k=3.0)), Gain("g1", Gain.Params(k=2.0)), Clock("clock")]
    m = Master(blocks, C("clock.t -> g1.u", "g1.y -> g2.u"), 0.1)
    assert [b.name for b in m.order].index("g1") < [b.name for b in m.order].index("g2")
    _, t, s = record(m, 1.0)
    # same instant: g2 = 3 * 2 * t exactly, no one-step lag
    np.testing.assert_allclose(s["g2.y"][:, 0], 6.0 * t, rtol=0, atol=1e-12)


def test_integrator_of_clock_is_exact_for_rk4():
    # y' = u with u = t held over each step (ZOH): y(t_k) = sum h * t_j = h^2 k (k-1) / 2
    blocks = [Clock("clock"), Integrator("int")]
    h = 0.01
    m = Master(blocks, C("clock.t -> int.u"), h)
    _, t, s = record(m, 1.0)
    k = np.round(t / h)
    np.testing.assert_allclose(s["int.y"][:, 0], h * h * k * (k - 1) / 2, atol=1e-12)


def test_zero_order_hold_feedback_loop_through_state_block():
    # x' = -x through a gain of -1: a sampled loop, exact solution of the ZOH discretisation
    # is x_k = (1 - h)^k (input held, RK4 exact for a constant input).
    h = 0.05
    m = Master([Integrator("int", Integrator.Params(x0=1.0)), Gain("g", Gain.Params(k=-1.0))],
               C("int.y -> g.u", "g.y -> int.u"), h)
    _, t, s = record(m, 2.0)
    k = np.round(t / h)
    np.testing.assert_allclose(s["int.y"][:, 0], (1 - h) ** k, rtol=1e-12)
    # and it converges to exp(-t) at first order as h -> 0
    assert abs(s["int.y"][-1, 0] - math.exp(-2.0)) < 0.01


def test_multirate_slow_block_samples_and_holds():
    # sampler at rate 5 (every 5th step): it sees the clock only at its own steps and holds
    h = 0.001
    log = Log("log")
    m = Master([Clock("clock"), Sampler("s", rate=5), log], C("clock.t -> s.u", "s.y -> log.u"), h)
    _, t, sig = record(m, 0.05)
    y = sig["s.y"][:, 0]
    k = np.round(t / h).astype(int)
    # the value published at step k is the clock sampled at the last multiple of 5 before k (held
    # for 5 steps), appearing one slow period after it was sampled
    expected = np.where(k >= 5, ((k // 5) - 1) * 5 * h, -1.0)
    np.testing.assert_allclose(y, expected, atol=1e-12)
    # the fast logger saw the held value at every step
    assert len(log.seen) == len(t)


def test_multirate_slow_integrator_advances_by_its_own_period():
    h = 0.001
    m = Master([Clock("clock"), Integrator("int", rate=10)], C("clock.t -> int.u"), h)
    _, t, s = record(m, 0.1)
    k = np.round(t / h).astype(int)
    # updated only at multiples of 10 steps; y at 10j = sum over slow steps of H * t_slow
    H = 10 * h
    j = k // 10
    expected = H * H * j * (j - 1) / 2
    np.testing.assert_allclose(s["int.y"][:, 0], expected, atol=1e-12)


def test_algebraic_loop_is_refused_naming_blocks_and_ports():
    blocks = [Gain("a"), Gain("b")]
    with pytest.raises(AlgebraicLoopError) as ei:
        Master(blocks, C("a.y -> b.u", "b.y -> a.u"), 0.1)
    msg = str(ei.value)
    assert "algebraic loop" in msg
    for part in ("a.y", "b.u", "b.y", "a.u"):
        assert part in msg


def test_loop_through_a_state_block_is_fine():
    m = Master([Gain("a", Gain.Params(k=-1.0)), Integrator("b", Integrator.Params(x0=1.0))],
               C("a.y -> b.u", "b.y -> a.u"), 0.1)
    stats, t, s = record(m, 1.0)
    assert stats.status == "completed" and s["b.y"][-1, 0] == pytest.approx(0.9 ** 10)


@pytest.mark.parametrize("conns, needle", [
    (("clock.t -> nope.u",), "no block named 'nope'"),
    (("clock.x -> int.u",), "has no output 'x'"),
    (("clock.t -> int.y",), "has no input 'y'"),
    (("clock.t -> int.u", "clock.t -> int.u"), "already connected"),
    ((), "int.u (size 1) is not connected"),
])
def test_connection_errors(conns, needle):
    with pytest.raises(ConnectionError_) as ei:
        Master([Clock("clock"), Integrator("int")], C(*conns), 0.1)
    assert needle in str(ei.value)


def test_step_must_be_positive():
    with pytest.raises(ScenarioError, match="step must be > 0"):
        Master([Clock("c")], [], 0.0)


def test_constant_input_replaces_a_connection():
    m = Master([Integrator("int")], [], 0.1, constants={("int", "u"): 2.0})
    _, t, s = record(m, 1.0)
    np.testing.assert_allclose(s["int.y"][:, 0], 2.0 * t, atol=1e-12)


def test_runs_are_deterministic():
    def once():
        m = Master([Integrator("int", Integrator.Params(x0=1.0)), Gain("g", Gain.Params(k=-3.0)),
                    Sampler("s", rate=3)], C("int.y -> g.u", "g.y -> int.u", "g.y -> s.u"), 0.01)
        return record(m, 1.0)[2]
    a, b = once(), once()
    for k in a:
        assert np.array_equal(a[k], b[k])


def test_divergence_is_reported_with_its_time_not_raised():
    # x' = +10 x: unstable; g.y = 10 x crosses the bound 1e3 near t = ln(100)/10 = 0.46 s
    m = Master([Integrator("int", Integrator.Params(x0=1.0)), Gain("g", Gain.Params(k=10.0))],
               C("int.y -> g.u", "g.y -> int.u"), 1e-3)
    stats = m.run(5.0, diverge_bound=1e3, check_every=10)
    assert stats.status == "diverged"
    assert "diverged at t = " in stats.message
    t_div = float(stats.message.split("t = ")[1].split(" ")[0])
    assert 0.45 < t_div < 0.48
    assert "g.y exceeds" in stats.message


def test_metrics_stop_at_the_first_non_finite_row():
    from cosim.results import MetricsSink
    m = MetricsSink([("q", slice(0, 1), slice(1, 2))], [("robot.tau", slice(2, 3))])
    m.write(np.arange(3.0), np.array([[1.0, 0.0, 2.0], [3.0, 0.0, 1.0], [np.inf, 0.0, 5.0]]))
    m.write(np.arange(3.0, 4.0), np.array([[100.0, 0.0, 100.0]]))   # after the blow-up: ignored
    out = m.metrics()
    assert out["max_e"][0] == 3.0 and out["max_tau"][0] == 2.0
    assert out["rms_e"][0] == pytest.approx(np.sqrt((1 + 9) / 2))
    assert out["tracks"]["q"]["max"][0] == 3.0 and out["effort"]["robot.tau"][0] == 2.0


def test_a_block_that_declares_no_feedthrough_is_ordered_as_if_it_had_all():
    # The safe default: an output not listed in `feedthrough` depends on every input, so a gain
    # written without the declaration still gives 2 t at t (not 2 (t - h), one step late).
    class Forgetful(Gain):
        feedthrough = {}

    m = Master([Forgetful("g", Gain.Params(k=2.0)), Clock("clock")], C("clock.t -> g.u"), 0.1)
    assert m.by_name["g"].feedthrough_outputs == (0,)
    _, t, s = record(m, 1.0)
    np.testing.assert_allclose(s["g.y"][:, 0], 2.0 * t, rtol=0, atol=1e-12)


class _Shapes(PythonBlock):
    """Publishes its outputs as the arrays a block may hand over: a strided view, integers, a
    buffer it overwrites at the next step (the recorder copies each row when it takes it)."""

    inputs = (Port("u", 1),)
    outputs = (Port("view", 2), Port("ints", 2), Port("reused", 2))
    feedthrough = {"view": ("u",), "ints": ("u",), "reused": ("u",)}

    def start(self, t0):
        self._buf = np.zeros(2)
        super().start(t0)

    def output(self, t, x, u):
        k = float(u[0][0])
        self._buf[:] = (k, -k)   # the same array every step, overwritten
        return (np.array([[k, 0.0], [2.0 * k, 0.0]])[:, 0], np.array([1, 2]) * round(k * 10),
                self._buf)


def test_recorded_rows_hold_each_output_as_it_was_at_its_step():
    m = Master([Clock("clock"), _Shapes("s")], C("clock.t -> s.u"), 0.1)
    stats, t, s = record(m, 1.0)
    assert stats.status == "completed"
    np.testing.assert_array_equal(s["s.view"], np.c_[t, 2.0 * t])
    np.testing.assert_array_equal(s["s.ints"], np.c_[1, 2] * np.round(t * 10)[:, None])
    np.testing.assert_array_equal(s["s.reused"], np.c_[t, -t])


class _Reused(_Shapes):
    outputs = (Port("reused", 2),)
    feedthrough = {"reused": ("u",)}

    def output(self, t, x, u):
        return super().output(t, x, u)[2:]


def test_a_reused_float_buffer_is_recorded_as_it_was_at_each_step():
    # every output a contiguous float array: the recorder's fast packing (bytes joined)
    m = Master([Clock("clock"), _Reused("s")], C("clock.t -> s.u"), 0.1)
    _, t, s = record(m, 1.0)
    np.testing.assert_array_equal(s["s.reused"], np.c_[t, -t])


class _Grows(PythonBlock):
    inputs = (Port("u", 1),)
    outputs = (Port("y", 1),)
    feedthrough = {"y": ("u",)}

    def output(self, t, x, u):
        return (np.zeros(1 if t < 0.25 else 2),)


def test_an_output_that_changes_its_size_midway_is_an_error_naming_the_time():
    m = Master([Clock("clock"), _Grows("g")], C("clock.t -> g.u"), 0.1)
    sig = m.signals()
    rec = Recorder([n for n, _ in sig], [p.size for _, p in sig], [MemorySink()], chunk=7)
    with pytest.raises(CosimError, match=r"t = 0\.3 s.*float array of its port's size"):
        m.run(1.0, recorder=rec)
