"""Joint friction (fmus/common/friction.h): the static model (viscous, smoothed Coulomb, Stribeck)
and LuGre, as the arm FMU, the Python arm blocks and the regressor's friction columns run it.

Every expected value is written here independently: the Stribeck curve and the steady state of
LuGre as numpy formulas (Canudas de Wit et al., IEEE TAC 1995, eqs. 1-3), the arm with LuGre as a
scipy solution of the monolithic ODE in (q, dq, z), the two-link D and C of tests/twolink_reference.py.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from cosim.cli import main
from cosim.fmu_build import build
from cosim.plants.arms import SlotineLiArm
from cosim.plants.friction import FrictionParams, JointFriction
from cosim.plants.serial import SerialArmPlant
from cosim.robots import SerialArm, load
from serial_helpers import initialization_messages, simulate
from tests.twolink_reference import A_TRUE, D_C

# a LuGre set with a Stribeck breakaway that meets sigma1 (F_s - F_c) <= F_v F_c (friction.h)
LUGRE = dict(friction="lugre", F_v=[0.5, 0.2], F_c=[1.0, 0.5], F_s=[1.3, 0.6], v_s=[0.1, 0.1],
             sigma0=[200.0, 100.0], sigma1=[1.5, 0.9])


def stribeck(v, F_c, F_s, v_s):
    return F_c + (F_s - F_c) * np.exp(-(v / v_s) ** 2)


@pytest.fixture(scope="module")
def twolink_fmu(fmu_cache):
    return build("slotine_li_2link")


def test_static_friction_is_the_stribeck_formula_and_bounded():
    F_v, F_c, F_s, v_s, eps = 0.4, 2.0, 3.0, 0.05, 0.01
    fr = JointFriction(1, FrictionParams(F_v=F_v, F_c=F_c, F_s=F_s, v_s=v_s, eps_c=eps))
    for v in np.linspace(-1.0, 1.0, 201):
        f = fr.torque([v])[0]
        assert f == pytest.approx(F_v * v + stribeck(v, F_c, F_s, v_s) * np.tanh(v / eps), abs=1e-13)
        assert abs(f) <= F_s + F_v * abs(v) and f * v >= 0.0          # bounded, dissipative
    exact = JointFriction(1, FrictionParams(F_c=F_c, eps_c=0.0))     # eps_c = 0: the exact sign
    assert [exact.torque([v])[0] for v in (-0.3, 0.0, 1e-9)] == [-F_c, 0.0, F_c]


def test_a_breakaway_level_of_zero_reads_as_coulomb_in_the_block_as_in_the_fmu(tmp_path):
    """F_s = 0 is the arm FMUs' "F_s = F_c" (their model.toml): the block reads it so too, so that
    one parameter set fits both, and an FMU with it is drawn through its block (it was refused:
    "component 'robot' supplies no kinematics")."""
    F_c = [2.0, 1.0]
    zero = JointFriction(2, FrictionParams(F_v=0.4, F_c=F_c, F_s=[0.0, 0.0], v_s=0.05))
    plain = JointFriction(2, FrictionParams(F_v=0.4, F_c=F_c, v_s=0.05))
    for v in np.linspace(-0.5, 0.5, 41):
        assert np.array_equal(zero.torque([v, -v]), plain.torque([v, -v]))
    scen = Path(__file__).resolve().parents[2] / "scenarios" / "slotine_li_2link_friction.toml"
    for kind in ("fmu", "block"):
        assert main(["run", str(scen), "--t-end", "0.05", "--out", str(tmp_path / kind), "-q",
                     "--set", f"components.robot.{kind}=slotine_li_2link",
                     "--set", "components.robot.params.F_s=[0.0, 0.0]"]) == 0
        assert len(list((tmp_path / kind).glob("*.rrd"))) == 1


def test_lugre_steady_state_is_the_stribeck_curve():
    p = FrictionParams(friction="lugre", F_v=0.5, F_c=1.0, F_s=1.3, v_s=0.1, sigma0=200.0, sigma1=1.5)
    fr = JointFriction(1, p)
    for v in (-0.5, -0.1, -0.02, 0.01, 0.05, 0.3, 2.0):
        z = np.zeros(1)
        fr.torque([v], z, 100.0)                 # one long step: z at its steady state
        assert z[0] == pytest.approx(np.sign(v) * stribeck(v, 1.0, 1.3, 0.1) / 200.0, rel=1e-12)
        assert fr.torque([v], z)[0] == pytest.approx(
            np.sign(v) * stribeck(v, 1.0, 1.3, 0.1) + 0.5 * v, rel=1e-12)


@pytest.mark.parametrize("h", [1e-6, 1e-4, 1e-2, 1.0, 10.0])
def test_lugre_bristle_force_stays_below_the_breakaway_level_at_any_step(h):
    """|sigma0 z| <= F_s is invariant (Property 1 of Canudas de Wit et al.) for the exact update
    at every step size, so the friction is bounded by F_s + the viscous and damping parts."""
    fr = JointFriction(2, FrictionParams(**LUGRE))
    rng = np.random.default_rng(1)
    z = np.zeros(2)
    F_s, F_c = np.array(LUGRE["F_s"]), np.array(LUGRE["F_c"])
    F_v, s0, s1 = (np.array(LUGRE[k]) for k in ("F_v", "sigma0", "sigma1"))
    for v in rng.normal(0.0, 0.5, (300, 2)):
        f = fr.torque(v, z, h)
        assert np.all(np.abs(s0 * z) <= F_s * (1 + 1e-12))
        # |dz/dt| <= |v| (1 + F_s / F_c) on the invariant set: the damping part is bounded too
        assert np.all(np.abs(f) <= F_s + F_v * np.abs(v) + s1 * np.abs(v) * (1 + F_s / F_c) + 1e-12)


def test_presliding_hysteresis_against_the_lugre_ode():
    """A slow sinusoidal displacement below the breakaway level: the friction traces a
    hysteresis loop in (x, F); the kernel's exact steps agree with scipy's solution of the ODE."""
    sigma0, sigma1, F_v, F_c, F_s, v_s = 1e3, 10.0, 0.5, 1.0, 1.0, 0.1
    fr = JointFriction(1, FrictionParams(friction="lugre", F_v=F_v, F_c=F_c, F_s=F_s, v_s=v_s,
                                         sigma0=sigma0, sigma1=sigma1))
    A, w, h = 2e-3, 2 * np.pi, 2e-3
    t = np.arange(0.0, 2.0 + h / 2, h)
    v = lambda s: A * w * np.cos(w * s)                               # noqa: E731
    g = lambda s: F_c + (F_s - F_c) * np.exp(-(v(s) / v_s) ** 2)       # noqa: E731
    sol = solve_ivp(lambda s, z: v(s) - sigma0 * abs(v(s)) * z / g(s), (0.0, 2.0), [0.0],
                    t_eval=t, method="Radau", rtol=1e-10, atol=1e-14)
    z_ref = sol.y[0]
    F_ref = sigma0 * z_ref + sigma1 * (v(t) - sigma0 * np.abs(v(t)) * z_ref / g(t)) + F_v * v(t)
    z, F = np.zeros(1), [fr.torque([v(0.0)], np.zeros(1))[0]]
    for k in range(1, t.size):                  # 10 exact substeps per step, velocity at each start
        for s in np.linspace(t[k - 1], t[k], 11)[:-1]:
            fr.torque([v(s)], z, h / 10)
        F.append(fr.torque([v(t[k])], z)[0])
    F = np.array(F)
    assert np.abs(F - F_ref).max() < 2e-3 * F_c
    x = A * np.sin(w * t)
    second = t >= 1.0                              # one period on the loop
    area = np.trapezoid(F[second], x[second])          # the energy dissipated per cycle, > 0
    assert area > 0.0 and np.abs(F).max() < F_c    # presliding: no gross sliding


def lugre_arm_rhs(tau, p):
    """The monolithic arm + LuGre ODE in x = (q, dq, z), written from the equations."""
    F_v, F_c, F_s, v_s = (np.array(p[k]) for k in ("F_v", "F_c", "F_s", "v_s"))
    s0, s1 = np.array(p["sigma0"]), np.array(p["sigma1"])

    def rhs(t, x):
        q, dq, z = x[:2], x[2:4], x[4:]
        g = stribeck(dq, F_c, F_s, v_s)
        dz = dq - s0 * np.abs(dq) * z / g
        D, C = D_C(A_TRUE, q, dq)
        ddq = np.linalg.solve(D, tau - C @ dq - (s0 * z + s1 * dz + F_v * dq))
        return np.concatenate([dq, ddq, dz])
    return rhs


def test_lugre_arm_fmu_and_block_converge_to_the_monolithic_ode(twolink_fmu):
    """Joint 1 breaks away and slides, joint 2 sticks (its torque is below F_c) and preslides.
    The FMU holds each substep's mean friction: its error is first order in the substep."""
    tau = np.array([1.6, 0.3])
    T, H = 1.0, 1e-3
    params = {k: v for k, v in LUGRE.items() if k != "friction"}
    sol = solve_ivp(lugre_arm_rhs(tau, LUGRE), (0.0, T), np.zeros(6), method="Radau",
                    t_eval=np.arange(0.0, T + H / 2, H), rtol=1e-10, atol=1e-12)
    ref = sol.y.T
    errs = []
    for m in (5, 10, 20):
        y = simulate(twolink_fmu, 2, 2, T, H, friction=1, n_substeps=m, tau=tau, **params)
        errs.append(np.abs(y[:, 1:5] - ref[:, :4]).max())
    assert abs(ref[-1, 2]) > 0.05 and abs(ref[-1, 1]) < 0.05        # sliding, and (nearly) stuck
    assert errs[-1] < 1e-4 and errs[0] / errs[1] > 1.6 and errs[1] / errs[2] > 1.6
    # the Python blocks run the same C friction and the same substeps: they agree with the FMU to
    # rounding (over the first 0.2 s, where joint 1 breaks away)
    block = SlotineLiArm("arm", SlotineLiArm.Params(n_substeps=20, **LUGRE))
    serial = SerialArmPlant("arm", SerialArmPlant.Params(robot="slotine_li_2link", n_substeps=20, **LUGRE))
    x, xs = block.initial_state(), serial.initial_state()
    for _ in range(200):
        x = block.update(0.0, x, (tau, np.zeros(2)), H)
        xs = serial.update(0.0, xs, (tau, np.zeros(2)), H)
    np.testing.assert_allclose(x[:4], y[200, 1:5], rtol=0, atol=1e-12)
    np.testing.assert_allclose(xs, x, rtol=0, atol=1e-10)


