"""Amestegui et al. (tutorial eqs. 62-71, Theorem 2) on the two-link arm, Example 9.2's trajectory.

Theorem 2: V = |theta_hat - theta|_Gamma^2 never increases (V' = -2 |eps|^2, so the integral of
|eps|^2 is at most V(0) / 2) and e -> 0. The sampled loop (the arm's ddq one step old) keeps that at
the scenario's settings (Gamma_inv = diag(0.1, 0.05, 0.01, 0.01), 2 kHz) up to O(h^2) per step; with
the tutorial's Gamma_inv = diag(0.03, 0.05, 0.1, 0.3) it diverges within 0.1 s at every step tried,
while the continuous loop (true q'', tests/laws/ddq_loops.py) tracks: a result of sampling, shown
here with its cause (the fixed-point iteration for q'' leaves its stability region) and reproduced by
an independent sampled loop.
"""

from __future__ import annotations

import numpy as np
import pytest

from controllers.amestegui import Amestegui
from ddq_checks import (FAST, assert_converges_to_monolithic, assert_matches_sampled_loop, assert_twin_equals_the_law,
                        divergence_times, sign_flipped, tracking_error)
from ddq_loops import amestegui, continuous, diverged_at, first_unstable_time
from family_runs import run
from twolink_reference import A_TRUE, D_C, GAIN_92, THETA0, trajectory

G_SHIPPED = np.array([0.1, 0.05, 0.01, 0.01])
TUTORIAL = {"controller.params.Gamma_inv": list(GAIN_92)}

AmesteguiFlipped = sign_flipped(Amestegui, "amestegui_sign_flipped")   # eq. 66


def test_gamma_distance_never_increases_and_the_error_vanishes():
    rises, defects = [], []
    for h in (5e-4, 2.5e-4):
        res = run("amestegui", 2.0, h, **FAST)
        assert res.status == "completed", res.message
        tt = res["controller.theta_hat"] - A_TRUE
        V = np.einsum("ij,j,ij->i", tt, 1.0 / G_SHIPPED, tt)           # eq. 69, independently
        np.testing.assert_allclose(res["controller.V"][:, 0], V, rtol=1e-9)
        dV = np.diff(V)
        rises.append(max(dV.max(), 0.0))
        assert dV.max() < 1e-5 * V[0], dV.max()
        assert V[-1] < 0.3 * V[0], (V[0], V[-1])
        # eq. 70 integrated: V(0) - V(T) = 2 int |eps|^2, eps = D0 (a - q'') (eq. 64) from the logs;
        # the sampled eps (one-step-old q'') differs by O(h), mostly in its start-up transient
        q, dq, ddq = res["robot.q"], res["robot.dq"], res["robot.ddq"]
        ref = trajectory("ex92")
        eps2 = 0.0
        for t, qi, dqi, ai in zip(res.time, q, dq, ddq):
            q_d, dq_d, ddq_d = ref(t)
            a = ddq_d - 20.0 * (dqi - dq_d) - 100.0 * (qi - q_d)
            eps = D_C(THETA0, qi, dqi)[0] @ (a - ai)
            eps2 += h * eps @ eps
        defects.append(abs(2 * eps2 / (V[0] - V[-1]) - 1))
        e = np.abs(q - res["reference.q_d"])
        n = len(e) // 6
        assert e[-n:].max() < 0.1 * e[:n].max(), (e[:n].max(), e[-n:].max())
    assert rises[1] < 0.35 * rises[0], rises                             # O(h^2) per step
    assert defects[0] < 0.08 and defects[1] < 0.6 * defects[0], defects   # O(h)


def test_update_with_the_sign_flipped_diverges():
    res = run("amestegui", 2.0, 5e-4, **FAST, **{"controller.block": "amestegui_sign_flipped"})
    assert diverged_at(res) < 2.0


@pytest.fixture(scope="module")
def tutorial_gain_loop():
    """The continuous loop (true q'') with the tutorial's gain: it tracks."""
    sol = continuous(amestegui(THETA0, G=GAIN_92), THETA0, 0.5)
    assert sol.success, sol.message
    return sol


def test_sampling_divergence_with_the_tutorial_gain(tutorial_gain_loop):
    """A result, not a bug: the continuous loop tracks; sampled, it diverges within 0.1 s at 1, 2
    and 4 kHz, after the fixed-point iteration for q'' along the continuous solution has become
    unstable (spectral radius of D^-1 D(q; theta_hat - theta0) >= 1); and an independent sampled
    loop diverges at the same step."""
    sol = tutorial_gain_loop
    assert tracking_error(sol, 0.25, 0.5) < 0.03
    t_unstable = first_unstable_time(sol, THETA0, 0.2)
    assert t_unstable is not None and t_unstable < 0.03, t_unstable
    times = divergence_times("amestegui", amestegui(THETA0, G=GAIN_92), THETA0, (1e-3, 5e-4, 2.5e-4), TUTORIAL)
    assert all(t_unstable < td < 0.1 for td in times), (t_unstable, times)


def test_cosimulation_converges_to_the_monolithic_loop():
    """q(t) co-simulated at the scenario's settings against the continuous loop (true q'', the
    estimate integrated with the arm): O(h), halving with the step."""
    sol = continuous(amestegui(THETA0, G=G_SHIPPED), THETA0, 1.0)
    assert_converges_to_monolithic("amestegui", sol, (5e-4, 2.5e-4, 1.25e-4), 5e-3)


def test_cosimulation_is_the_sampled_loop():
    """Independently of the blocks: the same sampled loop written from the equations."""
    assert_matches_sampled_loop("amestegui", amestegui(THETA0, G=G_SHIPPED), THETA0, 5e-4)


def test_the_compiled_twin_equals_the_law_on_a_serial_arm():
    """The twin on the Puma 560's base parameters (the serial-arm model in C)."""
    assert assert_twin_equals_the_law("amestegui", np.random.default_rng(3), model="puma560") == (20, 0)
