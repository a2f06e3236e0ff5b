"""The serial arm's friction torque output tau_f (the serial_arm FMU and its Python block): the
torque its equation of motion (D(q) + J_r) ddq + C(q, dq) dq + g(q) = tau + tau_ext - tau_f
subtracts at the current state, published at initialisation and after every step.

The friction run is scenarios/puma560_motors.toml, the Puma 560 whose description carries its
motors' reflected friction (G^2 B viscous, |G| Tc Coulomb, cosim/robots/data/puma560_motors.toml),
closed loop through the motor circuits. Checked against things written here: the equation of
motion with the independent numpy Lagrangian of cosim.robots.LagrangeReference (D from the link
Jacobians, C from dD/dq, g from the potential), the static friction and LuGre's
F = sigma0 z + sigma1 dz/dt + sigma2 dq as numpy formulas (Canudas de Wit, Olsson, Astrom &
Lischinsky, IEEE TAC 40(3), 1995, eqs. 1-3).
"""

from __future__ import annotations

from pathlib import Path

import fmpy
import numpy as np
import pytest

import cosim
from cosim.fmu_build import build
from cosim.robots import LagrangeReference, load
from serial_helpers import input_table, scenario_runs, start_values

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"
MOTORS = SCENARIOS / "puma560_motors.toml"
T_END = 0.3
DESC = load("puma560_motors").description
F_V = np.array([lk.viscous for lk in DESC.links])      # G^2 B, N m s/rad
F_C = np.array([lk.coulomb for lk in DESC.links])      # |G| Tc, N m
EPS_C = 0.01                                           # the FMU's default, the scenario's
# LuGre on the same F_v, F_c (F_s = F_c: dissipative for any sigma1 >= 0); F_c given again, as
# the scenario's check of an FMU's friction does not read the description's
SIGMA0 = np.full(6, 1e4)
SIGMA1 = np.array([20.0, 20.0, 10.0, 1.0, 1.0, 1.0])
LUGRE = {"components.robot.params.friction": "lugre", "components.robot.params.F_c": F_C.tolist(),
         "components.robot.params.sigma0": SIGMA0.tolist(),
         "components.robot.params.sigma1": SIGMA1.tolist()}
PLANTS = {"fmi2": {}, "fmi3": {"components.robot.fmi_version": 3},
          "block": {"components.robot.block": "serial_arm"}}


@pytest.fixture(scope="module")
def runs(fmu_cache):
    """``runs(friction, plant)``: the Puma-with-motors scenario (T_END s), run once each."""
    return scenario_runs(MOTORS, T_END, {"static": {}, "lugre": LUGRE}, PLANTS)


@pytest.mark.parametrize("friction", ["static", "lugre"])
def test_fmu_and_block_publish_the_same_friction_torque(runs, friction):
    """The same C code (model.c / arm_dynamics.c, friction.h) behind both: equal to rounding
    along the run, the initial instant included."""
    ref = runs(friction, "fmi2")["robot.tau_f"]
    assert np.all(np.abs(ref).max(axis=0) > 0.5 * F_C)     # friction acts on every joint
    for plant in ("fmi3", "block"):
        np.testing.assert_allclose(runs(friction, plant)["robot.tau_f"], ref, rtol=0, atol=1e-10)


@pytest.mark.parametrize("plant", ["fmi2", "block"])
@pytest.mark.parametrize("friction", ["static", "lugre"])
def test_friction_torque_closes_the_equation_of_motion(runs, friction, plant):
    """At t_k the outputs ddq and tau_f belong to the state at t_k and to the torque held over
    the last step, the motors' tau at t_{k-1}: tau - tau_f = (D(q) + J_r) ddq + C(q, dq) dq + g(q)
    there, with D, C, g of the independent Lagrangian (the rotor inertias J_r, no friction)."""
    res = runs(friction, plant)
    q, dq, ddq, tau_f, tau = (res[k] for k in ("robot.q", "robot.dq", "robot.ddq", "robot.tau_f",
                                               "motor.tau"))
    model = LagrangeReference(DESC, friction=False)
    rhs = np.array([model.torque(q[k], dq[k], dq[k], ddq[k]) for k in range(1, len(q))])
    lhs = tau[:-1] - tau_f[1:]
    scale = np.abs(rhs).max(axis=0)                       # per joint: the wrist's are small
    assert np.all(np.abs(lhs - rhs).max(axis=0) < 1e-12 * scale)
    assert np.all(np.abs(tau[:-1] - rhs).max(axis=0) > 0.2 * scale)    # without tau_f it does not


def test_static_friction_torque_is_the_description_s_friction(runs):
    """F_v dq + F_c tanh(dq / eps_c), with the description's reflected G^2 B and |G| Tc."""
    res = runs("static", "fmi2")
    dq = res["robot.dq"]
    np.testing.assert_allclose(res["robot.tau_f"], F_V * dq + F_C * np.tanh(dq / EPS_C),
                               rtol=1e-12, atol=1e-12)


