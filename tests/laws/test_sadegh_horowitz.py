"""Sadegh-Horowitz (tutorial eq. 102 with eqs. 91-97; L(s) = L0 + L1/s + L2/s^2) on the two-link arm.

V = 1/2 r^T D r + 1/2 theta_tilde^T Gamma theta_tilde (r = e' + L0 e + L1 z1 + L2 z2) has
V' = -r^T K_D r as for Slotine-Li: V non-increasing up to O(h^2) per step, so theta_tilde^T Gamma
theta_tilde <= 2 V(0) (theta_hat bounded); the update with its sign flipped diverges; at a set point
with a constant disturbance d (Y = 0 at rest on the horizontal arm) Slotine-Li ends at
e = (Lambda K_D)^-1 d and L1 > 0 at e = 0. And the co-simulated q(t) against the monolithic scipy
solution, in (q, q', theta_hat, z1, z2), from eqs. 91-97 with the independent model.
"""

from __future__ import annotations

import numpy as np

from controllers.sadegh_horowitz import SadeghHorowitz
from family_runs import disturbed, run, sign_flipped
from twolink_reference import A_TRUE, GAIN_92, D_C, Y, assert_first_order, forward, solve, trajectory

L0, L1, L2, KD = 15.0, 75.0, 125.0, 100.0           # the scenario's: a triple pole at -5
GAMMA = np.diag(1.0 / GAIN_92)
FAST = {"components.robot.params.n_substeps": 2}


sign_flipped(SadeghHorowitz, "sadegh_horowitz_sign_flipped")  # the block of the sign test


def test_V_does_not_increase_and_theta_hat_stays_bounded():
    rises = []
    for h in (1e-3, 5e-4):
        res = run("sadegh_horowitz", 2.0, h, **FAST)
        q, e = res["robot.q"], res["robot.q"] - res["reference.q_d"]
        de = res["robot.dq"] - res["reference.dq_d"]
        z1 = np.vstack([np.zeros(2), h * np.cumsum(e, 0)[:-1]])      # forward Euler, as the controller
        z2 = np.vstack([np.zeros(2), h * np.cumsum(z1, 0)[:-1]])
        r = de + L0 * e + L1 * z1 + L2 * z2
        tt = res["controller.theta_hat"] - A_TRUE
        V_th = 0.5 * np.einsum("ij,jk,ik->i", tt, GAMMA, tt)
        V = np.array([0.5 * ri @ D_C(A_TRUE, qi, qi)[0] @ ri for ri, qi in zip(r, q)]) + V_th
        np.testing.assert_allclose(res["controller.V"][:, 0], V, rtol=1e-8)
        assert V[-1] < V[0] - 10.0
        assert np.all(V_th <= V[0] * (1 + 1e-6))                     # theta_hat in the ball V(0) bounds
        rises.append(np.diff(V).max())
        assert rises[-1] < 2e-5 * V[0], rises
    assert rises[1] < 0.35 * rises[0], rises                          # O(h^2) per step


def test_update_with_the_sign_flipped_diverges():
    res = run("sadegh_horowitz", 3.0, **FAST, **{"controller.block": "sadegh_horowitz_sign_flipped"})
    assert res.status == "diverged", res.status
    assert run("sadegh_horowitz", 3.0, **FAST).status == "completed"


def test_integral_removes_the_steady_error_slotine_li_leaves():
    d = np.array([10.0, 5.0])
    sl = disturbed("slotine_li", 4.0, ("constant", d))
    sh = disturbed("sadegh_horowitz", 4.0, ("constant", d))
    e_sl = (sl["robot.q"] - sl["reference.q_d"])[-1]
    e_sh = (sh["robot.q"] - sh["reference.q_d"])[-1]
    np.testing.assert_allclose(e_sl, d / (20.0 * KD), rtol=1e-3)    # e = (Lambda K_D)^-1 d
    assert np.abs(e_sh).max() < 1e-3 * np.abs(e_sl).max(), (e_sh, e_sl)
    th = sh["controller.theta_hat"]                                   # Y = 0 at rest: theta_hat stops
    assert np.abs(th[-1] - th[-500]).max() < 1e-4 * np.abs(th[-1]).max(), th[[-500, -1]]


def test_cosimulation_converges_to_the_monolithic_solution():
    ref, T = trajectory("ex92"), 1.0

    def rhs(t, z):
        q, dq, th, z1, z2 = z[:2], z[2:4], z[4:8], z[8:10], z[10:]
        q_d, dq_d, ddq_d = ref(t)
        e, de = q - q_d, dq - dq_d
        v = dq_d - L0 * e - L1 * z1 - L2 * z2                          # (92)
        a = ddq_d - L0 * de - L1 * e - L2 * z1
        r = dq - v                                                    # (91)
        Yr = Y(q, dq, v, a)
        tau = Yr @ th - KD * r                                        # (94)
        return np.concatenate([dq, forward(A_TRUE, q, dq, tau), -GAIN_92 * (Yr.T @ r), e, z1])   # (97)

    sol = solve(rhs, np.zeros(12), T)
    errs = []
    for h in (2e-3, 1e-3, 5e-4):
        res = run("sadegh_horowitz", T, h, **FAST)
        assert res.status == "completed", res.message
        errs.append(np.abs(res["robot.q"] - sol.sol(res.time)[:2].T).max())
    assert errs[1] < 2e-3, errs
    assert_first_order(errs)
