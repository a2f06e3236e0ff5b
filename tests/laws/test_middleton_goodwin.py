"""Middleton-Goodwin (tutorial eqs. 72-82) on the two-link arm: what section 3.2 predicts.

The law measures q and q' only. Its filters, W = w / (s + w), are states of the block advanced by
forward Euler with the inputs held over the step: Z' = -w Z + w (Y_2 - w Y_D) gives the filtered
regressor Y_f = w Y_D(q, q') + Z, and tau_f' = -w tau_f + w tau filters the block's own held torque,
so that Y_f theta = tau_f up to O(h). Checked here: that identity, and the sharp one behind eq. 82,
zeta = z + z'/w with zeta = q'' - a and z = D_hat^-1 eps, on the filter states (read from a probe
subclass, recomputed with the independent model); V = theta_tilde^T Gamma theta_tilde non-increasing
up to O(h^2) per step; theta_hat kept in the projection set {g <= delta}; e -> 0; the update with
its sign flipped diverges; and q(t) converging at O(h) to the monolithic closed loop (plant, filters
and estimate in one scipy ODE, the projection included).

The tracking error peaks near 27 deg at 0.2 s on Example 9.2 (theta_hat(0) = theta0): the estimate
reaches the boundary of the projection set within 0.05 s, where D_hat is nearly singular and
e = (s^2 + K_v s + K_p)^-1 (1 + s/w) D_hat^-1 eps is large. The monolithic loop shows the same peak,
and it does not depend on h: it is the law with this update, not the sampling.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers.middleton_goodwin import MiddletonGoodwin
from cosim.registry import register
from family_runs import assert_converges_to_monolithic, assert_flipped_update_diverges, run, sign_flipped
from twin_checks import assert_twin_equals_python_at, assert_twin_equals_python_near_start, assert_twin_runs_as_python
from twolink_reference import A_TRUE, GAIN_92, THETA0, D_C, Y, filtered_regressor_rates, forward, solve, trajectory

KP, KV, W, EPS_SET, DELTA = 100.0, 20.0, 20.0, 0.1, 0.01
GAMMA = np.diag(1.0 / GAIN_92)
Z2 = np.zeros(2)


sign_flipped(MiddletonGoodwin)


@register("middleton_goodwin_probe")
class MiddletonGoodwinProbe(MiddletonGoodwin):
    """The law, recording its filter states Z and tau_f at every t_k (tests only)."""

    states: dict[float, tuple[np.ndarray, np.ndarray]] = {}

    def law(self, t, s, theta_hat):
        self.states[t] = (self.state.Z.copy(), self.state.tau_f.copy())
        return super().law(t, s, theta_hat)


def g_set(a):
    """The projection set {g <= 0}: a2 (a1 - a2) >= a3^2 + a4^2 + epsilon, a1 >= 0; g and its gradient."""
    s = math.sqrt((2 * a[1] - a[0]) ** 2 + 4 * a[2] ** 2 + 4 * a[3] ** 2 + 4 * EPS_SET)
    return s - a[0], np.array([-(2 * a[1] - a[0]) / s - 1, 2 * (2 * a[1] - a[0]) / s, 4 * a[2] / s, 4 * a[3] / s])


def V_theta(res):
    tt = res["controller.theta_hat"] - A_TRUE
    return np.einsum("ij,jk,ik->i", tt, GAMMA, tt)


def test_filter_identities_hold_on_the_filter_states():
    """Y_f theta = tau_f (eq. 72) and zeta = z + z'/w (eqs. 81-82), both up to O(h)."""
    dev = []
    for h in (1e-3, 5e-4):
        MiddletonGoodwinProbe.states = {}
        res = run("middleton_goodwin", 1.0, h, **{"controller.block": "middleton_goodwin_probe"})
        t, q, dq, th = res.time, res["robot.q"], res["robot.dq"], res["controller.theta_hat"]
        Zs, tfs = zip(*(MiddletonGoodwinProbe.states[tk] for tk in t))
        Yf = [W * Y(qk, Z2, Z2, dqk) + Zk for qk, dqk, Zk in zip(q, dq, Zs)]
        tf = np.array(tfs)
        miss = np.array([Yk @ A_TRUE for Yk in Yf]) - tf
        z = np.array([np.linalg.solve(D_C(thk, qk, dqk)[0], Yk @ thk - tfk)
                      for thk, qk, dqk, Yk, tfk in zip(th, q, dq, Yf, tf)])
        a = res["reference.ddq_d"] - KV * (dq - res["reference.dq_d"]) - KP * (q - res["reference.q_d"])
        ddq = (dq[2:] - dq[:-2]) / (2 * h)                 # central differences at t_1 .. t_{N-1}
        zeta = ddq - a[1:-1]
        resid = zeta - z[1:-1] - (z[2:] - z[:-2]) / (2 * h) / W
        dev.append((np.abs(miss).max(), np.abs(resid).max()))
        assert dev[-1][0] < 1e-3 * np.abs(tf).max(), dev             # 0.1 N.m of 160 at 1 ms
        assert dev[-1][1] < 0.03 * np.abs(zeta).max(), (dev, np.abs(zeta).max())   # 3 of 140 rad/s2
    assert dev[1][0] < 0.65 * dev[0][0] and dev[1][1] < 0.65 * dev[0][1], dev


