"""cosim.log.server: the resident log server whose spare writer, rerun imported, becomes the next
``cosim run``'s writer. Real processes throughout: the server started as a user would (``cosim
log-server start``, or left behind by a run), runs of the CLI in fresh processes, real .rrd files
that Rerun's own tools read. Each test has a server of its own (``COSIM_LOG_SERVER_NAME``) and
stops it; the rest of the suite runs with ``COSIM_LOG_SERVER=0`` (conftest)."""

from __future__ import annotations

import os
import resource
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rerun")
if not sys.platform.startswith("linux"):
    pytest.skip("the log server runs on Linux (abstract Unix sockets)", allow_module_level=True)

from cosim.log import read_scalars, server  # noqa: E402
from cosim.log.process import LogProcess  # noqa: E402

from test_log import LAYOUT, SIGNALS, chunks, column, expected  # noqa: E402
from test_log_process import content, verify  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "scenarios" / "slotine_li_2link.toml"


@pytest.fixture
def env(monkeypatch: pytest.MonkeyPatch):
    """The environment of runs that use a log server of this test's own; stopped at the end."""
    name = f"test-{uuid.uuid4().hex[:12]}"
    monkeypatch.setenv("COSIM_LOG_SERVER", "1")
    monkeypatch.setenv("COSIM_LOG_SERVER_NAME", name)      # server.status() etc. in this process
    monkeypatch.setenv("COSIM_LOG_SERVER_IDLE", "120")      # a killed test leaves none for long
    e = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    yield e
    server.stop()
    server_gone(server.status)


def cosim(*args: str, env: dict, cwd: Path | None = None, **kw) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "cosim.cli", *args], capture_output=True, text=True,
                          env=env, cwd=cwd, timeout=180, **kw)


def start(env: dict) -> dict:
    p = cosim("log-server", "start", env=env)
    assert p.returncode == 0, p.stderr
    assert "spare writer ready" in p.stdout, p.stdout
    st = server.status()
    assert st is not None and st["spare"] == "ready"
    return st


def test_the_first_run_leaves_a_server_whose_writer_logs_the_next_run_as_its_own_fork_would(
        tmp_path: Path, env: dict) -> None:
    """No server: the run forks its writer and leaves a server at its exit. The next run, started
    in another folder with a relative --out, gets the server's spare: its file lands in that
    folder (the run's working folder reached the writer) and holds what the forked writer wrote."""
    assert server.status() is None
    first = cosim("run", str(SCENARIO), "--t-end", "0.5", "--out", str(tmp_path / "forked"), env=env)
    assert first.returncode == 0, first.stderr
    assert "started the log server: the next runs start faster (`cosim log-server stop` ends it" in first.stderr
    st = server.wait_ready(60.0)
    assert st is not None and st["served"] == 0
    work = tmp_path / "elsewhere"
    work.mkdir()
    second = cosim("run", str(SCENARIO), "--t-end", "0.5", "--out", "runs", "-q", env=env, cwd=work)
    assert second.returncode == 0, second.stderr
    assert server.status()["served"] == 1 and "started the log server" not in second.stderr
    forked, = (tmp_path / "forked").glob("*.rrd")
    served, = (work / "runs").glob("*.rrd")
    verify(served)
    assert content(served) == content(forked)
    for entity in ("/robot/q/1", "/controller/tau/2", "/controller/theta_hat/4"):
        for a, b in zip(read_scalars(served, entity), read_scalars(forked, entity)):
            assert a.size == 501
            np.testing.assert_array_equal(a, b)
    third = cosim("run", str(SCENARIO), "--t-end", "0.2", "--out", str(tmp_path / "third"), "-q", env=env)
    assert third.returncode == 0 and server.wait_ready(60.0)["served"] == 2   # a new spare each time


def _small_files() -> None:
    resource.setrlimit(resource.RLIMIT_FSIZE, (1_000_000, 1_000_000))


def test_the_served_writer_has_the_runs_limits_and_tells_its_failure_on_the_runs_stderr(
        tmp_path: Path, env: dict) -> None:
    """The run's file-size limit (1 MB; the default scenario's log is about 5 MB) reaches the
    served writer, whose failure ends `cosim run` with exit 1 and the error line naming the .rrd,
    and rerun's own line on the run's stderr, as with a forked writer (test_log_process)."""
    start(env)
    p = cosim("run", str(SCENARIO), "--out", str(tmp_path), "-q", env=env, preexec_fn=_small_files)
    assert p.returncode == 1, p.stdout + p.stderr
    assert server.status()["served"] == 1
    f, = tmp_path.glob("*.rrd")
    line = next(ln for ln in p.stderr.splitlines() if ln.startswith("error:"))
    assert line.startswith(f"error: run log {f}: writing the file failed"), p.stderr
    assert "File too large" in p.stderr and "Traceback" not in p.stderr


