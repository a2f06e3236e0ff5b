"""The Slotine-Li scenario co-simulated against the monolithic closed loop solved by scipy.

The reference is written in tests/twolink_reference.py and here from eqs. 91-97, independently of cosim's
model and controller code: one ODE in (q, dq, theta_hat), solved with DOP853 at rtol 1e-11.
The co-simulation holds tau and samples q over each communication step h, so it differs from
the continuous loop by O(h): the difference must be small at h = 1 ms and halve with h.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import cosim
from twolink_reference import A_TRUE, D_C, GAIN_92, Y, forward, trajectory

SCENARIO = Path(__file__).parent.parent / "scenarios" / "slotine_li_2link.toml"
LAM, KD = 20.0, 100.0
T_END = 3.0
reference = trajectory("ex92")


def closed_loop(t, z):
    q, dq, th = z[:2], z[2:4], z[4:]
    q_d, dq_d, ddq_d = reference(t)
    e, de = q - q_d, dq - dq_d
    v, a = dq_d - LAM * e, ddq_d - LAM * de
    r = dq - v
    Yr = Y(q, dq, v, a)
    tau = Yr @ th - KD * r
    return np.concatenate([dq, forward(A_TRUE, q, dq, tau), -GAIN_92 * (Yr.T @ r)])


def test_the_reference_regressor_is_D_and_C_at_the_unit_vectors():
    """Y is written out in twolink_reference.py; column i must be D(q; e_i) acc + C(q, dq; e_i) v."""
    rng = np.random.default_rng(3)
    for q, dq, v, acc in rng.normal(scale=3.0, size=(20, 4, 2)):
        cols = [D_C(e, q, dq)[0] @ acc + D_C(e, q, dq)[1] @ v for e in np.eye(4)]
        np.testing.assert_allclose(Y(q, dq, v, acc), np.column_stack(cols), rtol=0, atol=1e-12)
        np.testing.assert_allclose(Y(q, dq, v, acc) @ A_TRUE,
                                   D_C(A_TRUE, q, dq)[0] @ acc + D_C(A_TRUE, q, dq)[1] @ v, atol=1e-12)


@pytest.fixture(scope="module")
def monolithic():
    sol = solve_ivp(closed_loop, (0, T_END), np.zeros(8), method="DOP853", rtol=1e-11, atol=1e-12,
                    dense_output=True)
    assert sol.success
    return sol


@functools.cache
def cosimulated(h, robot):
    """One run per (h, robot) in the session: the tests below only read the result."""
    ov = {"components.robot.fmu" if robot == "fmu" else "components.robot.block": "slotine_li_2link"}
    res = cosim.run(SCENARIO, t_end=T_END, step=h, overrides=ov, log=False)
    assert res.status == "completed", res.message
    return res


@pytest.mark.parametrize("robot", ["block", "fmu"])
def test_cosimulation_converges_to_the_monolithic_solution(monolithic, robot):
    errs = []
    for h in (2e-3, 1e-3, 5e-4):
        res = cosimulated(h, robot)
        q_ref = monolithic.sol(res.time)[:2].T
        errs.append(np.abs(res["robot.q"] - q_ref).max())
    # consistent with the step: well below the tracking error itself, and first order in h
    assert errs[1] < 2e-3, errs
    assert 0.4 < errs[1] / errs[0] < 0.6, errs
    assert 0.4 < errs[2] / errs[1] < 0.6, errs


def test_example_9_2_tracking_accuracy():
    """Slotine & Li, Example 9.2: error on [2, 3] s below about 0.5 deg (q1) and 0.25 deg (q2)."""
    res = cosimulated(1e-3, "fmu")
    sel = (res.time >= 2.0) & (res.time <= 3.0)
    e = np.degrees(np.abs(res["robot.q"] - res["reference.q_d"])[sel]).max(0)
    assert e[0] < 0.5 and e[1] < 0.25, e


def test_fmu_and_python_block_agree_to_integration_accuracy():
    a, b = cosimulated(1e-3, "fmu"), cosimulated(1e-3, "block")
    assert a.components["robot"].startswith("fmu") and b.components["robot"].startswith("python")
    assert np.abs(a["robot.q"] - b["robot.q"]).max() < 1e-9
    assert np.abs(a["controller.theta_hat"] - b["controller.theta_hat"]).max() < 1e-8


def test_multirate_1khz_controller_beside_5khz_plant():
    """The controller and reference at 1 kHz (rate 5) beside the plant stepped at 5 kHz: the
    torque is held for five plant steps, which is the 1 kHz loop again, with the plant
    integrated on a finer grid (the FMU's RK4 substeps make that difference tiny)."""
    single = cosim.run(SCENARIO, t_end=1.0, step=1e-3, log=False)
    multi = cosim.run(SCENARIO, t_end=1.0, step=2e-4, log=False,
                      overrides={"controller.rate": 5, "reference.rate": 5,
                                 "components.robot.params.n_substeps": 2})
    assert multi.time.size == 5 * (single.time.size - 1) + 1
    sub = slice(None, None, 5)
    np.testing.assert_allclose(multi.time[sub], single.time, atol=1e-12)
    np.testing.assert_allclose(multi["robot.q"][sub], single["robot.q"], atol=1e-9)
    # the controller's output is held between its own steps
    tau = multi["controller.tau"]
    for j in range(1, 5):
        np.testing.assert_array_equal(tau[j::5][: tau[::5].shape[0] - 1], tau[::5][:-1])
