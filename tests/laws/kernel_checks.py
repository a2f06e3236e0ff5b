"""A law block's compiled twin against its Python law at random instants (for the laws' tests)."""

from __future__ import annotations

import numpy as np

from controllers import _kernel
from controllers.base import AdaptiveController


def assert_twin_equals_python(b, seed: int = 7, instants: int = 20) -> None:
    """Outputs and state rates of the twin (``_kernel.evaluate``) and of the Python law at random
    inputs, times and states (the extra states perturbed too), to rounding."""
    rng = np.random.default_rng(seed)
    for _ in range(instants):
        u = tuple(rng.uniform(-2, 2, p.size) for p in b.inputs)
        x = np.asarray(b._initial_x(b.signals(0.0, u)) if isinstance(b, AdaptiveController)
                       else b.initial_state(), float)
        x = x + rng.uniform(-0.5, 0.5, x.size)   # states away from their start
        if isinstance(b, AdaptiveController) and b._layout:
            b.state.bind(x)
        t = float(rng.uniform(0, 5))
        want = b.output(t, x, u)
        dx_want = b.derivative(t, x, u) if x.size else np.zeros(0)
        got, dx, rc = _kernel.evaluate(b, t, x, u)
        assert rc == 0
        for p, w, g in zip(b.outputs, want, got):
            np.testing.assert_allclose(g, w, rtol=1e-12, atol=1e-12 * (1 + np.abs(w).max()), err_msg=p.name)
        np.testing.assert_allclose(dx, dx_want, rtol=1e-12, atol=1e-12 * (1 + np.abs(dx_want).max(initial=0)))
