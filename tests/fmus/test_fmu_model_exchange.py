"""Our FMUs as Model Exchange (FMI 2.0): the same model.toml and C give both interfaces
(fmus/common/model_me.c, fmi2_me.c, fmi3_me.c, model_derivatives). Checked through fmpy (its
validation, its simulate_fmu with CVode, and FMU2Model / FMU3Model driven by hand): the
derivatives against the equations written out here, CVODE's solution against the CS FMU's, and
an RK4 over fmi2GetDerivatives against the CS FMU's internal RK4, bit for bit. The last test runs
a shipped scenario with the arm as CS and as ME through our importer (cosim.fmu.me)."""

from __future__ import annotations

import ctypes
import math
import re
import shutil
from pathlib import Path

import fmpy
import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Model, FMU2Slave
from fmpy.fmi3 import FMU3Model
from fmpy.validation import validate_fmu

import cosim
from cosim.errors import UserError
from cosim.fmu_build import FMUS_DIR, build, load_model
from cosim.plants.motors import DCMotor
from cosim.robots import LagrangeReference, load
from twolink_reference import A_TRUE, D_C

#: Every shipped model, with the robot of those generated per robot: all have Model Exchange.
ME_MODELS = {"dc_motor": {}, "slotine_li_2link": {}, "flexible_joint": {},
             "serial_arm": {"robot": "puma560"}, "flexible_arm": {"robot": "slotine_li_2link"}}
MODELS = Path(__file__).parent / "models"


@pytest.fixture(scope="module")
def fmus(fmu_cache):
    return {m: build(m, fmi_version=2, **kw) for m, kw in ME_MODELS.items()}


@pytest.fixture(scope="module")
def fmus3(fmu_cache):
    return {m: build(m, fmi_version=3, **kw) for m, kw in ME_MODELS.items()}


def _ptr(a: np.ndarray):
    """fmpy's FMU2Model takes the arrays of fmi2SetContinuousStates & co. as ctypes pointers."""
    return a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))


class Handle:
    """One instance of an FMU through fmpy's FMU2Model or FMU2Slave, variables by FMI 2.0 name."""

    def __init__(self, path, cls=FMU2Model, start=None):
        md = fmpy.read_model_description(str(path))
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.ders = [d.variable.name for d in md.derivatives]
        iface = md.modelExchange if cls is FMU2Model else md.coSimulation
        self.messages = []
        self.fmu = cls(guid=md.guid, unzipDirectory=fmpy.extract(str(path)),
                       modelIdentifier=iface.modelIdentifier, instanceName="x")
        self.fmu.instantiate(callbacks=None)
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        for k, x in (start or {}).items():
            (self.fmu.setInteger if k in ("n_substeps", "friction") else self.fmu.setReal)(
                [self.vr[k]], [int(x) if k in ("n_substeps", "friction") else float(x)])
        self.fmu.exitInitializationMode()
        if cls is FMU2Model:
            assert self.fmu.newDiscreteStates()[0:2] == (False, False)   # nothing discrete
            self.fmu.enterContinuousTimeMode()
        self.nx = len(self.ders)

    def set(self, names, values):
        self.fmu.setReal([self.vr[n] for n in names], list(map(float, values)))

    def get(self, names):
        return np.array(self.fmu.getReal([self.vr[n] for n in names]))

    def states(self):
        x = np.zeros(self.nx)
        self.fmu.getContinuousStates(_ptr(x), self.nx)
        return x

    def derivatives(self, t=None, x=None):
        if t is not None:
            self.fmu.setTime(t)
        if x is not None:
            self.fmu.setContinuousStates(_ptr(np.ascontiguousarray(x, float)), self.nx)
        dx = np.zeros(self.nx)
        self.fmu.getDerivatives(_ptr(dx), self.nx)
        return dx

    def close(self):
        self.fmu.terminate()
        self.fmu.freeInstance()


