"""The scenarios the blocks' C steps (cosim/cblocks) made compiled: their whole run in the Python
loop and in the compiled one (a script, not a test). Prints a table.

    python bench/bench_cblocks.py              # best of 3 of each whole run (about 2 minutes)
    python bench/bench_cblocks.py --repeat 1

The time is the run's own (result.metrics["wall_time"]: the blocks started, every step, the
blocks closed; not the scenario's loading), no log; each scenario is run once for 0.1 s first so
that its FMUs and kernels are built and loaded.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cosim

ROOT = Path(__file__).resolve().parent.parent / "scenarios"
SCENARIOS = ["slotine_li_2link_motor.toml", "slotine_li_2link_motor_lag.toml", "puma560_motors.toml",
             "slotine_li_2link_flexible.toml", "slotine_li_2link_flexible_arm.toml",
             "slotine_li_2link_disturbance.toml", "benchmark/sensor_2link.toml"]


def wall(path: Path, loop: str, repeat: int) -> tuple[float, int]:
    best, steps = float("inf"), 0
    for _ in range(repeat):
        r = cosim.run(path, overrides={"simulation.loop": loop}, log=False)
        assert r.metrics["loop"] == ("python" if loop == "python" else "compiled"), r.metrics.get("loop_why")
        best, steps = min(best, r.metrics["wall_time"]), r.metrics["steps"]
    return best, steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    print(f"{'scenario':36} {'steps':>7} {'python s':>9} {'compiled s':>10} {'us/step py':>10} "
          f"{'us/step C':>9} {'speedup':>7}")
    for name in SCENARIOS:
        path = ROOT / name
        cosim.run(path, t_end=0.1, log=False)
        (tp, n), (tc, _) = wall(path, "python", args.repeat), wall(path, "auto", args.repeat)
        print(f"{name:36} {n:7d} {tp:9.3f} {tc:10.3f} {1e6 * tp / n:10.2f} {1e6 * tc / n:9.2f} {tp / tc:6.1f}x")


if __name__ == "__main__":
    main()
