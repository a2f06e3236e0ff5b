"""Control laws checked against what their theory guarantees."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import cosim
from controllers.computed_torque import ComputedTorque
from controllers.slotine_li import SlotineLi
from cosim.robots.twolink import SlotineLi2Link

SCEN = Path(__file__).parent.parent / "scenarios"
ARM = SlotineLi2Link()


def lyapunov(res):
    """V = 1/2 r^T D r + 1/2 theta_tilde^T Gamma theta_tilde (eqs. 86, 99), Gamma^-1 of the scenario."""
    q, dq = res["robot.q"], res["robot.dq"]
    e, de = q - res["reference.q_d"], dq - res["reference.dq_d"]
    r = de + 20.0 * e
    tt = res["controller.theta_hat"] - ARM.theta
    Gamma = np.diag(1.0 / np.array([0.03, 0.05, 0.1, 0.3]))
    return np.array([0.5 * r[i] @ ARM.inertia(q[i]) @ r[i] + 0.5 * tt[i] @ Gamma @ tt[i] for i in range(len(q))])


def test_slotine_li_lyapunov_function_does_not_increase():
    """dV/dt = -r^T K_D r <= 0 (eq. 88): along the sampled loop V may rise only by the
    discretisation error, which shrinks as h^2 per step."""
    rises = []
    for h in (1e-3, 5e-4):
        res = cosim.run(SCEN / "slotine_li_2link.toml", t_end=3.0, step=h, log=False)
        V = lyapunov(res)
        dV = np.diff(V)
        assert V[-1] < V[0] - 10.0                   # it does decrease
        assert dV.max() < 2e-5 * V[0], dV.max()      # and never rises by more than O(h^2)
        rises.append(dV.max())
    assert rises[1] < 0.35 * rises[0], rises


def test_slotine_li_with_known_parameters_and_zero_error_is_the_feedforward():
    c = SlotineLi("c", SlotineLi.Params(Gamma_inv=np.array([0.03, 0.05, 0.1, 0.3])))
    rng = np.random.default_rng(1)
    for _ in range(20):
        q, dq_d, ddq_d = rng.normal(size=(3, 2))
        u = (q, dq_d, q, dq_d, ddq_d)          # e = 0, e' = 0  -> v = dq_d, a = ddq_d, r = 0
        tau, theta, V = c.output(0.0, ARM.theta, u)
        np.testing.assert_allclose(tau, ARM.inertia(q) @ ddq_d + ARM.coriolis(q, dq_d) @ dq_d, atol=1e-12)
        np.testing.assert_allclose(c.update(0.0, ARM.theta, u, 1e-3), ARM.theta)  # r = 0: no adaptation


def test_slotine_li_update_law_is_eq_97():
    c = SlotineLi("c", SlotineLi.Params(Gamma_inv=np.array([0.03, 0.05, 0.1, 0.3])))
    rng = np.random.default_rng(2)
    q, dq, q_d, dq_d, ddq_d = rng.normal(size=(5, 2))
    x = rng.normal(size=4)
    e, de = q - q_d, dq - dq_d
    v, a = dq_d - 20 * e, ddq_d - 20 * de
    r = dq - v
    Y = ARM.regressor(q, dq, v, a)
    h = 1e-3
    expected = x - h * np.diag([0.03, 0.05, 0.1, 0.3]) @ Y.T @ r
    np.testing.assert_allclose(c.update(0.0, x, (q, dq, q_d, dq_d, ddq_d), h), expected, rtol=1e-12)


def test_computed_torque_gives_the_linear_error_equation():
    """With exact parameters, e'' + K_v e' + K_p e = 0 (eq. 41); K_p = 400, K_v = 40 is critically
    damped with w = 20, so e(t) = e0 (1 + w t) exp(-w t) from e(0) = e0, e'(0) = 0."""
    e0 = np.array([0.1, -0.05])
    errs = []
    for h in (1e-3, 5e-4):
        res = cosim.run(SCEN / "computed_torque_2link.toml", t_end=1.0, step=h, log=False,
                        overrides={"components.robot.params.q0": list(e0)})
        t = res.time
        e = res["robot.q"] - res["reference.q_d"]
        w = 20.0
        e_lin = e0[None, :] * ((1 + w * t) * np.exp(-w * t))[:, None]
        errs.append(np.abs(e - e_lin).max())
    assert errs[0] < 2e-3 * np.abs(e0).max() / 0.1, errs
    assert errs[1] < 0.6 * errs[0], errs


def test_computed_torque_block_is_inverse_dynamics():
    c = ComputedTorque("c", ComputedTorque.Params(K_p=np.array([4.0, 9.0]), K_v=np.diag([1.0, 2.0])))
    rng = np.random.default_rng(3)
    q, dq, q_d, dq_d, ddq_d = rng.normal(size=(5, 2))
    a = ddq_d - np.array([1.0, 2.0]) * (dq - dq_d) - np.array([4.0, 9.0]) * (q - q_d)
    tau, _ = c.output(0.0, np.zeros(0), (q, dq, q_d, dq_d, ddq_d))
    np.testing.assert_allclose(tau, ARM.inertia(q) @ a + ARM.coriolis(q, dq) @ dq, atol=1e-12)


def test_adaptation_beats_fixed_estimates():
    """Slotine & Li, Example 9.2: with theta_hat fixed at 0 the error on [2, 3] s is about 5.6 deg (q1)."""
    fixed = cosim.run(SCEN / "slotine_li_2link.toml", t_end=3.0, log=False,
                      overrides={"controller.params.Gamma_inv": 0.0})
    adaptive = cosim.run(SCEN / "slotine_li_2link.toml", t_end=3.0, log=False)
    sel = (fixed.time >= 2.0) & (fixed.time <= 3.0)
    e_fixed = np.degrees(np.abs(fixed["robot.q"] - fixed["reference.q_d"])[sel].max(0))
    e_adapt = np.degrees(np.abs(adaptive["robot.q"] - adaptive["reference.q_d"])[sel].max(0))
    assert 4.5 < e_fixed[0] < 6.5, e_fixed
    assert e_adapt[0] < e_fixed[0] / 8