def _pairs(model, n):
    states = {"dc_motor": ["i"], "slotine_li_2link": ["q", "dq", "z"],
              "flexible_joint": ["q_m", "dq_m"], "serial_arm": ["q", "dq", "z"],
              "flexible_arm": ["q", "dq", "q_m", "dq_m"]}[model]
    return [(f"{s}[{k}]", f"der_{s}[{k}]") for s in states for k in range(1, n + 1)]


def test_the_me_fmus_validate_and_name_their_states(fmus, fmus3):
    for model, path in fmus.items():
        assert validate_fmu(str(path)) == [], model
        md = fmpy.read_model_description(str(path), validate=True)
        assert md.modelExchange is not None and md.coSimulation is not None
        pairs = [(d.variable.derivative.name, d.variable.name) for d in md.derivatives]
        assert pairs == _pairs(model, 6 if model == "serial_arm" else 2), model
        # FMI 3.0: one array variable per state, its derivative by value reference
        assert validate_fmu(str(fmus3[model])) == [], model
        md3 = fmpy.read_model_description(str(fmus3[model]), validate=True)
        assert md3.modelExchange is not None and md3.coSimulation is not None
        pairs3 = [(d.variable.derivative.name, d.variable.name) for d in md3.derivatives]
        assert pairs3 == list(dict.fromkeys((s.split("[")[0], d.split("[")[0]) for s, d in pairs))


def test_a_model_without_states_has_no_model_exchange(fmu_cache):
    """A model that declares no derivative_of (the conformance tests' stepper) stays CS only."""
    path = build("stepper", fmi_version=2, source_dir=MODELS / "stepper")
    md = fmpy.read_model_description(str(path))
    assert md.modelExchange is None and md.derivatives == []
    lib = ctypes.CDLL(str(fmpy.extract(str(path))) + "/binaries/linux64/stepper.so")
    assert hasattr(lib, "fmi2DoStep") and not hasattr(lib, "fmi2GetDerivatives")


def _friction(dq, z, p):
    """Per joint: the friction torque and dz/dt of friction.h's two models, written out from
    Canudas de Wit et al. 1995 (eqs. 1-3)."""
    g = p["F_c"] + (p["F_s"] - p["F_c"]) * np.exp(-(dq / p["v_s"]) ** 2)
    if p["friction"] == 0:
        return p["F_v"] * dq + g * np.tanh(dq / p["eps_c"]), np.zeros(2)
    dz = dq - p["sigma0"] * np.abs(dq) * z / g
    return p["sigma0"] * z + p["sigma1"] * dz + p["F_v"] * dq, dz


@pytest.mark.parametrize("friction", [0, 1], ids=["static", "lugre"])
def test_arm_derivatives_at_random_states_are_the_equation_of_motion(fmus, friction):
    """dx/dt = (dq, D^-1 (tau + tau_ext - C dq - F), dz/dt) with D of the reference (Slotine & Li's
    a1..a4) plus the reflected rotor inertia G^2 Jm, at random states and inputs; the ddq output
    follows the state and inputs set."""
    p = {"friction": friction, "F_v": np.array([0.4, 0.3]), "F_c": np.array([1.0, 0.7]),
         "F_s": np.array([1.2, 0.7]), "v_s": np.array([0.1, 0.2]), "eps_c": 0.05,
         "sigma0": np.array([1e3, 5e2]), "sigma1": np.array([0.3, 0.2]),
         "Jm": np.array([1e-5, 2e-5]), "G": np.array([50.0, -30.0])}
    start = {"friction": friction, "eps_c": p["eps_c"]}
    for k in ("F_v", "F_c", "F_s", "v_s", "sigma0", "sigma1", "Jm", "G"):
        start |= {f"{k}[{i + 1}]": p[k][i] for i in range(2)}
    h = Handle(fmus["slotine_li_2link"], start=start)
    rng = np.random.default_rng(16)
    worst = 0.0
    for _ in range(25):
        q, dq, z = rng.uniform(-3, 3, 2), rng.uniform(-2, 2, 2), rng.uniform(-1e-3, 1e-3, 2)
        tau, tau_ext = rng.uniform(-10, 10, 2), rng.uniform(-1, 1, 2)
        h.set(["tau[1]", "tau[2]", "tau_ext[1]", "tau_ext[2]"], [*tau, *tau_ext])
        dx = h.derivatives(rng.uniform(0, 5), np.r_[q, dq, z])
        D, C = D_C(A_TRUE, q, dq)
        D = D + np.diag(p["G"] ** 2 * p["Jm"])
        F, dz = _friction(dq, z, p)
        ddq = np.linalg.solve(D, tau + tau_ext - C @ dq - F)
        np.testing.assert_allclose(dx, np.r_[dq, ddq, dz], rtol=1e-11, atol=1e-11)
        np.testing.assert_allclose(h.get(["ddq[1]", "ddq[2]"]), ddq, rtol=1e-11, atol=1e-11)
        worst = max(worst, np.max(np.abs(ddq)))
    assert worst > 1.0   # the states were far from rest
    h.close()


