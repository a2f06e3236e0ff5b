"""What a controller or a plant needs from a robot: the protocol every dynamics model follows.

A model gives the terms of eq. 17, D(q) q'' + C(q, q') q' + g(q) = tau, with C built from the
Christoffel symbols (eq. 18) so that dD/dt - 2C is skew-symmetric (Property 4), and the regressor
of Property 3 in the form of eq. 96: Y(q, q', v, a) theta = D(q) a + C(q, q') v + g(q).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class DynamicsModel(Protocol):
    name: str
    n: int                          # joints
    theta: np.ndarray               # true parameters, shape (p,)
    param_names: tuple[str, ...]    # one name per entry of theta

    def inertia(self, q: np.ndarray) -> np.ndarray: ...                       # D(q), (n, n)
    def coriolis(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray: ...     # C(q, dq), (n, n)
    def gravity(self, q: np.ndarray) -> np.ndarray: ...                       # g(q), (n,)
    def inverse_dynamics(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray: ...
    def torque(self, q: np.ndarray, dq: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray: ...
    # ^ D(q) a + C(q, dq) v + g(q) = Y(q, dq, v, a) theta without forming Y (every method also takes theta=)
    def kinetic_energy(self, q: np.ndarray, dq: np.ndarray) -> float: ...     # 1/2 dq^T D(q) dq
    def regressor(self, q: np.ndarray, dq: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray: ...
    def link_points(self, q: np.ndarray) -> np.ndarray: ...
    """Positions of the base, each joint and the tool tip for a batch q (N, n) -> (N, n + 1, 3)."""
