"""The closed loops of the three laws that measure the joint acceleration (tutorial eqs. 42-71),
written from the equations, independently of cosim: the monolithic continuous-time loop (true
q'', the controller's estimate integrated with the arm) for scipy, and the sampled loop the
master runs (torque held over each step, q'' one step old, forward-Euler update) with the arm
integrated by scipy between steps.

Gains per joint: K_p, K_v, lambda_P scalars; Gamma^-1 a diagonal (the vector G). theta is
the arm's a1..a4 (A_TRUE); theta0 the laws' prior.
"""

from __future__ import annotations

import math
import re

import numpy as np
from scipy.integrate import solve_ivp

from twolink_reference import A_TRUE, D_C, Y, forward, trajectory


def _outer(ref, t, q, dq, K_p, K_v):
    q_d, dq_d, ddq_d = ref(t)
    e, de = q - q_d, dq - dq_d
    return e, de, ddq_d - K_v * de - K_p * e                 # a (38, 40)


def projected(rate, th, G, epsilon, delta):
    """Krstic et al. (1995, App. E) projection onto a2 (a1 - a2) >= a3^2 + a4^2 + epsilon."""
    b = 2 * th[1] - th[0]
    R = math.sqrt(b * b + 4 * (th[2] ** 2 + th[3] ** 2 + epsilon))
    g, dg = R - th[0], np.array([-b / R - 1, 2 * b / R, 4 * th[2] / R, 4 * th[3] / R])
    if g > 0 and dg @ rate > 0:
        rate = rate - min(1.0, g / delta) * G * dg * (dg @ rate) / (dg @ (G * dg))
    return rate


def craig(K_p=100.0, K_v=20.0, lam=5.0, G=(0.03, 0.05, 0.1, 0.3), epsilon=0.1, delta=0.01, project=True):
    """C2, eqs. 42-49: tau = D_hat a + C_hat q', theta_hat' = -G Y(q, q', q'')^T D_hat^-1 (e' + lam e).
    Returns (tau(t, q, dq, th), rate(t, q, dq, ddq, th)); q'' does not enter tau."""
    G = np.asarray(G, dtype=float)

    def tau(ref, t, q, dq, th, ddq=None):
        _, _, a = _outer(ref, t, q, dq, K_p, K_v)
        Dh, Ch = D_C(th, q, dq)
        return Dh @ a + Ch @ dq

    def rate(ref, t, q, dq, ddq, th):
        e, de, _ = _outer(ref, t, q, dq, K_p, K_v)
        Dh, _ = D_C(th, q, dq)
        r = -G * (Y(q, dq, dq, ddq).T @ np.linalg.solve(Dh, de + lam * e))
        return projected(r, th, G, epsilon, delta) if project else r

    def ddq_true(ref, t, q, dq, th):
        return forward(A_TRUE, q, dq, tau(ref, t, q, dq, th))
    return tau, rate, ddq_true


def spong_ortega(theta0, K_p=100.0, K_v=20.0, lam=5.0, G=(0.03, 0.05, 0.1, 0.3), sign=1.0):
    """C3, eqs. 56-60 with Delta theta_hat = theta0 - theta_hat: tau = D0 a + C0 q' - Y(q, q', q'') Delta
    theta_hat, theta_hat' = -G Y^T D0^-1 (e' + lam e) (sign=-1: the printed eq. 60)."""
    G, th0 = np.asarray(G, dtype=float), np.asarray(theta0, dtype=float)

    def tau(ref, t, q, dq, th, ddq):
        _, _, a = _outer(ref, t, q, dq, K_p, K_v)
        D0, C0 = D_C(th0, q, dq)
        return D0 @ a + C0 @ dq - Y(q, dq, dq, ddq) @ (th0 - th)

    def rate(ref, t, q, dq, ddq, th):
        e, de, _ = _outer(ref, t, q, dq, K_p, K_v)
        D0, _ = D_C(th0, q, dq)
        return -sign * G * (Y(q, dq, dq, ddq).T @ np.linalg.solve(D0, de + lam * e))

    def ddq_true(ref, t, q, dq, th):
        # (D + D(q; Delta theta_hat)) q'' = D0 a + (C0 - C(Delta theta_hat) - C) q'
        _, _, a = _outer(ref, t, q, dq, K_p, K_v)
        D, C = D_C(A_TRUE, q, dq)
        Dd, Cd = D_C(th0 - th, q, dq)
        D0, C0 = D_C(th0, q, dq)
        return np.linalg.solve(D + Dd, D0 @ a + (C0 - Cd - C) @ dq)
    return tau, rate, ddq_true


