"""Craig, Hsu & Sastry (tutorial eqs. 42-49, Theorem 1) on the two-link arm, Example 9.2's trajectory.

V = x^T P x + theta_tilde^T Gamma theta_tilde (eq. 52) has V' <= -x^T Q x (eq. 54, and with the
projection), so x = (e, e') -> 0, and the projection onto a2 (a1 - a2) >= a3^2 + a4^2 + epsilon keeps
D_hat = D(q; theta_hat) positive definite. The sampled loop (the arm's ddq one step old) keeps that at
the scenario's settings (epsilon = 0.5, 1 kHz) up to O(h^2) per step. Negatives: the update's sign
flipped; no projection (D_hat indefinite at 0.66 s, as in the continuous loop, whatever the step);
epsilon -> 0; and, a result of sampling, the tutorial's epsilon = 0.1 at 1 and 2 kHz, where one
Euler step carries the estimate across the projection's layer (the continuous loop and 4 kHz keep it).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers import _kernel
from controllers.craig import Craig
from cosim.cli import main
from cosim.registry import register
from ddq_checks import (FAST, assert_converges_to_monolithic, assert_matches_sampled_loop, assert_twin_equals_the_law,
                        assert_twin_stops_as_the_python_law, sign_flipped, tracking_error)
from ddq_loops import continuous, craig, diverged_at, sampled
from family_runs import SCENARIOS, run
from twolink_reference import A_TRUE, D_C, GAIN_92, THETA0

EPS, DELTA = 0.5, 0.01          # the scenario's projection margin and layer
TUTORIAL = {"controller.params.epsilon": 0.1}

CraigFlipped = sign_flipped(Craig, "craig_sign_flipped")


@register("craig_unprojected")
class CraigUnprojected(Craig):
    """Eq. 49 without the projection (a negative control, tests only)."""

    def constraint(self, th):
        return None


def g(th, eps):
    """The projection set is {g <= 0}: a2 (a1 - a2) >= a3^2 + a4^2 + eps with a1 >= 0."""
    return math.sqrt((2 * th[1] - th[0]) ** 2 + 4 * (th[2] ** 2 + th[3] ** 2 + eps)) - th[0]


def lambda_min_D_hat(q, th):
    return np.array([np.linalg.eigvalsh(D_C(t, qi, qi)[0]).min() for qi, t in zip(q, th)])


def test_V_does_not_increase_and_the_projection_keeps_D_hat_positive_definite():
    rises = []
    for h in (1e-3, 5e-4):
        res = run("craig", 3.0, h, **FAST)
        assert res.status == "completed", res.message
        e, de = res["robot.q"] - res["reference.q_d"], res["robot.dq"] - res["reference.dq_d"]
        th = res["controller.theta_hat"]
        tt = th - A_TRUE
        V = (200 * e * e + 10 * e * de + de * de).sum(1) + np.einsum("ij,j,ij->i", tt, 1.0 / GAIN_92, tt)
        np.testing.assert_allclose(res["controller.V"][:, 0], V, rtol=1e-9)          # eq. 52
        dV = np.diff(V)
        rises.append(max(dV.max(), 0.0))
        assert dV.max() < 2e-5 * V[0], dV.max()
        # V' <= -x^T Q x: V falls at least by the integral of x^T Q x (up to O(h))
        xQx = (1000 * e * e + 30 * de * de).sum(1)
        assert V[0] - V[-1] > 0.97 * h * xQx[:-1].sum(), (V[0] - V[-1], h * xQx.sum())
        gs = np.array([g(t, EPS) for t in th])
        assert 0.0 < gs.max() < 2 * DELTA, gs.max()         # active, and the layer holds
        lo = lambda_min_D_hat(res["robot.q"], th)
        assert lo.min() > 0.05, lo.min()
    assert rises[1] < 0.35 * rises[0], rises                             # O(h^2) per step


def test_update_with_the_sign_flipped_diverges():
    res = run("craig", 3.0, **FAST, **{"controller.block": "craig_sign_flipped"})
    assert diverged_at(res) < 3.0


def test_without_the_projection_D_hat_becomes_indefinite_whatever_the_step():
    sol = continuous(craig(project=False), THETA0, 1.0)
    assert not sol.success and 0.6 < sol.t[-1] < 0.7, (sol.message, sol.t[-1])    # D_hat singular
    for h in (1e-3, 2.5e-4):
        res = run("craig", 1.0, h, **FAST, **{"controller.block": "craig_unprojected"})
        assert abs(diverged_at(res) - sol.t[-1]) < 5e-3, (res.message, sol.t[-1])
        assert "not positive definite" in res.message
    # a vanishing margin is no better: the estimate reaches D_hat singular before the layer stops it
    res = run("craig", 1.0, **FAST, **{"controller.params.epsilon": 1e-3})
    assert diverged_at(res) < 1.0 and "not positive definite" in res.message


def test_sampling_divergence_with_the_tutorial_epsilon():
    """A result, not a bug: with epsilon = 0.1 the continuous loop keeps D_hat > 0 and tracks, the
    sampled loop loses D_hat > 0 at 0.79 s at 1 kHz, at 1.27 s at 2 kHz, and keeps it at 4 kHz; an
    independent sampled loop loses it at the same step."""
    sol = continuous(craig(epsilon=0.1), THETA0, 1.5)
    assert sol.success, sol.message
    t = np.linspace(0.0, 1.5, 301)
    z = sol.sol(t)
    assert lambda_min_D_hat(z[:2].T, z[4:].T).min() > 0.01
    assert tracking_error(sol, 1.0, 1.5) < 0.05
    t1 = diverged_at(run("craig", 1.5, 1e-3, **FAST, **TUTORIAL))
    t2 = diverged_at(run("craig", 1.5, 5e-4, **FAST, **TUTORIAL))
    assert 0.6 < t1 < t2 < 1.5, (t1, t2)
    ok = run("craig", 1.5, 2.5e-4, **FAST, **TUTORIAL)
    assert ok.status == "completed", ok.message
    T, Q, TH, _ = sampled(craig(epsilon=0.1), THETA0, t1 + 0.01, 1e-3)
    lo = lambda_min_D_hat(Q, TH)
    t_ind = T[np.flatnonzero(lo <= 0)[0]]
    assert abs(t_ind - t1) <= 2e-3, (t_ind, t1)


def test_cosimulation_converges_to_the_monolithic_loop():
    sol = continuous(craig(epsilon=EPS), THETA0, 1.0)
    assert_converges_to_monolithic("craig", sol, (1e-3, 5e-4, 2.5e-4), 5e-3)


@pytest.mark.parametrize("theta_hat0", [
    [2.5, 0.8, 1.2, 0.9],     # a2 (a1 - a2) = 1.36 < a3^2 + a4^2 + epsilon
    [0.0, 0.0, 0.0, 0.0],     # D_hat singular
])
def test_initial_estimate_outside_the_projection_set_is_one_line(tmp_path, capsys, theta_hat0):
    text = (SCENARIOS / "craig_2link.toml").read_text()
    text = text.replace("theta_hat0 = [2.5, 0.8, 0.7, 0.3]", f"theta_hat0 = {theta_hat0}")
    assert f"theta_hat0 = {theta_hat0}" in text
    p = tmp_path / "bad.toml"
    p.write_text(text)
    rc = main(["check", str(p)])
    err = capsys.readouterr().err
    assert rc == 2, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert str(p) in lines[0] and "controller.params.theta_hat0" in lines[0], lines[0]
    assert "outside the projection set" in lines[0]


def test_cosimulation_is_the_sampled_loop():
    """Independently of the blocks: the same sampled loop written from the equations."""
    assert_matches_sampled_loop("craig", craig(epsilon=EPS), THETA0, 1e-3)


def test_D_hat_not_positive_definite_stops_the_run_alike_compiled_or_not():
    """The tutorial's epsilon at 1 kHz (above): the run stops in the law at 0.79 s, with the
    compiled twin (which hands that instant to the Python law) as without it."""
    res = assert_twin_stops_as_the_python_law("craig", 0.85, "D(q; theta_hat) is not positive definite", **TUTORIAL)
    assert 0.75 < diverged_at(res) < 0.85, res.message


def test_the_compiled_twin_projects_as_the_python_law():
    """Where the projection acts (theta_hat in or beyond the layer 0 < g <= delta, the rate pointing
    out of the set) the twin's rate is the Python law's, for both the partial (g < delta) and
    the full (g >= delta) removal of the outward component."""
    b = Craig("controller", Craig.Params(epsilon=EPS, delta=DELTA, Gamma_inv=list(GAIN_92)))
    rng = np.random.default_rng(11)
    seen = []
    for _ in range(20000):
        u = tuple(rng.uniform(-2, 2, p.size) for p in b.inputs)
        th = A_TRUE + rng.uniform(-0.5, 0.5, 4)
        gth = g(th, EPS)
        if not 0 < gth < 3 * DELTA:
            continue
        free = b.Gamma_inv.dot(b.law(1.0, b.signals(1.0, u), th).rho)
        want = b.derivative(1.0, th, u)
        if np.array_equal(want, free):   # pointing inwards: not projected
            continue
        _, dx, rc = _kernel.evaluate(b, 1.0, th, u)
        assert rc == 0
        np.testing.assert_allclose(dx, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())
        seen.append(gth)
        if len(seen) == 20:
            break
    assert len(seen) == 20 and min(seen) < DELTA < max(seen), seen


def test_the_compiled_twin_equals_the_law_on_a_serial_arm():
    """No projection set there (only the check of D_hat): the twin's n-joint path on the Puma 560,
    where some estimates make D_hat indefinite and the twin hands the instant to the Python law."""
    ok, stopped = assert_twin_equals_the_law("craig", np.random.default_rng(3), draws=40, spread=1.0, model="puma560")
    assert ok >= 5 and stopped >= 5, (ok, stopped)
