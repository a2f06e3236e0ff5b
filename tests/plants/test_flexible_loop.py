"""The elastic two-link robot in closed loop (tutorial eqs. 116-118): the split
(scenarios/slotine_li_2link_flexible.toml: arm FMU + flexible_joint FMU + fj_damping) against an
independent monolithic scipy solution written here and against the monolithic FMU
(slotine_li_2link_flexible_arm.toml); the damping term of eq. 118; `cosim check`'s warning
beyond the split's limit; bad input.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import cosim
from cosim.cli import main
from twolink_reference import A_TRUE, Y, assert_first_order, forward, slotine_li_signals, trajectory

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"
SPLIT = SCENARIOS / "slotine_li_2link_flexible.toml"
MONO = SCENARIOS / "slotine_li_2link_flexible_arm.toml"
K, J, B = 1e4, 0.134, 1.0                 # N.m/rad, kg.m2 (RE40 rotor x 100^2), N.m.s/rad
K_FJ = 1.4 * math.sqrt(K * J)             # eq. 118
LAM, K_D = 20.0, 100.0
# theta_A = (a1 + J1, a2, a3, a4, J2, B1, B2): the reduced rigid model (D + J) q'' + C q' + B q'
THETA_A = [A_TRUE[0] + J, *A_TRUE[1:], J, B, B]
FIXED_LAW = {"controller.params.Gamma_inv": [0.0] * 7, "controller.params.theta_hat0": THETA_A}


def reference_split_free(h: float, t_end: float) -> np.ndarray:
    """q at t_k of the monolithic elastic robot (eqs. 116-117, scipy DOP853) under Slotine-Li on
    the true theta_A plus eq. 118, the torque computed at t_k from the exact state and held over
    [t_k, t_k + h)."""
    ref = trajectory("ex92")
    z = np.zeros(8)                        # q, dq, q_m, dq_m
    out = [z[:2].copy()]

    def rhs(t, z, tau):
        q, dq, q_m, dq_m = z[:2], z[2:4], z[4:6], z[6:]
        spring = K * (q_m - q)
        return np.concatenate([dq, forward(A_TRUE, q, dq, spring), dq_m, (tau - B * dq_m - spring) / J])

    n = round(t_end / h)
    for k in range(n):
        q, dq, dq_m = z[:2], z[2:4], z[6:]
        v, a, r = slotine_li_signals(q, dq, *ref(k * h), LAM)
        tau_r = Y(q, dq, v, a) @ A_TRUE + J * a + B * v - K_D * r     # (D + J) a + C v + B v - K_D r
        tau = tau_r + K_FJ * (dq - dq_m)                                # (118)
        sol = solve_ivp(rhs, (k * h, (k + 1) * h), z, method="DOP853", rtol=1e-9, atol=1e-12,
                        args=(tau,))
        z = sol.y[:, -1]
        out.append(z[:2].copy())
    return np.array(out)


def run(path, h: float, t_end: float, rate: int, **overrides):
    res = cosim.run(path, t_end=t_end, step=h, log=False, overrides={   # every step recorded
        "controller.rate": rate, "reference.rate": rate, "logging.every": 1, **overrides})
    assert res.status == "completed", res.message
    return res


def test_split_loop_converges_to_a_monolithic_scipy_solution_at_order_h():
    """Every block at the step h (the controller held over each step in both): the split's only
    error is the coupling at the spring, O(h)."""
    t_end, errs = 0.06, []
    for h in (6e-4, 3e-4, 1.5e-4):
        res = run(SPLIT, h, t_end, 1, **FIXED_LAW)
        ref = reference_split_free(h, t_end)
        assert res["robot.q"].shape == ref.shape
        errs.append(np.abs(res["robot.q"] - ref).max())
    assert errs[-1] < 5e-4, errs          # rad: 0.03 deg at h = 0.15 ms
    assert_first_order(errs)


def test_split_converges_to_the_monolithic_fmu_as_the_step_shrinks():
    """The scenarios as shipped (adaptive, controller at 1 kHz), the plant step halved twice."""
    errs = []
    for h, rate in ((5e-4, 2), (2.5e-4, 4), (1.25e-4, 8)):
        split, mono = run(SPLIT, h, 0.3, rate), run(MONO, h, 0.3, rate)
        errs.append(np.abs(split["robot.q"] - mono["robot.q"]).max())
        np.testing.assert_allclose(split["joint.q_m"], mono["robot.q_m"], atol=4 * errs[-1])
    assert_first_order(errs)


def without_eq_118(path: Path, folder: Path) -> Path:
    """The scenario with the rigid law's torque straight into the motors (no fj_damping)."""
    text = path.read_text()
    motor = "joint.tau" if 'fmu = "flexible_joint"' in text else "robot.tau"
    text = text.replace('"controller.tau -> damping.tau_r"', f'"controller.tau -> {motor}"')
    text = "\n".join(line for line in text.splitlines()
                     if not line.strip().startswith(('"robot.dq -> damping', '"joint.dq_m -> damping',
                                                     '"robot.dq_m -> damping', '"damping.tau ->')))
    a, b = text.index("[components.damping]"), text.index("[controller]")
    out = folder / path.name
    out.write_text(text[:a] + text[b:])
    return out


