"""The elastic-joint FMUs (fmus/flexible_joint, fmus/flexible_arm; tutorial eqs. 116-117) alone.

Yardsticks written here: the closed-form damped oscillator of a rotor on a spring to a held link,
the two-mass oscillator's frequency sqrt(K (1/I + 1/J)) of a one-link arm on an elastic joint,
and the energy balance of the elastic robot, dH/dt = dq_m' tau - dq_m' B dq_m - d |dq_m - dq|^2,
with H from the FMU's outputs and the two-link D(q) of tests/twolink_reference.py.
"""

from __future__ import annotations

import math
import shutil

import fmpy
import numpy as np
import pytest
from fmpy import instantiate_fmu
from fmpy.validation import validate_fmu
from scipy.integrate import cumulative_trapezoid

from cosim.fmu_build import build
from twolink_reference import A_TRUE, D_C

VERSIONS = pytest.mark.parametrize("fmi_version", [2, 3], ids=["fmi2", "fmi3"])

# a one-link arm turning about a vertical axis (no gravity torque): a rod of inertia I about joint 1
ONE_LINK = """
[robot]
name = "one_link"
convention = "standard"
gravity = [0.0, 0.0, 0.0]
[[links]]
name = "rod"
a = 0.5
alpha = 0.0
d = 0.0
mass = 1.2
com = [-0.25, 0.0, 0.0]
inertia = { xx = 0.001, yy = 0.025, zz = 0.025 }
"""
I_ROD = 0.025 + 1.2 * 0.25 ** 2     # about the joint: I_c + m c^2


def start(fmi_version: int, **values) -> dict:
    """simulate_fmu start values: FMI 2.0 scalars name[i], FMI 3.0 arrays."""
    if fmi_version == 3:
        return values
    out = {}
    for k, v in values.items():
        v = np.atleast_1d(v)
        out.update({f"{k}[{i + 1}]" if v.size > 1 else k: float(x) for i, x in enumerate(v)})
    return out


def outputs(fmi_version: int, *names: str, n: int = 2) -> list[str]:
    """simulate_fmu output names: FMI 2.0 scalars name[i], FMI 3.0 arrays."""
    if fmi_version == 3:
        return list(names)
    return [f"{k}[{i}]" for k in names for i in range(1, n + 1)]


def column(res, name: str, n: int = 2) -> np.ndarray:
    """An output of simulate_fmu as (samples, n), whichever FMI version."""
    if name in res.dtype.names:
        return np.asarray(res[name]).reshape(len(res), -1)
    return np.stack([res[f"{name}[{i}]"] for i in range(1, n + 1)], axis=1)


@pytest.fixture(scope="module")
def joint_fmus(fmu_cache):
    return {v: build("flexible_joint", fmi_version=v) for v in (2, 3)}


@pytest.fixture(scope="module")
def arm_fmus(fmu_cache):
    return {v: build("flexible_arm", fmi_version=v, robot="slotine_li_2link") for v in (2, 3)}


@VERSIONS
def test_the_fmus_pass_fmpy_validation(joint_fmus, arm_fmus, fmi_version):
    assert validate_fmu(str(joint_fmus[fmi_version])) == []
    assert validate_fmu(str(arm_fmus[fmi_version])) == []
    md = fmpy.read_model_description(str(joint_fmus[fmi_version]))
    deps = {v.variable.name.split("[")[0]: {d.name.split("[")[0] for d in v.dependencies or []}
            for v in md.outputs}
    assert deps == {"tau_link": {"q", "dq"}, "q_m": set(), "dq_m": set()}


