"""The Slotine & Li arm FMU (fmus/slotine_li_2link), FMI 2.0 and 3.0, through FMPy.

The independent model here is built from the geometry of the arm (positions of the centres of
mass, their Jacobians, the Lagrangian with the Coriolis terms from complex-step derivatives of
D(q)), not from the closed-form D, C of eq. 17 that the C code and make_reference.py use.
"""

from __future__ import annotations

import importlib.util

import fmpy
import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu
from scipy.integrate import solve_ivp

from cosim.fmu_build import FMUS_DIR

ARM = "slotine_li_2link"
MODEL_DIR = FMUS_DIR / ARM
H = 0.01  # communication step = hold interval of reference.csv
DEFAULTS = dict(m1=1.0, l1=1.0, me=2.0, delta_e=np.pi / 6, I1=0.12, lc1=0.5, Ie=0.25, lce=0.6)
VERSIONS = pytest.mark.parametrize("fmi_version", [2, 3], ids=["fmi2", "fmi3"])


# -- the independent model -------------------------------------------------------------------

def inertia(q, p=DEFAULTS) -> np.ndarray:
    """D(q) = sum over bodies of m J^T J + I w^T w; works on complex q (for the complex step).

    The end-effector's centre of mass sits at angle q1 + q2 - delta_e, the convention in which
    D11 = a1 + 2 a3 cos q2 + 2 a4 sin q2 (eq. 17).
    """
    q1, q2 = q
    ang = q1 + q2 - p["delta_e"]
    J1 = p["lc1"] * np.array([[-np.sin(q1), 0.0 * q2], [np.cos(q1), 0.0 * q2]])
    Je = np.array([[-p["l1"] * np.sin(q1) - p["lce"] * np.sin(ang), -p["lce"] * np.sin(ang)],
                   [p["l1"] * np.cos(q1) + p["lce"] * np.cos(ang), p["lce"] * np.cos(ang)]])
    return (p["m1"] * J1.T @ J1 + p["I1"] * np.array([[1.0, 0.0], [0.0, 0.0]])
            + p["me"] * Je.T @ Je + p["Ie"] * np.ones((2, 2)))


def lagrange_rhs(x, tau, p=DEFAULTS) -> np.ndarray:
    """d/dt (q, dq) from d/dt(D dq) - dT/dq = tau, T = dq^T D dq / 2."""
    q, dq = x[:2], x[2:]
    eps = 1e-30
    dD = [np.imag(inertia(q + 1j * eps * e, p)) / eps for e in np.eye(2)]  # dD/dq_i, exact
    D_dot = dD[0] * dq[0] + dD[1] * dq[1]
    dT_dq = 0.5 * np.array([dq @ dD[0] @ dq, dq @ dD[1] @ dq])
    ddq = np.linalg.solve(inertia(q, p), tau - D_dot @ dq + dT_dq)
    return np.concatenate([dq, ddq])


def tau_signal(t):
    return np.stack([np.sin(t), 0.5 * np.cos(2.0 * t)], axis=-1)


def solve_held(t_end: float, x0, p=DEFAULTS, hold: float = H, signal=tau_signal) -> np.ndarray:
    """(q, dq) at t_k = k * hold with signal(t_k) held over [t_k, t_k + hold)."""
    x = np.asarray(x0, float)
    out = [x]
    for k in range(round(t_end / hold)):
        u = signal(k * hold)
        sol = solve_ivp(lambda t, y: lagrange_rhs(y, u, p), (k * hold, (k + 1) * hold), x,
                        method="DOP853", rtol=1e-11, atol=1e-13)
        x = sol.y[:, -1]
        out.append(x)
    return np.array(out)


# -- running the FMU through fmpy.simulate_fmu -----------------------------------------------

