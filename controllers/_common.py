"""What the controllers share: the robot model, the ports, gain checks."""

from __future__ import annotations

import numpy as np

from cosim.block import Port
from cosim.robots.catalog import dynamics_model


def tracking_inputs(n: int) -> tuple[Port, ...]:
    return (Port("q", n, "rad"), Port("dq", n, "rad/s"),
            Port("q_d", n, "rad"), Port("dq_d", n, "rad/s"), Port("ddq_d", n, "rad/s2"))


def square(name: str, M: np.ndarray, n: int, *, positive: bool = True) -> np.ndarray:
    """Check a gain matrix: n x n, symmetric positive definite when ``positive``."""
    if M.shape != (n, n):
        raise ValueError(f"{name} must be {n} x {n} (or a list of {n} diagonal entries), got shape {M.shape}")
    if positive:
        if not np.allclose(M, M.T):
            raise ValueError(f"{name} must be symmetric")
        if np.linalg.eigvalsh(M).min() <= 0:
            raise ValueError(f"{name} must be positive definite")
    return M


def diagonal(M: np.ndarray) -> np.ndarray | None:
    """The diagonal of M if M is diagonal (then gains act elementwise, cheaper than a matmul)."""
    d = np.diag(M).copy()
    return d if np.array_equal(M, np.diag(d)) else None


def model(name: str):
    return dynamics_model(name)
