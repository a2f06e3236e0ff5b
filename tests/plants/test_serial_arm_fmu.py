"""The n-DOF arm FMU (fmus/serial_arm), generated per robot, FMI 2.0 and 3.0, through FMPy.

The independent model is the numpy Lagrangian of cosim.robots.LagrangeReference (D from the link
Jacobians, C from the analytic dD/dq, g and P from the potential energy), solved by scipy's
DOP853; the FMU runs the Newton-Euler / composite-rigid-body C kernels with RK4.
"""

from __future__ import annotations

import importlib.util
import zipfile

import fmpy
import numpy as np
import pytest
from fmpy.validation import validate_fmu
from scipy.integrate import solve_ivp

from serial_helpers import ROBOTS, VERSIONS, initialization_messages, input_table, simulate
from cosim import fmu_build
from cosim.errors import RobotModelError, UserError
from cosim.fmu_build import FMUS_DIR, build, build_all, resolve
from cosim.robots import LagrangeReference, load

MODEL_DIR = FMUS_DIR / "serial_arm"
H = 0.01    # communication step = hold interval of the input
BY_VERSION = pytest.mark.parametrize("fmi_version", VERSIONS, ids=["fmi2", "fmi3"])
BY_ROBOT = pytest.mark.parametrize("robot", ROBOTS)


