"""Regenerate reference_puma560.csv: the Puma 560 under a sampled-and-held open-loop torque.

Independent of the C code: the numpy Lagrangian of ``cosim.robots.LagrangeReference`` (D from
the link Jacobians, C from the analytic dD/dq, g from the potential energy) solved with scipy's
DOP853 (rtol 1e-11, atol 1e-13), one solve per hold interval so that the jumps of the input fall
on interval ends.

The input (any robot, n joints, :func:`torque`): gravity compensation at the start pose plus a
sinusoidal acceleration demand scaled by the diagonal of D(q0),

    tau(t) = g(q0) + D_ii(q0) * 2 sin(2 pi t + i)  rad/s^2,   i = 0 .. n-1   (N.m)

sampled every H = 0.01 s and held (what a master with communication step 0.01 s feeds the FMU),
from q0 = Q0 (below; the first n entries), dq0 = 0, with the description's gravity.

    python fmus/serial_arm/make_reference.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

H = 0.01          # hold interval of the input (the communication step of the test)
T_END = 0.5
ROBOT = "puma560"
Q0 = np.array([0.3, -0.4, 0.5, 0.2, -0.6, 0.1])


def reference_model(robot: str = ROBOT):
    from cosim.robots import LagrangeReference, load
    return LagrangeReference(load(robot).description)


def torque(model, t, q0) -> np.ndarray:
    """The open-loop input before sampling, rows for each t."""
    t = np.atleast_1d(np.asarray(t, float))
    n = model.n
    g0 = model.gravity(q0)
    d0 = np.diag(model.inertia(q0))
    return g0 + d0 * 2.0 * np.sin(2.0 * np.pi * t[:, None] + np.arange(n))


def solve(model=None, t_end: float = T_END, hold: float = H, q0=None, dq0=None) -> np.ndarray:
    """Rows (t, q_1..q_n, dq_1..dq_n) at the hold instants t_k = k * hold."""
    model = model or reference_model()
    n = model.n
    q0 = Q0[:n] if q0 is None else np.asarray(q0, float)
    x = np.concatenate([q0, np.zeros(n) if dq0 is None else np.asarray(dq0, float)])
    u_all = torque(model, np.arange(round(t_end / hold)) * hold, q0)
    rows = [np.concatenate([[0.0], x])]
    for k, u in enumerate(u_all):
        t0, t1 = k * hold, (k + 1) * hold
        sol = solve_ivp(lambda t, y: np.concatenate([y[n:], model.forward_dynamics(y[:n], y[n:], u)]),
                        (t0, t1), x, method="DOP853", rtol=1e-11, atol=1e-13)
        x = sol.y[:, -1]
        rows.append(np.concatenate([[t1], x]))
    return np.array(rows)


def main() -> None:
    model = reference_model()
    rows = solve(model)
    n = model.n
    header = ",".join(["time"] + [f"q[{i}]" for i in range(1, n + 1)]
                      + [f"dq[{i}]" for i in range(1, n + 1)])
    out = Path(__file__).with_name(f"reference_{ROBOT}.csv")
    np.savetxt(out, rows, delimiter=",", header=header, comments="", fmt="%.17g")
    print(f"wrote {out} ({len(rows)} rows)")


if __name__ == "__main__":
    main()
