"""Cost of monitors and of the lti block (a script, not a test). Prints a table.

    python bench/bench_monitors.py [--repeat 5]

(a) the Slotine-Li scenario, 10 s at 1 kHz with the .rrd log, without monitors, with three
    monitors (none halting: checked once per chunk), and with the same three of which one halts
    (checked every HALT_SCAN_ROWS rows, and at other strides for comparison). Reported: best wall
    time of the master's loop and the cost per step against no monitors.
(b) the monitors' check alone (Monitors.scan on recorded rows of the same width), per row, at
    the chunk lengths of (a): robust to the machine's load, which (a) is not.
(c) the lti block alone: a 4th-order filter on a constant input, 100,000 steps, per-step cost
    against a gain block (the cost of any Python block in the master).

The configurations are measured interleaved, repeat times each, so a change in the machine's
speed during the run hits them alike.
"""

from __future__ import annotations

import argparse
import time
import tempfile
from pathlib import Path

import numpy as np

import cosim
from cosim import monitors

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "scenarios" / "slotine_li_2link.toml"

MONITORS = '''
[[monitors]]
port = "controller.theta_hat"
check = "norm_below"
bound = 1e3
halt = {halt}

[[monitors]]
port = "controller.tau"
check = "abs_below"
bound = 1e4

[[monitors]]
port = "robot.dq"
check = "non_increasing"
tol = 1e3
'''

FILTER = '''
connections = ["src.y -> f.u"]
[simulation]
t_end = 100.0
step = 1e-3
[components.src]
block = "constant"
params = {{ value = [1.0, 1.0] }}
[components.f]
block = "{block}"
params = {{ {params} }}
[logging]
enabled = false
'''


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp())
    base = SCENARIO.read_text()
    files = {"no monitors": SCENARIO}
    for name, halt in (("3 monitors, none halting", "false"), ("3 monitors, one halting", "true")):
        p = tmp / f"{len(files)}.toml"
        p.write_text(base + MONITORS.format(halt=halt))
        files[name] = p
    default = monitors.HALT_SCAN_ROWS
    runs = [(label, p, default) for label, p in files.items()]
    label = f"3 monitors, one halting (every {default} rows)"
    runs[-1] = (label, runs[-1][1], default)
    runs += [(f"  ... checked every {s} rows", files["3 monitors, one halting"], s) for s in (16, 256)]
    best: dict[str, float] = {}
    for _ in range(a.repeat):
        for label, path, stride in runs:
            monitors.HALT_SCAN_ROWS = stride  # read by the runner at each run
            r = cosim.run(path, out_dir=tmp, keep=False)
            assert r.status == "completed", r.message
            best[label] = min(best.get(label, np.inf), r.metrics["wall_time"])
            Path(r.rrd).unlink()
    monitors.HALT_SCAN_ROWS = default
    steps = 10_000
    print("(a) Slotine-Li, 10 s at 1 kHz, .rrd log; best of", a.repeat)
    ref = best["no monitors"]
    for label, w in best.items():
        print(f"    {label:<36} {w:7.3f} s  {10.0 / w:6.1f}x real time  {1e6 * (w - ref) / steps:+6.2f} us/step")

    from cosim.monitors import MonitorSpec, Monitors
    specs = [MonitorSpec("a", "c.x", "norm_below", "m0", bound=1e3), MonitorSpec("b", "c.tau", "abs_below", "m1", bound=1e4),
             MonitorSpec("c", "c.dq", "non_increasing", "m2", tol=1e3)]
    cols = {"c.x": slice(0, 4), "c.tau": slice(4, 6), "c.dq": slice(6, 8)}
    rng = np.random.default_rng(0)
    print("(b) Monitors.scan, 3 monitors, 20 columns; best of", a.repeat)
    for rows in (16, 64, 256, 4096):
        m = Monitors(specs, cols)
        t, d = np.arange(rows) * 1e-3, rng.normal(size=(rows, 20))
        reps = max(1, 20000 // rows)
        w = np.inf
        for _ in range(a.repeat):
            t0 = time.perf_counter()
            for _ in range(reps):
                m.scan(t, d)
            w = min(w, (time.perf_counter() - t0) / reps)
        print(f"    {rows:5d} rows per scan: {1e6 * w:7.1f} us per scan, {1e6 * w / rows:6.3f} us per row")

    sysp = ("num = [[1.0], [1.0]], den = [[1.0, 2.6131, 3.4142, 2.6131, 1.0], "
            "[1.0, 2.6131, 3.4142, 2.6131, 1.0]]")  # 4th-order Butterworth, wc = 1 rad/s, 2 channels
    cases = {"gain (reference)": ("gain", "k = [2.0, 2.0]"), "lti, 2 x 4th order (8 states)": ("lti", sysp),
             "lti, D != 0 (feedthrough)": ("lti", "num = [[1.0, 2.0], [1.0, 2.0]], den = [[1.0, 10.0], [1.0, 10.0]]")}
    fb: dict[str, float] = {}
    for _ in range(a.repeat):
        for label, (blk, params) in cases.items():
            p = tmp / "f.toml"
            p.write_text(FILTER.format(block=blk, params=params))
            r = cosim.run(p, keep=False)
            fb[label] = min(fb.get(label, np.inf), r.metrics["wall_time"])
    print("(c) one filter block on a constant, 100,000 steps, no log; best of", a.repeat)
    for label, w in fb.items():
        print(f"    {label:<36} {w:7.3f} s  {1e6 * w / 100_000:6.2f} us/step")


if __name__ == "__main__":
    main()