def input_table(fmi_version: int, t_end: float, tau=tau_signal, tau_ext=None) -> np.ndarray:
    """tau(t) and tau_ext(t) (default 0) sampled every H, as fmpy's input table."""
    t = np.arange(round(t_end / H) + 1) * H
    ext = np.zeros((t.size, 2)) if tau_ext is None else tau_ext(t)
    if fmi_version == 2:
        sig = np.zeros(t.size, dtype=[("time", float)] + [(f"{n}[{i}]", float) for n in ("tau", "tau_ext")
                                                          for i in (1, 2)])
        sig["tau[1]"], sig["tau[2]"] = tau(t).T
        sig["tau_ext[1]"], sig["tau_ext[2]"] = ext.T
    else:
        sig = np.zeros(t.size, dtype=[("time", float), ("tau", float, (2,)), ("tau_ext", float, (2,))])
        sig["tau"], sig["tau_ext"] = tau(t), ext
    sig["time"] = t
    return sig


def simulate(path, fmi_version: int, t_end: float, *, tau: bool = True, inputs=None, **start_values):
    """Rows (t, q1, q2, dq1, dq2, ddq1, ddq2) every H (inputs: an input_table, default tau_signal)."""
    names = ["q", "dq", "ddq"] if fmi_version == 3 else [
        f"{n}[{i}]" for n in ("q", "dq", "ddq") for i in (1, 2)]
    if inputs is None and tau:
        inputs = input_table(fmi_version, t_end)
    r = fmpy.simulate_fmu(str(path), stop_time=t_end, output_interval=H, output=names,
                          input=inputs, start_values=start_values)
    cols = [r["time"][:, None]] + [np.atleast_2d(r[n].T).T for n in names]
    return np.hstack(cols)


@pytest.fixture(scope="module")
def reference() -> np.ndarray:
    return np.loadtxt(MODEL_DIR / "reference.csv", delimiter=",", skiprows=1)


# -- tests -----------------------------------------------------------------------------------

@VERSIONS
def test_validates(arm_fmus, fmi_version):
    assert validate_fmu(str(arm_fmus[fmi_version])) == []


def test_independent_model_has_the_inertia_of_eq_17():
    a1, a2, a3, a4 = 3.34, 0.97, 2 * 0.6 * np.cos(np.pi / 6), 2 * 0.6 * np.sin(np.pi / 6)
    for q2 in (0.0, 0.7, -2.0):
        c, s = np.cos(q2), np.sin(q2)
        expected = [[a1 + 2 * a3 * c + 2 * a4 * s, a2 + a3 * c + a4 * s], [a2 + a3 * c + a4 * s, a2]]
        np.testing.assert_allclose(inertia(np.array([0.3, q2])), expected, rtol=1e-12)


@VERSIONS
def test_matches_reference_csv(arm_fmus, reference, fmi_version):
    """Default n_substeps = 10, so RK4 with h = 1e-3: global error ~ C h^4 = C 1e-12."""
    y = simulate(arm_fmus[fmi_version], fmi_version, 5.0)
    np.testing.assert_array_equal(y[:, 0], reference[:, 0])
    err = np.abs(y[:, 1:5] - reference[:, 1:]).max()
    assert err < 1e-10, err


@VERSIONS
def test_matches_independent_lagrangian_model(arm_fmus, fmi_version):
    y = simulate(arm_fmus[fmi_version], fmi_version, 2.0)
    x = solve_held(2.0, np.zeros(4))
    assert np.abs(y[:, 1:5] - x).max() < 1e-10
    # ddq is the acceleration at t_k with the input held over the step that ended at t_k
    t = y[:, 0]
    u_prev = tau_signal(np.maximum(t - H, 0.0))
    ddq = np.array([lagrange_rhs(xk, uk)[2:] for xk, uk in zip(y[:, 1:5], u_prev)])
    np.testing.assert_allclose(y[:, 5:7], ddq, rtol=0, atol=1e-12)


def test_rk4_is_fourth_order(arm_fmus, reference):
    """Halving the substep (same input hold) divides the error by about 2^4 = 16."""
    errors = [np.abs(simulate(arm_fmus[2], 2, 5.0, n_substeps=n)[:, 1:5] - reference[:, 1:]).max()
              for n in (1, 2, 4)]
    ratios = [errors[0] / errors[1], errors[1] / errors[2]]
    assert all(12 < r < 20 for r in ratios), (errors, ratios)


