"""General outer loops (controllers/outer_loop.py): K(s) of computed torque (eqs. 38-39) and L(s) of
the passivity-based laws (eqs. 91-93) given as transfer functions or state-space models.

A K(s) or L(s) equal to the fixed-form gains gives the same run to rounding; a python-control
design realises to the same system; det(s^2 I + K(s)) and det(sI + L(s)) have the roots of the
polynomials the theory gives; a PI L(s) removes the steady error of a constant disturbance from
passivity-based control (r -> K_D^-1 d at rest, and the integrator of L takes e to 0); improper
or unstable designs are refused in one line naming the field.
"""

from __future__ import annotations

import control
import numpy as np
import pytest

from controllers.computed_torque import ComputedTorque
from controllers.outer_loop import OuterLoop
from controllers.passivity import Passivity
from controllers.sadegh_horowitz import SadeghHorowitz
from cosim.errors import UserError
from family_runs import disturbed, run
from twolink_reference import THETA0

FAST = {"components.robot.params.n_substeps": 2}
PI_SS = {"A": [[0.0, 0.0], [0.0, 0.0]], "B": [[1.0, 0.0], [0.0, 1.0]],     # L(s) = 20 + 100/s, 2 joints
         "C": [[100.0, 0.0], [0.0, 100.0]], "D": [[20.0, 0.0], [0.0, 20.0]]}


def same_run(a, b):
    for k in ("robot.q", "controller.tau"):
        np.testing.assert_allclose(a[k], b[k], rtol=1e-11, atol=1e-12, err_msg=k)


def test_K_s_equal_to_the_pid_gives_the_same_run():
    gains = {"controller_K_v": 30.0, "controller_K_p": 300.0, "controller_K_I": 1000.0}
    K_s = {"num": [30.0, 300.0, 1000.0], "den": [1.0, 0.0]}      # K_v s + K_p + K_I / s
    a = run("computed_torque", 1.0, controller_theta_c=list(THETA0), **gains)
    b = run("computed_torque", 1.0, controller_theta_c=list(THETA0), controller_K_s=K_s)
    same_run(a, b)
    assert np.abs(a["robot.q"] - a["reference.q_d"]).max() > 1e-2      # a run with something to match


def test_L_s_equal_to_the_fixed_forms_gives_the_same_run():
    sh = run("sadegh_horowitz", 1.0, **FAST)
    same_run(sh, run("sadegh_horowitz", 1.0, **FAST,
                     controller_L_s={"num": [15.0, 75.0, 125.0], "den": [1.0, 0.0, 0.0]}, controller_L0=15.0,
                     controller_L1=75.0, controller_L2=125.0))
    sl = run("slotine_li", 1.0, **FAST)                         # L = Lambda: Slotine-Li, z empty
    same_run(sl, run("sadegh_horowitz", 1.0, **FAST, controller_L0=20.0, controller_L1=0.0, controller_L2=0.0))
    pa = run("passivity", 1.0, **FAST)
    same_run(pa, run("passivity", 1.0, **FAST, controller_L_s={"num": [20.0], "den": [1.0]},
                     controller_Lambda=20.0))
    pi_tf = run("passivity", 1.0, **FAST, controller_L_s={"num": [20.0, 100.0], "den": [1.0, 0.0]})
    same_run(pi_tf, run("passivity", 1.0, **FAST, controller_L_s=PI_SS))


def test_python_control_designs_realise_to_the_same_system_and_its_roots():
    s = control.tf("s")
    K = ComputedTorque("c", ComputedTorque.Params(K_s=30 * s + 300 + 1000 / s)).K   # improper: k s split off
    np.testing.assert_allclose(K.k, 30 * np.eye(2))
    roots = np.linalg.eigvals(K.closed_loop(2))
    np.testing.assert_allclose(np.sort_complex(roots), np.full(6, -10.0), atol=1e-3)  # (s + 10)^3, twice
    L = 15 + 75 / s + 125 / s**2
    blocks = [SadeghHorowitz("c", SadeghHorowitz.Params(L_s=g)).L for g in (L, [L, L], control.ss(L.minreal()))]
    for b in blocks:
        lam = np.linalg.eigvals(b.closed_loop(1))
        np.testing.assert_allclose(np.sort(lam.real), np.full(6, -5.0), atol=1e-3)    # (s + 5)^3, twice
    w = np.array([0.3, 2.0, 7.0])
    for b in blocks:   # the same L(jw) on each joint as python-control's
        G = b.frequency_response(w)
        np.testing.assert_allclose(G[:, 1, 1], L(1j * w), rtol=1e-9)
        np.testing.assert_allclose(G[:, 0, 0], L(1j * w), rtol=1e-9)