def amestegui(theta0, K_p=100.0, K_v=20.0, G=(0.03, 0.05, 0.1, 0.3), sign=1.0):
    """C4, eqs. 62-66 with Delta theta_hat = theta_hat - theta0: tau = D0 a + C0 q' + Y(q, q', q'') Delta
    theta_hat, eps = D0 (a - q''), theta_hat' = G Y^T eps."""
    G, th0 = np.asarray(G, dtype=float), np.asarray(theta0, dtype=float)

    def tau(ref, t, q, dq, th, ddq):
        _, _, a = _outer(ref, t, q, dq, K_p, K_v)
        D0, C0 = D_C(th0, q, dq)
        return D0 @ a + C0 @ dq + Y(q, dq, dq, ddq) @ (th - th0)

    def rate(ref, t, q, dq, ddq, th):
        _, _, a = _outer(ref, t, q, dq, K_p, K_v)
        D0, _ = D_C(th0, q, dq)
        return sign * G * (Y(q, dq, dq, ddq).T @ (D0 @ (a - ddq)))

    def ddq_true(ref, t, q, dq, th):
        # (D - D(q; Delta theta_hat)) q'' = D0 a + (C0 + C(Delta theta_hat) - C) q'
        _, _, a = _outer(ref, t, q, dq, K_p, K_v)
        D, C = D_C(A_TRUE, q, dq)
        Dd, Cd = D_C(th - th0, q, dq)
        D0, C0 = D_C(th0, q, dq)
        return np.linalg.solve(D - Dd, D0 @ a + (C0 + Cd - C) @ dq)
    return tau, rate, ddq_true


def continuous(loop, th0, t_end, traj="ex92", **kw):
    """The monolithic loop with the true q'' (the algebraic loop solved), DOP853; z = (q, dq, th)."""
    _, rate, ddq_true = loop
    ref = trajectory(traj)

    def rhs(t, z):
        q, dq, th = z[:2], z[2:4], z[4:]
        ddq = ddq_true(ref, t, q, dq, th)
        return np.concatenate([dq, ddq, rate(ref, t, q, dq, ddq, th)])
    sol = solve_ivp(rhs, (0.0, t_end), np.concatenate([np.zeros(4), th0]), method="DOP853",
                    rtol=1e-10, atol=1e-11, dense_output=True, **kw)
    return sol


def _rk4(q, dq, tau, t0, h, n):
    """The arm over [t0, t0 + h] with tau held: n classical RK4 substeps."""
    x, dt = np.concatenate([q, dq]), h / n
    f = lambda x: np.concatenate([x[2:], forward(A_TRUE, x[:2], x[2:], tau)])  # noqa: E731
    for _ in range(n):
        k1 = f(x)
        k2 = f(x + 0.5 * dt * k1)
        k3 = f(x + 0.5 * dt * k2)
        k4 = f(x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x[:2], x[2:]


def sampled(loop, th0, t_end, h, traj="ex92", limit=1e6, substeps=2):
    """The loop as the master runs it: at t_k the controller reads q_k, q'_k and the arm's
    q''_k = forward(q_k, q'_k, tau_{k-1}), holds tau_k over [t_k, t_k + h] and steps theta_hat by
    forward Euler; the arm by RK4. At t0 the master's initialization has already set the arm's
    input to the law's first torque (computed with q'' = 0 read), so q''_0 answers that torque.
    Returns (t, q, th, t at which |tau| first exceeds ``limit``, or None)."""
    tau_f, rate, _ = loop
    ref = trajectory(traj)
    q, dq, th = np.zeros(2), np.zeros(2), np.array(th0, dtype=float)
    tau = tau_f(ref, 0.0, q, dq, th, np.zeros(2))
    T, Q, TH = [0.0], [q], [th]
    for k in range(int(round(t_end / h))):
        t = k * h
        ddq = forward(A_TRUE, q, dq, tau)
        tau = tau_f(ref, t, q, dq, th, ddq)
        if not np.all(np.isfinite(tau)) or np.abs(tau).max() > limit:
            return np.array(T), np.array(Q), np.array(TH), t
        th = th + h * rate(ref, t, q, dq, ddq, th)
        q, dq = _rk4(q, dq, tau, t, h, substeps)
        T.append(t + h); Q.append(q); TH.append(th)
    return np.array(T), np.array(Q), np.array(TH), None


def diverged_at(res):
    """The time in a diverged run's message ("diverged at t = 0.067 s: ...")."""
    m = re.search(r"diverged at t = ([0-9.eE+-]+) s", res.message or "")
    assert res.status == "diverged" and m, (res.status, res.message)
    return float(m.group(1))


def first_unstable_time(sol, th0, t_end, n=2001):
    """The first time the fixed-point iteration q''_{k+1} = M q''_k + ... of the sampled loop
    (M = D^-1 D(q; theta_hat - theta0), the same for C3 and C4) has spectral radius >= 1 along
    the continuous solution ``sol`` (None: never before t_end)."""
    for t in np.linspace(0.0, t_end, n):
        z = sol.sol(t)
        D, _ = D_C(A_TRUE, z[:2], z[2:4])
        Dd, _ = D_C(z[4:] - np.asarray(th0), z[:2], z[2:4])
        if np.abs(np.linalg.eigvals(np.linalg.solve(D, Dd))).max() >= 1.0:
            return t
    return None