@VERSIONS
def test_flexible_joint_on_a_held_link_is_the_exact_damped_oscillator(joint_fmus, fmi_version):
    """J z'' + (B + d) z' + K z = 0 for z = q_m - z_inf, z_inf = q + (tau + d dq)/K: the FMU's
    exact step matches the closed form to rounding at a coarse step (K/J h^2 = 0.07)."""
    K, J = np.array([1e4, 4e4]), np.array([0.134, 0.2])
    B, d = np.array([1.0, 30.0]), np.array([0.5, 200.0])       # joint 2 overdamped
    q, dq, tau = np.array([0.02, -0.1]), np.array([0.3, 0.0]), np.array([5.0, -2.0])
    res = fmpy.simulate_fmu(str(joint_fmus[fmi_version]), stop_time=0.2, output_interval=1e-3,
                            start_values=start(fmi_version, K=K, J=J, B=B, d=d, q_m0=[0.01, 0.0],
                                               q=q, dq=dq, tau=tau),
                            output=outputs(fmi_version, "q_m", "tau_link"))
    t = res["time"][:, None]
    z_inf = q + (tau + d * dq) / K
    a, w2 = 0.5 * (B + d) / J, K / J
    z0 = np.array([0.01, 0.0]) - z_inf
    s = np.sqrt((a * a - w2).astype(complex))         # joint 2 is overdamped: complex algebra
    z = (np.exp(-a * t) * (z0 * np.cosh(s * t) + a * z0 * np.sinh(s * t) / s)).real
    np.testing.assert_allclose(column(res, "q_m"), z_inf + z, rtol=1e-9, atol=1e-13)
    dz = (-w2 * z0 * np.exp(-a * t) * np.sinh(s * t) / s).real
    np.testing.assert_allclose(column(res, "tau_link"), K * (z_inf + z - q) + d * (dz - dq),
                               rtol=1e-8, atol=1e-9)


@VERSIONS
def test_flexible_arm_is_the_two_mass_oscillator(tmp_path, fmi_version):
    """A one-link arm (inertia I about its joint) on an elastic joint, rotor deflected by 0.01 rad,
    no torque, no friction: the deflection oscillates at sqrt(K (1/I + 1/J)) and the momentum
    I q' + J q_m' stays zero, so q = J/(I + J) 0.01 (1 - cos w t)."""
    desc = tmp_path / "one_link.toml"
    desc.write_text(ONE_LINK)
    path = build("flexible_arm", fmi_version=fmi_version, robot=desc)
    K, J = 2e3, 0.05
    res = fmpy.simulate_fmu(str(path), stop_time=0.3, output_interval=1e-3,
                            start_values={"K": K, "J": J, "B": 0.0, "q_m0": 0.01},
                            output=["q", "q_m"])
    w = math.sqrt(K * (1.0 / I_ROD + 1.0 / J))
    t = res["time"]
    q = J / (I_ROD + J) * 0.01 * (1.0 - np.cos(w * t))
    # RK4 at w dt <= 0.2: a relative phase error of about 1e-5 over these 12 periods
    np.testing.assert_allclose(res["q"], q, atol=1e-4 * 0.01)
    np.testing.assert_allclose(res["q_m"], q + 0.01 * np.cos(w * t), atol=1e-4 * 0.01)