def test_pi_L_removes_the_steady_error_of_a_constant_disturbance():
    d = np.array([10.0, 5.0])
    lam = disturbed("passivity", 3.0, ("constant", d))
    pi = disturbed("passivity", 3.0, ("constant", d), **{"controller.params.L_s": {"num": [20.0, 100.0],
                                                                                   "den": [1.0, 0.0]}})
    e_lam = (lam["robot.q"] - lam["reference.q_d"])[-1]
    e_pi = (pi["robot.q"] - pi["reference.q_d"])[-1]
    np.testing.assert_allclose(e_lam, d / (20.0 * 100.0), rtol=1e-3)   # r = K_D^-1 d, e = Lambda^-1 r
    assert np.abs(e_pi).max() < 1e-3 * np.abs(e_lam).max(), (e_pi, e_lam)


@pytest.mark.parametrize("cls, params, needle", [
    (Passivity, {"L_s": {"num": [1.0, 0.0, 0.0], "den": [1.0, 0.0]}}, "L_s: num .* improper"),
    (Passivity, {"L_s": {"num": [-30.0], "den": [1.0]}}, r"L_s: det\(sI \+ L\(s\)\) .* not Hurwitz"),
    (SadeghHorowitz, {"L_s": {"num": [1.0, 5.0, 50.0], "den": [1.0, 0.0, 0.0]}}, "L_s: .* not Hurwitz"),
    (ComputedTorque, {"K_s": {"num": [1.0, 30.0, 300.0, 1000.0], "den": [1.0, 0.0]}}, "K_s: num of joint 1 has degree 3"),
    (ComputedTorque, {"K_s": {"num": [30.0, 300.0, 10000.0], "den": [1.0, 0.0]}}, r"K_s: det\(s\^2 I \+ K\(s\)\)"),
    (ComputedTorque, {"K_s": {"A": [[0.0]], "B": [[1.0, 0.0]], "C": [[1.0]]}}, "K_s: C has 1 rows"),
])
def test_improper_or_unstable_designs_are_refused(cls, params, needle):
    with pytest.raises(UserError, match=needle):
        cls("c", cls.Params(**{k: (np.array(v) if not isinstance(v, dict) else v) for k, v in params.items()}))


def test_scenario_errors_name_the_field():
    with pytest.raises(UserError, match=r"controller\.params\.L_s.*not Hurwitz"):
        run("passivity", 0.1, controller_L_s={"num": [-30.0], "den": [1.0]})
    with pytest.raises(UserError, match=r"controller\.params\.L_s\.nmu.*unknown key"):
        run("passivity", 0.1, controller_L_s={"nmu": [1.0], "den": [1.0]})


def test_integrator_form_is_the_realisation_of_the_transfer_function():
    """integrators([G0, G1, G2]) (the L0, L1, L2 path) and L_s give the same G0 + G1/s + G2/s^2."""
    I, w = np.eye(2), np.array([0.1, 1.0, 10.0])
    a = OuterLoop.integrators([15 * I, 75 * I, 125 * I])
    b = OuterLoop.from_spec({"num": [15.0, 75.0, 125.0], "den": [1.0, 0.0, 0.0]}, 2, "L_s")
    L = 15 + 75 / (1j * w) + 125 / (1j * w) ** 2
    for g in (a, b):
        np.testing.assert_allclose(g.frequency_response(w), L[:, None, None] * I, rtol=1e-12, atol=1e-12)