def test_motor_derivatives_are_the_python_blocks_circuit(fmus):
    """di/dt of the FMU against DCMotor.derivative (cosim.plants.motors) with a supply limit."""
    R_a, L_a, K, G, u_max = [1.2, 0.9], [0.4e-3, 0.2e-3], [0.06, 0.05], [100.0, 50.0], [24.0, 30.0]
    start = {}
    for name, vals in (("R_a", R_a), ("L_a", L_a), ("K_T", K), ("K_e", K), ("G", G), ("u_max", u_max)):
        start |= {f"{name}[{i + 1}]": vals[i] for i in range(2)}
    h = Handle(fmus["dc_motor"], start=start)
    block = DCMotor("m", DCMotor.Params(**{k: np.array(v) for k, v in (
        ("R_a", R_a), ("L_a", L_a), ("K_T", K), ("K_e", K), ("G", G), ("u_max", u_max))}))
    rng = np.random.default_rng(7)
    for _ in range(25):
        i, u, dq = rng.uniform(-5, 5, 2), rng.uniform(-40, 40, 2), rng.uniform(-3, 3, 2)
        h.set(["u[1]", "u[2]", "dq[1]", "dq[2]"], [*u, *dq])
        dx = h.derivatives(0.0, i)
        np.testing.assert_allclose(dx, block.derivative(0.0, i, (u, dq)), rtol=1e-13, atol=1e-9)
        assert np.allclose(h.get(["tau[1]", "tau[2]"]), np.array(G) * K * i, rtol=1e-15)
        assert np.allclose(h.get(["u_a[1]", "u_a[2]"]), np.clip(u, -np.array(u_max), u_max))
    h.close()


def _vec(name, values):
    return {f"{name}[{i + 1}]": float(x) for i, x in enumerate(values)}


def test_serial_arm_derivatives_are_the_lagrangian(fmus):
    """puma560, gravity and rotor inertias on, friction off: ddq of fmi2GetDerivatives against
    cosim.robots.LagrangeReference (D from the link Jacobians, C from dD/dq, g from the potential),
    independent of the Newton-Euler and CRBA kernels the FMU runs."""
    ref = LagrangeReference(load("puma560").description, friction=False)
    n = ref.n
    h = Handle(fmus["serial_arm"], start=_vec("F_v", np.zeros(n)) | _vec("F_c", np.zeros(n)))
    rng = np.random.default_rng(3)
    for _ in range(10):
        q, dq, tau = rng.uniform(-2, 2, n), rng.uniform(-1, 1, n), rng.uniform(-20, 20, n)
        h.set([f"tau[{i + 1}]" for i in range(n)], tau)
        dx = h.derivatives(0.0, np.r_[q, dq, np.zeros(n)])
        ddq = ref.forward_dynamics(q, dq, tau)
        np.testing.assert_allclose(dx, np.r_[dq, ddq, np.zeros(n)], rtol=1e-9,
                                   atol=1e-9 * np.abs(ddq).max())
    h.close()