@VERSIONS
def test_kinetic_energy_is_conserved_without_torque(arm_fmus, fmi_version):
    dq0 = {"dq0[1]": 1.5, "dq0[2]": -2.0} if fmi_version == 2 else {"dq0": [1.5, -2.0]}
    y = simulate(arm_fmus[fmi_version], fmi_version, 10.0, tau=False, **dq0)
    energy = np.array([0.5 * dq @ inertia(q) @ dq for q, dq in zip(y[:, 1:3], y[:, 3:5])])
    assert energy[0] == pytest.approx(0.5 * np.array([1.5, -2.0]) @ inertia([0, 0]) @ [1.5, -2.0])
    assert np.abs(energy / energy[0] - 1).max() < 1e-8
    assert np.ptp(y[:, 2]) > 1.0  # the arm really moved (q2 changes, so D(q) does)


@VERSIONS
def test_parameters_and_start_values_take_effect(arm_fmus, fmi_version):
    sv = {"me": 3.0, "q0[1]": 0.2} if fmi_version == 2 else {"me": 3.0, "q0": [0.2, 0.0]}
    y = simulate(arm_fmus[fmi_version], fmi_version, 1.0, **sv)
    np.testing.assert_allclose(y[0, 1:5], [0.2, 0.0, 0.0, 0.0], atol=0)
    x = solve_held(1.0, [0.2, 0.0, 0.0, 0.0], {**DEFAULTS, "me": 3.0})
    assert np.abs(y[:, 1:5] - x).max() < 1e-10
    assert np.abs(y[:, 1:5] - solve_held(1.0, [0.2, 0, 0, 0])).max() > 1e-3  # me mattered


@VERSIONS
def test_calculated_parameters_are_the_linear_parameters(open_instance, fmi_version):
    arm = open_instance(fmi_version)
    arm.initialize(me=3.0)
    a = [arm.get(n)[0] for n in ("a1", "a2", "a3", "a4")]
    np.testing.assert_allclose(a, [0.12 + 0.25 + 0.25 + 3 * 0.36 + 3.0, 0.25 + 3 * 0.36,
                                   3 * 0.6 * np.cos(np.pi / 6), 3 * 0.6 * np.sin(np.pi / 6)],
                               rtol=1e-15)


@VERSIONS
def test_outputs_are_set_by_initialization(open_instance, fmi_version):
    arm = open_instance(fmi_version)
    x0, tau0 = [0.3, -0.4, 0.5, 0.6], [1.0, -2.0]
    arm.initialize(q0=x0[:2], dq0=x0[2:], tau=tau0)
    np.testing.assert_array_equal(arm.get("q"), x0[:2])
    np.testing.assert_array_equal(arm.get("dq"), x0[2:])
    np.testing.assert_allclose(arm.get("ddq"), lagrange_rhs(np.array(x0), tau0)[2:], atol=1e-13)


@VERSIONS
def test_no_output_depends_directly_on_the_input(open_instance, fmi_version):
    arm = open_instance(fmi_version)
    arm.initialize(dq0=[0.5, -0.5], tau=[1.0, 2.0])
    arm.step(H)
    before = {n: arm.get(n) for n in ("q", "dq", "ddq")}
    arm.set("tau", [-5.0, 7.0])  # the next step's input
    for n, value in before.items():
        np.testing.assert_array_equal(arm.get(n), value)
    x = np.concatenate([before["q"], before["dq"]])
    np.testing.assert_allclose(before["ddq"], lagrange_rhs(x, [1.0, 2.0])[2:], atol=1e-12)
    arm.step(H)
    x = np.concatenate([arm.get("q"), arm.get("dq")])
    np.testing.assert_allclose(arm.get("ddq"), lagrange_rhs(x, [-5.0, 7.0])[2:], atol=1e-12)


@VERSIONS
def test_model_structure_declares_no_feedthrough(arm_fmus, fmi_version):
    md = fmpy.read_model_description(str(arm_fmus[fmi_version]))
    assert md.outputs and all(u.dependencies == [] for u in md.outputs)


