"""The Slotine-Li scenario co-simulated against the monolithic closed loop solved by scipy.

The reference is written here from REFERENCE.md §1 and eqs. 91-97, independently of cosim's
model and controller code: one ODE in (q, dq, theta_hat), solved with DOP853 at rtol 1e-11.
The co-simulation holds tau and samples q over each communication step h, so it differs from
the continuous loop by O(h): the difference must be small at h = 1 ms and halve with h.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import cosim

SCENARIO = Path(__file__).parent.parent / "scenarios" / "slotine_li_2link.toml"
A = np.array([3.34, 0.97, 0.6 * 2 * math.cos(math.radians(30)), 0.6 * 2 * math.sin(math.radians(30))])
LAM, KD = 20.0, 100.0
GAIN = np.array([0.03, 0.05, 0.1, 0.3])
T_END = 3.0


def D_C(a, q, dq):
    c2, s2 = math.cos(q[1]), math.sin(q[1])
    D = np.array([[a[0] + 2 * a[2] * c2 + 2 * a[3] * s2, a[1] + a[2] * c2 + a[3] * s2],
                  [a[1] + a[2] * c2 + a[3] * s2, a[1]]])
    h = a[2] * s2 - a[3] * c2
    C = np.array([[-h * dq[1], -h * (dq[0] + dq[1])], [h * dq[0], 0.0]])
    return D, C


def reference(t):
    amp = np.array([math.pi / 6, math.pi / 4])
    w = 2 * math.pi
    return amp * (1 - math.cos(w * t)), amp * w * math.sin(w * t), amp * w * w * math.cos(w * t)


def closed_loop(t, z):
    q, dq, th = z[:2], z[2:4], z[4:]
    q_d, dq_d, ddq_d = reference(t)
    e, de = q - q_d, dq - dq_d
    v, a = dq_d - LAM * e, ddq_d - LAM * de
    r = dq - v
    # Y theta for any theta: columns by differentiating D a + C v, linear in theta
    Y = np.column_stack([sum(M @ x for M, x in zip(D_C(np.eye(4)[i], q, dq), (a, v))) for i in range(4)])
    tau = Y @ th - KD * r
    D, C = D_C(A, q, dq)
    ddq = np.linalg.solve(D, tau - C @ dq)
    return np.concatenate([dq, ddq, -GAIN * (Y.T @ r)])


@pytest.fixture(scope="module")
def monolithic():
    sol = solve_ivp(closed_loop, (0, T_END), np.zeros(8), method="DOP853", rtol=1e-11, atol=1e-12,
                    dense_output=True)
    assert sol.success
    return sol


def cosimulated(h, robot):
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
    """REFERENCE.md §1: error on [2, 3] s below about 0.5 deg (q1) and 0.25 deg (q2)."""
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