@VERSIONS
def test_energy_of_the_elastic_robot(arm_fmus, fmi_version):
    """H = 1/2 dq' D dq + 1/2 dq_m' J dq_m + 1/2 (q_m - q)' K (q_m - q) (no gravity: the arm is
    horizontal) has H' = dq_m' tau - dq_m' B dq_m - d |dq_m - dq|^2: the integrated balance holds
    to the accuracy of the trapezoid rule on the 0.1 ms samples."""
    K, J = np.array([2e3, 1e3]), np.array([0.134, 0.1])
    B, d, tau = np.array([1.0, 0.5]), np.array([0.3, 0.1]), np.array([3.0, -1.5])
    res = fmpy.simulate_fmu(str(arm_fmus[fmi_version]), stop_time=0.5, output_interval=1e-4,
                            start_values=start(fmi_version, K=K, J=J, B=B, d=d, tau=tau,
                                               q0=[0.2, 0.5], q_m0=[0.21, 0.49]),
                            output=outputs(fmi_version, "q", "dq", "q_m", "dq_m"))
    q, dq, q_m, dq_m = (column(res, k) for k in ("q", "dq", "q_m", "dq_m"))
    kin = np.array([0.5 * v @ D_C(A_TRUE, x, v)[0] @ v for x, v in zip(q, dq)])
    H = kin + 0.5 * (J * dq_m ** 2).sum(1) + 0.5 * (K * (q_m - q) ** 2).sum(1)
    power = dq_m @ tau - (B * dq_m ** 2).sum(1) - (d * (dq_m - dq) ** 2).sum(1)
    work = cumulative_trapezoid(power, res["time"], initial=0.0)
    scale = np.abs(H - H[0]).max()
    assert scale > 0.1                                  # energy does flow
    np.testing.assert_allclose(H - H[0], work, atol=1e-4 * scale)


class Instance:
    """A flexible_joint instance through FMPy's classes, FMI 2.0 or 3.0."""

    def __init__(self, path, fmi_version):
        self.v = fmi_version
        self.md = fmpy.read_model_description(str(path))
        self.dir = fmpy.extract(str(path))
        self.fmu = instantiate_fmu(self.dir, self.md, fmi_type="CoSimulation")
        self.vr = {}
        for var in self.md.modelVariables:
            self.vr.setdefault(var.name.split("[")[0], []).append(var.valueReference)
        if fmi_version == 2:
            self.fmu.setupExperiment(startTime=0.0)
            self.fmu.enterInitializationMode()
        else:
            self.fmu.enterInitializationMode(startTime=0.0)
        self.fmu.exitInitializationMode()
        self.t = 0.0

    def set(self, name, values):
        (self.fmu.setReal if self.v == 2 else self.fmu.setFloat64)(self.vr[name], list(values))

    def get(self, name):
        if self.v == 2:
            return np.array(self.fmu.getReal(self.vr[name]))
        return np.array(self.fmu.getFloat64(self.vr[name], nValues=2))

    def step(self, tau, q, dq, h=1e-3):
        self.set("tau", tau)
        self.set("q", q)
        self.set("dq", dq)
        self.fmu.doStep(currentCommunicationPoint=self.t, communicationStepSize=h)
        self.t += h
        return np.concatenate([self.get("q_m"), self.get("dq_m"), self.get("tau_link")])

    def close(self):
        self.fmu.terminate()
        self.fmu.freeInstance()
        shutil.rmtree(self.dir, ignore_errors=True)


@VERSIONS
def test_state_get_set_and_serialize_roll_back(joint_fmus, fmi_version):
    m = Instance(joint_fmus[fmi_version], fmi_version)
    try:
        for k in range(5):
            m.step([1.0, -1.0], [0.001 * k, 0.0], [0.1, 0.0])
        get, put = ((m.fmu.getFMUstate, m.fmu.setFMUstate) if fmi_version == 2 else
                    (m.fmu.getFMUState, m.fmu.setFMUState))
        ser, des = ((m.fmu.serializeFMUstate, m.fmu.deSerializeFMUstate) if fmi_version == 2 else
                    (m.fmu.serializeFMUState, m.fmu.deserializeFMUState))
        state, t = get(), m.t
        blob = ser(state)
        first = [m.step([2.0, 0.5], [0.01, 0.02], [0.0, 0.3]) for _ in range(5)]
        put(state)
        m.t = t
        np.testing.assert_array_equal([m.step([2.0, 0.5], [0.01, 0.02], [0.0, 0.3]) for _ in range(5)], first)
        put(des(blob))
        m.t = t
        np.testing.assert_array_equal([m.step([2.0, 0.5], [0.01, 0.02], [0.0, 0.3]) for _ in range(5)], first)
        # tau_link follows an input set between steps at once (direct feedthrough from q, dq)
        m.set("q", [1.0, 1.0])
        K = 1e4
        np.testing.assert_allclose(m.get("tau_link"), K * (m.get("q_m") - 1.0), rtol=1e-12)
    finally:
        m.close()


