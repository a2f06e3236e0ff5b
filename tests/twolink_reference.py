"""The Slotine & Li two-link arm and the reference trajectories, written independently of cosim.

From Slotine & Li, *Applied Nonlinear Control* (1991), Examples 9.1-9.2: horizontal plane, so
g = 0; with a = (a1, a2, a3, a4),

    D11 = a1 + 2 a3 cos q2 + 2 a4 sin q2,  D12 = D21 = a2 + a3 cos q2 + a4 sin q2,  D22 = a2
    h = a3 sin q2 - a4 cos q2,  C = [[-h dq2, -h (dq1 + dq2)], [h dq1, 0]]

Tests solve closed loops with these (scipy, tight tolerances) to compare against the
co-simulation, which uses cosim's own models: two implementations, one truth.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

# m1 = 1, l1 = 1, me = 2, delta_e = 30 deg, I1 = 0.12, lc1 = 0.5, Ie = 0.25, lce = 0.6
A_TRUE = np.array([3.34, 0.97, 1.2 * math.cos(math.radians(30)), 1.2 * math.sin(math.radians(30))])
GAIN_92 = np.array([0.03, 0.05, 0.1, 0.3])          # the adaptation gain of Example 9.2
THETA0 = np.array([2.5, 0.8, 0.7, 0.3])              # a prior 18-50 % off, D(q; THETA0) > 0 for all q


def D_C(a, q, dq):
    """D(q; a) and the Christoffel C(q, dq; a)."""
    c2, s2 = math.cos(q[1]), math.sin(q[1])
    D = np.array([[a[0] + 2 * a[2] * c2 + 2 * a[3] * s2, a[1] + a[2] * c2 + a[3] * s2],
                  [a[1] + a[2] * c2 + a[3] * s2, a[1]]])
    h = a[2] * s2 - a[3] * c2
    C = np.array([[-h * dq[1], -h * (dq[0] + dq[1])], [h * dq[0], 0.0]])
    return D, C


def Y(q, dq, v, acc):
    """Y(q, dq, v, acc) with Y a = D(q; a) acc + C(q, dq; a) v: column i is D_C above at the unit
    vector e_i, written out (the ODE right-hand sides call it thousands of times;
    test_closed_loop.py checks it against D_C column by column)."""
    c2, s2 = math.cos(q[1]), math.sin(q[1])
    w = dq[0] + dq[1]
    return np.array([
        [acc[0], acc[1],
         c2 * (2 * acc[0] + acc[1]) - s2 * (dq[1] * v[0] + w * v[1]),
         s2 * (2 * acc[0] + acc[1]) + c2 * (dq[1] * v[0] + w * v[1])],
        [0.0, acc[0] + acc[1], c2 * acc[0] + s2 * dq[0] * v[0], s2 * acc[0] - c2 * dq[0] * v[0]]])


def Y_Ddot(q, dq):
    """Y_Ddot(q, dq) a = D'(q, dq; a) dq, in closed form (k1 = 2 dq1 dq2 + dq2^2, k2 = dq1 dq2): the
    columns of a1, a2 vanish, a3's is -sin q2 (k1, k2), a4's cos q2 (k1, k2)."""
    k1, k2 = 2 * dq[0] * dq[1] + dq[1] ** 2, dq[0] * dq[1]
    s2, c2 = math.sin(q[1]), math.cos(q[1])
    return np.array([[0.0, 0.0, -s2 * k1, c2 * k1], [0.0, 0.0, -s2 * k2, c2 * k2]])


def filtered_regressor_rates(q, dq, Z, w):
    """The filtered regressor of Middleton & Goodwin (tutorial eq. 72), Y_f a = W[tau], W = w/(s + w):
    Y_f = w Y_D + Z with Y_D a = D(q; a) dq, and Z' = w (Y_2 - w Y_D - Z), where Y_2 a = -C^T dq + g
    (here Y(q, dq, dq, 0) - Y_Ddot). Returns (Y_f, Z')."""
    z = np.zeros(2)
    YD = Y(q, z, z, dq)
    return w * YD + Z, w * (Y(q, dq, dq, z) - Y_Ddot(q, dq) - w * YD - Z)


def slotine_li_signals(q, dq, q_d, dq_d, ddq_d, lam):
    """v = q_d' - Lambda e, a = q_d'' - Lambda e', r = q' - v (tutorial eqs. 91, 92, 100), scalar Lambda."""
    v, a = dq_d - lam * (q - q_d), ddq_d - lam * (dq - dq_d)
    return v, a, dq - v


def forward(a, q, dq, tau):
    """ddq = D^-1 (tau - C dq), the 2 x 2 solve by Cramer's rule."""
    D, C = D_C(a, q, dq)
    b = tau - C @ dq
    det = D[0, 0] * D[1, 1] - D[0, 1] * D[1, 0]
    return np.array([D[1, 1] * b[0] - D[0, 1] * b[1], D[0, 0] * b[1] - D[1, 0] * b[0]]) / det


def trajectory(name: str):
    """t -> (q_d, dq_d, ddq_d) for the trajectories the laws are tested on.

    ex92: Example 9.2, (pi/6, pi/4)(1 - cos 2 pi t); rich: two frequencies (1 and sqrt 2 Hz),
    persistently exciting; flat: joint 2 at rest (the regressor loses rank); hold: a set point.
    """
    amp = {"ex92": (math.pi / 6, math.pi / 4), "rich": (math.pi / 6, math.pi / 4),
           "flat": (math.pi / 6, 0.0), "hold": (0.0, 0.0)}[name]
    amp = np.array(amp)
    f = np.array([1.0, math.sqrt(2.0)]) if name == "rich" else np.array([1.0, 1.0])
    off = np.array([math.pi / 6, math.pi / 4]) if name == "hold" else np.zeros(2)
    w = 2 * math.pi * f

    def ref(t):
        return off + amp * (1 - np.cos(w * t)), amp * w * np.sin(w * t), amp * w * w * np.cos(w * t)
    return ref


# The same trajectories as scenario overrides of the `cosine` reference block.
TRAJECTORY_OVERRIDES = {
    "ex92": {},
    "rich": {"reference.params.frequency": [1.0, math.sqrt(2.0)]},
    "flat": {"reference.params.amplitude": [math.pi / 6, 0.0]},
    "hold": {"reference.params.amplitude": [0.0, 0.0],
             "reference.params.offset": [math.pi / 6, math.pi / 4]},
}


def solve(rhs, z0, t_end, **kw):
    """The monolithic closed loop, DOP853 at tight tolerances, with a dense solution."""
    sol = solve_ivp(rhs, (0.0, t_end), np.asarray(z0, dtype=float), method="DOP853", rtol=1e-10,
                    atol=1e-11, dense_output=True, **kw)
    assert sol.success, sol.message
    return sol


def assert_first_order(errs, *, lo=0.35, hi=0.65):
    """errs at h, h/2, h/4, ...: each halving of the step about halves the error (O(h))."""
    for a, b in zip(errs, errs[1:]):
        assert lo < b / a < hi, errs
