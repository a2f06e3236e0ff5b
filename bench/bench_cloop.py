"""The compiled loop's own cost (cosim/cloop): what a step costs beyond its blocks' C calls (a
script, not a test). Prints a table.

    python bench/bench_cloop.py [--steps 900] [--repeat 30] [SCENARIO ...]

For each scenario (default: every shipped one that takes the compiled loop), a run is started
(no log) and its compiled program timed in C over ``--steps`` steps, best of ``--repeat``:

- ``full``: the program as a run takes it (copies, calls, rows into the recorder, the check);
- ``no rows``: the same without recording;
- ``calls``: only the blocks' calls (their FMI calls, their laws), no copies, rows or check;
- ``copies``: only the copies between the blocks' buffers and the bus, no calls;
- ``empty``: no ops at all (the loop's own step).

The overhead of the loop is ``copies`` (the copies and the loop around them: what a step costs
beyond its blocks' own C), per step and per block (wires included); the target is at most 0.3 us
per block. ``no rows - calls`` estimates the same where the calls cost the same on inputs that
are not refreshed (not the serial arm's, whose steps then take other paths). Beside it, the Python loop's wall time per step of a 2 s run (``simulation.loop =
"python"``, start-up included). nan: the variant stopped (its calls blew up).
The calls-only variant computes on inputs that are not refreshed: its numbers time the calls,
they are not a simulation.
"""

from __future__ import annotations

import argparse
import ctypes
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import cosim  # noqa: E402
from cosim.cloop import CALL, Op  # noqa: E402

DEFAULT = ["slotine_li_2link", "computed_torque_2link", "composite_2link", "computed_torque_puma560",
           "benchmark/puma560_excite", "studies/drift_base"]


def variant(cl, keep) -> tuple[ctypes.Array, list[int]]:
    """The program with only the ops ``keep(op)`` accepts, and its section offsets."""
    ops, start = [], []
    bounds = list(cl.start)
    for a, b in zip(bounds[:-1], bounds[1:]):
        start.append(len(ops))
        ops += [Op.from_buffer_copy(cl.ops[i]) for i in range(a, b) if keep(cl.ops[i])]
    start.append(len(ops))
    return (Op * max(len(ops), 1))(*ops), start


def time_program(cl, ops, start, steps: int, repeat: int, record: bool) -> float:
    """Best time per step (us) of ``steps`` steps of the program, continuing the run each time."""
    import numpy as np
    L = cl.L
    st = np.asarray(start, dtype=np.int64)
    L.ops, L.start = ctypes.addressof(ops), st.ctypes.data
    rec = cl.recorder
    every = L.record_every
    L.record_every = every if (record and rec is not None) else 0
    best = float("inf")
    k = L.k
    for _ in range(repeat):
        if rec is not None:
            L.rows, L.rows_stop = 0, rec.chunk + 1
        L.next_rec = L.next_check = k
        k_end = cl.limit(k, k + steps)   # the sources' rows computed ahead (as a run does)
        if k_end - k < steps // 2:
            k_end = cl.limit(k_end, k_end + steps)
        t0 = time.perf_counter()
        cl.run_c(cl.pL, k, k_end)
        dt = time.perf_counter() - t0
        if L.k - k < steps // 2:   # a variant that blew up (calls on inputs not refreshed)
            return float("nan")
        best = min(best, dt / (L.k - k) * 1e6)
        k = L.k
    L.ops, L.start, L.record_every = ctypes.addressof(cl.ops), cl.start.ctypes.data, every
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scenarios", nargs="*", help="scenario files (default: the shipped ones above)")
    ap.add_argument("--steps", type=int, default=900)
    ap.add_argument("--repeat", type=int, default=30)
    a = ap.parse_args()
    paths = [Path(p) for p in a.scenarios] or [ROOT / "scenarios" / f"{n}.toml" for n in DEFAULT]
    print(f"{'scenario':<28} {'blocks':>6} {'ops':>5} {'full':>7} {'no rows':>8} {'calls':>7} {'copies':>7} {'empty':>7} "
          f"{'overhead':>9} {'/block':>7} {'python':>8}   (us per step)")
    worst = 0.0
    for path in paths:
        sim = cosim.Simulation(path, t_end=1000.0, log=False).start()
        sim.advance_to(0.01)   # past the first steps (a law's first one is Python's)
        cl = sim._run.cl
        if cl is None:
            print(f"{path.stem:<28} takes the Python loop: {sim.built.master._c_refusal}")
            sim.close()
            continue
        n_blocks = len(sim.built.master.blocks)
        full = time_program(cl, cl.ops, list(cl.start), a.steps, a.repeat, True)
        norows = time_program(cl, cl.ops, list(cl.start), a.steps, a.repeat, False)
        calls_ops, calls_start = variant(cl, lambda op: op.kind == CALL)
        calls = time_program(cl, calls_ops, calls_start, a.steps, a.repeat, False)
        copy_ops, copy_start = variant(cl, lambda op: op.kind != CALL)
        copies = time_program(cl, copy_ops, copy_start, a.steps, a.repeat, False)
        empty_ops, empty_start = variant(cl, lambda op: False)
        empty = time_program(cl, empty_ops, empty_start, a.steps, a.repeat, False)
        sim.close()
        py = cosim.run(path, t_end=2.0, log=False, overrides={"simulation.loop": "python"})
        py_step = py.metrics["wall_time"] / py.metrics["steps"] * 1e6
        over = copies
        worst = max(worst, over / n_blocks)
        print(f"{path.stem:<28} {n_blocks:>6} {len(cl.owners):>5} {full:7.3f} {norows:8.3f} {calls:7.3f} "
              f"{copies:7.3f} {empty:7.3f} {over:9.3f} {over / n_blocks:7.3f} {py_step:8.2f}")
    print(f"loop overhead per block at most {worst:.3f} us (target <= 0.3 us: {'met' if worst <= 0.3 else 'NOT met'})")


if __name__ == "__main__":
    main()