def test_Y_Ddot_is_the_rate_of_D_along_dq():
    """Y_Ddot(q, q') a = D'(q, q'; a) q' (the filter input's term from D q'' = d/dt(D q') - D' q'),
    against d/ds D(q + s q'; e_j) q' by a central difference of D, column j by column: the two-link
    model's closed form that the law uses (D from the independent reference), and the law's central
    difference of Y_D for a model without one (the arm with rotors, D from that model)."""
    rng = np.random.default_rng(3)
    for model, D in (("slotine_li_2link", lambda e, q: D_C(e, q, Z2)[0]),
                     ("slotine_li_2link_flexible", None)):
        c = MiddletonGoodwin("c", MiddletonGoodwin.Params(model=model))
        assert hasattr(c.model, "regressor_Ddot") == (D is not None)
        D = D or (lambda e, q: c.model.inertia(q, e))
        for q, dq in rng.normal(size=(5, 2, 2)):
            rate = np.array([(D(e, q + 1e-6 * dq) - D(e, q - 1e-6 * dq)) @ dq / 2e-6
                             for e in np.eye(c.p)]).T
            np.testing.assert_allclose(c.Y_Ddot(q, dq), rate, atol=1e-8)


def test_V_does_not_increase_and_the_projection_keeps_theta_hat_in_its_set():
    rises, over = [], []
    for h in (1e-3, 5e-4):
        res = run("middleton_goodwin", 1.5, h)
        V = V_theta(res)
        np.testing.assert_allclose(res["controller.V"][:, 0], V, rtol=1e-9)
        rises.append(np.diff(V).max())
        assert V[-1] < 0.3 * V[0] and rises[-1] < 1e-6 * V[0], (V[0], V[-1], rises)
        th = res["controller.theta_hat"]
        g = np.array([g_set(a)[0] for a in th])
        over.append(g.max() - DELTA)
        assert g.max() > 0 and over[-1] < 0.5 * DELTA, over       # active, and held near g = delta
        margin = th[:, 1] * (th[:, 0] - th[:, 1]) - th[:, 2] ** 2 - th[:, 3] ** 2
        assert margin.min() > 0.5 * EPS_SET, margin.min()          # D_hat > 0 for every q
    assert rises[1] < 0.35 * rises[0], rises               # O(h^2) per step
    assert 0 < over[1] < 0.65 * over[0], over              # the Euler step crosses g = delta by O(h)
    e = np.abs(res["robot.q"] - res["reference.q_d"])
    assert e[res.time >= 1.0].max() < 0.05 * e.max()      # e -> 0 after the transient


def test_update_with_the_sign_flipped_diverges():
    assert_flipped_update_diverges("middleton_goodwin", 2.0)