def friction_from_ddq(q, dq, ddq):
    """tau = 0: friction = -(D ddq + C dq), from the independent two-link model."""
    D, C = D_C(A_TRUE, q, dq)
    return -(D @ ddq + C @ dq)


@pytest.mark.parametrize("dq", [[0.3, -0.02], [-1.5, 0.004], [0.0, 0.8]])
def test_fmu_blocks_and_regressor_column_give_the_same_friction(twolink_fmu, dq):
    q, dq = np.array([0.4, -0.7]), np.array(dq)
    fv, fc, eps = np.array([5.0, 2.0]), np.array([10.0, 5.0]), 0.01
    static = dict(F_v=fv.tolist(), F_c=fc.tolist(), eps_c=eps)
    expected = fv * dq + fc * np.tanh(dq / eps)
    y = simulate(twolink_fmu, 2, 2, 1e-3, 1e-3, q0=q, dq0=dq, **static)
    np.testing.assert_allclose(friction_from_ddq(q, dq, y[0, 5:7]), expected, rtol=1e-12, atol=1e-12)
    block = SlotineLiArm("a", SlotineLiArm.Params(q0=q, dq0=dq, **static))
    np.testing.assert_allclose(friction_from_ddq(q, dq, block.output(0, block.initial_state(), (np.zeros(2), np.zeros(2)))[2]),
                               expected, rtol=1e-12, atol=1e-12)
    serial = SerialArmPlant("s", SerialArmPlant.Params(robot="slotine_li_2link", **static))
    np.testing.assert_allclose(serial.friction(dq), expected, rtol=1e-14, atol=1e-14)
    # the regressor's friction columns (v and tanh(v / eps_c)) at v = dq, with the plant's eps_c
    desc = load("slotine_li_2link").description
    desc = dataclasses.replace(desc, eps_c=eps, links=tuple(
        dataclasses.replace(lk, viscous=a, coulomb=b) for lk, a, b in zip(desc.links, fv, fc)))
    arm = SerialArm(desc)
    Y = arm.regressor(q, dq, dq, np.zeros(2))
    np.testing.assert_allclose(Y[:, 20:] @ arm.theta[20:], expected, rtol=1e-12, atol=1e-12)
    # LuGre at z = 0 (the start): sigma1 dq + F_v dq, in the FMU and in the block alike
    lugre = {k: v for k, v in LUGRE.items() if k != "friction"}
    y = simulate(twolink_fmu, 2, 2, 1e-3, 1e-3, q0=q, dq0=dq, friction=1, **lugre)
    want = (np.array(LUGRE["sigma1"]) + np.array(LUGRE["F_v"])) * dq
    np.testing.assert_allclose(friction_from_ddq(q, dq, y[0, 5:7]), want, rtol=1e-12, atol=1e-12)
    block = SlotineLiArm("a", SlotineLiArm.Params(q0=q, dq0=dq, **LUGRE))
    np.testing.assert_allclose(friction_from_ddq(q, dq, block.output(0, block.initial_state(), (np.zeros(2), np.zeros(2)))[2]),
                               want, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("params", [
    dict(F_v=[0.5, 0.2], F_c=[1.0, 0.5], F_s=[1.5, 0.8], v_s=[0.05, 0.05], eps_c=0.02),
    LUGRE,
])
def test_friction_only_dissipates(params):
    """No input: the energy 1/2 dq^T D dq (+ the bristles' 1/2 sigma0 z^2) never increases."""
    block = SlotineLiArm("a", SlotineLiArm.Params(dq0=np.array([1.0, -2.0]), n_substeps=10, **params))
    lugre = params.get("friction") == "lugre"
    s0 = np.array(params.get("sigma0", [0.0, 0.0]))

    def energy(x):
        D, _ = D_C(A_TRUE, x[:2], x[2:4])
        return 0.5 * x[2:4] @ D @ x[2:4] + (0.5 * s0 @ x[4:] ** 2 if lugre else 0.0)

    x = block.initial_state()
    E = [energy(x)]
    for _ in range(3000):
        x = block.update(0.0, x, (np.zeros(2), np.zeros(2)), 1e-3)
        E.append(energy(x))
    E = np.array(E)
    assert np.all(np.diff(E) <= 1e-9 * E[0]) and E[-1] < 0.2 * E[0]


@pytest.mark.parametrize("params, field, needle", [
    ({"F_v": [-1.0, 0.0]}, "F_v", "must be finite and >= 0"),
    ({"F_c": [1.0, 1.0], "F_s": [0.5, 1.0]}, "F_s", ">= F_c"),
    ({"F_c": [1.0, 1.0], "v_s": [0.0, 0.1]}, "v_s", "> 0"),
    ({**LUGRE, "sigma1": [50.0, 0.9]}, "sigma1", "not dissipative"),
    ({"viscous": [1.0, 1.0]}, "viscous", "now called 'F_v'"),
    ({"friction": "dahl"}, "friction", "lugre"),
])
@pytest.mark.parametrize("plant", ['block = "slotine_li_2link"', 'fmu = "slotine_li_2link"'])
def test_bad_friction_is_one_line_naming_the_file_and_field(tmp_path, capsys, plant, params, field,
                                                            needle):
    if plant.startswith("fmu") and field == "viscous":
        params, needle = {"F_c": [1.0, 1.0], "F_s": [0.5, 0.0]}, ">= F_c"   # the FMU has no old names
        field = "F_s"
    lines = ["[components.robot]", plant, "[components.robot.params]"]
    lines += [f"{k} = {v!r}".replace("'", '"') for k, v in params.items()]
    text = "\n".join(lines) + "\n"
    scn = tmp_path / "bad.toml"
    scn.write_text('connections = ["controller.tau -> robot.tau", "robot.q -> controller.q", '
                   '"robot.dq -> controller.dq", "reference.q_d -> controller.q_d", '
                   '"reference.dq_d -> controller.dq_d", "reference.ddq_d -> controller.ddq_d"]\n'
                   "[simulation]\nt_end = 0.1\nstep = 0.001\n" + text
                   + '[controller]\nblock = "slotine_li"\n[reference]\ngenerator = "cosine"\n')
    assert main(["check", str(scn)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bad.toml" in err[0] and f"params.{field}" in err[0] and needle in err[0], err


def test_the_fmu_refuses_a_lugre_set_that_is_not_dissipative(twolink_fmu):
    ok, messages = initialization_messages(twolink_fmu, friction=1, F_v=[0.1, 0.1], F_c=[1.0, 1.0],
                                           F_s=[2.0, 1.0], sigma0=[100.0, 100.0], sigma1=[1.0, 1.0])
    assert not ok and any("joint 1: sigma1" in m and "not dissipative" in m for m in messages)


def test_serial_arm_fmu_runs_the_same_lugre_as_its_block(serial_fmu):
    """The n-joint arm FMU (here the two-link description) and the serial_arm block, LuGre on."""
    tau, H, steps = np.array([1.6, 0.3]), 1e-3, 200
    params = {k: v for k, v in LUGRE.items() if k != "friction"}
    y = simulate(serial_fmu("slotine_li_2link", 2), 2, 2, steps * H, H, friction=1, tau=tau,
                 gravity=[0.0, 0.0, 0.0], **params)
    block = SerialArmPlant("arm", SerialArmPlant.Params(robot="slotine_li_2link", **LUGRE))
    x = block.initial_state()
    for _ in range(steps):
        x = block.update(0.0, x, (tau, np.zeros(2)), H)
    np.testing.assert_allclose(x[:4], y[-1, 1:5], rtol=0, atol=1e-10)
    assert abs(x[2]) > 1e-3          # joint 1 moved: the comparison is not of a resting arm


def test_a_serial_arm_fmus_friction_is_checked_with_its_descriptions_defaults(capsys):
    """The check before the build takes F_v, F_c from the robot description, as the block and the
    FMU do: LuGre on the Puma with motors (F_c from its motors) is accepted; the rigid Puma has no
    Coulomb level, so LuGre is refused there, naming the field; a vector of the wrong size names
    the joint count."""
    scenarios = Path(__file__).resolve().parents[2] / "scenarios"
    lugre = ["--set", "components.robot.params.friction=lugre", "--set", "components.robot.params.sigma0=[1e4, 1e4, 1e4, 1e4, 1e4, 1e4]"]
    assert main(["check", str(scenarios / "puma560_motors.toml"), *lugre]) == 0
    assert main(["check", str(scenarios / "computed_torque_puma560.toml"), *lugre]) == 2
    assert "components.robot.params.F_c: joint 1: LuGre needs a Coulomb level > 0" in capsys.readouterr().err
    assert main(["check", str(scenarios / "puma560_motors.toml"), "--set", "components.robot.params.F_c=[1, 1]"]) == 2
    assert "F_c: must have 6 entries (one per joint), got 2" in capsys.readouterr().err
