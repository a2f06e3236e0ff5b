"""Computed torque (tutorial eqs. 35-41) on the two-link arm: what section 3.1 predicts.

With the exact model the error obeys e'' + K_v e' + K_p e = 0 (eq. 41); with a PID outer loop
s^3 + K_v s^2 + K_p s + K_I must be Hurwitz and a constant disturbance leaves no steady error; with a
wrong model (theta_c = theta0, 18-50 % off) the error stays bounded but does not vanish, and is far
larger than the adaptive law's. And the co-simulated loop against the monolithic scipy solution.
"""

from __future__ import annotations

import numpy as np
import pytest

from controllers.computed_torque import ComputedTorque
from family_runs import HOLD, disturbed, run
from twolink_reference import A_TRUE, THETA0, D_C, assert_first_order, forward, solve, trajectory

PID = {"controller_K_v": 30.0, "controller_K_p": 300.0, "controller_K_I": 1000.0}   # triple pole at -10


def test_pd_error_is_the_critically_damped_response():
    """K_p = 100, K_v = 20 (w = 10, zeta = 1) from e(0) = (0.1, 0): e1 = 0.1 (1 + 10 t) exp(-10 t),
    e2 = 0, up to the O(h) of the held torque."""
    errs = []
    for h in (1e-3, 5e-4):
        res = run("computed_torque", 1.0, h, controller_K_p=100.0, controller_K_v=20.0,
                  **{"components.robot.params.q0": [0.1, 0.0]})
        t, e = res.time, res["robot.q"] - res["reference.q_d"]
        dev = np.abs(e - np.column_stack([0.1 * (1 + 10 * t) * np.exp(-10 * t), 0 * t])).max(0)
        errs.append(dev.max())
        assert dev.max() < 3e-3, dev       # against 0.1 rad initially (1.3e-3 at h = 1 ms)
    assert 0.35 < errs[1] / errs[0] < 0.65, errs


def test_pid_and_mismatched_model_against_the_monolithic_solution():
    """PID with theta_c = theta0 on Example 9.2: q, dq, z = int e in one ODE (scipy), the torque
    of eq. 35 evaluated with the independent model at theta0."""
    ref, T = trajectory("ex92"), 1.5
    Kv, Kp, KI = 30.0, 300.0, 1000.0

    def rhs(t, z):
        q, dq, zi = z[:2], z[2:4], z[4:]
        q_d, dq_d, ddq_d = ref(t)
        a = ddq_d - Kv * (dq - dq_d) - Kp * (q - q_d) - KI * zi
        D, C = D_C(THETA0, q, dq)
        return np.concatenate([dq, forward(A_TRUE, q, dq, D @ a + C @ dq), q - q_d])

    sol = solve(rhs, np.zeros(6), T)
    errs = []
    for h in (2e-3, 1e-3, 5e-4):
        res = run("computed_torque", T, h, controller_theta_c=list(THETA0), **PID)
        errs.append(np.abs(res["robot.q"] - sol.sol(res.time)[:2].T).max())
    assert errs[1] < 2e-3, errs     # against a tracking error of about 0.15 rad
    assert_first_order(errs)


def test_pid_must_be_hurwitz():
    with pytest.raises(ValueError, match="K_I must be below K_v K_p"):
        ComputedTorque("c", ComputedTorque.Params(K_p=np.array(100.0), K_v=np.array(20.0), K_I=np.array(2500.0)))
    ComputedTorque("c", ComputedTorque.Params(K_p=np.array(100.0), K_v=np.array(20.0), K_I=np.array(1900.0)))


def test_integral_removes_the_steady_error_of_a_constant_disturbance():
    """At a set point q* with tau_ext = d: PD ends at e = K_p^-1 D(q* + e)^-1 d (D (q'' - a) = d), the
    PID at e = 0."""
    d = np.array([10.0, 5.0])
    pd = disturbed("computed_torque", 3.0, ("constant", d), controller_K_p=100.0, controller_K_v=20.0)
    pid = disturbed("computed_torque", 3.0, ("constant", d), **PID)
    e_pd = (pd["robot.q"] - pd["reference.q_d"])[-1]
    e_pid = (pid["robot.q"] - pid["reference.q_d"])[-1]
    expected = np.zeros(2)
    for _ in range(50):     # the fixed point e = K_p^-1 D(q* + e)^-1 d: D at the displaced arm
        expected = np.linalg.solve(D_C(A_TRUE, np.array(HOLD) + expected, np.zeros(2))[0], d) / 100.0
    np.testing.assert_allclose(e_pd, expected, rtol=1e-3)
    assert np.abs(e_pid).max() < 1e-3 * np.abs(expected).max(), (e_pid, expected)
    assert np.abs((pid["robot.q"] - pid["reference.q_d"])[len(pid.time) // 3]).max() > 10 * np.abs(e_pid).max()


def test_mismatched_model_leaves_a_bounded_error_larger_than_the_adaptive_law():
    """theta_c = theta0, K_p = 100, K_v = 20 on Example 9.2: a periodic error of about 10 deg that does
    not decay, against Slotine-Li's, which falls over the run (0.44 deg on [3, 4] s)."""
    ct = run("computed_torque", 4.0, controller_K_p=100.0, controller_K_v=20.0, controller_theta_c=list(THETA0))
    sl = run("slotine_li", 4.0)

    def peak(res, a, b):
        sel = (res.time >= a) & (res.time <= b)
        return np.abs(res["robot.q"] - res["reference.q_d"])[sel].max()
    assert ct.status == "completed"
    assert 0.9 < peak(ct, 3, 4) / peak(ct, 1, 2) < 1.1       # not vanishing, not growing
    assert peak(ct, 0, 4) < 0.5                               # bounded (rad)
    assert peak(ct, 3, 4) > 10 * peak(sl, 3, 4)