def exact_steps(x, params, tau, q, dq, h, steps):
    """(q_m, dq_m) after each of ``steps`` steps of h of eq. 117 with tau, q, dq held: per joint
    the affine system x' = A x + b written as one 3 x 3 matrix exponential (scipy's expm)."""
    from scipy.linalg import expm
    K, J, B, d = params
    out = []
    for _ in range(steps):
        nxt = np.empty_like(x)
        for k in range(2):
            M = np.array([[0.0, 1.0, 0.0],
                          [-K[k] / J[k], -(B[k] + d[k]) / J[k], (tau[k] + K[k] * q[k] + d[k] * dq[k]) / J[k]],
                          [0.0, 0.0, 0.0]])
            nxt[[k, k + 2]] = (expm(M * h) @ [x[k], x[k + 2], 1.0])[:2]
        x = nxt
        out.append(x)
    return np.array(out)


@VERSIONS
def test_tunable_parameters_set_between_steps_apply_from_the_next_step(joint_fmus, fmi_version):
    """K, J, B, d are tunable: set between steps (fmi2SetReal / fmi3SetFloat64) the next steps are
    the exact solution with the new values, also at a new step size, and tau_link follows at once;
    an FMU state restored brings the old values back, and their steps; a bad value stops the
    step, naming the joint."""
    tau, q, dq = [2.0, -1.0], [0.01, 0.02], [0.1, -0.3]
    old = ([1e4, 1e4], [0.134, 0.134], [1.0, 1.0], [0.0, 0.0])       # the defaults
    new = ([2e4, 5e3], [0.2, 0.134], [1.0, 3.0], [0.0, 5.0])
    m = Instance(joint_fmus[fmi_version], fmi_version)
    get, put = ((m.fmu.getFMUstate, m.fmu.setFMUstate) if fmi_version == 2 else
                (m.fmu.getFMUState, m.fmu.setFMUState))
    try:
        for _ in range(20):
            x0 = m.step(tau, q, dq)[:4]
        state, t = get(), m.t
        kept = np.array([m.step(tau, q, dq) for _ in range(10)])
        np.testing.assert_allclose(kept[:, :4], exact_steps(x0, old, tau, q, dq, 1e-3, 10),
                                   rtol=1e-9, atol=1e-13)
        put(state)
        m.t = t
        for name, value in zip("KJBd", new):
            m.set(name, value)
        K, d = np.array(new[0]), np.array(new[3])
        np.testing.assert_allclose(m.get("tau_link"), K * (x0[:2] - q) + d * (x0[2:] - dq), rtol=1e-12)
        got = np.array([m.step(tau, q, dq) for _ in range(10)])
        want = exact_steps(x0, new, tau, q, dq, 1e-3, 10)
        np.testing.assert_allclose(got[:, :4], want, rtol=1e-9, atol=1e-13)
        assert np.abs(want - kept[:, :4]).max() > 1e-3 * np.abs(want).max()   # the change shows
        x1 = got[-1, :4]
        finer = np.array([m.step(tau, q, dq, h=2.5e-4) for _ in range(4)])   # another step size
        np.testing.assert_allclose(finer[:, :4], exact_steps(x1, new, tau, q, dq, 2.5e-4, 4),
                                   rtol=1e-9, atol=1e-13)
        put(state)                  # the state holds the parameters: the old ones, and their steps
        m.t = t
        np.testing.assert_array_equal([m.step(tau, q, dq) for _ in range(10)], kept)
        m.set("K", [1e4, -1.0])
        with pytest.raises(Exception, match="DoStep"):
            m.step(tau, q, dq)
    finally:
        m.close()
