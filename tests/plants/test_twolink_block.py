"""The Slotine-Li arm as a Python block (cosim/plants/arms.py): its C step (twolink.c, the FMU's
code) against classic RK4 of the block's own numpy model, and a blown-up step reported as such."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import cosim
from cosim.block import PythonBlock
from cosim.params import parse
from cosim.plants.arms import SlotineLiArm

H = 1e-3
SCEN = Path(__file__).parents[2] / "scenarios" / "slotine_li_2link.toml"


def arm(**params) -> SlotineLiArm:
    return SlotineLiArm("robot", parse(SlotineLiArm.Params, params, "params"))


def tau(t: float) -> np.ndarray:
    return np.array([20.0 * np.sin(3.0 * t), -8.0 * np.cos(5.0 * t)])


@pytest.mark.parametrize("params", [
    {},
    {"m1": 2.0, "me": 0.7, "delta_e": -0.4, "lce": 0.9, "n_substeps": 3, "q0": [0.4, -1.0], "dq0": [2.0, -3.0]},
])
def test_c_step_is_rk4_of_the_numpy_model(params):
    """Two seconds of steps under a varying held torque: the C step and PythonBlock's RK4 of the
    numpy derivative (SlotineLi2Link.forward_dynamics) follow the same arithmetic."""
    blk = arm(**params)
    x_c = x_py = blk.initial_state()
    moved = worst = 0.0
    for k in range(2000):
        u = (tau(k * H), np.zeros(2))
        x_c = blk.update(k * H, x_c, u, H)
        x_py = PythonBlock.update(blk, k * H, x_py, u, H)
        moved = max(moved, float(np.abs(x_c).max()))
        worst = max(worst, float(np.max(np.abs(x_c - x_py) / (1.0 + np.abs(x_py)))))
    assert worst < 1e-12
    assert moved > 1.0  # the arm really moved
    q, dq, ddq, tau_f = blk.output(2.0, x_c, (tau(2.0), np.zeros(2)))
    np.testing.assert_array_equal(np.concatenate([q, dq]), x_c)
    np.testing.assert_allclose(ddq, blk.model.forward_dynamics(q, dq, tau(2.0)), rtol=1e-13, atol=1e-12)
    np.testing.assert_array_equal(tau_f, np.zeros(2))      # no friction by default


def test_update_is_a_pure_function_of_its_arguments():
    blk = arm()
    x0 = np.array([0.1, 0.2, 0.3, 0.4])
    u = (np.array([1.0, -1.0]), np.array([0.5, 0.25]))
    a = blk.update(0.0, x0, u, H)
    b = blk.update(0.0, x0, u, H)
    assert a is not b and np.array_equal(a, b)
    np.testing.assert_array_equal(x0, [0.1, 0.2, 0.3, 0.4])
    blk.update(0.0, a, (np.array([50.0, 9.0]), np.zeros(2)), H)  # shared buffers do not leak into results
    np.testing.assert_array_equal(a, b)


def test_a_non_finite_step_raises():
    blk = arm()
    with pytest.raises(FloatingPointError, match="not finite"):
        blk.update(0.0, blk.initial_state(), (np.array([np.inf, 0.0]), np.zeros(2)), H)


def test_unstable_loop_with_the_block_plant_is_a_divergence():
    res = cosim.run(SCEN, step=0.05, log=False, overrides={"components.robot.block": "slotine_li_2link"})
    assert res.status == "diverged", res.message
    assert res.components["robot"] == "python slotine_li_2link"


@pytest.mark.parametrize("friction", [
    {},
    {"F_v": [5.0, 2.0], "F_c": [10.0, 5.0], "F_s": [12.0, 6.0], "v_s": [0.05, 0.05]},
    {"friction": "lugre", "F_v": [0.5, 0.2], "F_c": [1.0, 0.5], "sigma0": [200.0, 100.0],
     "sigma1": [1.5, 0.9]},
], ids=["none", "static", "lugre"])
def test_master_fast_path_equals_the_pure_functions(friction):
    """advance()/refresh() take one C call per step; they must give exactly what update() and
    output() give, ddq and tau_f included (at the new state, with the torque held over the last
    step)."""
    from cosim.master import Master, Recorder
    from cosim.results import MemorySink

    blk = arm(q0=[0.2, -0.3], dq0=[1.0, 0.5], **friction)
    mem = MemorySink()
    m = Master([blk], [], H, constants={("robot", "tau"): [3.0, -1.5]})
    rec = Recorder(["robot.q", "robot.dq", "robot.ddq", "robot.tau_f"], [2, 2, 2, 2], [mem], chunk=64)
    m.run(0.5, recorder=rec)
    t, data = mem.arrays(rec.width)
    assert (np.abs(data[:, 6:]).max() > 0.1) == bool(friction)
    ref = arm(q0=[0.2, -0.3], dq0=[1.0, 0.5], **friction)
    x, u, rows = ref.initial_state(), (np.array([3.0, -1.5]), np.zeros(2)), []
    for k in range(t.size):
        # at t0 too: the master starts the blocks with the connected inputs (here the constant)
        rows.append(np.concatenate(ref.output(k * H, x, u)))
        x = ref.update(k * H, x, u, H)
    np.testing.assert_array_equal(data, np.array(rows))


def test_tau_ext_enters_exactly_like_tau():
    """tau_ext is added to tau (eq. 17's right-hand side): tau - d with tau_ext = d moves the arm
    as tau alone, bit for bit, through the master's fast path too; and d alone does move it."""
    from cosim.master import Master, Recorder
    from cosim.results import MemorySink

    def run(tau_, ext):
        mem = MemorySink()
        m = Master([arm(dq0=[0.5, -1.0])], [], H,
                   constants={("robot", "tau"): tau_, ("robot", "tau_ext"): ext})
        rec = Recorder(["robot.q", "robot.dq", "robot.ddq"], [2, 2, 2], [mem], chunk=64)
        m.run(0.5, recorder=rec)
        return mem.arrays(rec.width)[1]

    d = [2.0, -1.25]   # sums that are exact in binary, so the comparison can be exact
    a = run([3.0, 1.0], [0.0, 0.0])
    b = run([1.0, 2.25], d)
    np.testing.assert_array_equal(a, b)
    c = run([3.0, 1.0], d)
    assert np.abs(c[:, :4] - a[:, :4]).max() > 1e-2
    blk = arm()
    x = np.array([0.1, 0.2, 0.3, 0.4])
    tau_, ext = np.array([1.0, -1.0]), np.array([0.5, 0.25])
    np.testing.assert_array_equal(blk.update(0.0, x, (tau_, ext), H),
                                  blk.update(0.0, x, (tau_ + ext, np.zeros(2)), H))
    np.testing.assert_allclose(blk.output(0.0, x, (tau_, ext))[2],
                               blk.model.forward_dynamics(x[:2], x[2:], tau_ + ext), rtol=1e-13)
    assert [(p.name, p.size, p.unit) for p in blk.inputs] == [("tau", 2, "N.m"), ("tau_ext", 2, "N.m")]
