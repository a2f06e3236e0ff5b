"""Start-up cost of `cosim run` (a script, not a test). Prints a table.

    python bench/bench_startup.py                 # the default scenario, 5 runs each
    python bench/bench_startup.py --runs 9 --top 25 [SCENARIO]

(a) `cosim run SCENARIO` in a fresh process, end to end (process start to exit), minus the
    simulation wall time the run itself reports ("simulated 10 s in X s wall": the master's loop,
    including starting the blocks). Target (issue 6): <= 0.6 s beyond the simulation, with logging.
    The floors next to it: `python -c pass`, `import numpy` and `import rerun` alone, each in a
    fresh process: no run can start faster than the interpreter plus the rerun import it needs.
(b) `python -X importtime` of one such run: the modules that cost most, cumulative, top level
    first, and whether scipy, control, tqdm or pandas were imported at all (they should not be).

Bytecode: by default the child processes cache compiled modules as any normal installation does
(in a private ``PYTHONPYCACHEPREFIX``, so the tree stays clean), even when the calling environment
sets ``PYTHONDONTWRITEBYTECODE``; ``--no-bytecode`` measures the cold case, where every start
compiles the project's sources again (that costs 0.2-0.3 s by itself).

Medians over the runs: the machine is shared, single runs vary by a factor of two.
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "scenarios" / "slotine_li_2link.toml"
SIM = re.compile(r"simulated \S+ s in ([0-9.]+) s wall")


BYTECODE = True


def _env() -> dict[str, str]:
    env = dict(os.environ)
    if BYTECODE:
        env.pop("PYTHONDONTWRITEBYTECODE", None)
        env["PYTHONPYCACHEPREFIX"] = str(Path(tempfile.gettempdir()) / "cosim-bench-pycache")
    else:
        env["PYTHONDONTWRITEBYTECODE"] = "1"
        env.pop("PYTHONPYCACHEPREFIX", None)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def run_once(scenario: Path, out: Path, extra: list[str] = ()) -> tuple[float, float, str]:
    """(end-to-end wall, reported simulation wall, stderr) of one `cosim run` in a new process."""
    cmd = [sys.executable, *extra, "-m", "cosim.cli", "run", str(scenario), "--out", str(out), "-q"]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, env=_env())
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({p.returncode}):\n{p.stderr}")
    m = SIM.search(p.stdout)
    if not m:
        raise SystemExit(f"no 'simulated ... s wall' line in the output:\n{p.stdout}")
    return wall, float(m.group(1)), p.stderr


def floor(code: str) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], check=True, env=_env())
    return time.perf_counter() - t0


CHILD = r"""
import sys
from cosim.cli import main
main(["run", sys.argv[1], "--out", sys.argv[2], "-q"])  # with argv, main returns
print(" ".join(sorted(m for m in sys.modules if "." not in m)), file=sys.stderr)
"""


def modules_after_run(scenario: Path) -> set[str]:
    """The top-level modules loaded by the end of one run (read from the process itself)."""
    with tempfile.TemporaryDirectory() as tmp:
        p = subprocess.run([sys.executable, "-c", CHILD, str(scenario), tmp], capture_output=True,
                           text=True, env=_env())
    return set(p.stderr.split()[-1000:]) if p.returncode == 0 else set()


def importtime(stderr: str) -> list[tuple[int, int, str]]:
    """(cumulative us, depth, module) of every `-X importtime` line."""
    rows = []
    for line in stderr.splitlines():
        if not line.startswith("import time:") or "cumulative" in line:
            continue
        _, cum, name = line.split("|")
        depth = (len(name) - len(name.lstrip(" ")) - 1) // 2
        rows.append((int(cum), depth, name.strip()))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scenario", nargs="?", default=str(SCENARIO))
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--top", type=int, default=15, help="import-time rows to show")
    ap.add_argument("--no-bytecode", action="store_true",
                    help="compile every module at each start (PYTHONDONTWRITEBYTECODE=1)")
    a = ap.parse_args()
    global BYTECODE
    BYTECODE = not a.no_bytecode
    scn = Path(a.scenario)

    floors = {"pass": [], "import numpy": [], "import rerun": []}
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        run_once(scn, out)  # build the FMU on first use, warm the page cache
        for code in floors:
            floor(code)
        for _ in range(a.runs):  # interleaved, so that a change of the machine's load hits all alike
            rows.append(run_once(scn, out))
            for code, ts in floors.items():
                ts.append(floor(code))
        _, _, err = run_once(scn, out, ["-X", "importtime"])
    med = {code: statistics.median(ts) for code, ts in floors.items()}
    walls = [w for w, _, _ in rows]
    sims = [s for _, s, _ in rows]
    beyond = [w - s for w, s, _ in rows]
    b = statistics.median(beyond)
    print(f"(a) `cosim run {scn.name}` with logging, {a.runs} runs in fresh processes (medians), "
          f"{'bytecode cached' if BYTECODE else 'no bytecode cache (sources compiled at each start)'}")
    print(f"    end to end                        {statistics.median(walls):6.3f} s")
    print(f"    simulation (reported by the run)  {statistics.median(sims):6.3f} s")
    print(f"    beyond the simulation             {b:6.3f} s  (min {min(beyond):.3f}, max {max(beyond):.3f})"
          f"   target <= 0.6 s: {'met' if b <= 0.6 else 'NOT met'}")
    print(f"    floors, each a fresh process:     python -c pass {med['pass']:.3f} s, import numpy "
          f"{med['import numpy']:.3f} s, import rerun {med['import rerun']:.3f} s")
    print(f"    beyond the simulation and the `import rerun` floor: {b - med['import rerun']:6.3f} s "
          f"(scenario, FMU, log set-up and close, our imports)")

    imp = importtime(err)
    total = sum(c for c, d, _ in imp if d == 0)
    print(f"\n(b) -X importtime of one run: {total / 1e3:.0f} ms of imports in all; top level, cumulative")
    top = sorted((r for r in imp if r[1] == 0), reverse=True)[: a.top]
    for cum, _, name in top:
        print(f"    {cum / 1e3:8.1f} ms  {name}")
    print("    largest at any depth:")
    for cum, d, name in sorted((r for r in imp if r[1] > 0), reverse=True)[:8]:
        print(f"    {cum / 1e3:8.1f} ms  {'  ' * d}{name}")
    loaded = modules_after_run(scn)
    print("    after the run: " + ", ".join(f"{m} {'imported' if m in loaded else 'not imported'}"
                                          for m in ("scipy", "control", "tqdm", "rerun", "fmpy")))


if __name__ == "__main__":
    main()
