"""Passivity-based control with known parameters (tutorial eqs. 89-93, Theorem 3) on the two-link arm.

The closed loop is D r' + C r + K_D r = 0 (eq. 90), so V = 1/2 r^T D r has V' = -r^T K_D r
<= -2 lambda_min(K_D) / lambda_max(D) V: V decays at least at that rate, r -> 0 and
e = (sI + Lambda)^-1 r -> 0. Sampled at h with the torque held, the decay stops at a floor of
O(h^2) in V (O(h) in e). And the co-simulated q(t) against the monolithic scipy solution of the
same loop, written here from eqs. 89-92 with the independent model of tests/twolink_reference.py.
"""

from __future__ import annotations

import numpy as np

from family_runs import run
from twolink_reference import A_TRUE, D_C, Y, assert_first_order, forward, solve, trajectory

LAM, KD = 20.0, 100.0
Q0 = [0.1, -0.1]                                   # the scenario's e(0); q_d(0) = 0 on Example 9.2
FAST = {"components.robot.params.n_substeps": 2}


def test_V_decays_at_the_rate_of_theorem_3_down_to_an_O_h2_floor():
    lam_max = max(np.linalg.eigvalsh(D_C(A_TRUE, [0.0, q2], [0.0, 0.0])[0]).max()
                  for q2 in np.linspace(-np.pi, np.pi, 721))
    floors, e_floors, rises = [], [], []
    for h in (1e-3, 5e-4):
        res = run("passivity", 2.0, h, **FAST)
        t, q = res.time, res["robot.q"]
        e, de = q - res["reference.q_d"], res["robot.dq"] - res["reference.dq_d"]
        r = de + LAM * e
        V = np.array([0.5 * ri @ D_C(A_TRUE, qi, qi)[0] @ ri for ri, qi in zip(r, q)])
        np.testing.assert_allclose(res["controller.V"][:, 0], V, rtol=1e-9)
        early = t <= 0.2                            # above the floor: the continuous-time bound holds
        assert np.all(V[early] <= 1.01 * V[0] * np.exp(-2 * KD / lam_max * t[early])), "slower than Theorem 3"
        rises.append(np.diff(V).max())
        assert rises[-1] < 1e-6 * V[0], rises
        floors.append(V[t >= 1.0].max())
        e_floors.append(np.abs(e[t >= 1.0]).max())
        assert e_floors[-1] < 5e-3 * np.abs(e[0]).max(), e_floors      # e -> 0 (up to the O(h) floor)
    assert rises[1] < 0.35 * rises[0], rises
    assert 0.15 < floors[1] / floors[0] < 0.35, floors                 # O(h^2)
    assert 0.35 < e_floors[1] / e_floors[0] < 0.65, e_floors           # O(h)


def test_cosimulation_converges_to_the_monolithic_solution():
    ref, T = trajectory("ex92"), 1.0

    def rhs(t, z):
        q, dq = z[:2], z[2:]
        q_d, dq_d, ddq_d = ref(t)
        v, a = dq_d - LAM * (q - q_d), ddq_d - LAM * (dq - dq_d)       # (92)
        tau = Y(q, dq, v, a) @ A_TRUE - KD * (dq - v)                  # (89), r = q' - v (91)
        return np.concatenate([dq, forward(A_TRUE, q, dq, tau)])

    sol = solve(rhs, Q0 + [0.0, 0.0], T)
    errs = []
    for h in (2e-3, 1e-3, 5e-4):
        res = run("passivity", T, h, **FAST)
        assert res.status == "completed", res.message
        errs.append(np.abs(res["robot.q"] - sol.sol(res.time)[:2].T).max())
    assert errs[1] < 2e-3, errs                    # against e(0) = 0.1 rad
    assert_first_order(errs)