def test_cosimulation_converges_to_the_monolithic_solution():
    """q, q', theta_hat, Z, tau_f in one ODE, written from eqs. 72-80 with the independent model and
    the projection of Krstic, Kanellakopoulos & Kokotovic (1995, App. E)."""
    ref, T = trajectory("ex92"), 0.3     # past the projection's activation and the error peak

    def rhs(t, z):
        q, dq, th, Z, tf = z[:2], z[2:4], z[4:8], z[8:16].reshape(2, 4), z[16:18]
        q_d, dq_d, ddq_d = ref(t)
        a = ddq_d - KV * (dq - dq_d) - KP * (q - q_d)
        Yf, dZ = filtered_regressor_rates(q, dq, Z, W)
        eps = Yf @ th - tf
        dth = -GAIN_92 * (Yf.T @ eps)
        g, dg = g_set(th)
        if g > 0 and dg @ dth > 0:
            Gdg = GAIN_92 * dg
            dth = dth - min(1.0, g / DELTA) * Gdg * (dg @ dth) / (dg @ Gdg)
        Dh, Ch = D_C(th, q, dq)
        dDh = Ch + Ch.T + D_C(dth, q, dq)[0]
        tau = Y(q, dq, dq, a) @ th + (Yf @ dth - dDh @ np.linalg.solve(Dh, eps)) / W   # (79, 80)
        return np.concatenate([dq, forward(A_TRUE, q, dq, tau), dth, dZ.ravel(), W * (tau - tf)])

    sol = solve(rhs, np.concatenate([np.zeros(4), THETA0, np.zeros(10)]), T)
    assert_converges_to_monolithic("middleton_goodwin", sol, ref, T, (1e-3, 5e-4, 2.5e-4), 0.05)


def test_parameters_are_checked():
    with pytest.raises(ValueError, match="outside the projection set"):
        MiddletonGoodwin("c", MiddletonGoodwin.Params(theta_hat0=np.ones(4)))
    with pytest.raises(ValueError, match="update_period = 1"):
        MiddletonGoodwin("c", MiddletonGoodwin.Params(update_period=5))
    with pytest.raises(ValueError, match="w must be > 0"):
        MiddletonGoodwin("c", MiddletonGoodwin.Params(w=0.0))
    assert MiddletonGoodwin("c").initial_state().size == 4 + 8 + 2      # theta_hat, Z, tau_f


def test_the_compiled_twin_is_the_python_law_inside_outside_and_on_the_projection_boundary():
    """At random instants with kappa > 0 and theta_hat drawn about the set's boundary g = 0, so that
    the projection (g > 0 and theta_hat' pointing outwards) acts at some and not at others."""
    b = MiddletonGoodwin("controller", MiddletonGoodwin.Params(kappa=1e-4))
    rng = np.random.default_rng(5)
    projected = []
    for _ in range(24):
        u = tuple(rng.uniform(-2, 2, p.size) for p in b.inputs)
        x = b._initial_x(b.signals(0.0, u)) + rng.uniform(-0.5, 0.5, 14)
        a1, a2, phi = rng.uniform(2.5, 3.5), rng.uniform(0.8, 1.2), rng.uniform(0, 2 * math.pi)
        rad = math.sqrt(max(a2 * (a1 - a2) - EPS_SET, 0.0)) * (1 + rng.uniform(-0.01, 0.01))
        x[:4] = a1, a2, rad * math.cos(phi), rad * math.sin(phi)
        t = float(rng.uniform(0, 5))
        assert_twin_equals_python_at(b, t, x, u)
        L = b.law(t, b.signals(t, u), x[:4])
        projected.append(not np.allclose(b.derivative(t, x, u)[:4], b.Gamma_inv @ L.rho, rtol=1e-9))
    assert 0 < sum(projected) < len(projected), projected


def test_the_compiled_twin_runs_the_normalised_gradient_as_the_python_law():
    res = assert_twin_runs_as_python("middleton_goodwin", 1.0, controller_kappa=1e-4)
    assert res.status == "completed"


def test_a_divergent_gain_diverges_alike_compiled_and_in_python():
    """Gamma^-1 1000 times the default: tau exceeds its bound within 10 ms, the same step and
    message with the twin (which hands an instant of a non-finite D_hat to the Python law) as
    with the Python law."""
    res = assert_twin_runs_as_python("middleton_goodwin", 0.1, controller_Gamma_inv=list(1000 * GAIN_92))
    assert res.status == "diverged" and "controller.tau exceeds" in res.message


@pytest.mark.parametrize("model", ["puma560", "puma560_motors"])
def test_the_compiled_twin_is_the_python_law_on_the_puma(model):
    """A serial arm in base parameters: gravity in Y_D, Y_Ddot by the central difference, the
    Christoffel C of the arm's kernels, D_hat^-1 eps for n = 6, no projection."""
    b = MiddletonGoodwin("controller", MiddletonGoodwin.Params(model=model, kappa=1e-4))
    assert b.kernel_refusal() is None
    assert_twin_equals_python_near_start(b, seed=4)


def test_the_compiled_twin_runs_the_puma_with_its_motors_as_the_python_law():
    assert assert_twin_runs_as_python("middleton_goodwin", 0.3, puma=True).status == "completed"
