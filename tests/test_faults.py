"""Faults of FMUs and of the process: the fault-injection FMU of tests/fmus/fault (FMI 2.0 and 3.0)
returns Error or Discard, writes NaN, segfaults, aborts, exits or hangs at t = 0.5 s; what a run
reports for each, in process and isolated in a child process (``isolate = true``); and what
SIGINT, SIGTERM and kill -9 leave behind. Runs that kill their process run in subprocesses, started
together so that their start-up overlaps."""

from __future__ import annotations

import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import cosim
from cosim import guard
from cosim.cli import main
from cosim.log import read_scalars
from fault_modes import FAULTS

# A log cut short by a kill has no footer; Rerun's reader says so, and reads it.
pytestmark = pytest.mark.filterwarnings("ignore:RRD file has no footer")

ROOT = Path(__file__).parent.parent
SCEN = ROOT / "scenarios" / "slotine_li_2link.toml"
VERSIONS = pytest.mark.parametrize("v", [2, 3], ids=["fmi2", "fmi3"])
X = "/plant/x/1"  # the entity of the fault FMU's output x


def scenario(path: Path, fmu: Path, *, fault: str = "none", t_end: float = 1.0,
             step: float = 1e-3, plant: str = "", logging: str = "") -> Path:
    """A one-block scenario: the fault FMU as 'plant', u = 0, logged to ``path.parent/out``."""
    path.write_text(f"""
[simulation]
t_end = {t_end}
step = {step}

[components.plant]
fmu = "{fmu}"
inputs = {{ u = 0.0 }}
params = {{ fault = {FAULTS[fault]} }}
{plant}

[logging]
dir = "out"
{logging}
""")
    return path


def rrd(tmp: Path) -> Path:
    files = sorted(f for f in (tmp / "out").glob("*.rrd") if not f.name.endswith(".backup.rrd"))
    assert len(files) == 1, files
    return files[0]


def verify(path: Path) -> None:
    cmd = [shutil.which("rerun")] if shutil.which("rerun") else [sys.executable, "-m", "rerun"]
    p = subprocess.run(cmd + ["rrd", "verify", str(path)], capture_output=True, text=True,
                       env=dict(os.environ, CI="1"), timeout=60)
    assert p.returncode == 0, p.stdout + p.stderr


def last_sample(path: Path) -> float:
    t, x = read_scalars(path, X)
    assert len(t) and np.all(np.diff(t) > 0)
    w = 2 * math.pi  # the data are the oscillator's, not garbage
    ok = np.isfinite(x)
    np.testing.assert_allclose(x[ok], np.cos(w * t[ok]), atol=1e-9)
    return float(t[-1])


_CHILDREN: list[subprocess.Popen] = []


def _die_with_parent() -> None:
    """In the child before exec: SIGKILL when the test process dies (PR_SET_PDEATHSIG), so that
    a run that hangs forever never outlives a test run that was killed or timed out."""
    import ctypes
    ctypes.CDLL(None).prctl(1, signal.SIGKILL)


