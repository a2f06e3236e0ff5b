"""Slotine-Li (tutorial eqs. 94-101) on the two-link arm: what Theorem 3 and section 5.1 predict.

The co-simulated q(t) against the monolithic scipy solution is tests/test_closed_loop.py; here:
V = 1/2 r^T D r + 1/2 theta_tilde^T Gamma theta_tilde (the block's V output, checked against one
computed from the logs with the independent model) non-increasing up to O(h^2) per step; the update
with its sign flipped diverges; parameter convergence under persistent excitation (two frequencies,
1 and sqrt 2 Hz) and none when joint 2 rests (the regressor loses the direction n = (2, 1, -1, 0):
with q2 = 0, tau1 = (a1 + 2 a3) q1'' and tau2 = (a2 + a3) q1'' - a4 q1'^2), where the estimate goes to
theta + c n with c = n^T Gamma theta_tilde(0) / (n^T Gamma n), because Gamma theta_tilde' = -Y^T r has
no component along n while Y n = 0.
"""

from __future__ import annotations

import numpy as np

from controllers.slotine_li import SlotineLi
from family_runs import run, sign_flipped
from twolink_reference import A_TRUE, GAIN_92, D_C

GAMMA = np.diag(1.0 / GAIN_92)
FAST = {"components.robot.params.n_substeps": 2}


sign_flipped(SlotineLi, "slotine_li_sign_flipped")          # the block of the sign test


def V_theta(res):
    tt = res["controller.theta_hat"] - A_TRUE
    return 0.5 * np.einsum("ij,jk,ik->i", tt, GAMMA, tt)


def test_V_output_is_the_lyapunov_function_and_does_not_increase():
    rises = []
    for h in (1e-3, 5e-4):
        res = run("slotine_li", 2.0, h)
        q, e, de = res["robot.q"], res["robot.q"] - res["reference.q_d"], res["robot.dq"] - res["reference.dq_d"]
        r = de + 20.0 * e
        V = np.array([0.5 * ri @ D_C(A_TRUE, qi, qi)[0] @ ri for ri, qi in zip(r, q)]) + V_theta(res)
        np.testing.assert_allclose(res["controller.V"][:, 0], V, rtol=1e-9)
        dV = np.diff(V)
        assert V[-1] < V[0] - 10.0
        assert dV.max() < 2e-5 * V[0], dV.max()
        rises.append(dV.max())
    assert rises[1] < 0.35 * rises[0], rises          # O(h^2) per step


def test_update_with_the_sign_flipped_diverges():
    res = run("slotine_li", 3.0, **{"controller.block": "slotine_li_sign_flipped"})
    assert res.status == "diverged", res.status
    assert res.message and "diverged at t" in res.message
    ok = run("slotine_li", 3.0)
    assert ok.status == "completed"


def test_parameter_convergence_with_persistent_excitation_and_none_on_a_flat_trajectory():
    rich = run("slotine_li", 20.0, 2e-3, "rich", **FAST)
    flat = run("slotine_li", 40.0, 2e-3, "flat", **FAST)   # the null-space drift settles slowly
    for res in (rich, flat):
        assert res.status == "completed"
        e = np.abs(res["robot.q"] - res["reference.q_d"])
        assert e[-500:].max() < 0.2 * e[:500].max()        # e -> 0 in both: tracking needs no PE
    vr, vf = V_theta(rich), V_theta(flat)
    n2, f2 = len(vr) // 2, len(vf) // 2
    # PE: V_theta keeps falling, roughly exponentially (each half divides it again)
    assert vr[-1] < 0.3 * vr[0], (vr[0], vr[n2], vr[-1])
    assert vr[-1] / vr[n2] < 0.7 and vr[n2] / vr[0] < 0.7
    # flat: V_theta stalls, at theta + c n
    assert vf[-1] > 0.75 * vf[0] and abs(vf[-1] - vf[f2]) < 0.01 * vf[0], (vf[0], vf[f2], vf[-1])
    n = np.array([2.0, 1.0, -1.0, 0.0])
    c = n @ GAMMA @ (0.0 - A_TRUE) / (n @ GAMMA @ n)       # theta_hat(0) = 0
    np.testing.assert_allclose(flat["controller.theta_hat"][-1], A_TRUE + c * n, atol=0.02)   # |theta_tilde| = 3.5
    assert np.linalg.norm(rich["controller.theta_hat"][-1] - A_TRUE) < 0.5 * np.linalg.norm(A_TRUE + c * n - A_TRUE)
