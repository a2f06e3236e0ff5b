"""The arm's friction torque output tau_f (the slotine_li_2link FMU and its Python block): the
torque its equation of motion D(q) ddq + C(q, dq) dq = tau + tau_ext - tau_f subtracts at the
current state, published at initialisation and after every step.

Checked against things written here: the equation of motion with the independent D and C of
tests/twolink_reference.py, the static friction and LuGre's F = sigma0 z + sigma1 dz/dt + sigma2 dq
as numpy formulas (Canudas de Wit, Olsson, Astrom & Lischinsky, IEEE TAC 40(3), 1995, eqs. 1-3),
and LuGre's bound from its invariant set |sigma0 z| <= F_s (Property 1 of that paper).
"""

from __future__ import annotations

from pathlib import Path

import fmpy
import numpy as np
import pytest

import cosim
from cosim.fmu_build import build
from serial_helpers import input_table, scenario_runs, start_values
from tests.twolink_reference import A_TRUE, D_C

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"
FRICTION = SCENARIOS / "slotine_li_2link_friction.toml"
T_END = 0.5
# The shipped friction (scenarios/slotine_li_2link_friction.toml) ...
F_V, F_C, F_S, V_S, EPS_C = (np.array(v) for v in ([5.0, 2.0], [10.0, 5.0], [12.0, 6.0], [0.05, 0.05], 0.01))
# ... and LuGre on it: sigma1 (F_s - F_c) <= sigma2 F_c holds (20 <= 50, 5 <= 10), so it is dissipative
SIGMA0, SIGMA1 = np.array([1e4, 1e4]), np.array([10.0, 5.0])
LUGRE = {"components.robot.params.friction": "lugre", "components.robot.params.sigma0": SIGMA0.tolist(),
         "components.robot.params.sigma1": SIGMA1.tolist()}
PLANTS = {"fmi2": {}, "fmi3": {"components.robot.fmi_version": 3},
          "block": {"components.robot.block": "slotine_li_2link"}}


def stribeck(v):
    return F_C + (F_S - F_C) * np.exp(-(v / V_S) ** 2)


@pytest.fixture(scope="module")
def runs(fmu_cache):
    """``runs(friction, plant)``: the friction scenario closed loop (T_END s), run once each. With
    LuGre on the FMU the arm is still drawn: its Python twin takes the FMU's friction code 1."""
    return scenario_runs(FRICTION, T_END, {"static": {}, "lugre": LUGRE}, PLANTS)


@pytest.mark.parametrize("friction", ["static", "lugre"])
def test_fmu_and_block_publish_the_same_friction_torque(runs, friction):
    """The same C code (twolink.c, friction.h) behind both: equal to rounding along the run."""
    ref = runs(friction, "fmi2")["robot.tau_f"]
    assert np.abs(ref).max(axis=0).min() > 1.0          # friction acts on both joints
    for plant in ("fmi3", "block"):
        np.testing.assert_allclose(runs(friction, plant)["robot.tau_f"], ref, rtol=0, atol=1e-10)


@pytest.mark.parametrize("plant", ["fmi2", "block"])
@pytest.mark.parametrize("friction", ["static", "lugre"])
def test_friction_torque_closes_the_equation_of_motion(runs, friction, plant):
    """At t_k the outputs ddq and tau_f belong to the state at t_k and to the torque held over
    the last step, the controller's tau at t_{k-1}: tau - tau_f = D(q) ddq + C(q, dq) dq there."""
    res = runs(friction, plant)
    q, dq, ddq, tau_f, tau = (res[k] for k in ("robot.q", "robot.dq", "robot.ddq", "robot.tau_f",
                                               "controller.tau"))
    lhs = tau[:-1] - tau_f[1:]
    rhs = np.array([D @ a + C @ v for D, C, a, v in
                    ((*D_C(A_TRUE, q[k], dq[k]), ddq[k], dq[k]) for k in range(1, len(q)))])
    scale = np.abs(rhs).max()
    assert np.abs(lhs - rhs).max() < 1e-12 * scale
    assert np.abs(tau[:-1] - rhs).max() > 0.1 * scale      # without tau_f it does not close