@pytest.mark.parametrize("path", [SPLIT, MONO], ids=["split", "monolithic"])
def test_eq_118_is_what_keeps_the_loop_bounded(tmp_path, path):
    """Section 5.4 (Spong 1989): without the damping term the rigid law destabilises the elastic
    robot however stiff; with it the loop tracks, at the K = 1e4 N.m/rad of the scenarios."""
    res = cosim.run(path, t_end=1.0, log=False)
    assert res.status == "completed", res.message
    late = res.time >= 0.5
    assert np.degrees(np.abs(res["robot.q"] - res["reference.q_d"])[late]).max() < 2.0
    bad = cosim.run(without_eq_118(path, tmp_path), t_end=1.0, log=False)
    assert bad.status == "diverged", bad.message


def test_check_warns_beyond_the_split_limit(tmp_path, capsys):
    assert main(["check", str(SPLIT)]) == 0
    assert "warning" not in capsys.readouterr().out
    assert main(["check", str(SPLIT), "--set", "simulation.step=1e-3", "--set", "controller.rate=1",
                 "--set", "reference.rate=1"]) == 0
    out = capsys.readouterr().out
    line = next(x for x in out.splitlines() if "warning:" in x)
    assert "joint and robot" in line and "omega_e h = 0.39" in line and "a step <= 0.00013 s" in line
    assert main(["check", str(MONO), "--set", "simulation.step=1e-3"]) == 0   # nothing split
    assert "warning" not in capsys.readouterr().out
    # no eq. 118: the limit is the joint's damping ratio B / (2 sqrt(K J)) = 0.014
    assert main(["check", str(without_eq_118(SPLIT, tmp_path))]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if "warning:" in x)
    assert "omega_e h = 0.039" in line and "limit of 0.014" in line and "a step <= 3.5e-05 s" in line


