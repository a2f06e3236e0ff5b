"""The models' float forms that the laws call every step, against their plain definitions.

``torque(q, dq, v, a, theta)`` must be D(q) a + C(q, dq) v + g(q) = Y(q, dq, v, a) theta (eq. 96) and
``kinetic_energy(q, dq, theta)`` 1/2 dq^T D(q) dq, at any theta (the laws evaluate them at their
estimates and at the true parameters); for the two-link arm also against the independent
D and C of tests/twolink_reference.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from cosim.robots.catalog import dynamics_model
from tests import twolink_reference as ref

MODELS = ["slotine_li_2link", "puma560", "puma560_motors"]


@pytest.mark.parametrize("name", MODELS)
def test_torque_and_kinetic_energy_match_the_regressor_and_inertia(name):
    m = dynamics_model(name)
    rng = np.random.default_rng(7)
    theta_true = np.asarray(m.theta, dtype=float)
    for _ in range(20):
        q, dq, v, a = (rng.uniform(-2, 2, m.n) for _ in range(4))
        for theta in (theta_true, theta_true * rng.uniform(0.5, 1.5, theta_true.size)):
            Y = m.regressor(q, dq, v, a)
            np.testing.assert_allclose(m.torque(q, dq, v, a, theta), Y.dot(theta), rtol=1e-12, atol=1e-9)
            D = m.inertia(q, theta)
            assert m.kinetic_energy(q, dq, theta) == pytest.approx(0.5 * dq.dot(D.dot(dq)), rel=1e-12, abs=1e-12)
        np.testing.assert_allclose(m.inverse_dynamics(q, dq, a), m.regressor(q, dq, dq, a).dot(theta_true),
                                   rtol=1e-12, atol=1e-9)


def test_two_link_forms_against_the_independent_model():
    m = dynamics_model("slotine_li_2link")
    rng = np.random.default_rng(3)
    for _ in range(20):
        q, dq, v, a = (rng.uniform(-2, 2, 2) for _ in range(4))
        theta = ref.A_TRUE * rng.uniform(0.5, 1.5, 4)
        D, C = ref.D_C(theta, q, dq)
        np.testing.assert_allclose(m.torque(q, dq, v, a, theta), D.dot(a) + C.dot(v), rtol=1e-12, atol=1e-12)
        assert m.kinetic_energy(q, dq, theta) == pytest.approx(0.5 * dq.dot(D.dot(dq)), rel=1e-12)
