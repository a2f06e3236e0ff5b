"""A law's compiled twin (controllers/kernels/) against its Python law: at one instant of chosen
states or at random ones, and along a closed-loop run, where both must end alike (status,
message) and agree to rounding. test_kernels.py checks every twin's defaults; the laws' own tests
their other configurations."""

from __future__ import annotations

import cosim
import numpy as np

from controllers import _kernel
from controllers.base import AdaptiveController
from cosim.errors import DivergedError
from cosim.benchmark import SCENARIOS, _read, law_case
from family_runs import run

PUMA = SCENARIOS / "puma560_motors.toml"


def puma_run(law: str, t_end: float, compiled: bool = True):
    """The law with its defaults on the Puma 560 with its motors, as ``cosim benchmark --robot
    puma560`` runs it (condition "motors")."""
    ov = law_case(law, _read(PUMA), "puma560")
    ov["controller.params"] = dict(ov["controller.params"], compiled=compiled)
    return cosim.run(PUMA, t_end=t_end, log=False, overrides=ov)


def assert_twin_equals_python_at(block, t: float, x: np.ndarray, u: tuple, tol: float = 1e-12) -> bool:
    """Outputs and state rates of the twin and of the Python law at (t, x, u), to ``tol``; or,
    where the Python law stops (a D not positive definite: DivergedError), a non-zero return of
    the twin, which hands the instant to it. Returns whether the instant was computed."""
    if isinstance(block, AdaptiveController) and block._layout:
        block.state.bind(x)
    got, dx, rc = _kernel.evaluate(block, t, x, u)
    try:
        want = block.output(t, x, u)
        dx_want = block.derivative(t, x, u) if x.size else np.zeros(0)
    except DivergedError:
        assert rc != 0, "the Python law stops here, the twin did not"
        return False
    assert rc == 0
    for port, w, g in zip(block.outputs, want, got):
        np.testing.assert_allclose(g, w, rtol=tol, atol=tol * (1 + np.abs(w).max()), err_msg=port.name)
    np.testing.assert_allclose(dx, dx_want, rtol=tol, atol=tol * (1 + np.abs(dx_want).max(initial=0)))
    return True


def assert_twin_equals_python(block, seed: int = 7, instants: int = 20) -> None:
    """At random inputs in [-2, 2], times, and states (the law's start from those inputs,
    perturbed by up to 0.5, extra states too)."""
    rng = np.random.default_rng(seed)
    done = 0
    for _ in range(instants):
        u = tuple(rng.uniform(-2, 2, p.size) for p in block.inputs)
        x = np.asarray(block._initial_x(block.signals(0.0, u)) if isinstance(block, AdaptiveController)
                       else block.initial_state(), float)
        done += assert_twin_equals_python_at(block, float(rng.uniform(0, 5)), x + rng.uniform(-0.5, 0.5, x.size), u)
    assert done >= instants // 2, f"only {done} of {instants} instants computed (the others stop the Python law)"


def assert_twin_equals_python_near_start(block, seed: int, instants: int = 4, spread: float = 0.1) -> None:
    """At random inputs in [-1, 1], with the states the first measurements give (the filters',
    F^-1, theta_hat(0)) perturbed by up to ``spread``."""
    rng = np.random.default_rng(seed)
    for _ in range(instants):
        u = tuple(rng.uniform(-1, 1, p.size) for p in block.inputs)
        x = block._initial_x(block.signals(0.0, u))
        assert_twin_equals_python_at(block, 0.3, x + rng.uniform(-spread, spread, x.size), u)


def assert_twin_runs_as_python(law: str, t_end: float, *, puma: bool = False, **overrides):
    """The law's scenario (``family_runs.run``; ``puma``: :func:`puma_run`) with its twin and with
    the Python law: the same end and the same signals to 1e-9 of their range. Returns the compiled
    run."""
    seen, real = [], _kernel.bind
    _kernel.bind = lambda block, spec: seen.append(real(block, spec)) or seen[-1]
    try:
        fast = puma_run(law, t_end) if puma else run(law, t_end, **overrides)
    finally:
        _kernel.bind = real
    assert seen == [None], f"the twin did not run: {seen}"
    slow = puma_run(law, t_end, compiled=False) if puma else run(law, t_end, controller_compiled=False, **overrides)
    assert fast.status == slow.status and fast.message == slow.message, (fast.message, slow.message)
    for port in [k for k in slow.signals if k.startswith(("controller.", "robot."))]:
        w, g = slow[port], fast[port]
        assert g.shape == w.shape, port
        if slow.status != "completed":   # up to the blow-up, which amplifies rounding without bound
            keep = np.all(np.abs(w.reshape(len(w), -1)) < 1e6, axis=1)
            w, g = w[keep], g[keep]
        np.testing.assert_allclose(g, w, rtol=0, atol=1e-9 * (1 + np.abs(w).max()), err_msg=port)
    return fast
