"""The serial arm as a Python block (cosim/plants/serial.py) against the FMU, through the master."""

from __future__ import annotations

import numpy as np
import pytest

from serial_helpers import ROBOTS, VERSIONS
from cosim import registry
from cosim.errors import ScenarioError
from cosim.fmu import FMUBlock
from cosim.master import Master, Recorder
from cosim.params import parse
from cosim.plants.serial import SerialArmPlant
from cosim.results import MemorySink
from cosim.robots import LagrangeReference, load
from cosim.robots.catalog import dynamics_model

Q0 = np.array([0.3, -0.4, 0.5, 0.2, -0.6, 0.1])
DQ0 = np.array([0.5, -0.3, 0.8, 1.0, -1.2, 0.7])


def plant(**params) -> SerialArmPlant:
    return SerialArmPlant("p", parse(SerialArmPlant.Params, params, "params"))


def run_pair(fmu_path, params: dict, fmu_params: dict, tau, tau_ext, t_end=0.5, h=1e-3):
    """The FMU ('f') and the block ('p') side by side, constant inputs; signals by name."""
    blocks = [FMUBlock("f", fmu_path, params=fmu_params),
              SerialArmPlant("p", parse(SerialArmPlant.Params, params, "params"))]
    constants = {(b, "tau"): np.asarray(tau, float) for b in ("f", "p")}
    constants.update({(b, "tau_ext"): np.asarray(tau_ext, float) for b in ("f", "p")})
    m = Master(blocks, [], h, constants=constants)
    sig = m.signals()
    mem = MemorySink()
    rec = Recorder([n for n, _ in sig], [p.size for _, p in sig], [mem])
    stats = m.run(t_end, recorder=rec)
    assert stats.status == "completed", stats.message
    t, d = mem.arrays(rec.width)
    return t, {n: d[:, rec.column(n)] for n, _ in sig}


def test_registered_with_the_ports_of_the_fmu():
    assert registry.get("serial_arm") is SerialArmPlant
    b = plant(robot="puma560")
    assert [(p.name, p.size, p.unit) for p in b.inputs] == [("tau", 6, "N.m"), ("tau_ext", 6, "N.m")]
    assert [(p.name, p.size, p.unit) for p in b.outputs] == [
        ("q", 6, "rad"), ("dq", 6, "rad/s"), ("ddq", 6, "rad/s2"), ("tau_f", 6, "N.m")]
    assert b.feedthrough_outputs == ()


@pytest.mark.parametrize("robot", ROBOTS)
@pytest.mark.parametrize("fmi_version", VERSIONS, ids=["fmi2", "fmi3"])
def test_block_and_fmu_agree_through_the_master(serial_fmu, robot, fmi_version):
    n = load(robot).n
    q0, dq0 = Q0[:n], DQ0[:n]
    g0 = LagrangeReference(load(robot).description).gravity(q0)
    tau = 0.9 * g0 + 0.1                       # not quite holding the arm: it moves
    ext = np.linspace(-0.05, 0.05, n)
    t, s = run_pair(serial_fmu(robot, fmi_version), {"robot": robot, "q0": list(q0), "dq0": list(dq0)},
                    {"q0": list(q0), "dq0": list(dq0)}, tau, ext)
    for port in ("q", "dq", "ddq", "tau_f"):
        err = np.abs(s[f"f.{port}"] - s[f"p.{port}"]).max()
        scale = max(1.0, np.abs(s[f"p.{port}"]).max())
        assert err < 1e-9 * scale, (port, err)
    assert np.abs(s["p.q"][-1] - q0).max() > 1e-3


def test_friction_and_gravity_parameters_match_the_fmu(serial_fmu):
    common = {"q0": list(Q0[:3]), "dq0": [2.0, -3.0, 4.0], "F_v": [0.2, 0.1, 0.05],
              "F_c": [0.3, 0.2, 0.1], "eps_c": 0.05, "gravity": [0.0, -5.0, 1.0]}
    t, s = run_pair(serial_fmu("planar3", 2), {"robot": "planar3", **common}, common,
                    [0.1, 0.0, -0.1], [0.0, 0.0, 0.0])
    assert np.abs(s["f.q"] - s["p.q"]).max() < 1e-9
    assert np.abs(s["f.dq"] - s["p.dq"]).max() < 1e-9
    assert np.abs(s["f.tau_f"] - s["p.tau_f"]).max() < 1e-9 and np.abs(s["p.tau_f"]).max() > 0.1


def test_the_block_alone_is_a_pure_function():
    b = plant(robot="planar3", q0=[0.1, 0.2, 0.3])
    x0 = b.initial_state()
    np.testing.assert_array_equal(x0, [0.1, 0.2, 0.3, 0, 0, 0])
    u = (np.array([1.0, 0.5, 0.2]), np.array([0.0, 0.1, 0.0]))
    ref = LagrangeReference(load("planar3").description)
    np.testing.assert_allclose(b.derivative(0.0, x0, u)[3:],
                               ref.forward_dynamics(x0[:3], x0[3:], u[0] + u[1]), atol=1e-12)
    q, dq, ddq, tau_f = b.output(0.0, x0, u)
    np.testing.assert_array_equal(q, x0[:3])
    np.testing.assert_allclose(ddq, b.derivative(0.0, x0, u)[3:], rtol=0, atol=0)
    np.testing.assert_array_equal(tau_f, np.zeros(3))      # planar3 has no friction


def test_true_parameters_are_those_the_controller_model_estimates():
    theta = plant(robot="puma560").true_parameters()["theta"]
    np.testing.assert_allclose(theta, dynamics_model("puma560").theta, rtol=1e-14)
    theta = plant(robot="puma560_motors").true_parameters()["theta"]   # with J_r and friction
    np.testing.assert_allclose(theta, dynamics_model("puma560_motors").theta, rtol=1e-14)
    np.testing.assert_allclose(plant(robot="slotine_li_2link").true_parameters()["theta"],
                               [3.34, 0.97, 1.0392304845413265, 0.6], rtol=1e-12)


@pytest.mark.parametrize("params, message", [
    ({"robot": "puma560", "q0": [0.0, 0.0]}, "q0 must have 6 entries"),
    ({"robot": "puma560", "n_substeps": 0}, "n_substeps must be >= 1"),
    ({"robot": "planar3", "gravity": [0.0, 1.0]}, "gravity must have 3 entries"),
    ({"robot": "planar3", "F_v": [-1.0, 0.0, 0.0]}, "must be finite and >= 0"),
    ({"robot": "planar3", "viscous": [1.0, 0.0, 0.0]}, "'viscous' is now called 'F_v'"),
])
def test_bad_parameters(params, message):
    with pytest.raises((ValueError, ScenarioError), match=message):
        plant(**params)


def test_unknown_robot():
    with pytest.raises(ValueError, match="no shipped robot 'puma'"):
        plant(robot="puma")
