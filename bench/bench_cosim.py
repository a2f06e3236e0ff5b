"""Benchmarks of the co-simulation core (a script, not a test). Prints a table.

    python bench/bench_cosim.py            # everything (about 3-5 minutes: (d) simulates one hour)
    python bench/bench_cosim.py --quick    # shorter memory runs

(a) the two-link FMU stepped 10,000 times through the master, against hand-written fmpy loops
    making the same FMI calls (fmpy's Python API, and raw ctypes calls with preallocated buffers);
    target master / fmpy loop <= 1.3.
    The same arm as a Python block (cosim/plants/arms.py, the FMU's C step through ctypes) beside it.
(b) the Slotine-Li scenario, 10 s at 1 kHz with logging to file, against the same closed loop
    written the python-control way (nlsys, interconnect, input_output_response); targets >= 50x
    real time and >= 10x faster than python-control. The same scenario with the Python-block plant
    (block = "slotine_li_2link"); target >= 20x real time (issue 6).
(c) logging on against off; target <= 15 % overhead.
(d) peak RSS of `cosim run` over one hour of simulated time at 1 kHz with logging, against a run
    six times shorter; target <= 500 MB and not growing with the run's length.
"""

from __future__ import annotations

import argparse
import ctypes
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "scenarios" / "slotine_li_2link.toml"


def best(f, repeat=5):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        f()
        times.append(time.perf_counter() - t0)
    return min(times), statistics.median(times)


# ---------------------------------------------------------------- (a)
def bench_fmu_stepping(n=10_000, h=1e-3):
    import fmpy
    from fmpy.fmi2 import FMU2Slave

    from cosim import fmu_build
    from cosim.fmu import FMUBlock
    from cosim.master import Master

    path = fmu_build.resolve("slotine_li_2link", 2)
    md = fmpy.read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    vr_tau = [vr["tau[1]"], vr["tau[2]"]]
    vr_out = [vr[f"{p}[{i}]"] for p in ("q", "dq", "ddq") for i in (1, 2)]
    unzip = fmpy.extract(str(path))

    def master_run():
        blk = FMUBlock("robot", path)
        m = Master([blk], [], h, constants={("robot", "tau"): [0.1, -0.1]})
        m.run(n * h)

    def master_block_run():
        from cosim.plants.arms import SlotineLiArm
        m = Master([SlotineLiArm("robot")], [], h, constants={("robot", "tau"): [0.1, -0.1]})
        m.run(n * h)

    def fmpy_loop():
        fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                        instanceName="robot")
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        tau = [0.1, -0.1]
        t = 0.0
        y = fmu.getReal(vr_out)
        for k in range(n):
            fmu.setReal(vr_tau, tau)
            fmu.doStep(t, h)
            t = (k + 1) * h
            y = fmu.getReal(vr_out)
        fmu.terminate()
        fmu.freeInstance()
        fmu.freeLibrary()
        return y

    def raw_loop():
        fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                        instanceName="robot")
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        f = fmu._functions
        c = fmu.component
        set_, get_, step = f["fmi2SetReal"], f["fmi2GetReal"], f["fmi2DoStep"]
        vin = (ctypes.c_uint32 * 2)(*vr_tau)
        tau = (ctypes.c_double * 2)(0.1, -0.1)
        vout = (ctypes.c_uint32 * 6)(*vr_out)
        y = (ctypes.c_double * 6)()
        get_(c, vout, 6, y)
        for k in range(n):
            set_(c, vin, 2, tau)
            step(c, k * h, h, 1)
            get_(c, vout, 6, y)
        fmu.terminate()
        fmu.freeInstance()
        fmu.freeLibrary()

    rows = []
    for name, fn in (("master (FMUBlock)", master_run), ("fmpy loop (setReal/doStep/getReal)", fmpy_loop),
                     ("raw ctypes loop (floor)", raw_loop), ("master (Python block, same arm)", master_block_run)):
        fn()  # warm up
        b, med = best(fn, 7)
        rows.append((name, b, med))
    return rows


# ---------------------------------------------------------------- (b)
def python_control_loop(t_end=10.0, h=1e-3):
    import control as ct

    from cosim.robots.twolink import SlotineLi2Link

    m = SlotineLi2Link()
    lam, kd = 20.0, 100.0
    G = np.array([0.03, 0.05, 0.1, 0.3])
    amp = np.array([np.pi / 6, np.pi / 4])
    w = 2 * np.pi

    def ref(t):
        return amp * (1 - np.cos(w * t)), amp * w * np.sin(w * t), amp * w * w * np.cos(w * t)

    def robot_upd(t, x, u, params):
        return np.concatenate([x[2:], m.forward_dynamics(x[:2], x[2:], u)])

    robot = ct.nlsys(robot_upd, lambda t, x, u, params: x, inputs=["tau1", "tau2"],
                     outputs=["q1", "q2", "dq1", "dq2"], states=4, name="robot")

    def terms(t, u):
        q, dq = u[:2], u[2:]
        q_d, dq_d, ddq_d = ref(t)
        e, de = q - q_d, dq - dq_d
        v, a = dq_d - lam * e, ddq_d - lam * de
        return m.regressor(q, dq, v, a), dq - v

    def ctrl_upd(t, x, u, params):
        Y, r = terms(t, u)
        return -G * (Y.T @ r)

    def ctrl_out(t, x, u, params):
        Y, r = terms(t, u)
        return Y @ x - kd * r

    ctrl = ct.nlsys(ctrl_upd, ctrl_out, inputs=["q1", "q2", "dq1", "dq2"], outputs=["tau1", "tau2"],
                    states=4, name="controller")
    sys_ = ct.interconnect([robot, ctrl], inputs=[], outputs=["q1", "q2"])
    T = np.linspace(0, t_end, int(round(t_end / h)) + 1)
    return ct.input_output_response(sys_, T, 0, X0=np.zeros(8))


