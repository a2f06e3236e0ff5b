"""Kelly-Carelli (tutorial eqs. 103-107) on the two-link arm: what section 4.4 predicts.

The law measures q and q' only: r = q'' - a is the acceleration error of computed torque, and its
filtered value r_f = W[r] = w (q' - q'_f) - a_f, W = w / (s + w), needs the filter states q'_f and
a_f, which the block advances by forward Euler with its inputs held over the step. With
D r_f' + C r_f + w D r_f = w Y theta_tilde (eq. 106 times w), V = 1/2 r_f^T D r_f +
(w/2) theta_tilde^T Gamma theta_tilde has V' = -w r_f^T D r_f: V is non-increasing up to O(h^2) per
step (checked here against a V computed from the logs with the independent model, the filters
rerun from the logged q'), the update with its sign flipped diverges, and the co-simulated q(t)
converges at O(h) to the monolithic closed loop (plant, filters and estimate in one scipy ODE).

At the defaults (K_p = 400, K_v = 40, w = 50 rad/s, theta_hat(0) = 0) the first 0.1 s drive the
update hard: 1 kHz resolves it only roughly (2 ms diverges), so the V test runs at 2 and 4 kHz.
"""

from __future__ import annotations

import numpy as np

from controllers.kelly_carelli import KellyCarelli
from family_runs import assert_converges_to_monolithic, assert_flipped_update_diverges, run, sign_flipped
from twolink_reference import A_TRUE, GAIN_92, D_C, Y, forward, solve, trajectory

KP, KV, W = 400.0, 40.0, 50.0
GAMMA = np.diag(1.0 / GAIN_92)


sign_flipped(KellyCarelli)


def V_from_logs(res, h):
    """V of the law from the logged q, q', q_d and theta_hat, the filters rerun as the block runs
    them (forward Euler from q'_f(0) = q'(0), a_f(0) = 0)."""
    q, dq = res["robot.q"], res["robot.dq"]
    a = res["reference.ddq_d"] - KV * (dq - res["reference.dq_d"]) - KP * (q - res["reference.q_d"])
    dqf, af = dq[0].copy(), np.zeros(2)
    V = []
    for qk, dqk, ak, th in zip(q, dq, a, res["controller.theta_hat"]):
        rf = W * (dqk - dqf) - af
        tt = th - A_TRUE
        V.append(0.5 * rf @ D_C(A_TRUE, qk, dqk)[0] @ rf + 0.5 * W * tt @ GAMMA @ tt)
        dqf, af = dqf + h * W * (dqk - dqf), af + h * W * (ak - af)
    return np.array(V)


def test_V_is_the_lyapunov_function_and_does_not_increase():
    rises = []
    for h in (5e-4, 2.5e-4):
        res = run("kelly_carelli", 1.0, h)
        V = V_from_logs(res, h)
        np.testing.assert_allclose(res["controller.V"][:, 0], V, rtol=1e-9)
        assert V[-1] < 0.1 * V[0], (V[0], V[-1])
        rises.append(np.diff(V).max())
        assert rises[-1] < 2e-3 * V[0], rises
    assert rises[1] < 0.3 * rises[0], rises           # O(h^2) per step
    e = np.abs(res["robot.q"] - res["reference.q_d"])
    assert e[-400:].max() < 0.35 * e.max()             # e -> 0 (the last 0.1 s against the peak)


def test_update_with_the_sign_flipped_diverges():
    assert_flipped_update_diverges("kelly_carelli", 2.0)


def test_cosimulation_converges_to_the_monolithic_solution():
    """q, q', theta_hat, q'_f, a_f in one ODE, written from eqs. 103 and 107 with the independent model."""
    ref, T = trajectory("ex92"), 0.5

    def rhs(t, z):
        q, dq, th, dqf, af = z[:2], z[2:4], z[4:8], z[8:10], z[10:12]
        q_d, dq_d, ddq_d = ref(t)
        a = ddq_d - KV * (dq - dq_d) - KP * (q - q_d)
        rf = W * (dq - dqf) - af
        Yr = Y(q, dq, dqf + af / W, a)
        return np.concatenate([dq, forward(A_TRUE, q, dq, Yr @ th), -GAIN_92 * (Yr.T @ rf),
                               W * (dq - dqf), W * (a - af)])

    sol = solve(rhs, np.zeros(12), T)
    assert_converges_to_monolithic("kelly_carelli", sol, ref, T, (1e-3, 5e-4, 2.5e-4), 0.5)
