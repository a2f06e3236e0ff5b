"""Scenario overrides shared by the tests of the Slotine-Li family (C1, C6-C8, C11): a set point
with a disturbance on the arm's tau_ext port, and the trajectories of tests/twolink_reference.py."""

from __future__ import annotations

import math
from pathlib import Path

import cosim
from cosim.registry import register
import numpy as np

from twolink_reference import TRAJECTORY_OVERRIDES, assert_first_order

SCENARIOS = Path(__file__).parent.parent.parent / "scenarios"
HOLD = [math.pi / 6, math.pi / 4]
LOOP = ["robot.q -> controller.q", "robot.dq -> controller.dq", "reference.q_d -> controller.q_d",
        "reference.dq_d -> controller.dq_d", "reference.ddq_d -> controller.ddq_d",
        "controller.tau -> robot.tau"]


def run(law, t_end, step=1e-3, trajectory="ex92", **overrides):
    """The law's two-link scenario on a trajectory of twolink_reference, with overrides
    (``controller_K_p=...`` is ``controller.params.K_p``)."""
    ov = dict(TRAJECTORY_OVERRIDES[trajectory])
    for k, v in overrides.items():
        ov[k.replace("controller_", "controller.params.", 1) if k.startswith("controller_") else k] = v
    res = cosim.run(SCENARIOS / f"{law}_2link.toml", t_end=t_end, step=step, overrides=ov, log=False)
    return res


def disturbed(law, t_end, disturbance, step=1e-3, *, fmu=True, n_substeps=2, q0=HOLD, **overrides):
    """At the set point HOLD (starting there) on the serial_arm plant of the same two-link arm,
    with tau_ext from the blocks of ``disturbance``: ("constant", d), or ("sines", a1, a2, w, phase)
    for tau_ext = (a1 sin w t, a2 sin(w t + phase))."""
    ov = {("components.robot.fmu" if fmu else "components.robot.block"): "serial_arm",
          "components.robot.robot": "slotine_li_2link",
          "components.robot.params": {"q0": list(q0), "n_substeps": n_substeps}}
    if disturbance[0] == "constant":
        ov.update({"components.dist.block": "constant",
                   "components.dist.params.value": list(disturbance[1]),
                   "connections": LOOP + ["dist.y -> robot.tau_ext"]})
    else:
        _, a1, a2, w, ph = disturbance
        f = w / (2 * math.pi)
        ov.update({"components.d1.block": "sine", "components.d1.params": {"amplitude": [a1, 0.0], "frequency": f},
                   "components.d2.block": "sine",
                   "components.d2.params": {"amplitude": [0.0, a2], "frequency": f, "phase": ph},
                   "components.dist.block": "sum", "components.dist.params.n": 2,
                   "connections": LOOP + ["d1.y -> dist.u1", "d2.y -> dist.u2", "dist.y -> robot.tau_ext"]})
    ov.update(overrides)
    return run(law, t_end, step, "hold", **ov)


def sign_flipped(cls, name: str | None = None):
    """Register ``name`` (default ``<law>_sign_flipped``): the law ``cls`` with its update's sign
    flipped, theta_hat' = -Gamma^-1 rho (a negative control, tests only)."""
    name = name or f"{cls.type_name}_sign_flipped"

    def law(self, t, s, theta_hat):
        L = cls.law(self, t, s, theta_hat)
        return L._replace(rho=-L.rho)
    return register(name)(type(f"{cls.__name__}SignFlipped", (cls,), {"law": law, "__doc__": sign_flipped.__doc__}))


def assert_flipped_update_diverges(law, t_end, **overrides):
    """The law's scenario diverges with the update's sign flipped and completes without."""
    res = run(law, t_end, **{"controller.block": f"{law}_sign_flipped"}, **overrides)
    assert res.status == "diverged", res.status
    assert res.message and "diverged at t" in res.message
    assert run(law, t_end, **overrides).status == "completed"


def assert_converges_to_monolithic(law, sol, ref, t_end, steps, rel, trajectory="ex92", **overrides):
    """The co-simulated q(t) at each step h of ``steps`` against the monolithic solution ``sol`` (dense,
    q first): first order in h, and at steps[1] below ``rel`` times the tracking error of ``sol``
    against ``ref``. Returns the errors."""
    errs = []
    for h in steps:
        res = run(law, t_end, h, trajectory, **overrides)
        assert res.status == "completed", res.message
        errs.append(np.abs(res["robot.q"] - sol.sol(res.time)[:2].T).max())
    e = np.abs(sol.y[:2].T - np.array([ref(t)[0] for t in sol.t])).max()
    assert errs[1] < rel * e, (errs, e)
    assert_first_order(errs)
    return errs
