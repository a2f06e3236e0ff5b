"""Start-up cost of `cosim run` (a script, not a test). Prints a table.

    python bench/bench_startup.py                 # the default scenario, 5 runs each
    python bench/bench_startup.py --runs 9 --top 25 [SCENARIO]

(a) `cosim run SCENARIO` in a fresh process, end to end (process start to exit), minus the
    simulation wall time the run itself reports ("simulated 10 s in X s wall": the master's loop,
    including starting the blocks). Target (issue 6): <= 0.6 s beyond the simulation, with logging.
    Twice: with the log server's spare writer ready (cosim.log.server: every run after the first,
    the writer has imported rerun before the run starts; the bench starts a server of its own and
    waits for its spare before each such run), and without a log server (COSIM_LOG_SERVER=0, as
    a first run), where the writer is a fork of the run:
    The run's process does not import rerun: its log is written by a child process
    (cosim.log.process), started first thing, which imports rerun on the other core while the
    run is built and simulated, and which the run waits for at its end (the file closed). So the
    floors next to it, each a fresh process: `python -c pass`, `import numpy`, `import rerun`,
    the writer's imports (`import cosim.log.stream, rerun.blueprint`: the writer cannot take a
    chunk sooner), and the same run with --no-log (the run's own process: scenario, FMU, imports,
    summary). Beyond the simulation a logged run costs about the larger of the --no-log run's
    share and the writer's imports, plus the writer's last chunk and close, on two idle cores;
    on a loaded machine the two processes share a core and the figures approach their sum.
    CPU time (user + system of the run and its writer, from the rusage of the waited-for
    processes) and the load average are printed beside the medians to tell load from cost.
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
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from cosim.log import server as log_server

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "scenarios" / "slotine_li_2link.toml"
SIM = re.compile(r"simulated \S+ s in ([0-9.]+) s wall")


BYTECODE = True
SERVER_NAME = f"bench-startup-{os.getpid()}"   # a log server of the bench's own, stopped at its end


def _env(server: bool = False) -> dict[str, str]:
    """The children's environment; ``server``: the runs use the bench's own log server."""
    env = dict(os.environ)
    env["COSIM_LOG_SERVER"] = "1" if server else "0"
    env["COSIM_LOG_SERVER_NAME"] = SERVER_NAME
    if BYTECODE:
        env.pop("PYTHONDONTWRITEBYTECODE", None)
        env["PYTHONPYCACHEPREFIX"] = str(Path(tempfile.gettempdir()) / "cosim-bench-pycache")
    else:
        env["PYTHONDONTWRITEBYTECODE"] = "1"
        env.pop("PYTHONPYCACHEPREFIX", None)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run_once(scenario: Path, out: Path, extra: list[str] = (), flags: list[str] = (), server: bool = False
             ) -> tuple[float, float, str, float]:
    """(end-to-end wall, reported simulation wall, stderr, CPU time of the process and its
    children) of one `cosim run` in a new process; ``server``: once the log server's spare writer
    is ready (its CPU time is not counted: the server's children are not ours)."""
    cmd = [sys.executable, *extra, "-m", "cosim.cli", "run", str(scenario), "--out", str(out), "-q", *flags]
    if server and log_server.wait_ready(60.0) is None:
        raise SystemExit("the bench's log server did not get ready within 60 s")
    c0 = _cpu()
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, env=_env(server))
    wall = time.perf_counter() - t0
    cpu = _cpu() - c0
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({p.returncode}):\n{p.stderr}")
    m = SIM.search(p.stdout)
    if not m:
        raise SystemExit(f"no 'simulated ... s wall' line in the output:\n{p.stdout}")
    return wall, float(m.group(1)), p.stderr, cpu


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

    writer = "import cosim.log.stream, rerun.blueprint"
    floors = {"pass": [], "import numpy": [], "import rerun": [], writer: []}
    rows, bare = [], []
    load = []
    served = []
    os.environ["COSIM_LOG_SERVER_NAME"] = SERVER_NAME   # log_server.status() and stop() here
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        run_once(scn, out)  # build the FMU on first use, warm the page cache
        for code in floors:
            floor(code)
        subprocess.run([sys.executable, "-m", "cosim.cli", "log-server", "start"], env=_env(True),
                       check=True, capture_output=True)
        try:
            for _ in range(a.runs):  # interleaved, so that a change of the machine's load hits all alike
                load.append(os.getloadavg()[0])
                rows.append(run_once(scn, out))
                served.append(run_once(scn, out, server=True))
                bare.append(run_once(scn, out, flags=["--no-log"]))
                for code, ts in floors.items():
                    ts.append(floor(code))
            n_served = (log_server.status() or {}).get("served")
        finally:
            log_server.stop()
        _, _, err, _ = run_once(scn, out, ["-X", "importtime"])
    med = {code: statistics.median(ts) for code, ts in floors.items()}
    walls = [r[0] for r in rows]
    sims = [r[1] for r in rows]
    beyond = [r[0] - r[1] for r in rows]
    beyond_bare = [r[0] - r[1] for r in bare]
    beyond_served = [r[0] - r[1] for r in served]
    b = statistics.median(beyond)
    bs = statistics.median(beyond_served)
    print(f"(a) `cosim run {scn.name}` with logging, {a.runs} runs in fresh processes (medians), "
          f"{'bytecode cached' if BYTECODE else 'no bytecode cache (sources compiled at each start)'}; "
          f"load average {statistics.median(load):.1f} on {os.cpu_count()} cores")
    print("  with the log server's writer (every run after the first; the server served "
          f"{n_served} of {a.runs})")
    print(f"    end to end                        {statistics.median(r[0] for r in served):6.3f} s   "
          f"CPU {statistics.median(r[3] for r in served):.3f} s (the run; its writer is the server's)")
    print(f"    simulation (reported by the run)  {statistics.median(r[1] for r in served):6.3f} s")
    print(f"    beyond the simulation             {bs:6.3f} s  (min {min(beyond_served):.3f}, "
          f"max {max(beyond_served):.3f})   target <= 0.6 s: {'met' if bs <= 0.6 else 'NOT met'}")
    print("  without a log server (COSIM_LOG_SERVER=0, or the first run: the writer is a fork of the run)")
    print(f"    end to end                        {statistics.median(walls):6.3f} s   "
          f"CPU {statistics.median(r[3] for r in rows):.3f} s (run + writer)")
    print(f"    simulation (reported by the run)  {statistics.median(sims):6.3f} s")
    print(f"    beyond the simulation             {b:6.3f} s  (min {min(beyond):.3f}, max {max(beyond):.3f})"
          f"   target <= 0.6 s: {'met' if b <= 0.6 else 'NOT met'}")
    print(f"    the same run with --no-log: beyond the simulation {statistics.median(beyond_bare):.3f} s "
          f"(min {min(beyond_bare):.3f}), CPU {statistics.median(r[3] for r in bare):.3f} s")
    print(f"    floors, each a fresh process:     python -c pass {med['pass']:.3f} s, import numpy "
          f"{med['import numpy']:.3f} s, import rerun {med['import rerun']:.3f} s, "
          f"the writer's imports {med[writer]:.3f} s")

    imp = importtime(err)
    total = sum(c for c, d, _ in imp if d == 0)
    print(f"\n(b) -X importtime of one run (its own process; the writer is not traced): {total / 1e3:.0f} ms "
          "of imports in all; top level, cumulative")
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