def bench_scenario(tmp: Path):
    import cosim

    cosim.run(SCENARIO, t_end=1.0, out_dir=tmp)  # build the FMU, warm caches
    rows = {}
    rows["log"] = best(lambda: cosim.run(SCENARIO, out_dir=tmp, keep=False), 5)
    rows["nolog"] = best(lambda: cosim.run(SCENARIO, log=False, keep=False), 5)
    block = {"components.robot.block": "slotine_li_2link"}
    rows["block"] = best(lambda: cosim.run(SCENARIO, out_dir=tmp, keep=False, overrides=block), 5)
    rows["python-control"] = best(python_control_loop, 2)
    # the same over 60 s: the per-step cost of logging without its fixed set-up (open, blueprint, close)
    rows["log60"] = best(lambda: cosim.run(SCENARIO, t_end=60.0, out_dir=tmp, keep=False), 3)
    rows["nolog60"] = best(lambda: cosim.run(SCENARIO, t_end=60.0, log=False, keep=False), 3)
    return rows


# ---------------------------------------------------------------- (d)
RSS_CHILD = r"""
import resource, subprocess, sys
p = subprocess.run(sys.argv[1:], stdout=subprocess.DEVNULL)
print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss, p.returncode)
"""


def peak_rss_mb(t_end: float, out: Path) -> tuple[float, float, float]:
    cmd = [sys.executable, "-c", RSS_CHILD, sys.executable, "-m", "cosim.cli", "run", str(SCENARIO),
           "--t-end", str(t_end), "--out", str(out), "-q"]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, check=True)
    wall = time.perf_counter() - t0
    kb, rc = map(int, p.stdout.split())
    if rc != 0:
        raise SystemExit(f"cosim run failed ({rc})")
    size = sum(f.stat().st_size for f in out.glob("*.rrd"))
    return kb / 1024.0, wall, size / 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="memory runs of 60 s and 360 s instead of 600 s and 3600 s")
    ap.add_argument("--skip-memory", action="store_true", help="skip (d)")
    a = ap.parse_args()

    print("(a) two-link FMU, 10,000 steps (setReal tau, doStep, getReal q dq ddq), best of 7")
    rows = bench_fmu_stepping()
    ref = rows[1][1]
    for name, b, med in rows:
        print(f"    {name:<38} {b * 1e3:8.2f} ms  ({b / 1e4 * 1e6:5.2f} us/step, median {med * 1e3:.2f} ms)"
              f"  ratio to fmpy loop {b / ref:4.2f}")
    print(f"    target: master / fmpy loop <= 1.3  -> {'met' if rows[0][1] / ref <= 1.3 else 'NOT met'}")

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        print("\n(b, c) Slotine-Li scenario, 10 s at 1 kHz (10,000 steps), best of 5")
        r = bench_scenario(tmp)
        log_b, nolog_b, pc_b = r["log"][0], r["nolog"][0], r["python-control"][0]
        print(f"    cosim run, logging to .rrd      {log_b:7.3f} s   {10 / log_b:6.1f}x real time")
        print(f"    cosim run, no logging           {nolog_b:7.3f} s   {10 / nolog_b:6.1f}x real time")
        bl = r["block"][0]
        print(f"    cosim run, Python-block plant, logging  {bl:7.3f} s   {10 / bl:6.1f}x real time  (target >= 20x: "
              f"{'met' if 10 / bl >= 20 else 'NOT met'}; {bl / log_b:.2f} x the FMU plant's time)")
        print(f"    python-control (nlsys, interconnect, input_output_response)  {pc_b:7.3f} s "
              f"  {10 / pc_b:6.1f}x real time")
        print(f"    speed-up over python-control    {pc_b / log_b:6.1f}x  (target >= 10x: "
              f"{'met' if pc_b / log_b >= 10 else 'NOT met'})")
        print(f"    real-time factor with logging   {10 / log_b:6.1f}x  (target >= 50x: "
              f"{'met' if 10 / log_b >= 50 else 'NOT met'})")
        over = log_b / nolog_b - 1
        print(f"    logging overhead, 10 s run      {over * 100:6.1f} %  (target <= 15 %: {'met' if over <= 0.15 else 'NOT met'})")
        l60, n60 = r["log60"][0], r["nolog60"][0]
        print(f"    logging overhead, 60 s run      {(l60 / n60 - 1) * 100:6.1f} %  ({n60 / 6e4 * 1e6:.1f} us/step without, "
              f"{l60 / 6e4 * 1e6:.1f} us/step with logging; {60 / l60:.1f}x real time)")

    if not a.skip_memory:
        long_ = 360.0 if a.quick else 3600.0
        print(f"\n(d) peak RSS of `cosim run` with logging, 1 kHz")
        res = []
        for t_end in (long_ / 6, long_):
            with tempfile.TemporaryDirectory() as tmp:
                mb, wall, size = peak_rss_mb(t_end, Path(tmp))
            res.append(mb)
            print(f"    {t_end:7.0f} s simulated: peak RSS {mb:7.1f} MB, wall {wall:6.1f} s, .rrd {size:7.1f} MB")
        print(f"    target <= 500 MB and flat: {'met' if max(res) <= 500 and res[1] < 1.2 * res[0] + 20 else 'NOT met'}")


if __name__ == "__main__":
    main()
