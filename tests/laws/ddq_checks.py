"""Checks shared by the tests of the laws that measure ddq (tutorial eqs. 42-71: craig, spong_ortega,
amestegui): each compares a co-simulated scenario with the loops of ddq_loops.py."""

from __future__ import annotations

import numpy as np

from cosim.registry import get, register
from ddq_loops import diverged_at, sampled
from family_runs import run
from twin_checks import assert_twin_equals_python_at, assert_twin_runs_as_python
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
    [-2, 2], theta_hat within ``spread`` of theta relatively), to 1e-11, or handing the instant to
    the Python law where that stops. Returns how many instants each way."""
    cls = get(name)
    b = cls("controller", cls.Params(**params))
    done = [assert_twin_equals_python_at(b, 1.0, b.theta * (1 + rng.uniform(-spread, spread, b.p)),
                                         tuple(rng.uniform(-2, 2, p.size) for p in b.inputs), tol=1e-11)
            for _ in range(draws)]
    return sum(done), draws - sum(done)


def assert_twin_stops_as_the_python_law(law, t_end, what, **overrides):
    """A run that stops in the law (a D not positive definite) stops alike with the compiled twin
    (which hands that instant to the Python law) and without it: the same status and message.
    Returns the compiled run."""
    fast = assert_twin_runs_as_python(law, t_end, **overrides)
    assert fast.status == "diverged" and what in fast.message, fast.message
    return fast
