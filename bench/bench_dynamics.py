"""Per-call cost of the rigid-body dynamics from Python: cosim's SerialArm (C kernels through
ctypes) beside roboticstoolbox-python's rne, inertia and gravload on the same arms.

    python bench/bench_dynamics.py [--repeat 7] [--calls 20000]

Arms: slotine_li_2link (n = 2), planar3 (n = 3), puma560 (n = 6); the rtb robot is built from the
same description (RevoluteDH links with Jm = B = Tc = 0), and the script first checks that both
give the same D, g and inverse dynamics. Times are the best of ``--repeat`` runs of ``--calls``
calls, in microseconds per call, with numpy arrays as inputs. Target (n = 6): inverse dynamics,
D, g and Y each <= 20 us.
"""

from __future__ import annotations

import argparse
import platform
import timeit

import numpy as np

from cosim.robots import SlotineLi2Link, load


def rtb_robot(desc):
    import roboticstoolbox as rtb

    links = [rtb.RevoluteDH(a=lk.a, alpha=lk.alpha, d=lk.d, offset=lk.offset, m=lk.mass, r=lk.com,
                            I=lk.inertia, Jm=0.0, B=0.0, Tc=[0.0, 0.0], G=1.0)
             for lk in desc.links]
    return rtb.DHRobot(links, name=desc.name, gravity=desc.gravity)


def per_call(fn, calls: int, repeat: int) -> float:
    """Best time per call, in microseconds."""
    return min(timeit.repeat(fn, number=calls, repeat=repeat)) / calls * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--calls", type=int, default=20000)
    args = ap.parse_args()
    try:
        import roboticstoolbox  # noqa: F401
        have_rtb = True
    except ImportError:
        have_rtb = False

    rows = []
    rng = np.random.default_rng(0)
    for name in ("slotine_li_2link", "planar3", "puma560"):
        arm = load(name)
        n = arm.n
        q, dq, v, a = rng.normal(size=(4, n))
        r = dict(name=name, n=n)
        r["id"] = per_call(lambda: arm.inverse_dynamics(q, dq, a), args.calls, args.repeat)
        r["D"] = per_call(lambda: arm.inertia(q), args.calls, args.repeat)
        r["g"] = per_call(lambda: arm.gravity(q), args.calls, args.repeat)
        r["Y"] = per_call(lambda: arm.regressor(q, dq, v, a), args.calls, args.repeat)
        r["C"] = per_call(lambda: arm.coriolis(q, dq), args.calls, args.repeat)
        r["fd"] = per_call(lambda: arm.forward_dynamics(q, dq, a), args.calls, args.repeat)
        if have_rtb:
            robot = rtb_robot(arm.description)
            err = max(
                np.abs(robot.rne(q, dq, a) - arm.inverse_dynamics(q, dq, a)).max(),
                np.abs(robot.inertia(q) - arm.inertia(q)).max(),
                np.abs(robot.gravload(q) - arm.gravity(q)).max())
            assert err < 1e-9 * max(1.0, np.abs(arm.inverse_dynamics(q, dq, a)).max()), err
            few = max(args.calls // 20, 200)      # rtb is slower: fewer calls per run
            r["rtb_id"] = per_call(lambda: robot.rne(q, dq, a), few, args.repeat)
            r["rtb_D"] = per_call(lambda: robot.inertia(q), few, args.repeat)
            r["rtb_g"] = per_call(lambda: robot.gravload(q), few, args.repeat)
        rows.append(r)
        if name == "slotine_li_2link":
            closed = SlotineLi2Link()
            rows.append(dict(
                name="  twolink.py closed form", n=2,
                id=per_call(lambda: closed.inverse_dynamics(q, dq, a), args.calls, args.repeat),
                D=per_call(lambda: closed.inertia(q), args.calls, args.repeat),
                g=per_call(lambda: closed.gravity(q), args.calls, args.repeat),
                Y=per_call(lambda: closed.regressor(q, dq, v, a), args.calls, args.repeat),
                C=per_call(lambda: closed.coriolis(q, dq), args.calls, args.repeat),
                fd=per_call(lambda: closed.forward_dynamics(q, dq, a), args.calls, args.repeat)))

    print(f"per call, microseconds (best of {args.repeat}); python {platform.python_version()}, "
          f"numpy {np.__version__}, {platform.machine()}")
    cols = [("inv.dyn", "id"), ("D", "D"), ("g", "g"), ("Y", "Y"), ("C", "C"), ("fwd.dyn", "fd"),
            ("rtb rne", "rtb_id"), ("rtb inertia", "rtb_D"), ("rtb gravload", "rtb_g")]
    head = f"| {'arm':<26} | n | " + " | ".join(f"{c:>12}" for c, _ in cols) + " |"
    print(head)
    print("|" + "-" * 28 + "|---|" + "|".join("-" * 14 for _ in cols) + "|")
    for r in rows:
        cells = [f"{r[k]:12.2f}" if k in r else f"{'-':>12}" for _, k in cols]
        print(f"| {r['name']:<26} | {r['n']} | " + " | ".join(cells) + " |")
    six = next(r for r in rows if r["n"] == 6)
    worst = max(six[k] for k in ("id", "D", "g", "Y"))
    print(f"\nn = 6: slowest of inverse dynamics, D, g, Y = {worst:.2f} us "
          f"({'meets' if worst <= 20 else 'misses'} the 20 us target)")


if __name__ == "__main__":
    main()
