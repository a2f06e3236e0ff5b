"""cosim.log.process: the run's log written by a child process (the writer), as ``cosim run``
does (in a process that has not imported rerun: the CLI, or the tests' fresh processes). Compared with the in-process RunLog on the same rows (the reference); the writer's
failures (disk full, a writer that stops reading, a writer killed mid-run) end the parent's
writes with an error naming the file, never a hang; a parent killed mid-run leaves a file that
the writer closed, which ``rerun rrd verify`` accepts as it is."""

from __future__ import annotations

import os
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

rr = pytest.importorskip("rerun")

from cosim.errors import CosimError  # noqa: E402
from cosim.log import Arm, Layout, RunLog, read_scalars  # noqa: E402
from cosim.log import process  # noqa: E402
from cosim.log.process import LogProcess  # noqa: E402

from test_log import LAYOUT, SIGNALS, chunks, cli, column, expected  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(autouse=True)
def _no_analytics(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CI", os.environ.get("CI", "1"))


def verify(path: Path) -> None:
    v = cli("rrd", "verify", str(path))
    assert v.returncode == 0, v.stdout + v.stderr


def content(path: Path) -> dict[str, int]:
    """Rows per (entity, static) of a file, the recording's own properties left out."""
    out: dict[str, int] = {}
    for c in chunks(path):
        if c.entity_path.startswith("/__properties"):
            continue
        key = f"{c.entity_path} {'static' if c.is_static else ''}"
        out[key] = out.get(key, 0) + c.to_record_batch().num_rows
    return out


def link_frames(q: np.ndarray) -> np.ndarray:
    """The planar arm's link frames 0..2 (rotations about z, translations along the links)."""
    T = [np.eye(4)]
    for qi, length in zip(q, (1.0, 0.8)):
        c, s = np.cos(qi), np.sin(qi)
        A = np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])
        A[:3, 3] = A[:3, 0] * length
        T.append(T[-1] @ A)
    return np.array(T)


def test_the_writer_process_writes_what_the_in_process_log_writes(tmp_path: Path) -> None:
    """The same entities, rows and values, the arm's poses and link frames included (computed in
    this process, sent as arrays)."""
    t, data = expected(230)
    layout = Layout(LAYOUT.tracks, LAYOUT.effort, LAYOUT.estimates, LAYOUT.panels,
                    Arm(LAYOUT.arm.q, LAYOUT.arm.fk, link_frames, LAYOUT.arm.desired))
    kw = dict(layout=layout, recording_name="same", chunk_rows=100, t_span=2.3,
              metadata={"gain": 2.0}, scenario_text="x = 1\n", scenario_file="s.toml")
    with RunLog(SIGNALS, path=tmp_path / "ref.rrd", **kw) as ref:
        for a in range(0, 230, 100):
            ref.write(t[a:a + 100], data[a:a + 100])
        ref.event(1.0, "halfway", "WARN")
    log = LogProcess.start().open(SIGNALS, path=tmp_path / "child.rrd", **kw)
    for a in range(0, 230, 100):
        log.write(t[a:a + 100], data[a:a + 100].copy())
        data[a:a + 100] = np.nan      # the recorder reuses its buffer once write() returns
    log.event(1.0, "halfway", "WARN")
    log.close()
    assert log.error is None and log.t_last == t[-1]
    verify(tmp_path / "child.rrd")
    got, want = content(tmp_path / "child.rrd"), content(tmp_path / "ref.rrd")
    assert got == want and {"/world/arm ", "/world/arm_d ", "/world/arm/frames "} <= set(got)
    for entity in ("/robot/q/1", "/controller/theta_hat/4", "/tracking/q/2", "/controller/theta_hat/true/1"):
        for a, b in zip(read_scalars(tmp_path / "child.rrd", entity), read_scalars(tmp_path / "ref.rrd", entity)):
            np.testing.assert_array_equal(a, b)


def test_a_log_that_cannot_be_written_is_an_error_naming_the_file() -> None:
    """/dev/full: the writer's first write fails with ENOSPC; the parent learns it at a write
    (the pipe is closed) or at the close, with the file and the reason."""
    log = LogProcess.start().open(SIGNALS, layout=LAYOUT, path="/dev/full")
    t, data = expected(100)
    deadline = time.monotonic() + 30
    with pytest.raises(CosimError) as info:
        while time.monotonic() < deadline:
            log.write(t, data)
            time.sleep(0.05)
    log.close()
    assert "run log /dev/full" in str(info.value) and "No space left on device" in str(info.value)


