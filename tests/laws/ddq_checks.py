"""Checks shared by the tests of the laws that measure ddq (tutorial eqs. 42-71: craig, spong_ortega,
amestegui): each compares a co-simulated scenario with the loops of ddq_loops.py."""

from __future__ import annotations

import numpy as np

from controllers import _kernel
from cosim.errors import DivergedError
from cosim.registry import get, register
from ddq_loops import diverged_at, sampled
from family_runs import run
from twolink_reference import assert_first_order, trajectory

FAST = {"components.robot.params.n_substeps": 2}


def sign_flipped(cls, name):
    """A test-only block: the law ``cls`` with its update's sign flipped (a negative control)."""

    class Flipped(cls):
        def law(self, t, s, theta_hat):
            L = super().law(t, s, theta_hat)
            return L._replace(rho=-L.rho)
    Flipped.__name__ = Flipped.__qualname__ = f"{cls.__name__}SignFlipped"
    Flipped.__doc__ = f"{cls.__name__} with theta_hat' of the opposite sign (tests only)."
    return register(name)(Flipped)


def tracking_error(sol, t0, t1, traj="ex92"):
    """max |q - q_d| of a monolithic solution over [t0, t1]."""
    ref = trajectory(traj)
    t = np.linspace(t0, t1, 51)
    return np.abs(sol.sol(t)[:2].T - np.array([ref(x)[0] for x in t])).max()


def assert_converges_to_monolithic(law, sol, steps, first_max, t_end=1.0):
    """q(t) co-simulated at the scenario's settings against the continuous loop ``sol``: O(h)."""
    errs = []
    for h in steps:
        res = run(law, t_end, h, **FAST)
        assert res.status == "completed", res.message
        errs.append(np.abs(res["robot.q"] - sol.sol(res.time)[:2].T).max())
    assert errs[0] < first_max, errs
    assert_first_order(errs)
    return errs


def divergence_times(law, loop, th0, steps, overrides, t_end=1.0, within=5e-3):
    """The times at which the co-simulation diverges at each step, checked at the first step
    against the independent sampled loop of ddq_loops (the same step within ``within``)."""
    times = [diverged_at(run(law, t_end, h, **FAST, **overrides)) for h in steps]
    _, _, _, t_ind = sampled(loop, th0, min(t_end, times[0] + 0.05), steps[0])
    assert t_ind is not None and abs(t_ind - times[0]) <= within, (t_ind, times[0])
    return times


def assert_matches_sampled_loop(law, loop, th0, h, t_end=0.5, tol=1e-9):
    """The co-simulation is the sampled loop of ddq_loops (torque held, ddq one step old, Euler
    update, the arm by the same RK4 with 2 substeps): q and theta_hat agree to rounding."""
    res = run(law, t_end, h, **FAST)
    assert res.status == "completed", res.message
    T, Q, TH, t_div = sampled(loop, th0, t_end, h)
    assert t_div is None and len(T) == len(res.time)
    assert np.abs(res["robot.q"] - Q).max() < tol
    assert np.abs(res["controller.theta_hat"] - TH).max() < tol


def assert_twin_equals_the_law(name, rng, draws=20, spread=0.05, **params):
    """The law's compiled twin against its Python law at random instants (inputs uniform in
    [-2, 2], theta_hat within ``spread`` of theta relatively): the same outputs and rates to
    rounding, or, where the Python law stops (a D not positive definite), a non-zero return that
    hands the instant to it. Returns how many instants each way."""
    cls = get(name)
    b = cls("controller", cls.Params(**params))
    ok = stopped = 0
    for _ in range(draws):
        u = tuple(rng.uniform(-2, 2, p.size) for p in b.inputs)
        x = b.theta * (1 + rng.uniform(-spread, spread, b.p))
        got, dx, rc = _kernel.evaluate(b, 1.0, x, u)
        try:
            want, dx_want = b.output(1.0, x, u), b.derivative(1.0, x, u)
        except DivergedError:
            assert rc != 0
            stopped += 1
            continue
        assert rc == 0
        for port, w, g in zip(b.outputs, want, got):
            np.testing.assert_allclose(g, w, rtol=1e-11, atol=1e-11 * (1 + np.abs(w).max()), err_msg=port.name)
        np.testing.assert_allclose(dx, dx_want, rtol=1e-11, atol=1e-11 * (1 + np.abs(dx_want).max()))
        ok += 1
    return ok, stopped


def assert_twin_stops_as_the_python_law(law, t_end, what, **overrides):
    """A run that stops in the law (a D not positive definite) stops alike with the compiled twin
    (which hands that instant to the Python law) and without it: the same status and message.
    Returns the compiled run."""
    bound, real = [], _kernel.bind

    def spy(block, spec):
        bound.append(why := real(block, spec))
        return why

    _kernel.bind = spy
    try:
        fast = run(law, t_end, **overrides)
    finally:
        _kernel.bind = real
    assert bound == [None], f"the twin did not run: {bound}"
    slow = run(law, t_end, **overrides, **{"controller.params.compiled": False})
    assert (fast.status, fast.message) == (slow.status, slow.message)
    assert fast.status == "diverged" and what in fast.message, fast.message
    return fast