def test_elastic_derivatives_are_eqs_116_117(fmus):
    """flexible_arm (the two-link arm on elastic joints): D(q) ddq = K (q_m - q) + d (dq_m - dq)
    + tau_ext - C dq - g and J ddq_m = tau - B dq_m - K (q_m - q) - d (dq_m - dq), D and C of
    the Lagrangian reference; flexible_joint: the motor equation alone, q and dq inputs."""
    ref = LagrangeReference(load("slotine_li_2link").description, friction=False, armature=False)
    K, J, B, d = np.array([2e3, 1e3]), np.array([0.1, 0.05]), np.array([0.5, 0.2]), np.array([1.0, 2.0])
    par = _vec("K", K) | _vec("J", J) | _vec("B", B) | _vec("d", d)
    arm = Handle(fmus["flexible_arm"], start=par | _vec("F_v", [0, 0]) | _vec("F_c", [0, 0]))
    joint = Handle(fmus["flexible_joint"], start=par)
    rng = np.random.default_rng(5)
    for _ in range(10):
        q, dq, q_m, dq_m = (rng.uniform(-1, 1, 2) for _ in range(4))
        tau, tau_ext = rng.uniform(-10, 10, 2), rng.uniform(-1, 1, 2)
        spring = K * (q_m - q) + d * (dq_m - dq)
        ddq_m = (tau - B * dq_m - spring) / J
        arm.set(["tau[1]", "tau[2]", "tau_ext[1]", "tau_ext[2]"], [*tau, *tau_ext])
        dx = arm.derivatives(0.0, np.r_[q, dq, q_m, dq_m])
        ddq = ref.forward_dynamics(q, dq, spring + tau_ext)
        np.testing.assert_allclose(dx, np.r_[dq, ddq, dq_m, ddq_m], rtol=1e-10, atol=1e-9)
        joint.set(["tau[1]", "tau[2]", "q[1]", "q[2]", "dq[1]", "dq[2]"], [*tau, *q, *dq])
        np.testing.assert_allclose(joint.derivatives(0.0, np.r_[q_m, dq_m]), np.r_[dq_m, ddq_m],
                                   rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(joint.get(["tau_link[1]", "tau_link[2]"]), spring, rtol=1e-12)
    arm.close()
    joint.close()


def test_motor_as_model_exchange_refuses_what_its_derivative_cannot_express(fmus, capfd):
    for bad, motor in (({"L_a[2]": 0.0}, "motor 2: L_a = 0, i_max = 0"),
                       ({"i_max[1]": 5.0}, "motor 1: L_a = 0.00033, i_max = 5")):
        with pytest.raises(FMICallException, match=r"^fmi2ExitInitializationMode failed with status 3 \(error\)"):
            Handle(fmus["dc_motor"], start=bad)
        # the FMU's log says which motor and why
        assert f"{motor}; as Model Exchange this FMU needs L_a > 0 and i_max = 0" in capfd.readouterr().out
    Handle(fmus["dc_motor"], FMU2Slave, start={"L_a[2]": 0.0, "i_max[1]": 5.0}).close()  # CS takes both


ARM_START = {"tau[1]": 2.0, "tau[2]": -1.0, "q0[1]": 0.3, "dq0[2]": 0.5,
             "F_v[1]": 0.2, "F_c[2]": 0.3, "Jm[1]": 1e-5, "G[1]": 100.0}


@pytest.mark.parametrize("model, start", [
    ("slotine_li_2link", ARM_START),
    ("serial_arm", {"tau[1]": 5.0, "tau[3]": -2.0, "q0[2]": 0.4, "dq0[5]": 0.3,
                    "F_v[1]": 0.5, "F_c[2]": 0.2}),
], ids=["slotine_li_2link", "serial_arm"])
def test_rk4_over_get_derivatives_is_the_cs_step_bit_for_bit(fmus, model, start):
    """The CS FMU's step is RK4 over the right-hand side that fmi2GetDerivatives returns (static
    friction): the same RK4 written here over the ME instance gives the same bits."""
    path, n_sub, hc = fmus[model], 4, 0.01
    cs = Handle(path, FMU2Slave, start=start | {"n_substeps": n_sub})
    me = Handle(path, start=start)
    states = [s for s, _ in _pairs(model, me.nx // 3)]
    x0 = x = me.states()
    t, dt = 0.0, hc / n_sub
    for step in range(50):
        for _ in range(n_sub):
            k1 = me.derivatives(t, x)
            k2 = me.derivatives(t, x + 0.5 * dt * k1)
            k3 = me.derivatives(t, x + 0.5 * dt * k2)
            k4 = me.derivatives(t, x + dt * k3)
            x = x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        cs.fmu.doStep(step * hc, hc)
        t = (step + 1) * hc
        assert np.array_equal(cs.get(states), x), step
    assert np.abs(x - x0).max() > 0.1   # the arm moved
    cs.close()
    me.close()


def _run(path, fmi_type, sv, outputs, stop, **kw):
    return fmpy.simulate_fmu(str(path), fmi_type=fmi_type, stop_time=stop, start_values=sv,
                             output=outputs, **kw)


CVODE_CASES = {
    # model: (start values, outputs compared, stop, communication step, CS substeps)
    "slotine_li_2link": ({k: x for k, x in ARM_START.items() if not k.startswith("F_c")}
                         | {"F_v[2]": 0.1}, ["q[1]", "q[2]", "dq[1]", "dq[2]"], 2.0, 0.01, 200),
    "dc_motor": ({"u[1]": 10.0, "u[2]": -5.0, "dq[1]": 1.0, "i0[2]": 2.0},
                 ["i[1]", "i[2]", "tau[1]"], 0.01, 1e-4, None),
    "flexible_joint": ({"tau[1]": 5.0, "q[2]": 0.01, "dq[1]": 0.2, "d[1]": 2.0},
                       ["q_m[1]", "q_m[2]", "dq_m[1]", "dq_m[2]"], 0.05, 1e-3, None),
    "serial_arm": ({"tau[1]": 5.0, "q0[2]": 0.4, "F_v[1]": 0.5},
                   [f"{s}[{k}]" for s in ("q", "dq") for k in (1, 2, 3)], 0.5, 0.01, 100),
}


@pytest.mark.parametrize("model", CVODE_CASES)
def test_cvode_on_the_me_fmu_agrees_with_the_cs_fmu_within_its_tolerance(fmus, model):
    """fmpy's CVODE over the ME interface against the CS FMU at its communication points (the
    arms: RK4 at a substep of 5e-5 or 1e-4 s, converged to 1e-13; motor and elastic joint: the
    exact solution of their step). fmpy sets atol = rtol (nominals 1): the difference, CVODE's
    global error, measured from 2 rtol (motor) to 1200 rtol (the elastic joint, 270 rad/s, at
    rtol = 1e-10); it falls with the tolerance, so it is the integrator's and not a difference of the
    models. (Smooth friction: a sharp Coulomb tanh costs CVODE accuracy, not the comparison's
    validity.)"""
    sv, outputs, stop, step, n_sub = CVODE_CASES[model]
    path = fmus[model]
    cs = _run(path, "CoSimulation", sv | ({"n_substeps": n_sub} if n_sub else {}), outputs, stop,
              output_interval=step)
    errs = []
    for rtol in (1e-6, 1e-10):
        me = _run(path, "ModelExchange", sv, outputs, stop, output_interval=step, solver="CVode",
                  relative_tolerance=rtol)
        assert np.array_equal(me["time"], cs["time"])
        err = max(np.max(np.abs(me[k] - cs[k]) / max(1.0, np.max(np.abs(cs[k])))) for k in outputs)
        assert err < 2e3 * rtol, (rtol, err)
        errs.append(err)
    assert errs[1] < errs[0] / 100, errs
    assert max(np.max(np.abs(cs[k] - cs[k][0])) for k in outputs) > 0.01   # it moved


def test_model_exchange_state_get_set_rolls_back(fmus):
    """fmi2GetFMUstate / SetFMUstate on an ME instance restore the state vector and the mode."""
    h = Handle(fmus["slotine_li_2link"], start=ARM_START)
    x0 = h.states()
    d0 = h.derivatives(0.0, x0)
    saved = h.fmu.getFMUstate()
    h.derivatives(1.0, x0 + 1.0)
    h.set(["tau[1]"], [50.0])
    h.fmu.setFMUstate(saved)
    assert np.array_equal(h.states(), x0) and np.array_equal(h.derivatives(), d0)
    h.fmu.completedIntegratorStep()     # still in continuous-time mode
    h.fmu.freeFMUstate(saved)
    h.close()


def test_a_state_that_is_not_finite_ends_the_integrator_step(fmus, capfd):
    h = Handle(fmus["slotine_li_2link"], start=ARM_START)
    h.fmu.setContinuousStates(_ptr(np.array([0.0, 0.0, math.inf, 0.0, 0.0, 0.0])), h.nx)
    with pytest.raises(FMICallException, match=r"^fmi2CompletedIntegratorStep failed with status 3 \(error\)"):
        h.fmu.completedIntegratorStep()
    assert "fmi2CompletedIntegratorStep: state 3 is not finite at t = 0" in capfd.readouterr().out
    h.fmu.freeInstance()


@pytest.mark.parametrize("line, message", [
    ('der_w = { vr = 900, causality = "local", derivative_of = "nosuch" }', "names 'nosuch', which is not a variable"),
    ('der_w = { vr = 900, causality = "local", derivative_of = "m1" }', "a state must be a continuous float64"),
    ('der_w = { vr = 900, causality = "parameter", start = 0.0, derivative_of = "q" }', "a derivative must be"),
    ('der_w = { vr = 900, causality = "local", derivative_of = "q" }', "sizes differ (1 and 2)"),
    ('der_w = { vr = 900, causality = "local", size = 2, derivative_of = "z" }', "'der_z' is its derivative already"),
    ('der_w = { vr = 900, causality = "local", size = 2, start = 0.0, derivative_of = "tau_f" }', "takes no start value"),
    ('der_w = { vr = 900, causality = "local", derivative_of = 3 }', "derivative_of must be the name"),
])
def test_bad_state_declarations_are_named(tmp_path, line, message):
    src = tmp_path / "slotine_li_2link"
    shutil.copytree(FMUS_DIR / "slotine_li_2link", src)
    (src / "model.toml").write_text((src / "model.toml").read_text() + line + "\n")
    with pytest.raises(UserError, match=re.escape(message)) as e:
        load_model(src)
    assert "model.toml: variable 'der_w'" in str(e.value)


@pytest.mark.parametrize("model", ME_MODELS)
def test_fmi3_model_exchange_is_fmi2s_bit_for_bit(fmus, fmus3, model):
    """fmi3GetContinuousStateDerivatives and fmi2GetDerivatives at the same random states: one C
    source, so the same bits; the FMI 3.0 instance runs the whole ME calling sequence."""
    h2 = Handle(fmus[model])
    md = fmpy.read_model_description(str(fmus3[model]))
    fmu = FMU3Model(guid=md.instantiationToken, unzipDirectory=fmpy.extract(str(fmus3[model])),
                    modelIdentifier=md.modelExchange.modelIdentifier, instanceName="x")
    fmu.instantiate()
    fmu.enterInitializationMode(startTime=0.0)
    fmu.exitInitializationMode()
    assert fmu.updateDiscreteStates()[:2] == (False, False)
    fmu.enterContinuousTimeMode()
    nx = fmu.getNumberOfContinuousStates()
    assert nx == h2.nx and fmu.getNumberOfEventIndicators() == 0
    x0 = np.zeros(nx)
    fmu.getContinuousStates(_ptr(x0), nx)
    assert np.array_equal(x0, h2.states())
    rng = np.random.default_rng(11)
    for _ in range(5):
        x = rng.uniform(-1, 1, nx) * (1e-3 if model.endswith("2link") else 1.0)
        fmu.setTime(0.5)
        fmu.setContinuousStates(_ptr(x), nx)
        dx = np.zeros(nx)
        fmu.getContinuousStateDerivatives(_ptr(dx), nx)
        assert np.array_equal(dx, h2.derivatives(0.5, x))
        assert fmu.completedIntegratorStep()[:2] == (False, False)
    fmu.terminate()
    fmu.freeInstance()
    h2.close()


def test_fmi3_cvode_agrees_with_the_fmi3_cs_fmu(fmus3):
    """fmpy's CVODE on the FMI 3.0 ME interface (array variables) against the FMI 3.0 CS FMU."""
    sv = {"tau": [2.0, -1.0], "q0": [0.3, 0.0], "dq0": [0.0, 0.5], "F_v": [0.2, 0.1]}
    path = fmus3["slotine_li_2link"]
    cs = _run(path, "CoSimulation", sv | {"n_substeps": 200}, ["q", "dq"], 2.0, output_interval=0.01)
    me = _run(path, "ModelExchange", sv, ["q", "dq"], 2.0, output_interval=0.01, solver="CVode",
              relative_tolerance=1e-10)
    err = max(np.abs(me[k] - cs[k]).max() / max(1.0, np.abs(cs[k]).max()) for k in ("q", "dq"))
    assert err < 2e3 * 1e-10, err
    assert np.abs(cs["q"] - cs["q"][0]).max() > 0.1


def test_cs_computes_the_derivative_variables_when_read(fmus):
    """In Co-Simulation the derivative variables are the right-hand side at the current state,
    computed on read: with the input unchanged, der_q = dq and der_dq = ddq (ddq is at the input
    of the last step); after a new input, der_dq follows it and ddq does not (no feedthrough)."""
    cs = Handle(fmus["slotine_li_2link"], FMU2Slave, start=ARM_START)
    for k in range(3):
        cs.fmu.doStep(0.01 * k, 0.01)
    assert np.array_equal(cs.get(["der_q[1]", "der_q[2]"]), cs.get(["dq[1]", "dq[2]"]))
    ddq = cs.get(["ddq[1]", "ddq[2]"])
    assert np.array_equal(cs.get(["der_dq[1]", "der_dq[2]"]), ddq)
    cs.set(["tau[1]"], [ARM_START["tau[1]"] + 5.0])
    assert np.array_equal(cs.get(["ddq[1]", "ddq[2]"]), ddq)
    assert not np.allclose(cs.get(["der_dq[1]", "der_dq[2]"]), ddq)
    cs.close()


def test_the_shipped_scenario_runs_its_arm_as_me_and_as_cs_to_the_same_numbers(tmp_path, fmu_cache):
    """scenarios/slotine_li_2link.toml (the adaptive loop, 1 kHz) with the arm FMU as Co-Simulation
    (its own RK4, 1 substep) and as Model Exchange under the master's RK4 (cosim.fmu.me, 1
    substep): the same RK4 over the same right-hand side, so the same numbers but for the
    rounding of the step length (t_stop - t against h); CVODE at rtol 1e-10 within its
    tolerance of them."""
    root = Path(__file__).resolve().parents[2]
    src = (root / "scenarios/slotine_li_2link.toml").read_text()
    entry = 'fmu = "slotine_li_2link"'
    assert src.count(entry) == 1

    def run(extra):
        p = tmp_path / f"s{len(extra)}.toml"
        p.write_text(src.replace(entry, entry + extra))
        r = cosim.run(p, t_end=0.5, log=False)
        assert r.ok, r.message
        return r

    cs = run("")
    me = run('\ninterface = "model_exchange"\nn_substeps = 1')
    cv = run('\ninterface = "model_exchange"\nsolver = "cvode"\nrtol = 1e-10')
    for s in ("robot.q", "robot.dq"):
        assert np.abs(cs[s]).max() > 0.1
        assert np.abs(me[s] - cs[s]).max() < 1e-12, (s, np.abs(me[s] - cs[s]).max())
        assert np.abs(cv[s] - cs[s]).max() < 1e-6, (s, np.abs(cv[s] - cs[s]).max())
