"""The link friction torque output tau_f of the monolithic elastic arm FMU (fmus/flexible_arm).

tau_f is the friction that eq. 116 subtracts, F_v dq + F_c tanh(dq / eps_c), at the state of the
outputs and at the instant of ddq. Yardsticks written here: that formula at the output's dq, and
the link equation of motion D(q) ddq + C(q, dq) dq + tau_f = tau_link + tau_ext closed with the
independent two-link D and C of tests/twolink_reference.py (horizontal: g = 0) and the spring
torque K (q_m - q) + d (dq_m - dq) computed here from the motor and link outputs.
"""

from __future__ import annotations

import fmpy
import numpy as np
import pytest

from cosim.fmu_build import build
from twolink_reference import A_TRUE, D_C

VERSIONS = pytest.mark.parametrize("fmi_version", [2, 3], ids=["fmi2", "fmi3"])
NAMES = ("q", "dq", "ddq", "q_m", "dq_m", "tau_link", "tau_f")

# a torque that drives both links through dq = 0 and the tanh's steep range within 0.3 s
K, J = np.array([2e3, 1e3]), np.array([0.134, 0.1])
B, D_SPRING = np.array([1.0, 0.5]), np.array([0.3, 0.1])
TAU, TAU_EXT = np.array([3.0, -1.5]), np.array([0.4, -0.2])
F_V, F_C, EPS_C = np.array([0.8, 0.5]), np.array([1.5, 0.7]), 0.05


@pytest.fixture(scope="module")
def arm_fmus(fmu_cache):
    return {v: build("flexible_arm", fmi_version=v, robot="slotine_li_2link") for v in (2, 3)}


def run(path, fmi_version: int, friction: bool) -> dict[str, np.ndarray]:
    """0.3 s at 1 ms from dq0 = (-0.3, 0.2), the outputs as (samples, 2) arrays, the initial
    sample included."""
    values = dict(K=K, J=J, B=B, d=D_SPRING, tau=TAU, tau_ext=TAU_EXT, q0=[0.2, 0.5],
                  dq0=[-0.3, 0.2], q_m0=[0.21, 0.49])
    if friction:
        values.update(F_v=F_V, F_c=F_C)
    start = values if fmi_version == 3 else {
        f"{k}[{i + 1}]": float(x) for k, v in values.items() for i, x in enumerate(v)}
    if friction:
        start["eps_c"] = EPS_C
    output = list(NAMES) if fmi_version == 3 else [f"{k}[{i}]" for k in NAMES for i in (1, 2)]
    res = fmpy.simulate_fmu(str(path), stop_time=0.3, step_size=1e-3, output_interval=1e-3,
                            start_values=start, output=output)
    if fmi_version == 3:
        return {k: np.asarray(res[k]).reshape(len(res), 2) for k in NAMES}
    return {k: np.stack([res[f"{k}[{i}]"] for i in (1, 2)], axis=1) for k in NAMES}


@VERSIONS
def test_tau_f_is_the_link_friction_at_the_outputs_state(arm_fmus, fmi_version):
    out = run(arm_fmus[fmi_version], fmi_version, friction=True)
    dq = out["dq"]
    np.testing.assert_allclose(out["tau_f"], F_V * dq + F_C * np.tanh(dq / EPS_C),
                               rtol=1e-13, atol=1e-15)
    # the run exercises the friction: both signs of dq, and the tanh's steep range on joint 1
    assert (dq.min(0) < 0).all() and (dq.max(0) > 0).all()
    assert (np.abs(dq[:, 0]) < EPS_C).any()


@VERSIONS
def test_tau_f_closes_the_link_equation_at_the_ddq_instant(arm_fmus, fmi_version):
    """D(q) ddq + C(q, dq) dq + tau_f = tau_link + tau_ext at every output sample, tau_link the
    spring torque of the motor and link outputs: tau_f is the friction in that ddq."""
    out = run(arm_fmus[fmi_version], fmi_version, friction=True)
    spring = K * (out["q_m"] - out["q"]) + D_SPRING * (out["dq_m"] - out["dq"])
    np.testing.assert_allclose(out["tau_link"], spring, rtol=1e-12, atol=1e-12)
    lhs = []
    for x, v, a in zip(out["q"], out["dq"], out["ddq"]):
        D, C = D_C(A_TRUE, x, v)
        lhs.append(D @ a + C @ v)
    lhs = np.array(lhs)
    scale = np.abs(spring).max()
    np.testing.assert_allclose(lhs + out["tau_f"], spring + TAU_EXT, rtol=0, atol=1e-11 * scale)
    # without tau_f the balance fails by far more: the friction is in this ddq
    assert np.abs(lhs - spring - TAU_EXT).max() > 0.1


@VERSIONS
def test_tau_f_is_zero_without_friction(arm_fmus, fmi_version):
    out = run(arm_fmus[fmi_version], fmi_version, friction=False)
    assert np.abs(out["dq"]).max() > 0.1
    np.testing.assert_array_equal(out["tau_f"], 0.0)
