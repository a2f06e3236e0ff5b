"""The controller bases (controllers/base.py): gains, named inputs, states, the update pipeline."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.base import AdaptiveController, Law, TrackingController, resolve_gain
from controllers.slotine_li import SlotineLi
from cosim import registry
from cosim.params import Gain

LAWS = [n for n in registry.names() if issubclass(registry.get(n), TrackingController)]


def test_gain_forms_scalar_diagonal_matrix():
    np.testing.assert_array_equal(resolve_gain("K", np.array(3.0), 2, "x"), 3 * np.eye(2))
    np.testing.assert_array_equal(resolve_gain("K", np.array([1.0, 2.0]), 2, "x"), np.diag([1.0, 2.0]))
    M = np.array([[2.0, 0.5], [0.5, 1.0]])
    np.testing.assert_array_equal(resolve_gain("K", M, 2, "x"), M)


@pytest.mark.parametrize("value, needle", [
    (np.array([1.0, 2.0, 3.0]), "K_p has 3 entries but the model puma560 has 6 joints"),
    (np.eye(3), "K_p is 3 x 3 but the model puma560 has 6 joints"),
    (np.array([[1.0, 2.0], [0.0, 1.0]]), "must be symmetric"),
    (np.array(-1.0), "K_p must be positive definite"),
    (np.array(0.0), "K_p must be positive definite"),
])
def test_gain_errors_name_the_gain_and_the_model(value, needle):
    with pytest.raises(ValueError, match=needle.replace("(", r"\(")):
        n = 6 if "puma" in needle else 2
        resolve_gain("K_p", value if value.ndim != 2 or value.shape[0] != 2 else value, n,
                     "the model puma560 has 6 joints" if n == 6 else "x")


@pytest.mark.parametrize("name", LAWS)
def test_every_law_runs_on_the_puma_without_gains(name):
    """Default gains are scalars, broadcast to any model size."""
    cls = registry.get(name)
    b = cls("c", cls.Params(model="puma560"))
    sizes = {p.name: p.size for p in b.inputs}
    assert sizes["q"] == sizes["q_d"] == 6 and b.out_port("tau").size == 6
    b.comm_step = 1e-3
    b.bind([None] * (len(b.inputs) + len(b.outputs)), range(len(b.inputs)),
           range(len(b.inputs), len(b.inputs) + len(b.outputs)))
    b.start(0.0)
    rng = np.random.default_rng(0)
    b._vals[:len(b.inputs)] = [rng.normal(size=p.size) * 0.1 for p in b.inputs]
    b.io(0.0)
    b.advance(0.0, 1e-3)
    tau = b._vals[len(b.inputs)]
    assert tau.shape == (6,) and np.all(np.isfinite(tau))


@pytest.mark.parametrize("name", LAWS)
def test_every_law_documents_its_equations_and_measurements(name):
    cls = registry.get(name)
    doc = (__import__(cls.__module__, fromlist=["x"]).__doc__ or "")
    assert "eq" in doc and any(ch.isdigit() for ch in doc), name
    assert set(cls.measures) <= {"q", "dq", "ddq"} and {"q", "dq"} <= set(cls.measures)


class Toy(AdaptiveController):
    """theta_hat' = Gamma^-1 rho with rho a constant (set by the test), and one extra state z' = 1."""

    class Params(AdaptiveController.Params):
        K: Gain = 1.0

    rho = np.zeros(4)

    def initial_states(self, s):
        return {"z": s.q.copy(), "M": np.eye(2)}

    def law(self, t, s, theta_hat):
        return Law(tau=s.e + self.state.z, rho=self.rho, err=s.de, dx={"z": np.ones(2), "M": -np.eye(2)})


def run_toy(steps=3, h=0.1, **params):
    b = Toy("toy", Toy.Params(Gamma_inv=np.array([1.0, 2.0, 3.0, 4.0]), **params))
    b.comm_step = h
    n_in = len(b.inputs)
    b.bind([None] * (n_in + 3), range(n_in), range(n_in, n_in + 3))
    b.start(0.0)
    b._vals[:n_in] = [np.array([1.0, 2.0]), np.array([0.0, 0.5]), np.zeros(2), np.zeros(2), np.zeros(2)]
    out = []
    for k in range(steps):
        b.io(k * h)
        out.append(b._vals[n_in:n_in + 3])
        b.advance(k * h, h)
    return b, out


def test_extra_states_start_from_the_first_measurements_and_advance_by_name():
    b, out = run_toy(steps=3, h=0.1)
    np.testing.assert_allclose(out[0][0], [2.0, 4.0])                 # e + z(0), z(0) = q(0)
    np.testing.assert_allclose(out[2][0], [2.0 + 0.2, 4.0 + 0.2])     # z' = 1
    assert b.state.M.shape == (2, 2)                                 # a matrix state keeps its shape
    np.testing.assert_allclose(b.x[6:].reshape(2, 2), (1 - 0.3) * np.eye(2))


def test_update_is_gamma_inv_rho_and_the_box_stops_it():
    Toy.rho = np.array([1.0, -1.0, 1.0, 0.0])
    b, out = run_toy(steps=4, h=0.1, theta_min=np.array([-1.0, -0.15, -1.0, -1.0]),
                     theta_max=np.array([0.25, 1.0, 1.0, 1.0]))
    th = b.x[:4]
    np.testing.assert_allclose(th, [0.25, -0.15, 1.0, 0.0])   # rates 1, -2, 3 stopped at the faces


def test_dead_zone_scales_the_update_continuously():
    Toy.rho = np.array([1.0, 0.0, 0.0, 0.0])
    b, _ = run_toy(steps=1, h=0.1, dead_zone=0.25)               # |err| = |de| = 0.5: scaled by 1/2
    np.testing.assert_allclose(b.x[:4], [0.05, 0, 0, 0])
    b, _ = run_toy(steps=1, h=0.1, dead_zone=0.6)                # inside the zone: no update
    np.testing.assert_allclose(b.x[:4], 0.0)


def test_sigma_pulls_towards_theta_c_and_switching_sigma_only_beyond_M0():
    Toy.rho = np.zeros(4)
    th0 = np.array([2.0, 0.0, 0.0, 0.0])
    b, _ = run_toy(steps=1, h=0.1, sigma=0.5, theta_hat0=th0, theta_c=np.array([1.0, 0, 0, 0]))
    np.testing.assert_allclose(b.x[0], 2.0 - 0.1 * 1.0 * 0.5 * (2.0 - 1.0))
    b, _ = run_toy(steps=1, h=0.1, sigma0=0.5, M0=4.0, theta_hat0=th0)
    np.testing.assert_allclose(b.x[0], 2.0)                          # |theta_hat| < M0: untouched
    b, _ = run_toy(steps=1, h=0.1, sigma0=0.5, M0=1.0, theta_hat0=th0)
    np.testing.assert_allclose(b.x[0], 2.0 - 0.1 * 0.5 * 2.0)        # beyond 2 M0: full sigma0


def test_update_period_updates_every_m_steps_with_m_h():
    Toy.rho = np.array([1.0, 0.0, 0.0, 0.0])
    b, out = run_toy(steps=5, h=0.1, update_period=2)
    th = [o[1][0] for o in out]
    np.testing.assert_allclose(th, [0.0, 0.2, 0.2, 0.4, 0.4])


def test_convex_projection_never_increases_the_lyapunov_rate():
    """theta_tilde^T Gamma (Proj(rate) - rate) <= 0 whenever theta lies in the set (Krstic et al.,
    App. E): the parameter part of every V keeps its sign under projection."""
    rng = np.random.default_rng(4)

    class Ball(SlotineLi):
        def constraint(self, th):      # |theta - c|^2 <= R^2, with the true theta inside
            d = th - self.theta
            return float(d.dot(d) - 0.5), 2 * d

    b = Ball("c", Ball.Params(Gamma_inv=np.array([0.03, 0.05, 0.1, 0.3])))
    for _ in range(200):
        th = b.theta + rng.normal(size=4)
        rho = rng.normal(size=4) * 3
        L = Law(tau=np.zeros(2), rho=rho)
        proj = b.rate_of(th, L)
        raw = b.Gamma_inv.dot(rho)
        assert (th - b.theta).dot(b.Gamma.dot(proj - raw)) <= 1e-12
        g, dg = b.constraint(th)
        if g >= b.projection_delta:
            assert dg.dot(proj) <= 1e-9        # on and beyond the layer: never outwards


@pytest.mark.parametrize("field, value, needle", [
    ("update_period", 0, "update_period must be a positive integer"),
    ("theta_min", np.array([1.0, 0, 0, 0]), "theta_min must not exceed theta_max"),
    ("theta_hat0", np.array([5.0, 0, 0, 0]), "theta_hat0 lies outside"),
    ("sigma0", 0.5, "M0 must be given"),
    ("theta_hat0", np.zeros(3), "theta_hat0 has 3 entries but the model slotine_li_2link has 4 parameters"),
])
def test_bad_update_parameters(field, value, needle):
    kw = {field: value}
    if field in ("theta_min", "theta_hat0") and needle != "theta_hat0 has 3 entries but the model slotine_li_2link has 4 parameters":
        kw.setdefault("theta_max", np.array([0.5, 1, 1, 1]))
    with pytest.raises(ValueError, match=needle):
        SlotineLi("c", SlotineLi.Params(**kw))


ADAPTIVE = [n for n in LAWS if issubclass(registry.get(n), AdaptiveController)]


@pytest.mark.parametrize("name", ADAPTIVE)
def test_the_step_caches_change_no_number(name):
    """The update reuses the law evaluated for the outputs at the same instant, and theta_hat'
    computed during the law (middleton_goodwin); a block that evaluates everything afresh at
    every call gives the same outputs and states, bit for bit."""
    cls = registry.get(name)
    cached, fresh = cls("c", cls.Params()), cls("c", cls.Params())
    fresh.rate_of = lambda th, L: fresh._rate(th, L, fresh.adaptation_gain())   # no theta_hat' cache
    h, n_in = 1e-3, len(cached.inputs)
    for b in (cached, fresh):
        b.comm_step = h
        b.bind([None] * (n_in + 3), range(n_in), range(n_in, n_in + 3))
        b.start(0.0)
    for k in range(30):
        t = k * h
        u = [0.2 * np.array([np.sin(3 * t + 0.1 * j), np.cos(2 * t + 0.1 * j)]) for j in range(n_in)]
        for b in (cached, fresh):
            b._vals[:n_in] = u
            b.io(t)
        fresh._law_cache = None                                                    # no law cache
        for a, b in zip(cached._vals[n_in:], fresh._vals[n_in:]):
            np.testing.assert_array_equal(a, b)
        for b in (cached, fresh):
            b.advance(t, h)
        np.testing.assert_array_equal(cached.x, fresh.x)


def test_a_derivative_for_an_undeclared_state_is_named():
    class Stray(SlotineLi):
        def law(self, t, s, theta_hat):
            return super().law(t, s, theta_hat)._replace(dx={"w": np.ones(2)})

    b = Stray("c", Stray.Params())
    b.comm_step = 1e-3
    b.bind([None] * 8, range(5), range(5, 8))
    b.start(0.0)
    b._vals[:5] = [np.zeros(2)] * 5
    b.io(0.0)
    with pytest.raises(KeyError, match=r"dx for \['w'\], which initial_states does not declare"):
        b.advance(0.0, 1e-3)


def test_rollback_restores_the_update_counter():
    """The master's rollback (get_state/set_state) with update_period = 3: steps taken again from
    a saved state give what they gave the first time, the periodic update on the same steps."""
    cls = registry.get("slotine_li")
    b = cls("c", cls.Params(update_period=3))
    h, n_in = 1e-3, len(b.inputs)
    b.comm_step = h
    b.bind([None] * (n_in + 3), range(n_in), range(n_in, n_in + 3))
    b.start(0.0)

    def step(k):
        t = k * h
        b._vals[:n_in] = [0.2 * np.array([np.sin(3 * t + 0.1 * j), np.cos(2 * t)]) for j in range(n_in)]
        b.io(t)
        b.advance(t, h)
        return b.x.copy()

    for k in range(4):
        step(k)
    saved = b.get_state()
    first = [step(k) for k in range(4, 9)]   # 5 steps: not a multiple of the period
    b.set_state(saved)
    again = [step(k) for k in range(4, 9)]
    np.testing.assert_array_equal(np.array(first), np.array(again))
    changed = [not np.array_equal(a[:b.p], c[:b.p]) for a, c in zip(first, first[1:])]
    assert changed == [False, True, False, False]   # theta_hat moves at step 6 only
