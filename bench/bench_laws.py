"""Every control law on the two-link arm: real-time factor and per-step cost (a script, not a test).

    python bench/bench_laws.py             # each scenarios/<law>_2link.toml, 10 s at 1 kHz, logged
    python bench/bench_laws.py --no-log    # the same without the .rrd log
    python bench/bench_laws.py --repeat 5

For each shipped law scenario (a `controller` block that is a registered law), the run's wall
time (best of --repeat), the real-time factor, and the per-step cost of the controller alone
(its io + advance, timed over the same number of steps on recorded inputs). Targets (issue 6):
Slotine-Li >= 50x real time, every law >= 30x, with logging. The machine is shared and its speed
varies: compare the rows of one run with each other.
"""

from __future__ import annotations

import argparse
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def law_scenarios() -> list[tuple[str, Path]]:
    from controllers.base import TrackingController
    from cosim import registry

    out = []
    for p in sorted((ROOT / "scenarios").glob("*_2link.toml")):
        block = tomllib.loads(p.read_text()).get("controller", {}).get("block")
        cls = registry.get(block) if block else None
        if cls is not None and issubclass(cls, TrackingController):
            out.append((block, p))
    return out


def controller_cost(res, scn: Path, steps: int) -> float:
    """Microseconds per step of the controller block alone, fed the run's own recorded inputs."""
    import cosim
    from cosim.runner import build
    from cosim.scenario import load

    built = build(load(scn, {}, t_end=1.0))
    try:
        c = built.master.by_name["controller"]
        src = {(d, dp): f"{s}.{sp}" for (d, dp), (s, sp) in built.master.source.items()}
        cols = [res[src[("controller", p.name)]] for p in c.inputs]
        n_in = len(c.inputs)
        vals = [None] * (n_in + len(c.outputs))
        c.bind(vals, range(n_in), range(n_in, n_in + len(c.outputs)))
        c.comm_step = h = built.scenario.step
        rows = min(steps, len(res.time))
        inputs = [tuple(col[k] for col in cols) for k in range(rows)]
        c.start(0.0)
        t0 = time.perf_counter()
        for k in range(rows):
            vals[:n_in] = inputs[k]
            c.io(k * h)
            c.advance(k * h, h)
        return (time.perf_counter() - t0) / rows * 1e6
    finally:
        built.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-log", action="store_true")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--t-end", type=float, default=10.0)
    a = ap.parse_args()
    import cosim

    print(f"{'law':<20} {'wall s':>7} {'x real time':>12} {'us/step':>8} {'controller us/step':>19}  status")
    with tempfile.TemporaryDirectory() as out:
        scns = law_scenarios()
        cosim.run(scns[0][1], t_end=0.01, log=not a.no_log, out_dir=out)   # imports and builds, untimed
        for name, scn in scns:
            best, res = float("inf"), None
            for _ in range(a.repeat):
                t0 = time.perf_counter()
                r = cosim.run(scn, t_end=a.t_end, log=not a.no_log, out_dir=out)
                wall = time.perf_counter() - t0
                if wall < best:
                    best, res = wall, r
            steps = res.metrics["steps"]
            cost = controller_cost(res, scn, 5000)
            print(f"{name:<20} {best:7.3f} {res.metrics['sim_time'] / best:12.1f} "
                  f"{best / max(steps, 1) * 1e6:8.1f} {cost:19.1f}  {res.status}")


if __name__ == "__main__":
    main()
