"""The Puma 560 in the benchmark (cosim/benchmark): why the rigid arm diverged at 1 kHz under most
laws at their absolute default gains, and the reduced benchmark with gains = "inertia", in which
every law completes the nominal, payload and motor conditions.

Why, in numbers. A law with a torque gain K_D (Slotine-Li eq. 94: tau = Y theta_hat - K_D r) closes
D r' = -K_D r + ... per joint; sampled at h with the torque held (zero-order hold), the joint's
error (e, e') steps by Phi(a) = A_d - B_d [a Lambda, a], a = K_D / D_ii, whose spectral radius
passes 1 at a h = 2 (computed here). The Puma's D(q0) diagonal spans 2.57 to 4e-5 kg m^2, so the
default K_D = 100 N.m.s/rad gives K_D h / D_ii = 0.04 ... 0.28 on joints 1-3 and 55, 156, 2500 on
the wrist: the wrist leaves the sampled loop's region by three orders of magnitude. With the
known model the sharp limit of the real arm is K_D = 2 lambda_min(D) / h = 0.080 N.m.s/rad
(completes at 0.9 times it, diverges at 1.1 times). The adaptation gain is the second cause:
with Gamma^-1 = 0.1 on parameters of 1e-4, the estimate of a wrist inertia grows to hundreds of
times the true one within tens of ms, and D_hat Lambda e' in Y(q, q', v, a) theta_hat acts as a
derivative gain D_hat_ii Lambda that the same limit bounds.
"""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

import cosim
from cosim import benchmark as bm
from cosim.robots.catalog import dynamics_model

H = 1e-3
Q0 = np.radians([-60.0, 20.0, 90.0, 0.0, -110.0, 0.0])
RIGID = bm.SCENARIOS / "computed_torque_puma560.toml"


def sampled_joint(a: float, Lambda: float = 20.0, h: float = H) -> float:
    """Spectral radius of one joint's error step under u = -a (e' + Lambda e), held over h."""
    A = np.array([[1.0, h], [0.0, 1.0]])
    B = np.array([[h * h / 2], [h]])
    return float(np.abs(np.linalg.eigvals(A - B @ np.array([[a * Lambda, a]]))).max())


def run_law(law: str, t_end: float, **params) -> cosim.Result:
    base = tomllib.loads(RIGID.read_text())
    ov = {**bm.law_case(law, base, "puma560"), "simulation.t_end": t_end}
    ov["controller.params"] = {**ov["controller.params"], **params}
    return cosim.run(RIGID, log=False, keep=True, overrides=ov)


def test_the_sampled_joint_loop_is_stable_below_a_h_2_and_the_wrist_is_far_beyond():
    assert sampled_joint(1.99 / H) < 1 < sampled_joint(2.01 / H)
    # the edge is the r-loop's, r_k+1 = (1 - a h) r_k: Lambda does not move it
    assert sampled_joint(1.99 / H, Lambda=100.0) < 1 < sampled_joint(2.01 / H, Lambda=100.0)
    D = dynamics_model("puma560").inertia(Q0)
    np.testing.assert_allclose(np.diag(D), [2.5697, 1.3378, 0.35855, 1.8185e-3, 6.4216e-4, 4.0e-5], rtol=1e-3)
    ah = 100.0 * H / np.diag(D)                          # the default K_D = 100 N.m.s/rad
    np.testing.assert_allclose(ah, [0.0389, 0.0748, 0.279, 55.0, 155.7, 2500.0], rtol=2e-3)
    assert np.all(ah[:3] < 2) and np.all(ah[3:] > 2)
    assert [sampled_joint(a / H) > 1 for a in ah] == [False] * 3 + [True] * 3
    # with gains = "inertia" the same number is a bandwidth: K_D h / D_ii = 0.1 on every joint
    assert sampled_joint(100.0) < 1
    # the real arm, exact model, no adaptation, started 0.01 rad off on every joint: at the
    # absolute K_D = 100 the wrist's radius of hundreds a step diverges it within ten steps;
    # as a bandwidth every joint's r = e' + Lambda e decays (100/s alone would leave e^-5 =
    # 0.7 % after 50 ms; D's coupling slows the wrist, to 2 % at most)
    bad = offset_run(0.05, gains="absolute")
    assert bad.status == "diverged" and bad.time[-1] < 10 * H, bad.message
    good = offset_run(0.05, gains="inertia")
    assert good.status == "completed", good.message
    r = np.abs(good["robot.dq"] - good["reference.dq_d"] + 20.0 * (good["robot.q"] - good["reference.q_d"]))
    np.testing.assert_allclose(r[0], 0.2, rtol=1e-9)        # Lambda e(0) = 20 x 0.01
    assert np.all(r[-1] < 0.02 * r[0]), r[-1] / r[0]
    assert np.all(r.max(axis=0) < 1.1 * r[0])               # no growth past the coupling's first kick