def make_reference():
    spec = importlib.util.spec_from_file_location("serial_make_reference", MODEL_DIR / "make_reference.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


MR = make_reference()


def lagrange(robot, gravity=None) -> LagrangeReference:
    """The independent model of ``robot`` without friction (the motors' rotor inertias stay)."""
    desc = load(robot).description
    if gravity is not None:
        import dataclasses
        desc = dataclasses.replace(desc, gravity=np.asarray(gravity, float))
    return LagrangeReference(desc, friction=False)


def frictionless(n: int) -> dict:
    """FMU parameters that switch off the description's friction (puma560_motors carries some)."""
    return {"F_v": np.zeros(n), "F_c": np.zeros(n)}


def documented_input(model, fmi_version, t_end, q0):
    """MR.torque (gravity at q0 + D_ii(q0) 2 sin(2 pi t + i)) at t_k = k H, as an fmpy table."""
    t = np.arange(round(t_end / H) + 1) * H
    return input_table(fmi_version, t, tau=MR.torque(model, t, q0),
                       tau_ext=np.zeros((t.size, model.n)))


# -- the archive ------------------------------------------------------------------------------

@BY_ROBOT
@BY_VERSION
def test_validates(serial_fmu, robot, fmi_version):
    path = serial_fmu(robot, fmi_version)
    assert path.name == (f"serial_arm_{robot}.fmu" if fmi_version == 2 else f"serial_arm_{robot}_fmi3.fmu")
    assert validate_fmu(str(path)) == []


@BY_VERSION
def test_variables_and_defaults_come_from_the_description(serial_fmu, fmi_version):
    desc = load("puma560").description
    md = fmpy.read_model_description(str(serial_fmu("puma560", fmi_version)))
    assert md.coSimulation.modelIdentifier == "serial_arm_puma560"
    v = {x.name: x for x in md.modelVariables}
    n = 6
    if fmi_version == 2:
        theta = [float(v[f"theta[{i}]"].start) for i in range(1, 10 * n + 1)]
        gravity = [float(v[f"gravity[{i}]"].start) for i in (1, 2, 3)]
        for name in ("tau", "tau_ext", "q", "dq", "ddq", "tau_f", "q0", "dq0", "F_v", "F_c"):
            assert [f"{name}[{i}]" in v for i in range(1, n + 1)] == [True] * n
            assert f"{name}[{n + 1}]" not in v
        assert v["tau_ext[1]"].causality == "input" and float(v["tau_ext[1]"].start) == 0.0
        assert v["theta[1]"].valueReference == 1000 and v["q[1]"].valueReference == 3000
        assert v["tau_f[1]"].valueReference == 3300 and v["tau_f[1]"].causality == "output"
    else:
        theta = [float(x) for x in str(v["theta"].start).split()]
        gravity = [float(x) for x in str(v["gravity"].start).split()]
        for name in ("tau", "tau_ext", "q", "dq", "ddq", "tau_f", "q0", "dq0", "F_v", "F_c"):
            assert int(v[name].dimensions[0].start) == n
    np.testing.assert_array_equal(theta, desc.parameters())
    np.testing.assert_array_equal(gravity, [0.0, 0.0, -9.81])
    assert v["n_substeps"].start in (10, "10")
    assert v["q[1]" if fmi_version == 2 else "q"].unit == "rad"
    # no output depends on an input at the same instant
    assert md.outputs and all(u.dependencies == [] for u in md.outputs)


def test_sources_and_documentation_are_shipped(serial_fmu):
    with zipfile.ZipFile(serial_fmu("planar3", 3)) as z:
        names = set(z.namelist())
        header = z.read("sources/robot_kinematics.h").decode()
    assert {"sources/model.c", "sources/arm_dynamics.c", "sources/arm_dynamics.h",
            "sources/robot_kinematics.h", "sources/model_vars.h", "documentation/README.md",
            "sources/buildDescription.xml"} <= names
    assert "#define ARM_N 3" in header and "planar3" in header


# -- against the independent model -----------------------------------------------------------

@BY_VERSION
def test_matches_reference_csv(serial_fmu, fmi_version):
    """Default n_substeps = 10 with H = 0.01: RK4 with a 1 ms substep, global error ~ 1e-12."""
    ref = np.loadtxt(MODEL_DIR / "reference_puma560.csv", delimiter=",", skiprows=1)
    model = lagrange("puma560")
    y = simulate(serial_fmu("puma560", fmi_version), fmi_version, 6, MR.T_END, H,
                 inputs=documented_input(model, fmi_version, MR.T_END, MR.Q0), q0=MR.Q0)
    np.testing.assert_allclose(y[:, 0], ref[:, 0], rtol=0, atol=1e-12)
    err = np.abs(y[:, 1:13] - ref[:, 1:]).max()
    assert err < 1e-9, err
    assert np.abs(ref[-1, 1:7] - ref[0, 1:7]).max() > 0.1   # the arm really moved


@BY_ROBOT
def test_matches_independent_lagrangian_model(serial_fmu, robot):
    model = lagrange(robot)
    n, t_end = model.n, 0.3
    q0 = MR.Q0[:n]
    y = simulate(serial_fmu(robot, 2), 2, n, t_end, H,
                 inputs=documented_input(model, 2, t_end, q0), q0=q0, **frictionless(n))
    x = MR.solve(model, t_end=t_end, hold=H, q0=q0)
    err = np.abs(y[:, 1:2 * n + 1] - x[:, 1:]).max()
    assert err < 1e-9, err
    # ddq at t_k: the acceleration with the input held over the step that ended at t_k
    u_prev = MR.torque(model, np.maximum(y[:, 0] - H, 0.0), q0)
    ddq = np.array([model.forward_dynamics(r[1:n + 1], r[n + 1:2 * n + 1], u)
                    for r, u in zip(y, u_prev)])
    np.testing.assert_allclose(y[:, 2 * n + 1:], ddq, rtol=0, atol=1e-9 * max(1.0, np.abs(ddq).max()))


def test_rk4_is_fourth_order(serial_fmu):
    """Halving the substep (same input hold) divides the error by about 2^4 = 16."""
    ref = np.loadtxt(MODEL_DIR / "reference_puma560.csv", delimiter=",", skiprows=1)
    model = lagrange("puma560")
    inputs = documented_input(model, 2, MR.T_END, MR.Q0)
    errors = [np.abs(simulate(serial_fmu("puma560", 2), 2, 6, MR.T_END, H, inputs=inputs, q0=MR.Q0,
                              n_substeps=k)[:, 1:13] - ref[:, 1:]).max() for k in (1, 2, 4)]
    ratios = [errors[0] / errors[1], errors[1] / errors[2]]
    assert all(12 < r < 20 for r in ratios), (errors, ratios)


# -- energy -----------------------------------------------------------------------------------

DQ0 = np.array([1.0, -1.5, 2.0, 3.0, -2.5, 4.0])


@BY_ROBOT
@BY_VERSION
def test_kinetic_energy_is_conserved_without_gravity_and_torque(serial_fmu, robot, fmi_version):
    model = lagrange(robot, gravity=[0.0, 0.0, 0.0])
    n = model.n
    y = simulate(serial_fmu(robot, fmi_version), fmi_version, n, 2.0, 1e-3, q0=MR.Q0[:n],
                 dq0=DQ0[:n], gravity=[0.0, 0.0, 0.0], **frictionless(n))
    rows = y[::50]
    K = np.array([0.5 * r[n + 1:2 * n + 1] @ model.inertia(r[1:n + 1]) @ r[n + 1:2 * n + 1] for r in rows])
    assert K[0] == pytest.approx(0.5 * DQ0[:n] @ model.inertia(MR.Q0[:n]) @ DQ0[:n], rel=1e-14)
    assert np.abs(K / K[0] - 1).max() < 1e-8
    assert np.ptp(y[:, 1:n + 1], axis=0).max() > 1.0   # the arm moved, D(q) changed


@BY_ROBOT
def test_total_energy_is_conserved_with_gravity(serial_fmu, robot):
    model = lagrange(robot)
    n = model.n
    y = simulate(serial_fmu(robot, 2), 2, n, 2.0, 1e-3, q0=MR.Q0[:n], dq0=0.3 * DQ0[:n],
                 **frictionless(n))
    rows = y[::50]
    K = np.array([0.5 * r[n + 1:2 * n + 1] @ model.inertia(r[1:n + 1]) @ r[n + 1:2 * n + 1] for r in rows])
    P = np.array([model.potential(r[1:n + 1]) for r in rows])
    H_ = K + P
    scale = max(K.max(), np.ptp(P))     # the energy that moves around
    assert np.abs(H_ - H_[0]).max() < 1e-8 * scale, (np.abs(H_ - H_[0]).max(), scale)
    if np.any(model.description.gravity):
        assert np.ptp(P) > 0.1 * np.ptp(K)   # gravity did work: energy moved between K and P


# -- inputs and parameters ------------------------------------------------------------------

@BY_VERSION
def test_tau_ext_acts_like_tau(serial_fmu, fmi_version):
    model = lagrange("puma560")
    t = np.arange(round(0.3 / H) + 1) * H
    tau = MR.torque(model, t, MR.Q0)
    ext = 0.3 * np.sin(5 * t)[:, None] * np.array([5.0, -4.0, 2.0, 0.05, -0.05, 0.01])
    path = serial_fmu("puma560", fmi_version)
    a = simulate(path, fmi_version, 6, 0.3, H, q0=MR.Q0,
                 inputs=input_table(fmi_version, t, tau=tau, tau_ext=np.zeros_like(tau)))
    b = simulate(path, fmi_version, 6, 0.3, H, q0=MR.Q0,
                 inputs=input_table(fmi_version, t, tau=tau - ext, tau_ext=ext))
    c = simulate(path, fmi_version, 6, 0.3, H, q0=MR.Q0,
                 inputs=input_table(fmi_version, t, tau=tau, tau_ext=ext))
    np.testing.assert_allclose(b[:, 1:], a[:, 1:], rtol=0, atol=1e-11)
    assert np.abs(c[:, 1:7] - a[:, 1:7]).max() > 1e-4   # and it does act


def test_armature_comes_from_the_description_and_enters_D(serial_fmu):
    """The armature parameter defaults to the description's G^2 Jm; the Puma with its motors and
    friction switched off is the rigid Puma with diag(G^2 Jm) added to D: setting the rigid FMU's
    armature to those values gives the same run."""
    desc = load("puma560_motors").description
    md = fmpy.read_model_description(str(serial_fmu("puma560_motors", 2)))
    v = {x.name: x for x in md.modelVariables}
    np.testing.assert_array_equal([float(v[f"armature[{i}]"].start) for i in range(1, 7)],
                                  desc.armature)
    rigid = {x.name: x for x in fmpy.read_model_description(str(serial_fmu("puma560", 2))).modelVariables}
    assert [float(rigid[f"armature[{i}]"].start) for i in range(1, 7)] == [0.0] * 6
    model = lagrange("puma560_motors")
    inputs = documented_input(model, 2, 0.3, MR.Q0)
    a = simulate(serial_fmu("puma560_motors", 2), 2, 6, 0.3, H, inputs=inputs, q0=MR.Q0,
                 **frictionless(6))
    b = simulate(serial_fmu("puma560", 2), 2, 6, 0.3, H, inputs=inputs, q0=MR.Q0,
                 armature=desc.armature)
    c = simulate(serial_fmu("puma560", 2), 2, 6, 0.3, H, inputs=inputs, q0=MR.Q0)
    np.testing.assert_allclose(a[:, 1:], b[:, 1:], rtol=0, atol=1e-12)
    assert np.abs(c[:, 1:7] - a[:, 1:7]).max() > 1e-2     # the rotors slow the arm down


def test_dynamics_are_linear_in_theta(serial_fmu):
    """D, C, g are linear in theta: 2 theta driven by 2 tau moves exactly as theta by tau."""
    desc = load("puma560").description
    model = lagrange("puma560")
    t = np.arange(round(0.3 / H) + 1) * H
    tau = MR.torque(model, t, MR.Q0)
    zero = np.zeros_like(tau)
    path = serial_fmu("puma560", 2)
    a = simulate(path, 2, 6, 0.3, H, q0=MR.Q0, inputs=input_table(2, t, tau=tau, tau_ext=zero))
    b = simulate(path, 2, 6, 0.3, H, q0=MR.Q0, theta=2.0 * desc.parameters(),
                 inputs=input_table(2, t, tau=2.0 * tau, tau_ext=zero))
    c = simulate(path, 2, 6, 0.3, H, q0=MR.Q0, theta=2.0 * desc.parameters(),
                 inputs=input_table(2, t, tau=tau, tau_ext=zero))
    np.testing.assert_allclose(b[:, 1:], a[:, 1:], rtol=0, atol=1e-10)
    assert np.abs(c[:, 1:7] - a[:, 1:7]).max() > 1e-3


def test_friction_matches_the_independent_model_and_dissipates(serial_fmu):
    """Viscous and smoothed Coulomb friction, F_v dq + F_c tanh(dq / eps), no gravity or input.

    tanh is steep near dq = 0 (slope F_c / eps): the 1 ms substeps of the default give ~2e-7
    here, so the comparison at 1e-9 uses 40 substeps of 0.25 ms."""
    model = lagrange("planar3", gravity=[0.0, 0.0, 0.0])
    fv, fc, eps = np.array([0.2, 0.1, 0.05]), np.array([0.3, 0.2, 0.1]), 0.05
    q0, dq0 = MR.Q0[:3], np.array([2.0, -3.0, 4.0])
    y = simulate(serial_fmu("planar3", 2), 2, 3, 1.0, H, q0=q0, dq0=dq0, gravity=[0.0, 0.0, 0.0],
                 F_v=fv, F_c=fc, eps_c=eps, n_substeps=40)

    def rhs(t, x):
        q, dq = x[:3], x[3:]
        return np.concatenate([dq, model.forward_dynamics(q, dq, -fv * dq - fc * np.tanh(dq / eps))])

    sol = solve_ivp(rhs, (0.0, 1.0), np.concatenate([q0, dq0]), t_eval=y[:, 0], method="DOP853",
                    rtol=1e-11, atol=1e-13)
    assert np.abs(y[:, 1:7] - sol.y.T).max() < 1e-9
    K = np.array([0.5 * r[4:7] @ model.inertia(r[1:4]) @ r[4:7] for r in y])
    assert np.all(np.diff(K) < 0) and K[-1] < 0.8 * K[0]


@pytest.mark.parametrize("params, message", [
    ({"n_substeps": 0}, "n_substeps = 0"),
    ({"theta": np.zeros(30)}, "not positive definite"),
    ({"eps_c": -1.0}, "eps_c: must be finite"),
    ({"F_v": [-1.0, 0.0, 0.0]}, "joint 1: F_v"),
    ({"armature": [0.0, -1.0, 0.0]}, "armature[2]"),
])
def test_bad_parameters_fail_initialization_with_a_message(serial_fmu, params, message):
    ok, messages = initialization_messages(serial_fmu("planar3", 2), **params)
    assert not ok
    assert any(message in m for m in messages), messages
    assert initialization_messages(serial_fmu("planar3", 2)) == (True, [])


# -- building ------------------------------------------------------------------------------------

def test_resolve_needs_a_robot_and_names_the_shipped_ones():
    with pytest.raises(UserError, match="robot=.*puma560"):
        resolve("serial_arm")
    with pytest.raises(UserError, match="generated per robot"):
        build("slotine_li_2link", robot="puma560")
    with pytest.raises(RobotModelError, match="no shipped robot 'puma"):
        resolve("serial_arm", robot="puma")
    with pytest.raises(UserError, match=r"serial_arm \(with robot=...\)"):
        resolve("no_such_model")
    assert "serial_arm" in fmu_build.robot_models()
    assert "serial_arm" not in fmu_build.available_models()


def test_resolve_is_cached(serial_fmu):
    assert resolve("serial_arm", robot="puma560") == serial_fmu("puma560", 2)
    assert resolve("serial_arm", 3, robot="puma560") == serial_fmu("puma560", 3)


def test_cache_key_holds_the_description(tmp_path, serial_fmu):
    src = (load("planar3").description.source)
    text = open(src).read()
    same = tmp_path / "same.toml"
    same.write_text(text)
    heavier = tmp_path / "heavier.toml"
    assert "mass = 1.0" in text
    heavier.write_text(text.replace("mass = 1.0", "mass = 1.5", 1))
    a = build("serial_arm", robot=str(same))
    assert a == serial_fmu("planar3", 2)           # same robot, same content: the same build
    b = build("serial_arm", robot=heavier)
    assert b != a and b.name == "serial_arm_planar3.fmu"
    v = {x.name: x for x in fmpy.read_model_description(str(b)).modelVariables}
    assert float(v["theta[21]"].start) == 1.5      # m of link 3
    gravity_off = build("serial_arm", robot="planar3", start_values={"gravity": [0.0, 0.0, 0.0]})
    assert gravity_off != a


URDF = """<?xml version="1.0"?>
<robot name="urdf_arm">
  <link name="base"/>
  <link name="l1"><inertial><mass value="2.0"/><origin xyz="0.1 0.02 0.05"/>
    <inertia ixx="0.02" iyy="0.03" izz="0.025" ixy="0.001" ixz="0" iyz="0.002"/></inertial></link>
  <link name="l2"><inertial><mass value="1.0"/><origin xyz="0.2 0 0"/>
    <inertia ixx="0.01" iyy="0.012" izz="0.011" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0.3" rpy="0 0 0"/><axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="j2" type="continuous"><parent link="l1"/><child link="l2"/>
    <origin xyz="0.3 0 0.1" rpy="0.3 -0.2 0.1"/><axis xyz="0 0.6 0.8"/></joint>
</robot>
"""


def test_a_urdf_description_builds_and_agrees_with_the_python_model(tmp_path):
    path = tmp_path / "arm.urdf"
    path.write_text(URDF)
    fmu = build("serial_arm", robot=path)
    assert fmu.name == "serial_arm_urdf_arm.fmu" and validate_fmu(str(fmu)) == []
    arm = load(path)
    ref = LagrangeReference(arm.description)
    tau = np.array([0.5, -0.2])
    t = np.arange(51) * H
    y = simulate(fmu, 2, 2, 0.5, H, q0=[0.2, -0.3], dq0=[0.5, 1.0],
                 inputs=input_table(2, t, tau=np.tile(tau, (t.size, 1)), tau_ext=np.zeros((t.size, 2))))
    sol = solve_ivp(lambda _, x: np.concatenate([x[2:], ref.forward_dynamics(x[:2], x[2:], tau)]),
                    (0, 0.5), [0.2, -0.3, 0.5, 1.0], t_eval=t, method="DOP853", rtol=1e-11, atol=1e-13)
    assert np.abs(y[:, 1:5] - sol.y.T).max() < 1e-9


def test_build_all_builds_the_serial_arm_per_robot(tmp_path, serial_fmu):
    paths = build_all(tmp_path / "out", fmi_versions=(3,), robots=["planar3"])
    names = sorted(p.name for p in paths)
    assert "serial_arm_planar3_fmi3.fmu" in names
    assert [n for n in names if n.startswith("serial_arm")] == ["serial_arm_planar3_fmi3.fmu"]
    assert all(p.parent == tmp_path / "out" for p in paths)