# -- errors: an error status (FMPy raises), a message through the logger, no crash ----------

@VERSIONS
def test_do_step_before_initialization_is_an_error(open_instance, fmi_version):
    arm = open_instance(fmi_version)
    with pytest.raises(FMICallException):
        arm.step(H)
    assert "before the FMU was initialized" in arm.log_text
    arm.enter_initialization()
    with pytest.raises(FMICallException):
        arm.step(H)
    arm.fmu.exitInitializationMode()
    arm.step(H)  # and the instance is still usable


@VERSIONS
@pytest.mark.parametrize("when", ["instantiated", "step"])
def test_unknown_value_reference_is_an_error(open_instance, fmi_version, when):
    arm = open_instance(fmi_version)
    if when == "step":
        arm.initialize()
    get, set_ = ((arm.fmu.getReal, arm.fmu.setReal) if fmi_version == 2
                 else (arm.fmu.getFloat64, arm.fmu.setFloat64))
    with pytest.raises(FMICallException):
        set_([999], [1.0])
    with pytest.raises(FMICallException):
        get([999])
    assert "unknown value reference 999" in arm.log_text
    if fmi_version == 2:  # 41 is tau[2]; 42 lies between tau and q
        with pytest.raises(FMICallException):
            get([42])


@VERSIONS
def test_setting_what_cannot_be_set_is_an_error(open_instance, fmi_version):
    arm = open_instance(fmi_version)
    arm.initialize()
    for name, value in (("q", [1.0, 1.0]), ("a1", 1.0), ("me", 5.0)):
        with pytest.raises(FMICallException):
            arm.set(name, value)
    assert "output 'q'" in arm.log_text and "parameter 'me'" in arm.log_text
    with pytest.raises(FMICallException):
        (arm.fmu.setInteger if fmi_version == 2 else arm.fmu.setInt32)([3], [1])  # me is Real
    assert arm.get("me")[0] == 2.0


@VERSIONS
def test_invalid_parameter_fails_initialization(open_instance, fmi_version):
    arm = open_instance(fmi_version)
    arm.enter_initialization()
    arm.set("n_substeps", 0)
    with pytest.raises(FMICallException):
        arm.fmu.exitInitializationMode()
    assert "n_substeps = 0, must be >= 1" in arm.log_text


def test_fmi3_array_needs_all_its_values(open_instance):
    arm = open_instance(3)
    arm.initialize()
    with pytest.raises(FMICallException):
        arm.fmu.getFloat64([50], nValues=1)
    assert "1 values given" in arm.log_text


@VERSIONS
def test_wrong_instantiation_token_is_refused(open_instance, fmi_version):
    with pytest.raises(Exception, match="instantiate"):
        open_instance(fmi_version, guid="{00000000-0000-0000-0000-000000000000}")