def test_a_writer_that_stops_reading_stops_the_parent_with_an_error_not_a_hang(tmp_path, monkeypatch) -> None:
    monkeypatch.setattr(process, "STALL_S", 1.0)
    log = LogProcess.start().open(SIGNALS, layout=LAYOUT, path=tmp_path / "stopped.rrd")
    os.kill(log._proc.pid, signal.SIGSTOP)
    t, data = np.arange(5000) * 1e-3, np.zeros((5000, 11))
    t0 = time.monotonic()
    with pytest.raises(CosimError, match="the log writer read nothing for 1 s"):
        for _ in range(100):      # 44 MB: far beyond the pipe's buffer
            log.write(t, data)
    assert time.monotonic() - t0 < 15
    log.close()
    assert log._proc.poll() is not None   # killed, not left behind


DRIVER = """
import os, signal, sys
import numpy as np
sys.path.insert(0, sys.argv[2])
from test_log import LAYOUT, SIGNALS, expected
from cosim.log.process import LogProcess
log = LogProcess.start().open(SIGNALS, layout=LAYOUT, path=sys.argv[1])
t, data = expected(300)
for a in range(0, 300, 100):
    log.write(t[a:a + 100], data[a:a + 100])
print(log._proc.pid, flush=True)
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_a_run_killed_midway_leaves_a_log_the_writer_closed(tmp_path: Path) -> None:
    """kill -9 of the run's process: the writer writes every row it received and closes the
    file with its footer (no `rerun rrd migrate` needed) and an event saying so."""
    f = tmp_path / "killed.rrd"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(ROOT / "tests"),
                                                       os.environ.get("PYTHONPATH", "")]))
    p = subprocess.run([sys.executable, "-c", DRIVER, str(f), str(ROOT / "tests")], capture_output=True,
                       text=True, env=env, timeout=60)
    assert p.returncode == -9, p.stderr
    pid = int(p.stdout.split()[0])
    deadline = time.monotonic() + 30
    while Path(f"/proc/{pid}").exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    verify(f)
    t, _ = read_scalars(f, "/robot/q/1")
    assert t.size == 300
    texts = [x for c in chunks(f) if c.entity_path == "/events" for x in column(c, "TextLog:text")]
    assert any("ended without closing the log" in str(x) for x in texts), texts


def _small_files() -> None:
    resource.setrlimit(resource.RLIMIT_FSIZE, (1_000_000, 1_000_000))


def test_cosim_run_whose_log_cannot_grow_fails_with_an_error_naming_the_log(tmp_path: Path) -> None:
    """The writer's file stops growing midway (a file size limit of 1 MB, EFBIG; the default
    scenario's log is about 5 MB): `cosim run` ends with exit 1 and an error line naming the
    .rrd, no hang."""
    scen = ROOT / "scenarios" / "slotine_li_2link.toml"
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    subprocess.run([sys.executable, "-m", "cosim.cli", "run", str(scen), "--no-log", "-q", "--t-end", "0.01"],
                   env=env, check=True, capture_output=True, timeout=120)   # FMU built outside the limit
    p = subprocess.run([sys.executable, "-m", "cosim.cli", "run", str(scen), "--out", str(tmp_path), "-q"],
                       capture_output=True, text=True, env=env, preexec_fn=_small_files, timeout=120)
    assert p.returncode == 1, p.stdout + p.stderr
    line = next(ln for ln in p.stderr.splitlines() if ln.startswith("error:"))
    f = next(tmp_path.glob("*.rrd"))
    assert line.startswith(f"error: run log {f}: writing the file failed"), p.stderr
    assert "File too large" in p.stderr    # rerun's own line, with the OS error
    assert "Traceback" not in p.stderr


def test_a_run_streams_to_a_viewer_through_its_writer(tmp_path: Path) -> None:
    """cosim run --connect URL (a fresh process: the writer writes the log): the writer reaches
    the viewer (here a gRPC server hosted in this process) before the run starts, and streams
    to it beside the file."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = rr.RecordingStream("test_viewer_stand_in")
    url = server.serve_grpc(grpc_port=port)
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    try:
        p = subprocess.run([sys.executable, "-m", "cosim.cli", "run", str(ROOT / "scenarios" / "slotine_li_2link.toml"),
                            "--t-end", "0.2", "--connect", url, "--out", str(tmp_path), "-q"],
                           capture_output=True, text=True, env=env, timeout=120)
    finally:
        server.disconnect()
    assert p.returncode == 0, p.stderr
    f = next(tmp_path.glob("*.rrd"))
    assert read_scalars(f, "/robot/q/1")[0].size == 201
    verify(f)


