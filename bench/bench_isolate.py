"""Per-step cost of an FMU in process against the same FMU in a child process (a script, not a
test). Prints a table.

    python bench/bench_isolate.py [--steps N] [--repeat R]

The two-link FMU (fmus/slotine_li_2link, FMI 2.0 and 3.0) is stepped N times through the master,
its input tau held constant, once as an ordinary FMUBlock and once as an IsolatedFMU
(``isolate = true``): the same run, the same FMI calls. The child's start-up (a Python process,
fmpy, unpacking) is timed apart. Target: <= 20 us per communication step out of process.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def per_step(cls, path, n: int, h: float, repeat: int) -> tuple[float, float]:
    """(best us per step over the repeats, start-up s of the best) for n steps through the
    master; the loop is timed from the master's progress calls, so start-up is not in it."""
    from cosim.master import Master

    best, startup = float("inf"), 0.0
    for _ in range(repeat):
        blk = cls("robot", path)
        m = Master([blk], [], h, constants={("robot", "tau"): [0.1, -0.1]})
        marks: list[tuple[float, float]] = []
        t0 = time.perf_counter()
        m.run(n * h, progress=lambda t: marks.append((time.perf_counter(), t)))
        (w0, s0), (w1, s1) = marks[0], marks[-1]
        us = (w1 - w0) / ((s1 - s0) / h) * 1e6
        if us < best:
            best, startup = us, w0 - t0 - (s0 / h) * us * 1e-6
    return best, startup


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args()
    os.environ.setdefault("CI", "1")
    from cosim import fmu_build
    from cosim.fmu import FMUBlock
    from cosim.isolate import IsolatedFMU

    h = 1e-3
    print(f"two-link FMU, {a.steps} steps of {h:g} s through the master, best of {a.repeat} "
          f"(cpus: {os.cpu_count()}, load average {os.getloadavg()[0]:.2f})")
    print(f"{'FMI':<5} {'in process us/step':>20} {'isolated us/step':>18} {'ratio':>7} "
          f"{'child start-up s':>18}")
    for v in (2, 3):
        path = fmu_build.resolve("slotine_li_2link", v)
        inp, _ = per_step(FMUBlock, path, a.steps, h, a.repeat)
        iso, start = per_step(IsolatedFMU, path, a.steps, h, a.repeat)
        print(f"{v}.0   {inp:20.2f} {iso:18.2f} {iso / inp:7.1f} {start:18.3f}")


if __name__ == "__main__":
    main()