def spawn(args: list[str], tmp: Path, **kw) -> subprocess.Popen:
    """``cosim`` (or ``python args``) in a subprocess, with its temporary folder in tmp/tmp."""
    (tmp / "tmp").mkdir(exist_ok=True)
    env = dict(os.environ, CI="1", TMPDIR=str(tmp / "tmp"),
               PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    cmd = args if args[0] == "-c" else ["-m", "cosim.cli", *args]
    p = subprocess.Popen([sys.executable, *cmd], env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, cwd=tmp, preexec_fn=_die_with_parent, **kw)
    _CHILDREN.append(p)
    return p


@pytest.fixture(autouse=True)
def _no_child_left():
    """A test that fails while its subprocesses run (an FMU that hangs) kills them."""
    yield
    while _CHILDREN:
        p = _CHILDREN.pop()
        if p.poll() is None:
            p.kill()
            p.communicate()


@pytest.fixture
def dirs(tmp_path):
    """A fresh folder per case: dirs("name") -> tmp_path/name."""
    def make(name: str) -> Path:
        d = tmp_path / name
        d.mkdir()
        return d
    return make


# ---------------------------------------------------------------------------------------------
# the FMU itself


@VERSIONS
def test_fault_fmu_without_fault_is_a_harmonic_oscillator(tmp_path, fault_fmus, v):
    """x = cos(2 pi t), v = -2 pi sin(2 pi t), a = -(2 pi)^2 x with x0 = 1, v0 = 0, u = 0."""
    res = cosim.run(scenario(tmp_path / "s.toml", fault_fmus[v]), log=False)
    assert res.status == "completed" and res.time[-1] == pytest.approx(1.0)
    w = 2 * math.pi
    np.testing.assert_allclose(res["plant.x"][:, 0], np.cos(w * res.time), atol=1e-9)
    np.testing.assert_allclose(res["plant.v"][:, 0], -w * np.sin(w * res.time), atol=1e-8)
    np.testing.assert_allclose(res["plant.a"][:, 0], -w * w * res["plant.x"][:, 0], atol=1e-9)


# ---------------------------------------------------------------------------------------------
# faults that the process survives: in process and isolated


@VERSIONS
@pytest.mark.parametrize("isolate", [False, True], ids=["in-process", "isolated"])
@pytest.mark.parametrize("fault", ["error", "discard"])
def test_error_status_ends_the_run_naming_block_function_status_and_time(
        dirs, fault_fmus, capsys, v, fault, isolate):
    d = dirs("case")
    s = scenario(d / "s.toml", fault_fmus[v], fault=fault, plant=f"isolate = {str(isolate).lower()}")
    assert main(["run", str(s), "--out", str(s.parent / "out"), "-q"]) == 1
    err = capsys.readouterr().err
    line = next(ln for ln in err.splitlines() if ln.startswith("error:"))
    assert "block 'plant'" in line and f"fmi{v}DoStep" in line and "t = 0.5 s" in line
    # Discard may be retaken with substeps first; then the message still names the status
    assert f"fmi{v}{fault.capitalize()}" in line or fault in line.lower(), line
    assert "Traceback" not in err
    verify(rrd(d))
    assert last_sample(rrd(d)) >= 0.49


@VERSIONS
def test_discard_is_retaken_with_substeps_and_matches_the_run_at_the_smaller_step(dirs, fault_fmus, capsys, v):
    """Steps of 1 ms in [0.5, 0.6) s are discarded, steps of 0.5 ms accepted: the run completes,
    each of the 100 steps retaken as 2 substeps (an event each), and every sample equals the run
    at 0.5 ms (the same RK4 substeps). Isolated, the child saves and restores the FMU's state on
    the master's word: the same events and numbers, bit for bit."""
    d = dirs("case")
    s = scenario(d / "s.toml", fault_fmus[v], fault="discard")
    s.write_text(s.read_text().replace("fault = 2", "fault = 2, max_step = 0.0005, duration = 0.0995"))
    res = cosim.run(s, log=False)
    assert res.status == "completed" and res.time[-1] == pytest.approx(1.0)
    rejected = [e for e in res.events if e.kind == "step rejected"]
    assert len(rejected) == 100 and all("2 substeps" in e.message and e.source == "plant" for e in rejected)
    assert rejected[0].t == pytest.approx(0.5) and rejected[-1].t == pytest.approx(0.599)
    fine = cosim.run(s, log=False, step=0.0005)
    assert not [e for e in fine.events if e.kind == "step rejected"]
    np.testing.assert_allclose(fine.time[::2], res.time, atol=1e-12)
    np.testing.assert_allclose(res["plant.x"], fine["plant.x"][::2], rtol=0, atol=1e-12)

    iso = cosim.run(s, log=False, isolate=True)
    assert iso.status == "completed" and iso.events == res.events
    np.testing.assert_array_equal(iso.data, res.data)
    assert main(["run", str(s), "--out", str(d / "out"), "-q", "--isolate"]) == 0
    assert "completed" in capsys.readouterr().out
    verify(rrd(d))


@VERSIONS
def test_nan_output_is_a_diverged_result_with_its_time(dirs, fault_fmus, capsys, v):
    d = dirs("case")
    s = scenario(d / "s.toml", fault_fmus[v], fault="nan")
    assert main(["run", str(s), "--out", str(s.parent / "out"), "-q"]) == 0
    assert main(["run", str(s), "--out", str(s.parent / "out"), "-q", "--strict", "--no-log"]) == 1
    out = capsys.readouterr().out
    assert "DIVERGED: diverged at t = 0.501 s: plant.x is not finite" in out
    verify(rrd(d))
    assert last_sample(rrd(d)) >= 0.49


@VERSIONS
@pytest.mark.parametrize("fault,how", [("segfault", "signal 11"), ("abort", "signal 6"),
                                       ("exit", "exit code 3")])
def test_isolated_crash_is_reported_and_the_master_survives(dirs, fault_fmus, capsys, v, fault, how):
    d = dirs("case")
    s = scenario(d / "s.toml", fault_fmus[v], fault=fault, plant="isolate = true")
    assert main(["run", str(s), "--out", str(s.parent / "out"), "-q"]) == 1
    err = capsys.readouterr().err
    assert f"error: block 'plant' crashed ({how}) in fmi{v}DoStep at t = 0.5 s" in err
    verify(rrd(d))
    assert last_sample(rrd(d)) >= 0.49


@VERSIONS
def test_isolated_hang_times_out_and_the_master_survives(dirs, fault_fmus, capsys, v):
    d = dirs("case")
    s = scenario(d / "s.toml", fault_fmus[v], fault="hang", plant="timeout_s = 0.5")
    t0 = time.monotonic()
    assert main(["run", str(s), "--out", str(s.parent / "out"), "-q", "--isolate"]) == 1
    assert time.monotonic() - t0 < 10
    err = capsys.readouterr().err
    assert f"error: block 'plant' did not return from fmi{v}DoStep within 0.5 s at t = 0.5 s" in err
    verify(rrd(d))
    assert last_sample(rrd(d)) >= 0.49


def test_isolated_runs_give_the_same_numbers_as_in_process():
    """The closed loop of Slotine & Li with the arm FMU out of process: every signal equal,
    bit for bit (the same FMI calls in the same order, values through shared memory)."""
    ref = cosim.run(SCEN, t_end=0.3, log=False)
    iso = cosim.run(SCEN, t_end=0.3, log=False, isolate=True)
    assert iso.components["robot"] == ref.components["robot"]
    np.testing.assert_array_equal(iso.time, ref.time)
    np.testing.assert_array_equal(iso.data, ref.data)


def test_isolated_fmu_takes_the_connected_inputs_at_t0(fmu_cache):
    """The child leaves initialization mode only when the master sends the inputs at t0: ddq of
    the Puma arm at t0 is D^-1 (tau - C dq - g) with the controller's torque at t0, not with the
    start value 0 of tau (22 rad/s^2 off on joint 3 when the child left it without them)."""
    from cosim import robots
    path = ROOT / "scenarios" / "computed_torque_puma560.toml"
    res = cosim.run(path, t_end=0.002, log=False, isolate=True)
    q, dq, ddq, tau = (res[n][0] for n in ("robot.q", "robot.dq", "robot.ddq", "controller.tau"))
    arm = robots.load("puma560")
    np.testing.assert_allclose(arm.inverse_dynamics(q, dq, ddq), tau, rtol=1e-9, atol=1e-9)
    assert np.abs(arm.forward_dynamics(q, dq, np.zeros_like(tau)) - ddq).max() > 10.0


def test_isolated_feedthrough_output_follows_its_input(tmp_path, fault_fmus):
    """a = -omega^2 x + u is direct feedthrough: the second round trip per step (io) carries it."""
    for v in (2, 3):
        s = scenario(tmp_path / "s.toml", fault_fmus[v], t_end=0.2)
        s.write_text(s.read_text().replace("u = 0.0", "u = 0.25"))
        ref = cosim.run(s, log=False)
        iso = cosim.run(s, log=False, isolate=True)
        np.testing.assert_array_equal(iso.data, ref.data)
        np.testing.assert_allclose(ref["plant.a"][:, 0], -(2 * math.pi) ** 2 * ref["plant.x"][:, 0] + 0.25,
                                   atol=1e-9)


@pytest.mark.parametrize("field,value,needle", [
    ("components.plant.isolate", "1", "expected true or false"),
    ("components.plant.timeout_s", "0", "expected seconds"),
    ("components.plant.timeout_s", "nan", "expected a finite number"),
    ("logging.flush_interval", "-1", "flush_interval must be"),
    ("logging.flush_interval", "inf", "logging.flush_interval"),
])
def test_bad_isolation_and_flush_fields_are_refused(tmp_path, fault_fmus, capsys, field, value, needle):
    s = scenario(tmp_path / "s.toml", fault_fmus[2])
    assert main(["run", str(s), "--out", str(s.parent / "out"), "-q", "--set", f"{field}={value}"]) == 2
    err = capsys.readouterr().err
    assert field in err and needle in err and "Traceback" not in err
    assert not (tmp_path / "out").exists()


def test_isolate_is_for_fmus_only(tmp_path, capsys):
    assert main(["check", str(SCEN), "--set", "controller.isolate=true"]) == 2
    assert "controller.isolate: 'isolate' applies to FMUs only" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------
# faults that end the process: subprocesses


def test_in_process_crash_ends_the_process_and_the_log_is_readable_up_to_it(dirs, fault_fmus):
    """Without isolation a segfault or an abort takes the process with it, by the same signal
    (exit status 128 + signal), after one line naming the block, the FMI function and the time;
    the log is flushed and closed first (footer included: `rerun rrd verify` passes), also with
    --no-log (no log to close: the line alone). An exit (no signal) says nothing; what was sent
    is in the file (sent every 50 rows here), readable by Rerun's reader, and `rerun rrd
    migrate` adds the footer `rerun rrd verify` wants."""
    cases = {}
    for v, fault, code, no_log in ((2, "segfault", -11, False), (2, "abort", -6, False), (2, "exit", 3, False),
                                   (3, "segfault", -11, False), (3, "abort", -6, True)):
        d = dirs(f"{fault}{v}")
        s = scenario(d / "s.toml", fault_fmus[v], fault=fault, logging="chunk_rows = 50")
        cases[(v, fault)] = (d, code, no_log, spawn(["run", str(s), "-q"] + ["--no-log"] * no_log, d))
    for (v, fault), (d, code, no_log, p) in cases.items():
        _, err = p.communicate(timeout=60)
        assert p.returncode == code, (v, fault, p.returncode, err)
        assert "Traceback" not in err
        if fault == "exit":
            assert err.strip() == ""
            f = rrd(d)
            assert last_sample(f) >= 0.49
            subprocess.run([sys.executable, "-m", "rerun", "rrd", "migrate", str(f)],
                           capture_output=True, env=dict(os.environ, CI="1"), timeout=60, check=True)
            verify(f)
            continue
        name = signal.Signals(-code).name
        lines = err.strip().splitlines()
        assert len(lines) == 1, err
        assert lines[0].startswith(f"error: block 'plant' crashed (signal {-code}, {name}) in fmi{v}DoStep "
                                   "at t = 0.5 s; the process ends with it (with isolate = true only the run fails)"), err
        if no_log:
            assert lines[0].endswith("fails)") and not (d / "out").exists()
            continue
        assert lines[0].endswith("; the log was flushed and closed"), err
        f = rrd(d)
        verify(f)                        # closed by the handler: the footer is there
        assert last_sample(f) == 0.5     # every row up to the step that crashed
    assert not list((cases[(2, "segfault")][0] / "tmp").glob("cosim-run-*"))  # the scratch folder removed


def test_a_crash_outside_an_fmu_call_ends_the_process_silently_as_before(dirs):
    """The handler speaks only for the main thread inside an FMU call: a crash in the main
    thread's own code (here with the GIL held: ctypes.string_at is a Python-API call) or in
    another thread ends the process by its signal at once, with nothing printed and no hang."""
    body = ("import ctypes, threading\n"
            "from cosim import guard\n"
            "with guard.signals():\n"
            "    {}\n")
    procs = {where: spawn(["-c", body.format(code)], dirs(where)) for where, code in (
        ("main", "ctypes.string_at(0)"),
        ("thread", "t = threading.Thread(target=ctypes.string_at, args=(0,)); t.start(); t.join()"))}
    for where, p in procs.items():
        _, err = p.communicate(timeout=30)
        assert p.returncode == -signal.SIGSEGV, (where, err)
        assert err.strip() == "", (where, err)


def test_the_crash_handler_is_there_during_a_run_only(tmp_path, fault_fmus):
    """Installed for the run (the handler of SIGSEGV is ours while it steps) and the previous one
    put back after (pytest's faulthandler here), also after a run that fails."""
    import ctypes

    def current(sig=signal.SIGSEGV) -> int | None:
        sa = guard._Sigaction()
        assert ctypes.CDLL(None).sigaction(sig, None, ctypes.byref(sa)) == 0
        return sa.handler

    before = current()
    seen = []
    res = cosim.run(SCEN, t_end=0.05, log=False, progress=lambda t: seen.append(current()))
    assert res.status == "completed" and seen
    ours = ctypes.cast(guard._fatal_cb, ctypes.c_void_p).value
    assert set(seen) == {ours} and ours != before
    assert current() == before and current(signal.SIGABRT) != ours
    failing = scenario(tmp_path / "error.toml", fault_fmus[2], fault="error")
    with pytest.raises(cosim.FMUError):    # the FMU returns fmi2Error at t = 0.5 s
        cosim.run(failing, log=False, progress=lambda t: seen.append(current()))
    assert set(seen) == {ours} and current() == before


def test_ctrl_c_stops_an_fmu_that_hangs_in_process(dirs, fault_fmus):
    """SIGINT while the main thread is blocked in the FMU's doStep: the watchdog flushes and
    closes the log, says where the run was, and the process exits 130."""
    procs = {}
    for v in (2, 3):
        d = dirs(f"hang{v}")
        s = scenario(d / "s.toml", fault_fmus[v], fault="hang", logging="chunk_rows = 50")
        procs[v] = (d, spawn(["run", str(s), "-q"], d))
    for v, (d, p) in procs.items():
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:  # until the rows up to t = 0.499 s are in the file
            files = list((d / "out").glob("*.rrd"))
            try:
                if files and len(read_scalars(files[0], X)[0]) >= 500:
                    break
            except (RuntimeError, ValueError):  # the file is there, its first frames not yet
                pass
            time.sleep(0.1)
        time.sleep(0.5)  # the last step before the hang takes microseconds: now it is in doStep
        p.send_signal(signal.SIGINT)
    for v, (d, p) in procs.items():
        _, err = p.communicate(timeout=30)
        assert p.returncode == 130, err
        assert f"interrupted by SIGINT while block 'plant' was in fmi{v}DoStep at t = 0.5 s" in err
        verify(rrd(d))
        assert last_sample(rrd(d)) >= 0.49


KILL_DRIVER = """
import sys, time, cosim
marks = open(sys.argv[2], "w", buffering=1)
def progress(t):
    marks.write(f"{t} {time.monotonic()}\\n")
cosim.run(sys.argv[1], progress=progress, keep=False)
"""


def progress_marks(path: Path) -> np.ndarray:
    """(sim time, wall time) of each progress call of the KILL_DRIVER so far."""
    lines = path.read_text().splitlines() if path.exists() else []
    return np.array([[float(x) for x in ln.split()] for ln in lines if len(ln.split()) == 2]
                    ).reshape(-1, 2)


def test_signals_and_kill_on_a_long_logged_run(dirs, fault_fmus):
    """A run of ten hours of simulated time (the compiled loop takes one hour in seconds), logged
    with chunks too long to fill in the test (the wall time alone bounds the sends): SIGINT and SIGTERM stop it with a verified log and exit
    130 / 143; kill -9 after 5 s of running leaves a log whose data end at most one
    second of wall time before the kill; the next start removes the killed run's temporary
    folder and names its log."""
    runs = {}
    for name in ("INT", "TERM", "KILL"):
        d = dirs(name)
        s = scenario(d / "s.toml", fault_fmus[2], t_end=36000.0, logging="chunk_rows = 65536")
        args = ["-c", KILL_DRIVER, str(s), str(d / "marks")] if name == "KILL" else ["run", str(s), "-q"]
        runs[name] = (d, spawn(args, d))

    def running(name: str) -> bool:
        d, p = runs[name]
        assert p.poll() is None, p.communicate()
        if name == "KILL":
            m = progress_marks(d / "marks")
            return len(m) > 1 and m[-1, 1] - m[0, 1] > 5.0
        files = list((d / "out").glob("*.rrd"))
        try:  # past t = 0.5 s in the file (under load a run can be slow to get there)
            return bool(files) and read_scalars(files[0], X)[0][-1] > 0.6
        except (RuntimeError, ValueError, IndexError):  # the file is there, its first frames not yet
            return False

    deadline = time.monotonic() + 60
    while not all(running(n) for n in runs) and time.monotonic() < deadline:
        time.sleep(0.2)
    for name, (d, p) in runs.items():
        p.send_signal(getattr(signal, f"SIG{name}"))
    w_kill = time.monotonic()
    for name, code in (("INT", 130), ("TERM", 143)):
        d, p = runs[name]
        _, err = p.communicate(timeout=30)
        assert p.returncode == code, err
        assert f"interrupted by SIG{name} at t = " in err and "the log was flushed and closed" in err
        verify(rrd(d))
        assert last_sample(rrd(d)) > 0.5, err
        assert not list((d / "tmp").iterdir())  # its temporary folder went at exit

    d, p = runs["KILL"]
    p.communicate(timeout=30)
    assert p.returncode == -9
    marks = progress_marks(d / "marks")
    sim, wall = marks[:, 0], marks[:, 1]
    rtf = (sim[-1] - sim[0]) / (wall[-1] - wall[0])
    assert w_kill - wall[-1] < 0.2 and rtf > 1  # the progress marks reach the kill
    t_read = last_sample(rrd(d))
    lost = (sim[-1] - t_read) / rtf + (w_kill - wall[-1])
    assert 0 <= lost <= 1.0, (lost, rtf)
    left = list((d / "tmp").iterdir())
    assert [f.name.startswith("cosim-run-") for f in left] == [True]

    # what the next start does (cosim.runner.run -> guard.scratch_dir) removes it and names the
    # unclosed log, which the CLI prints as a note
    notes = guard.clean_stale(d / "tmp")
    guard.stale_notes()  # taken, so that later CLI calls of this process do not print them
    assert not list((d / "tmp").iterdir())
    assert len(notes) == 1 and f"a previous run ended without closing its log {rrd(d)}" in notes[0]


def test_the_next_start_removes_a_killed_runs_folder_and_the_cli_says_so(tmp_path, fault_fmus):
    """A scratch folder whose lock no process holds is a killed run's: the next `cosim run`
    removes it and prints where that run's log is; a live process's folder is left alone."""
    tmp = tmp_path / "tmp"
    s = scenario(tmp_path / "s.toml", fault_fmus[2], t_end=0.01, logging="enabled = false")
    p = spawn(["-c", "import cosim.guard as g, time, sys; g.scratch_dir(); sys.stdout.write('up\\n');"
               " sys.stdout.flush(); time.sleep(60)"], tmp_path, stdin=subprocess.DEVNULL)
    try:
        assert p.stdout.readline() == "up\n"  # a live process with its own folder
        live = list(tmp.iterdir())
        assert len(live) == 1
        dead = tmp / "cosim-run-99999-abc"
        (dead / "cosim-plant-x").mkdir(parents=True)
        (dead / ".lock").touch()
        log = tmp_path / "old.rrd"
        log.write_bytes(b"x")
        (dead / "log").write_text(str(log))
        q = spawn(["run", str(s), "-q"], tmp_path)
        _, err = q.communicate(timeout=60)
        assert q.returncode == 0, err
        assert not dead.exists() and all(f.exists() for f in live)
        assert f"note: a previous run ended without closing its log {log}" in err
    finally:
        p.kill()
        p.communicate()
