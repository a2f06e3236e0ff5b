"""Micro-benchmark of cosim.log: cost per step of RunLog.append + amortised send_columns.

    python bench/bench_log.py [--steps 200000] [--out /tmp/bench_log.rrd] [--rss-hours 0]

Logs a synthetic Slotine-Li 2-link run (q, dq, q_d, dq_d, tau, theta_hat, r, V: 21 scalar
components) and prints microseconds per step for: the loop alone, append only (disabled log),
append + send to an .rrd file, write() of whole chunks (the master's recorder), and the same
chunks handed to the log's writer process (cosim.log.process, as ``cosim run`` does: what the
run's own process pays, in CPU time of this process: the pipe and the arm's poses; the writer
sends on the other core). With --rss-hours H it also logs H simulated hours at 1 kHz and
prints the resident memory as it goes (it must stay flat).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("CI", "1")   # Rerun's analytics are off when CI is set (no RERUN_ANALYTICS in 0.41)

from cosim.log import Arm, Estimate, Layout, RunLog, Signal, Track  # noqa: E402
from cosim.log.process import LogProcess  # noqa: E402

L1, L2 = 1.0, 1.2


def fk(q: np.ndarray) -> np.ndarray:
    """Base, elbow and tip of a planar 2-link arm, shape (N, 3, 3)."""
    q = np.atleast_2d(q)
    n = q.shape[0]
    p = np.zeros((n, 3, 3))
    p[:, 1, 0], p[:, 1, 1] = L1 * np.cos(q[:, 0]), L1 * np.sin(q[:, 0])
    p[:, 2, 0] = p[:, 1, 0] + L2 * np.cos(q[:, 0] + q[:, 1])
    p[:, 2, 1] = p[:, 1, 1] + L2 * np.sin(q[:, 0] + q[:, 1])
    return p


THETA = np.array([3.34, 0.97, 1.0392, 0.6])
SIGNALS = [Signal("robot.q", 2, "rad"), Signal("robot.dq", 2, "rad/s"),
           Signal("reference.q_d", 2, "rad"), Signal("reference.dq_d", 2, "rad/s"),
           Signal("controller.tau", 2, "N.m"), Signal("controller.theta_hat", 4),
           Signal("controller.r", 2, "rad/s"), Signal("controller.V", 1, "J"),
           Signal("controller.s", 2, "rad/s"), Signal("robot.ddq", 2, "rad/s2")]
LAYOUT = Layout(tracks=[Track("robot.q", "reference.q_d")], effort=["controller.tau"],
                estimates=[Estimate("controller.theta_hat", true=THETA, names=("a1", "a2", "a3", "a4"))],
                arm=Arm(q="robot.q", fk=fk, desired="reference.q_d"))


def rows(t: float):
    """A plausible run: the arm converges onto the reference, the estimates drift to theta."""
    q_d = np.array([0.5 * (1 - np.cos(2 * np.pi * t)), 0.8 * np.sin(1.5 * np.pi * t)])
    dq_d = np.array([np.pi * np.sin(2 * np.pi * t), 1.2 * np.pi * np.cos(1.5 * np.pi * t)])
    decay = np.exp(-2.0 * t)
    q = q_d + np.array([0.3, -0.2]) * decay * np.cos(5 * t)
    dq = dq_d - np.array([0.6, -0.4]) * decay
    tau = np.array([20 * np.sin(2 * np.pi * t) + 30 * decay, 8 * np.cos(1.5 * np.pi * t) - 10 * decay])
    theta_hat = THETA * (1 - np.exp(-0.8 * t) * np.array([1.0, 0.6, 1.2, 0.4]) * np.cos(0.7 * t))
    r = dq - dq_d
    return [q, dq, q_d, dq_d, tau, theta_hat, r, np.array([float(r @ r)]), r * 0.5, dq * 0.1]


def demo(path: Path | None, t_end: float = 3.0, h: float = 1e-3, chunk_rows: int = 2000,
         scenario_text: str | None = None) -> RunLog:
    meta = {"scenario": "slotine_li_2link", "step": h, "t_end": t_end,
            "controller": {"Lambda": [20.0, 20.0], "K_v": [100.0, 100.0], "Gamma": [0.03, 0.05, 0.1, 0.3]}}
    with RunLog(SIGNALS, layout=LAYOUT, path=path, recording_name="slotine_li_2link",
                chunk_rows=chunk_rows, metadata=meta, scenario_text=scenario_text,
                scenario_file="slotine_li_2link.yaml") as log:
        for k in range(int(round(t_end / h)) + 1):
            log.append(k * h, rows(k * h))
        log.event(t_end, f"completed: t_end = {t_end} s, {k + 1} steps")
    return log


def _rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS"):
                return int(line.split()[1]) / 1024
    return float("nan")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=200_000)
    ap.add_argument("--out", type=Path, default=Path(tempfile.gettempdir()) / "bench_log.rrd")
    ap.add_argument("--rss-hours", type=float, default=0.0)
    ap.add_argument("--rss-chunk", type=int, default=2000)
    ap.add_argument("--no-footer", action="store_true")
    a = ap.parse_args()
    n = a.steps
    # precomputed rows (as the master holds them: a list of arrays, rewritten in place each step)
    vals = rows(0.3)
    width = sum(s.size for s in SIGNALS)

    def loop(log: RunLog | None, repeat: int = 3) -> float:
        """Best of `repeat` passes of n steps (the machine may be shared), in us per step."""
        best = math.inf
        for r in range(repeat):
            t0 = time.perf_counter()
            if log is None:
                for k in range(n):
                    pass
            else:
                app = log.append
                for k in range(n):
                    app((r * n + k) * 1e-3, vals)
            best = min(best, (time.perf_counter() - t0) / n * 1e6)
        return best

    base = loop(None)
    off = RunLog.disabled(SIGNALS)
    t_off = loop(off)
    print(f"{width} scalar components per row, {n} steps")
    print(f"empty loop                          {base:6.2f} us/step")
    print(f"append, logging disabled            {t_off:6.2f} us/step")
    for chunk in (500, 2000, 10000):
        log = RunLog(SIGNALS, layout=LAYOUT, path=a.out, chunk_rows=chunk)
        t_on = loop(log)
        t0 = time.perf_counter()
        log.close()
        t_close = time.perf_counter() - t0
        print(f"append + send, chunk_rows={chunk:<6d}  {t_on:6.2f} us/step  (close {t_close * 1e3:.0f} ms, "
              f"file {a.out.stat().st_size / (3 * n):.0f} B/step)")
    t, data = np.arange(n) * 1e-3, np.tile(np.concatenate(vals), (n, 1))
    log = RunLog(SIGNALS, layout=LAYOUT, path=a.out, chunk_rows=2000)
    t0 = time.perf_counter()
    for k in range(0, n, 2000):     # the master's recorder: it copies the rows, we send chunks
        log.write(t[k:k + 2000], data[k:k + 2000])
    t_write = (time.perf_counter() - t0) / n * 1e6
    log.close()
    print(f"write() of 2000-row chunks           {t_write:6.2f} us/step")
    wlog = LogProcess.start().open(SIGNALS, layout=LAYOUT, path=a.out)
    c0, t0 = time.process_time(), time.perf_counter()
    for k in range(0, n, 2000):
        wlog.write(t[k:k + 2000], data[k:k + 2000])
    c_proc, t_proc = (time.process_time() - c0) / n * 1e6, (time.perf_counter() - t0) / n * 1e6
    t0 = time.perf_counter()
    wlog.close()
    print(f"the same to the writer process       {c_proc:6.2f} us/step CPU here ({t_proc:.2f} wall, "
          f"close {(time.perf_counter() - t0) * 1e3:.0f} ms)")
    log2 = RunLog(SIGNALS, path=a.out, chunk_rows=2000)      # no layout: no derived entities, no arm
    t_plain = loop(log2)
    log2.close()
    print(f"append + send, no layout (no e, arm) {t_plain:6.2f} us/step")
    if a.rss_hours > 0:
        steps = int(a.rss_hours * 3600 * 1000)
        log = RunLog(SIGNALS, layout=LAYOUT, path=a.out, chunk_rows=a.rss_chunk, footer=not a.no_footer)
        app = log.append
        print(f"chunk_rows={a.rss_chunk}, footer={not a.no_footer}")
        print(f"RSS before: {_rss_mb():.1f} MB; logging {steps} steps")
        t0 = time.perf_counter()
        for k in range(steps):
            app(k * 1e-3, vals)
            if k % 360_000 == 0:
                print(f"  t = {k * 1e-3:7.0f} s  RSS {_rss_mb():7.1f} MB  {time.perf_counter() - t0:6.1f} s wall",
                      flush=True)
        log.close()
        print(f"RSS after close: {_rss_mb():.1f} MB, file {a.out.stat().st_size / 1e6:.0f} MB")


if __name__ == "__main__":
    main()