def test_static_friction_torque_is_the_stribeck_formula(runs):
    res = runs("static", "fmi2")
    dq = res["robot.dq"]
    np.testing.assert_allclose(res["robot.tau_f"], F_V * dq + stribeck(dq) * np.tanh(dq / EPS_C),
                               rtol=1e-12, atol=1e-12)


@pytest.fixture(scope="module", params=[2, 3], ids=["fmi2", "fmi3"])
def lugre_open_loop(request, fmu_cache):
    """The FMU alone with LuGre, a torque that reverses joint velocities (joint 1 breaks away,
    joint 2 partly sticks), recorded with its bristle state z (a local variable)."""
    v = request.param
    path = build("slotine_li_2link", fmi_version=v)
    h, T = 1e-3, 2.0
    t = np.arange(0.0, T + h / 2, h)
    tau = np.column_stack([30.0 * np.sin(2 * np.pi * t), 7.0 * np.cos(3 * np.pi * t)])
    names = ["dq", "tau_f", "z"] if v == 3 else [f"{n}[{i}]" for n in ("dq", "tau_f", "z") for i in (1, 2)]
    params = dict(friction=1, F_v=F_V, F_c=F_C, F_s=F_S, v_s=V_S, sigma0=SIGMA0, sigma1=SIGMA1,
                  n_substeps=4, dq0=[0.4, -0.3])
    r = fmpy.simulate_fmu(str(path), stop_time=T, step_size=h, output_interval=h, output=names,
                          input=input_table(v, t, tau=tau, tau_ext=np.zeros_like(tau)),
                          start_values=start_values(v, **params))
    cols = [np.asarray(r[n]).reshape(len(r), -1) for n in names]
    dq, tau_f, z = (np.hstack(cols[2 * i:2 * i + 2]) if v == 2 else cols[i] for i in range(3))
    return dq, tau_f, z


def test_lugre_friction_torque_is_the_model_at_the_bristle_state(lugre_open_loop):
    """tau_f = sigma0 z + sigma1 dz/dt + sigma2 dq, dz/dt = dq - sigma0 |dq| z / g(dq), at every
    output instant, the first (initialisation: z = 0, tau_f = (sigma1 + sigma2) dq0) included."""
    dq, tau_f, z = lugre_open_loop
    dz = dq - SIGMA0 * np.abs(dq) * z / stribeck(dq)
    np.testing.assert_allclose(tau_f, SIGMA0 * z + SIGMA1 * dz + F_V * dq, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(tau_f[0], (SIGMA1 + F_V) * np.array([0.4, -0.3]), rtol=1e-14)
    assert (np.diff(np.sign(dq), axis=0) != 0).sum(axis=0).min() >= 2   # velocities reverse


def test_lugre_friction_torque_is_bounded(lugre_open_loop):
    """|sigma0 z| <= F_s is invariant, and |dz/dt| <= |dq| (1 + F_s / F_c) on it, so
    |tau_f| <= F_s + (sigma2 + sigma1 (1 + F_s / F_c)) |dq|; in steady sliding (dz/dt = 0) the
    friction is the Stribeck curve g(dq) + sigma2 dq, at most F_s + sigma2 |dq|."""
    dq, tau_f, z = lugre_open_loop
    assert np.all(np.abs(SIGMA0 * z) <= F_S * (1 + 1e-12))
    bound = F_S + (F_V + SIGMA1 * (1 + F_S / F_C)) * np.abs(dq)
    assert np.all(np.abs(tau_f) <= bound + 1e-9)
    assert (np.abs(tau_f) / bound).max() > 0.8         # and nearly reached: not a vacuous bound
    sliding = np.abs(dq) > 0.5                          # far beyond v_s: z at its steady state
    assert np.all(np.abs(tau_f[sliding]) <= (F_S + F_V * np.abs(dq))[sliding] * (1 + 1e-3))


@pytest.mark.parametrize("plant", ["fmi2", "block"])
def test_no_friction_no_friction_torque(plant, fmu_cache):
    res = cosim.run(SCENARIOS / "slotine_li_2link.toml", t_end=0.2, log=False, overrides=PLANTS[plant])
    assert res.status == "completed" and np.abs(res["robot.dq"]).max() > 0.1
    assert np.all(res["robot.tau_f"] == 0.0)