DRIVER = """
import os, signal, sys
sys.path.insert(0, sys.argv[2])
from test_log import LAYOUT, SIGNALS, expected
from cosim.log import server
from cosim.log.process import LogProcess
proc, why = server.writer()
assert why == "ok", why
log = LogProcess.start(proc=proc).open(SIGNALS, layout=LAYOUT, path=sys.argv[1])
t, data = expected(300)
for a in range(0, 300, 100):
    log.write(t[a:a + 100], data[a:a + 100])
print(proc.pid, flush=True)
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_a_run_killed_midway_leaves_a_log_its_served_writer_closed(tmp_path: Path, env: dict) -> None:
    start(env)
    f = tmp_path / "killed.rrd"
    e = dict(env, PYTHONPATH=os.pathsep.join([env["PYTHONPATH"], str(ROOT / "tests")]))
    p = subprocess.run([sys.executable, "-c", DRIVER, str(f), str(ROOT / "tests")], capture_output=True,
                       text=True, env=e, timeout=60)
    assert p.returncode == -9, p.stderr
    pid = int(p.stdout.split()[0])
    deadline = time.monotonic() + 30
    while server._running(pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    verify(f)
    assert read_scalars(f, "/robot/q/1")[0].size == 300
    texts = [x for c in chunks(f) if c.entity_path == "/events" for x in column(c, "TextLog:text")]
    assert any("ended without closing the log" in str(x) for x in texts), texts


def test_a_writer_handed_out_finishes_its_log_after_the_server_stopped(tmp_path: Path, env: dict) -> None:
    """The server stopped (or killed) while its writer writes: the writer goes on, and the run
    learns that it ended from the kernel rather than from the server."""
    st = start(env)
    proc, why = server.writer()
    assert why == "ok" and proc.pid != st["pid"]
    log = LogProcess.start(proc=proc).open(SIGNALS, layout=LAYOUT, path=tmp_path / "on.rrd")
    t, data = expected(200)
    log.write(t[:100], data[:100])
    assert server.stop() == st["pid"]
    log.write(t[100:], data[100:])
    log.close()
    assert log.error is None and proc.returncode == 0
    verify(tmp_path / "on.rrd")
    assert read_scalars(tmp_path / "on.rrd", "/robot/q/2")[0].size == 200


def test_a_second_run_while_the_spare_is_taken_forks_its_own_writer(tmp_path: Path, env: dict) -> None:
    start(env)
    proc, why = server.writer()          # the spare, taken and held by this test
    assert why == "ok"
    assert server.writer() == (None, "busy")
    p = cosim("run", str(SCENARIO), "--t-end", "0.2", "--out", str(tmp_path), "-q", env=env)
    assert p.returncode == 0, p.stderr
    verify(next(tmp_path.glob("*.rrd")))
    assert server.status()["served"] == 1
    log = LogProcess.start(proc=proc)
    log.close()                          # never opened: the writer ends at the end of its input
    assert proc.wait(10) == 0


def test_a_spare_whose_files_changed_since_is_stale(tmp_path: Path) -> None:
    """The server's own files count as it read them (before the spare's fork), the spare's as it
    read them."""
    own, mine = tmp_path / "server.py", tmp_path / "module.py"
    for f in (own, mine):
        f.write_text("x = 1\n")
    stamp = {str(f): [f.stat().st_mtime_ns, f.stat().st_size] for f in (own, mine)}
    spare = object.__new__(server._Spare)
    spare.own, spare.files = {str(own): stamp[str(own)]}, None
    assert not spare.stale()
    spare.ready({str(mine): stamp[str(mine)], str(own): [0, 0]})   # the server's stamp wins
    assert spare.files[str(own)] == stamp[str(own)] and not spare.stale()
    mine.write_text("x = 22\n")
    assert spare.stale()
    mine.unlink()
    assert spare.stale()


def test_a_run_the_spare_cannot_become_forks_its_own_writer_and_the_server_goes_on(tmp_path: Path,
                                                                                  env: dict) -> None:
    """A request of another interpreter or checkout, a run niced below the server, a request the
    server does not understand: each is refused (or dropped) and the server stays."""
    pid = start(env)["pid"]
    here = os.open(".", os.O_PATH | os.O_DIRECTORY)
    r, w = os.pipe()
    job = {"key": ["/another/python", "/another/prefix", "/another/checkout"]}
    s, answer = server._request("job", job, fds=(r, w, 2, here))
    s.close()
    assert answer == ["unfit", "another interpreter or checkout"]
    for bad in (("job",), ("job", 3), ("job", {"key": server._key(), **server._fit()}), ("what",)):
        s, answer = server._request(*bad, fds=(r, w, 2, here))
        assert s is None and answer is None, (bad, answer)          # dropped
    for fd in (r, w, here):
        os.close(fd)
    assert server.status()["pid"] == pid and server.status()["spare"] == "ready"


def test_a_run_niced_below_the_server_or_above_its_limits_is_unfit(tmp_path: Path, env: dict) -> None:
    """A writer can raise its niceness and lower its limits, not the reverse: a server started
    niced (nice -n 5) or limited (ulimit -f) cannot give a plain run its writer."""
    for limit in (lambda: os.nice(5), lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (1 << 30, 1 << 30))):
        p = cosim("log-server", "start", env=env, preexec_fn=limit)
        assert p.returncode == 0, p.stderr
        assert server.writer()[1] == "unfit"
        q = cosim("run", str(SCENARIO), "--t-end", "0.1", "--out", str(tmp_path), "-q", env=env)
        assert q.returncode == 0, q.stderr
        assert server.status()["served"] == 0
        server.stop()
        server_gone(server.status)


def server_gone(status) -> None:
    deadline = time.monotonic() + 10
    while status() is not None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert status() is None


NICED = """
import os, sys
sys.path.insert(0, sys.argv[2])
from test_log import LAYOUT, SIGNALS, expected
from cosim.log import server
from cosim.log.process import LogProcess
os.nice(4)
proc, why = server.writer()
assert why == "ok", why
log = LogProcess.start(proc=proc).open(SIGNALS, layout=LAYOUT, path=sys.argv[1])
t, data = expected(50)
log.write(t, data)
assert log._await(b"ready", 30, "open the log")   # the writer has taken the run's place by then
task = f"/proc/{proc.pid}/task"
nice = [int(open(f"{task}/{tid}/stat").read().rsplit(")", 1)[1].split()[16]) for tid in os.listdir(task)]
names = [open(f"{task}/{t}/comm").read().strip() for t in os.listdir(task)]
log.close()
print(sorted(set(nice)), names, log.error)
"""


def test_a_niced_run_gets_a_writer_niced_as_it_is_every_thread(tmp_path: Path, env: dict) -> None:
    start(env)
    e = dict(env, PYTHONPATH=os.pathsep.join([env["PYTHONPATH"], str(ROOT / "tests")]))
    p = subprocess.run([sys.executable, "-c", NICED, str(tmp_path / "n.rrd"), str(ROOT / "tests")],
                       capture_output=True, text=True, env=e, timeout=60)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split("]")[0] == "[4" and "tokio-rt-worker" in p.stdout, p.stdout  # rerun's threads too
    assert p.stdout.strip().endswith("None")
    verify(tmp_path / "n.rrd")


def test_a_served_writer_killed_after_its_server_has_gone_is_a_failure_of_the_log(tmp_path: Path,
                                                                                 env: dict) -> None:
    """Its exit code is then unknown: the log counts as closed only if the writer said so."""
    start(env)
    proc, why = server.writer()
    log = LogProcess.start(proc=proc).open(SIGNALS, layout=LAYOUT, path=tmp_path / "k.rrd")
    t, data = expected(100)
    log.write(t, data)
    server.stop()
    server_gone(server.status)
    os.kill(proc.pid, signal.SIGSTOP)
    os.kill(proc.pid, signal.SIGKILL)
    log.close()
    assert log.error is not None and "ended before it closed the file" in str(log.error)
    assert str(tmp_path / "k.rrd") in str(log.error)


def test_an_idle_server_ends_with_its_spare(env: dict) -> None:
    env = dict(env, COSIM_LOG_SERVER_IDLE="1")
    st = start(env)
    time.sleep(1.5)
    deadline = time.monotonic() + 10
    while (server._running(st["pid"]) or server._running(st["spare_pid"])) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert server.status() is None
    assert not server._running(st["pid"]) and not server._running(st["spare_pid"])


def test_the_log_server_command(env: dict) -> None:
    p = cosim("log-server", env=env)
    assert p.returncode == 0 and p.stdout.strip() == "no log server is running"
    p = cosim("log-server", "stop", env=env)
    assert p.returncode == 0 and p.stdout.strip() == "no log server is running"
    off = dict(env, COSIM_LOG_SERVER="0")
    p = cosim("log-server", "start", env=off)
    assert p.returncode == 2 and "the log server is off here (COSIM_LOG_SERVER=0" in p.stderr
    assert "Traceback" not in p.stderr
    st = start(env)
    p = cosim("log-server", "status", env=env)
    assert p.returncode == 0 and f"log server {st['pid']}: up" in p.stdout and "0 runs served" in p.stdout
    assert str(ROOT) in p.stdout
    p = cosim("log-server", "stop", env=env)
    assert p.returncode == 0 and p.stdout.strip() == f"log server {st['pid']} stopped"
    p = cosim("run", str(SCENARIO), "--t-end", "0.1", "--no-log", "-q", env=env)
    assert p.returncode == 0 and server.status() is None     # a run without log leaves no server


def test_a_run_tells_nothing_to_a_server_of_another_user(env: dict, monkeypatch: pytest.MonkeyPatch) -> None:
    """An abstract socket name is anyone's to take: a run checks the server's user (SO_PEERCRED)
    before it sends its pipes and environment. Here the run believes itself another user than the
    server (which is this test's): it refuses the server and forks its own writer."""
    start(env)
    name, uid = server.address(), os.getuid()
    with monkeypatch.context() as m:
        m.setattr(server, "address", lambda: name)
        m.setattr(server.os, "getuid", lambda: uid + 1)
        assert server.writer() == (None, "none") and server.status() is None
    assert server.status()["served"] == 0