def test_make_reference_script_reproduces_reference_csv(reference):
    spec = importlib.util.spec_from_file_location("make_reference", MODEL_DIR / "make_reference.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    rows = module.solve(t_end=0.5)
    np.testing.assert_allclose(rows, reference[: len(rows)], rtol=0, atol=1e-13)


@VERSIONS
def test_fmu_alone_matches_the_python_block_alone(arm_fmus, fmi_version):
    """fmpy.simulate_fmu of the FMU against the Python block driven by hand through its pure
    functions (no master): same RK4, same held input, so the same numbers to rounding."""
    from cosim.plants.arms import SlotineLiArm

    y = simulate(arm_fmus[fmi_version], fmi_version, 2.0)
    blk = SlotineLiArm("robot")
    x = blk.initial_state()
    rows = []
    for k in range(y.shape[0]):
        u = (np.asarray(tau_signal(k * H), float), np.zeros(2))
        q, dq = blk.output(k * H, x, u)[:2]
        rows.append(np.concatenate([q, dq]))
        x = blk.update(k * H, x, u, H)
    np.testing.assert_allclose(y[:, 1:5], np.array(rows), rtol=0, atol=1e-12)


# -- tau_ext: an external disturbance that enters exactly like tau ---------------------------

def disturbance(t):
    return np.stack([3.0 * np.sin(4.0 * t), -2.0 + 0.0 * t], axis=-1)


@VERSIONS
def test_tau_ext_acts_like_tau(arm_fmus, fmi_version):
    """tau - d with tau_ext = d moves the arm as tau alone (eq. 17: tau_ext is added to tau), ddq
    included; tau with tau_ext = d does not."""
    path = arm_fmus[fmi_version]
    a = simulate(path, fmi_version, 1.0)
    b = simulate(path, fmi_version, 1.0, inputs=input_table(
        fmi_version, 1.0, tau=lambda t: tau_signal(t) - disturbance(t), tau_ext=disturbance))
    c = simulate(path, fmi_version, 1.0, inputs=input_table(fmi_version, 1.0, tau_ext=disturbance))
    np.testing.assert_allclose(b[:, 1:], a[:, 1:], rtol=0, atol=1e-12)
    assert np.abs(c[:, 1:5] - a[:, 1:5]).max() > 1e-2
    x = solve_held(1.0, np.zeros(4), signal=lambda t: tau_signal(t) + disturbance(t))
    assert np.abs(c[:, 1:5] - x).max() < 1e-10


@VERSIONS
def test_tau_ext_is_an_optional_input_with_start_zero(arm_fmus, fmi_version):
    """Marked optional in the FMU's own annotation: a scenario that does not connect it runs, and
    the arm then sees tau alone; validation still passes (test_validates) with the annotation."""
    from cosim.fmu import FMUBlock

    md = fmpy.read_model_description(str(arm_fmus[fmi_version]))
    ext = [v for v in md.modelVariables if v.name.startswith("tau_ext")]
    assert ext and all(v.causality == "input" and float(v.start.split()[0] if isinstance(v.start, str)
                                                         else v.start) == 0.0 for v in ext)
    blk = FMUBlock("robot", arm_fmus[fmi_version])
    assert blk.optional_inputs == {"tau_ext"}
    assert [p.name for p in blk.inputs] == ["tau", "tau_ext"]


@VERSIONS
def test_state_get_set_restores_a_step_with_tau_ext(open_instance, fmi_version):
    """FMU state saved and restored: the retaken step with the same tau_ext gives the same state."""
    arm = open_instance(fmi_version)
    arm.initialize(dq0=[0.5, -0.5], tau=[1.0, 2.0])
    arm.set("tau_ext", [4.0, -3.0])
    arm.step(H)
    get_state = arm.fmu.getFMUstate if fmi_version == 2 else arm.fmu.getFMUState
    set_state = arm.fmu.setFMUstate if fmi_version == 2 else arm.fmu.setFMUState
    st, t = get_state(), arm.t
    arm.step(H)
    first = np.concatenate([arm.get("q"), arm.get("dq"), arm.get("ddq")])
    set_state(st)
    arm.t = t
    arm.set("tau_ext", [-9.0, 9.0])   # a different disturbance: a different step
    arm.step(H)
    other = np.concatenate([arm.get("q"), arm.get("dq")])
    set_state(st)
    arm.t = t
    arm.set("tau_ext", [4.0, -3.0])
    arm.step(H)
    again = np.concatenate([arm.get("q"), arm.get("dq"), arm.get("ddq")])
    np.testing.assert_array_equal(again, first)
    assert np.abs(other - first[:4]).max() > 1e-6


def test_optional_is_for_inputs_only(tmp_path):
    """model.toml's optional = true marks an input a master may leave unconnected; on anything
    else it is refused by name."""
    from cosim.errors import UserError
    from cosim.fmu_build import load_model

    d = tmp_path / ARM
    d.mkdir()
    text = (MODEL_DIR / "model.toml").read_text()
    assert load_model(MODEL_DIR).variable("tau_ext").optional
    assert not load_model(MODEL_DIR).variable("tau").optional
    (d / "model.toml").write_text(text.replace('unit = "rad",    description = "joint angles"',
                                               'unit = "rad", optional = true, description = "joint angles"'))
    with pytest.raises(UserError, match="variable 'q': optional .* only for an input"):
        load_model(d)