@pytest.mark.parametrize("path,field,value,words", [
    (SPLIT, "components.joint.params.K", "[0.0, 1e4]", "K = [0.0, 10000.0]: expected finite numbers > 0"),
    (SPLIT, "components.joint.params.J", "[-0.1, 0.134]", "J = [-0.1, 0.134]: expected finite numbers > 0"),
    (SPLIT, "components.joint.params.K", "[1e4, 1e4, 1e4]", "'J' has 2 entries but 'K' has 3"),
    (MONO, "components.robot.params.K", "[-1.0, 1e4]", "expected finite numbers > 0"),
    (MONO, "components.robot.params.J", "[0.134, 0.134, 0.134]", "'J' has 2 entries, got 3"),
    (SPLIT, "components.damping.params.K_fj", "[-51.25, 51.25]", "every entry must be finite and > 0"),
])
def test_bad_input_is_one_line_naming_the_file_and_field(tmp_path, capsys, path, field, value, words):
    key = field.rsplit(".", 1)[1]
    old = {"K": "[1.0e4, 1.0e4]", "J": "[0.134, 0.134]", "K_fj": "[51.25, 51.25]"}[key]
    text = path.read_text()
    assert f"{key} = {old}" in text
    bad = tmp_path / path.name
    bad.write_text(text.replace(f"{key} = {old}", f"{key} = {value}", 1))
    assert main(["check", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert str(bad) in err and field.rsplit(".", 1)[0] in err and words in err, err
    assert "\n" not in err, err


def test_a_joint_of_another_size_than_the_arm_is_refused(capsys):
    sets = [f"components.joint.params.{k}={v}" for k, v in
            (("K", "[1e4, 1e4, 1e4]"), ("J", "[0.134, 0.134, 0.134]"), ("B", "[1, 1, 1]"), ("d", "[0, 0, 0]"))]
    assert main(["check", str(SPLIT), *[x for s in sets for x in ("--set", s)]]) == 2
    err = capsys.readouterr().err.strip()
    assert str(SPLIT) in err and "size mismatch" in err and "has size 3" in err and "\n" not in err, err


@pytest.mark.parametrize("stiffness, bounded", [(1e3, False), (1e5, True)])
def test_with_eq_118_the_softest_joints_diverge_and_stiffer_ones_track(stiffness, bounded):
    """Spong's two time scales need K large enough for these gains: K = 1e3 N.m/rad is too soft
    even with eq. 118, K = 1e5 tracks (the monolithic FMU, K_fj = 1.4 sqrt(K J))."""
    k_fj = 1.4 * math.sqrt(stiffness * J)
    res = cosim.run(MONO, t_end=1.0, log=False, overrides={
        "components.robot.params.K": [stiffness] * 2, "components.damping.params.K_fj": [k_fj] * 2})
    assert res.status == ("completed" if bounded else "diverged"), res.message
    if bounded:
        late = res.time >= 0.5
        assert np.degrees(np.abs(res["robot.q"] - res["reference.q_d"])[late]).max() < 2.0
        assert np.abs(res["robot.q_m"] - res["robot.q"]).max() < 26e-3 * 1e4 / stiffness * 2


def test_the_split_runs_the_same_in_fmi_3():
    runs = [cosim.run(SPLIT, t_end=0.2, log=False, overrides={
        "components.robot.fmi_version": v, "components.joint.fmi_version": v}) for v in (2, 3)]
    assert all(r.status == "completed" for r in runs)
    np.testing.assert_allclose(runs[1]["robot.q"], runs[0]["robot.q"], rtol=0, atol=1e-14)
    np.testing.assert_allclose(runs[1]["joint.q_m"], runs[0]["joint.q_m"], rtol=0, atol=1e-14)


def test_fj_damping_is_eq_118_and_refuses_a_gain_that_pumps_energy():
    from cosim.plants.flexible import FlexibleJointDamping
    P = FlexibleJointDamping.Params
    b = FlexibleJointDamping("damping", P(K_fj=np.array([50.0, 20.0])))
    (tau,) = b.output(0.0, None, (np.array([1.0, -2.0]), np.array([0.3, 0.1]), np.array([0.1, 0.4])))
    np.testing.assert_allclose(tau, [1.0 + 50.0 * 0.2, -2.0 + 20.0 * -0.3])
    for bad in ([-1.0, 1.0], [0.0]):
        with pytest.raises(ValueError, match="must be finite and > 0"):
            P(K_fj=np.array(bad))


def test_fj_damping_in_a_run_gives_the_bits_of_eq_118():
    """The block's per-step path (two joints: Python floats, not numpy) gives, at every recorded
    step of the split, exactly tau_r + K_fj (dq - dq_m) of the recorded inputs (numpy here)."""
    k_fj = np.array([51.25, 37.5])
    res = cosim.run(SPLIT, t_end=0.05, log=False, overrides={
        "logging.every": 1, "components.damping.params.K_fj": k_fj.tolist()})
    assert res.status == "completed", res.message
    tau = res["controller.tau"] + k_fj * (res["robot.dq"] - res["joint.dq_m"])
    assert np.abs(res["joint.dq_m"]).max() > 0 and np.abs(res["robot.dq"]).max() > 0
    np.testing.assert_array_equal(res["damping.tau"], tau)


def test_the_reduced_model_is_d_plus_j_and_b():
    """theta_A's regressor against the two-link D, C of tests/twolink_reference.py plus J, B."""
    from cosim.robots.catalog import dynamics_model
    from twolink_reference import D_C
    m = dynamics_model("slotine_li_2link_flexible")
    np.testing.assert_allclose(m.theta, THETA_A, rtol=1e-4)
    rng = np.random.default_rng(3)
    for _ in range(5):
        q, dq, v, a = rng.normal(size=(4, 2))
        D, C = D_C(A_TRUE, q, dq)
        np.testing.assert_allclose(m.regressor(q, dq, v, a) @ THETA_A, (D + J * np.eye(2)) @ a + C @ v + B * v,
                                   rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(m.inertia(q, THETA_A), D + J * np.eye(2), rtol=1e-12)
