"""The general description slotine_li_2link reproduces the closed-form arm of twolink.py."""

from __future__ import annotations

import numpy as np

from cosim.robots import SlotineLi2Link, load

from arm_cases import random_states


def test_same_dynamics_as_twolink():
    arm, closed = load("slotine_li_2link"), SlotineLi2Link()
    np.testing.assert_allclose(closed.theta, [3.34, 0.97, 1.0392, 0.60], atol=1e-4)
    for q, dq, v, a in random_states(arm, 100, seed=21):
        np.testing.assert_allclose(arm.inertia(q), closed.inertia(q), rtol=0, atol=1e-13)
        np.testing.assert_allclose(arm.coriolis(q, dq), closed.coriolis(q, dq), rtol=0, atol=1e-13)
        np.testing.assert_array_equal(arm.gravity(q), closed.gravity(q))
        np.testing.assert_allclose(arm.regressor(q, dq, v, a) @ arm.theta,
                                   closed.regressor(q, dq, v, a) @ closed.theta, rtol=0, atol=1e-12)
        tau = arm.inverse_dynamics(q, dq, a)
        np.testing.assert_allclose(tau, closed.inverse_dynamics(q, dq, a), rtol=0, atol=1e-12)
        np.testing.assert_allclose(arm.forward_dynamics(q, dq, tau),
                                   closed.forward_dynamics(q, dq, tau), rtol=0, atol=1e-11)


def test_elbow_position_as_twolink_draws_it():
    arm, closed = load("slotine_li_2link"), SlotineLi2Link()
    qs = np.array([s[0] for s in random_states(arm, 10, seed=22)])
    np.testing.assert_allclose(arm.link_points(qs)[:, :2], closed.link_points(qs)[:, :2], atol=1e-14)