# LuGre on the planar three-link arm alone (no gravity), recorded with its bristle state z
P3 = dict(friction=1, F_v=[0.5, 0.3, 0.1], F_c=[1.0, 0.6, 0.3], F_s=[1.2, 0.7, 0.35],
          v_s=[0.05, 0.05, 0.05], sigma0=[1e3, 1e3, 1e3], sigma1=[2.0, 1.0, 0.3],
          gravity=[0.0, 0.0, 0.0], n_substeps=4, dq0=[0.4, -0.3, 0.2])


@pytest.fixture(scope="module", params=[2, 3], ids=["fmi2", "fmi3"])
def lugre_open_loop(request, fmu_cache):
    """The FMU alone, torques that reverse the joint velocities: (dq, tau_f, z) at every step."""
    v = request.param
    path = build("serial_arm", fmi_version=v, robot="planar3")
    h, T = 1e-3, 1.0
    t = np.arange(0.0, T + h / 2, h)
    tau = np.column_stack([3.0 * np.sin(2 * np.pi * t), 1.5 * np.cos(3 * np.pi * t),
                           0.5 * np.sin(5 * np.pi * t)])
    names = (["dq", "tau_f", "z"] if v == 3 else
             [f"{n}[{i}]" for n in ("dq", "tau_f", "z") for i in (1, 2, 3)])
    r = fmpy.simulate_fmu(str(path), stop_time=T, step_size=h, output_interval=h, output=names,
                          input=input_table(v, t, tau=tau, tau_ext=np.zeros_like(tau)),
                          start_values=start_values(v, **P3))
    cols = [np.asarray(r[n]).reshape(len(r), -1) for n in names]
    return tuple(np.hstack(cols[3 * i:3 * i + 3]) if v == 2 else cols[i] for i in range(3))


def test_lugre_friction_torque_is_the_model_at_the_bristle_state(lugre_open_loop):
    """tau_f = sigma0 z + sigma1 dz/dt + sigma2 dq, dz/dt = dq - sigma0 |dq| z / g(dq) at every
    output instant, the first (initialisation: z = 0, tau_f = (sigma1 + sigma2) dq0) included."""
    dq, tau_f, z = lugre_open_loop
    s0, s1, fv, fc, fs, vs = (np.array(P3[k], float)
                              for k in ("sigma0", "sigma1", "F_v", "F_c", "F_s", "v_s"))
    g = fc + (fs - fc) * np.exp(-(dq / vs) ** 2)
    dz = dq - s0 * np.abs(dq) * z / g
    np.testing.assert_allclose(tau_f, s0 * z + s1 * dz + fv * dq, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(tau_f[0], (s1 + fv) * np.array(P3["dq0"]), rtol=1e-14)
    assert (np.diff(np.sign(dq), axis=0) != 0).sum(axis=0).min() >= 2   # velocities reverse
    assert np.abs(s0 * z).max(axis=0).min() > 0.5 * fc.min()            # the bristles load up


@pytest.mark.parametrize("plant", ["fmi2", "block"])
def test_no_friction_no_friction_torque(plant, fmu_cache):
    """The rigid Puma (computed_torque_puma560.toml: no friction in its description)."""
    res = cosim.run(SCENARIOS / "computed_torque_puma560.toml", t_end=0.1, log=False,
                    overrides=PLANTS[plant])
    assert res.status == "completed" and np.abs(res["robot.dq"]).max() > 0.01
    assert res["robot.tau_f"].shape[1] == 6 and np.all(res["robot.tau_f"] == 0.0)


def test_a_one_joint_arm_publishes_a_scalar_friction_torque(tmp_path, fmu_cache):
    """n = 1: the vectors are scalar variables of the FMU (tau_f, not tau_f[1])."""
    path = tmp_path / "pendulum.toml"
    path.write_text('[robot]\nname = "pendulum"\nconvention = "standard"\nangles = "deg"\n'
                    'gravity = [0.0, -9.81, 0.0]\n\n[[links]]\nname = "bar"\na = 0.5\nalpha = 0.0\n'
                    'd = 0.0\nmass = 1.0\ncom = [-0.25, 0.0, 0.0]\n'
                    'inertia = { xx = 0.001, yy = 0.021, zz = 0.021 }\n')
    fmu = build("serial_arm", robot=path)
    r = fmpy.simulate_fmu(str(fmu), stop_time=0.2, step_size=1e-3, output=["dq", "tau_f"],
                          start_values={"q0": 0.3, "F_v": 0.2, "F_c": 0.1})
    np.testing.assert_allclose(r["tau_f"], 0.2 * r["dq"] + 0.1 * np.tanh(r["dq"] / EPS_C),
                               rtol=1e-12, atol=1e-15)
    assert np.abs(r["dq"]).max() > 0.1