# -- the session's writer (cosim.run from Python) --------------------------------------------------

SESSION = r"""
import json, os, sys
import cosim
from cosim.log import process
scn, out = sys.argv[1], sys.argv[2]
pids = []
for i in range(2):
    r = cosim.run(scn, t_end=0.3, out_dir=out)
    pids.append(process._session._proc.pid if process._session is not None else None)
os.kill(pids[-1], 9)   # the writer died between runs: the next run has a new one
os.waitpid(pids[-1], 0)
r = cosim.run(scn, t_end=0.3, out_dir=out)
pids.append(process._session._proc.pid)
child = os.fork()
if child == 0:   # a forked process (a sweep's worker) does not write through its parent's writer
    cosim.run(scn, t_end=0.3, out_dir=out)
    os._exit(0 if process._session._proc.pid != pids[-1] else 3)
_, code = os.waitpid(child, 0)
print(json.dumps({"pids": pids, "fork": code, "rerun": "rerun" in sys.modules,
                  "files": len(os.listdir(out))}))
"""


def test_the_python_api_writes_its_logs_through_one_writer_per_session(tmp_path: Path) -> None:
    import json

    env = {k: v for k, v in os.environ.items() if k != "COSIM_LOG_IN_PROCESS"}
    p = subprocess.run([sys.executable, "-c", SESSION, str(ROOT / "scenarios" / "slotine_li_2link.toml"),
                        str(tmp_path)], capture_output=True, text=True, timeout=240, env=env)
    assert p.returncode == 0, p.stderr
    got = json.loads(p.stdout.strip().splitlines()[-1])
    assert got["pids"][0] == got["pids"][1] != got["pids"][2]      # reused; replaced once it died
    assert got["fork"] == 0 and not got["rerun"] and got["files"] == 4
    for f in tmp_path.glob("*.rrd"):
        verify(f)


def test_COSIM_LOG_IN_PROCESS_logs_in_the_run_s_process(tmp_path: Path) -> None:
    code = ("import sys, cosim; cosim.run(sys.argv[1], t_end=0.2, out_dir=sys.argv[2]); "
            "from cosim.log import process; print(process._session is None, 'rerun' in sys.modules)")
    p = subprocess.run([sys.executable, "-c", code, str(ROOT / "scenarios" / "slotine_li_2link.toml"),
                        str(tmp_path)], capture_output=True, text=True, timeout=120,
                       env=dict(os.environ, COSIM_LOG_IN_PROCESS="1"))
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == ["True", "True"]
    verify(next(tmp_path.glob("*.rrd")))


def test_a_session_writer_that_failed_is_replaced() -> None:
    """/dev/full: the log's error reaches the run; the session then starts another writer."""
    w = LogProcess.session()
    assert LogProcess.session() is w    # idle: the same one
    log = w.open(SIGNALS, layout=LAYOUT, path="/dev/full")
    t, data = expected(100)
    deadline = time.monotonic() + 30
    with pytest.raises(CosimError, match="No space left on device"):
        while time.monotonic() < deadline:
            log.write(t, data)
            time.sleep(0.05)
    log.close()
    assert log.error is not None and LogProcess.session() is not w


def test_a_busy_session_writer_is_not_shared(tmp_path: Path) -> None:
    """A run in another thread while one logs: a writer of its own, and the busy one, once
    closed, ends (nobody will use it again)."""
    w = LogProcess.session()
    log = w.open(SIGNALS, layout=LAYOUT, path=tmp_path / "busy.rrd")
    other = LogProcess.session()
    assert other is not w
    t, data = expected(100)
    log.write(t, data)
    log.close()
    assert log.error is None and w._proc.wait(timeout=10) == 0
    verify(tmp_path / "busy.rrd")
    assert LogProcess.session() is other


def test_a_session_writer_writes_one_log_after_another(tmp_path: Path) -> None:
    t, data = expected(230)
    w = LogProcess.session()
    for i in range(3):
        log = w.open(SIGNALS, layout=LAYOUT, path=tmp_path / f"{i}.rrd", chunk_rows=100, t_span=2.3)
        assert log is w
        for a in range(0, 230, 100):
            log.write(t[a:a + 100], data[a:a + 100])
        log.close()
        assert log.error is None and w._proc.poll() is None   # alive, for the next log
        verify(tmp_path / f"{i}.rrd")
        assert LogProcess.session() is w
    assert content(tmp_path / "0.rrd") == content(tmp_path / "2.rrd")
    process._end_session()    # as at exit: the writer ends with its input
    assert w._proc.wait(timeout=10) == 0
