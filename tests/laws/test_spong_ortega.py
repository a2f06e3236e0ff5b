"""Spong & Ortega (tutorial eqs. 56-61, eq. 60's sign corrected) on the two-link arm, Example 9.2's
trajectory.

V = x^T P x + theta_tilde^T Gamma theta_tilde (eq. 61) has V' = -x^T Q x, so x = (e, e') -> 0. The
sampled loop (the arm's ddq one step old) keeps that at the scenario's settings
(Gamma_inv = diag(0.1, 0.05, 0.01, 0.01), 1 kHz) up to O(h^2) per step; the printed sign of eq. 60
diverges; with the tutorial's Gamma_inv = diag(0.03, 0.05, 0.1, 0.3) the continuous loop (true q'',
tests/laws/ddq_loops.py) tracks, but the sampled one diverges at about 0.7 s whatever the step: the
fixed-point iteration for q'' has left its stability region, a condition on the estimate, not on h.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from controllers.spong_ortega import SpongOrtega
from ddq_checks import (FAST, assert_converges_to_monolithic, assert_matches_sampled_loop, assert_twin_equals_the_law,
                        assert_twin_stops_as_the_python_law, divergence_times, sign_flipped, tracking_error)
from ddq_loops import continuous, diverged_at, first_unstable_time, spong_ortega
from family_runs import run
from twolink_reference import A_TRUE, D_C, GAIN_92, THETA0

G_SHIPPED = np.array([0.1, 0.05, 0.01, 0.01])
TUTORIAL = {"controller.params.Gamma_inv": list(GAIN_92)}

SpongOrtegaFlipped = sign_flipped(SpongOrtega, "spong_ortega_printed_sign")   # eq. 60 as printed


def V_independent(res, G):
    """Eq. 61 with P_i = [[K_v lambda_P + K_p, lambda_P], [lambda_P, 1]] = [[200, 5], [5, 1]]."""
    e, de = res["robot.q"] - res["reference.q_d"], res["robot.dq"] - res["reference.dq_d"]
    tt = res["controller.theta_hat"] - A_TRUE
    return (200 * e * e + 10 * e * de + de * de).sum(1) + np.einsum("ij,j,ij->i", tt, 1.0 / G, tt)


def test_V_does_not_increase_and_falls_by_the_integral_of_xQx():
    rises, defects = [], []
    for h in (1e-3, 5e-4):
        res = run("spong_ortega", 3.0, h, **FAST)
        assert res.status == "completed", res.message
        V = V_independent(res, G_SHIPPED)
        np.testing.assert_allclose(res["controller.V"][:, 0], V, rtol=1e-9)
        dV = np.diff(V)
        rises.append(max(dV.max(), 0.0))
        assert dV.max() < 2e-5 * V[0], dV.max()
        assert V[-1] < 0.3 * V[0], (V[0], V[-1])
        # eq. 61 integrated: V(0) - V(T) = int x^T Q x, Q_i = diag(2 K_p lambda_P, 2 (K_v - lambda_P))
        e, de = res["robot.q"] - res["reference.q_d"], res["robot.dq"] - res["reference.dq_d"]
        xQx = (1000 * e * e + 30 * de * de).sum(1)
        defects.append(abs(h * xQx[:-1].sum() / (V[0] - V[-1]) - 1))
        n = len(e) // 6
        assert np.abs(e[-n:]).max() < np.abs(e[:n]).max(), "the error grows"
    assert rises[1] < 0.35 * rises[0], rises                             # O(h^2) per step
    assert defects[0] < 0.05 and defects[1] < 0.6 * defects[0], defects   # O(h)


def test_printed_sign_of_eq_60_diverges():
    res = run("spong_ortega", 3.0, **FAST, **{"controller.block": "spong_ortega_printed_sign"})
    assert diverged_at(res) < 3.0


@pytest.fixture(scope="module")
def tutorial_gain_loop():
    sol = continuous(spong_ortega(THETA0, G=GAIN_92), THETA0, 1.0)
    assert sol.success, sol.message
    return sol


def test_sampling_divergence_with_the_tutorial_gain(tutorial_gain_loop):
    """A result, not a bug: the continuous loop tracks; sampled at 1, 2 and 4 kHz it diverges
    within 0.2 s after the fixed-point iteration for q'' along the continuous solution has become
    unstable (spectral radius of D^-1 D(q; theta_hat - theta0) >= 1, at about 0.65 s), a smaller
    step does not delay it; an independent sampled loop diverges at the same step."""
    sol = tutorial_gain_loop
    assert tracking_error(sol, 0.5, 1.0) < 0.05
    t_unstable = first_unstable_time(sol, THETA0, 1.0)
    assert t_unstable is not None and 0.5 < t_unstable < 0.8, t_unstable
    times = divergence_times("spong_ortega", spong_ortega(THETA0, G=GAIN_92), THETA0, (1e-3, 5e-4, 2.5e-4), TUTORIAL)
    assert all(t_unstable < td < t_unstable + 0.2 for td in times), (t_unstable, times)
    assert times[2] <= times[1] <= times[0], times


def test_cosimulation_converges_to_the_monolithic_loop():
    """q(t) co-simulated at the scenario's settings against the continuous loop (true q'', the
    estimate integrated with the arm): O(h), halving with the step."""
    sol = continuous(spong_ortega(THETA0, G=G_SHIPPED), THETA0, 1.0)
    assert_converges_to_monolithic("spong_ortega", sol, (1e-3, 5e-4, 2.5e-4), 5e-3)


def test_cosimulation_is_the_sampled_loop():
    """Independently of the blocks: the same sampled loop written from the equations."""
    assert_matches_sampled_loop("spong_ortega", spong_ortega(THETA0, G=G_SHIPPED), THETA0, 1e-3)


def test_a_nominal_model_not_positive_definite_stops_the_run_alike_compiled_or_not():
    """theta0 = (2.5, 0.8, 0.2, 1.3): det D(q; theta0) = a2 (a1 - a2) - (a3 cos q2 + a4 sin q2)^2 > 0
    at q2 = 0 but < 0 beyond q2 = 0.937 rad, which the arm reaches at 0.49 s on Example 9.2's
    trajectory (slow adaptation keeps the loop bounded until then). The run stops in the law, with the compiled twin
    as without it, at an instant where D(q; theta0) is indeed not positive definite."""
    theta0 = [2.5, 0.8, 0.2, 1.3]
    res = assert_twin_stops_as_the_python_law("spong_ortega", 1.0, "the nominal D(q; theta0) is not positive definite",
                                              **{"controller.params.theta0": theta0,
                                                 "controller.params.Gamma_inv": [0.01, 0.005, 0.001, 0.001]})
    assert 0.3 < diverged_at(res) < 1.0, res.message
    q = [float(v) for v in re.search(r"q = \[([^]]*)\]", res.message).group(1).split()]
    assert np.linalg.eigvalsh(D_C(theta0, q, q)[0]).min() < 0


def test_the_compiled_twin_equals_the_law_on_a_serial_arm():
    """The twin's n-joint path (a 6 x 6 Cholesky solve for D0^-1 B^T P x) on the Puma 560."""
    ok, stopped = assert_twin_equals_the_law("spong_ortega", np.random.default_rng(3), model="puma560")
    assert ok == 20 and stopped == 0   # theta0 = theta: D0 > 0
