"""Regenerate reference.csv: the Slotine & Li arm under a sampled-and-held open-loop torque.

Independent of the C code: the equations of README.md solved with scipy's DOP853 (rtol 1e-10),
one solve per hold interval so that the jumps of the input fall on interval ends.

    python fmus/slotine_li_2link/make_reference.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

H = 0.01          # hold interval of the input (the communication step of the test)
T_END = 5.0
PARAMS = dict(m1=1.0, l1=1.0, me=2.0, delta_e=np.pi / 6, I1=0.12, lc1=0.5, Ie=0.25, lce=0.6)


def tau(t: float) -> np.ndarray:
    """The open-loop input before sampling."""
    return np.array([np.sin(t), 0.5 * np.cos(2.0 * t)])


def linear_parameters(m1, l1, me, delta_e, I1, lc1, Ie, lce) -> tuple[float, float, float, float]:
    a1 = I1 + m1 * lc1**2 + Ie + me * lce**2 + me * l1**2
    a2 = Ie + me * lce**2
    a3 = me * l1 * lce * np.cos(delta_e)
    a4 = me * l1 * lce * np.sin(delta_e)
    return a1, a2, a3, a4


def rhs(x: np.ndarray, u: np.ndarray, a: tuple[float, float, float, float]) -> np.ndarray:
    a1, a2, a3, a4 = a
    q2, dq1, dq2 = x[1], x[2], x[3]
    c, s = np.cos(q2), np.sin(q2)
    D = np.array([[a1 + 2 * a3 * c + 2 * a4 * s, a2 + a3 * c + a4 * s],
                  [a2 + a3 * c + a4 * s, a2]])
    h = a3 * s - a4 * c
    C = np.array([[-h * dq2, -h * (dq1 + dq2)], [h * dq1, 0.0]])
    ddq = np.linalg.solve(D, u - C @ x[2:])
    return np.concatenate([x[2:], ddq])


def solve(t_end: float = T_END, hold: float = H) -> np.ndarray:
    """Rows (t, q1, q2, dq1, dq2) at the hold instants t_k = k * hold."""
    a = linear_parameters(**PARAMS)
    n = round(t_end / hold)
    x = np.zeros(4)
    rows = [np.concatenate([[0.0], x])]
    for k in range(n):
        t0, t1 = k * hold, (k + 1) * hold
        u = tau(t0)
        sol = solve_ivp(lambda t, x: rhs(x, u, a), (t0, t1), x, method="DOP853",
                        rtol=1e-10, atol=1e-12)
        x = sol.y[:, -1]
        rows.append(np.concatenate([[t1], x]))
    return np.array(rows)


def main() -> None:
    out = Path(__file__).with_name("reference.csv")
    np.savetxt(out, solve(), delimiter=",", fmt="%.17g", header="time,q[1],q[2],dq[1],dq[2]",
               comments="")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