def offset_run(t_end: float, **params) -> cosim.Result:
    """Slotine-Li with the exact model and no adaptation on the rigid Puma, the arm starting
    0.01 rad off the reference on every joint."""
    theta = list(map(float, dynamics_model("puma560").theta))
    base = tomllib.loads(RIGID.read_text())
    ov = {**bm.law_case("slotine_li", base, "puma560"), "simulation.t_end": t_end,
          "components.robot.params.q0": list(map(float, Q0 + 0.01))}
    ov["controller.params"] = {**ov["controller.params"], "Gamma_inv": 0.0, "theta_hat0": theta, **params}
    return cosim.run(RIGID, log=False, overrides=ov)


@pytest.mark.parametrize("factor, status", [(0.9, "completed"), (1.1, "diverged")])
def test_the_limit_on_the_real_arm_is_2_lambda_min_D_over_h(factor, status):
    """Slotine-Li with the exact model and no adaptation, K_D = k I: the linear bound is
    k h / lambda_min(D) < 2, lambda_min(D) = 3.99e-5 kg m^2 (link 6, along the whole move)."""
    model = dynamics_model("puma560")
    lam = np.linalg.eigvalsh(model.inertia(Q0)).min()
    assert lam == pytest.approx(3.99e-5, rel=1e-3)
    k = factor * 2.0 * lam / H                            # 0.0718 and 0.0878 N.m.s/rad
    r = run_law("slotine_li", 0.3, gains="absolute", K_D=k, Gamma_inv=0.0,
                theta_hat0=list(map(float, model.theta)))
    assert r.status == status, r.message


def test_absolute_adaptation_gain_grows_the_wrist_estimate_past_the_limit():
    """K_D safely inside the limit (0.9 of it), but Gamma^-1 = 0.1 on parameters of 1e-4 from
    theta_hat = 0: before it diverges, D_hat's wrist diagonal times Lambda h exceeds D_ii's 2."""
    model = dynamics_model("puma560")
    k = 0.9 * 2.0 * np.linalg.eigvalsh(model.inertia(Q0)).min() / H
    r = run_law("slotine_li", 0.3, gains="absolute", K_D=k, Gamma_inv=0.1)
    assert r.status == "diverged", r.message
    th, q = r["controller.theta_hat"], r["robot.q"]
    ok = np.all(np.isfinite(th), axis=1) & np.all(np.abs(th) < 1e3, axis=1)
    i = np.flatnonzero(ok)[-1]
    ratio = np.diag(model.inertia(q[i], th[i]))[3:] / np.diag(model.inertia(q[i]))[3:]
    assert np.max(ratio * 20.0 * H) > 2.0, ratio
    # the same law with its gains in the arm's scale completes
    assert run_law("slotine_li", 0.3).status == "completed"


def test_reduced_puma_benchmark_every_law_completes_nominal_payload_and_motors(tmp_path):
    names = ("rigid", "payload_p30", "payload_m30", "motors", "excite")
    conds = tuple(c for c in bm.PUMA_CONDITIONS if c.name in names)
    res = bm.run(tmp_path, robot="puma560", conds=conds, t_end=0.4, workers=2, progress=False)
    cells = {(r["law"], r["condition"]): r for r in res.rows}
    assert set(cells) == {(law, c) for law in bm.LAWS for c in names}
    bad = {k: v["message"] for k, v in cells.items() if v["status"] != "completed"}
    assert not bad, bad
    for (law, c), r in cells.items():
        assert np.isfinite(r["max_e"]) and r["max_e"] < 2.0, (law, c, r["max_e"])
    # the payload moves the known-parameter law's error (it keeps its nominal model)
    assert cells[("computed_torque", "payload_p30")]["max_e"] > 5 * cells[("computed_torque", "rigid")]["max_e"]


def test_puma_payload_scales_links_3_to_6_only():
    theta = np.asarray(cosim.robots.load("puma560").theta, float)
    p = np.asarray(bm.puma_payload(1.3))
    np.testing.assert_array_equal(p[:20], theta[:20])
    np.testing.assert_allclose(p[20:], 1.3 * theta[20:], rtol=1e-15)
