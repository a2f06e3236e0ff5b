"""The compiled inner loop (cosim/cloop) against the Python loop (cosim/master/loop.py): the same
rows, bit for bit, for every shipped scenario, a multi-rate graph, a Discard retaken with substeps,
a halting monitor, a divergence, a stepped run with save/restore and gains set between steps;
SIGINT in the middle of a chunk; and which loop a run says it took."""

from __future__ import annotations

import signal
import time
from pathlib import Path

import numpy as np
import pytest

import cosim
from cosim.scenario import load
from cosim.log import read_scalars
from test_faults import rrd, scenario, spawn, verify

ROOT = Path(__file__).parent.parent
SHIPPED = sorted(p for p in (ROOT / "scenarios").rglob("*.toml")
                 if "sweeps" not in p.parts and "[sweep]" not in p.read_text() and "[study]" not in p.read_text())
# every block of these has a C step: they must take the compiled loop
COMPILED = {"amestegui_2link", "composite_2link", "computed_torque_2link", "computed_torque_puma560",
            "craig_2link", "external_2link", "kelly_carelli_2link", "middleton_goodwin_2link", "passivity_2link",
            "sadegh_horowitz_2link", "slotine_li_2link", "slotine_li_2link_friction", "spong_ortega_2link",
            "disturbance_2link", "flexible_no118_2link", "puma560_excite", "drift_base", "friction_base",
            # through the C steps of their drive, damping or sensor (cosim/cblocks, tests/test_cloop_blocks.py)
            "slotine_li_2link_motor", "slotine_li_2link_motor_lag", "puma560_motors", "slotine_li_2link_flexible",
            "slotine_li_2link_flexible_arm", "slotine_li_2link_disturbance", "sensor_2link"}


def both(path, **kw):
    """The run in the Python loop and in the compiled one (asserted to be compiled or not as the
    result says), and whether their rows are the same bits."""
    kw.setdefault("log", False)
    ov = kw.pop("overrides", {})
    py = cosim.run(path, overrides={**ov, "simulation.loop": "python"}, **kw)
    c = cosim.run(path, overrides=ov, **kw)
    assert py.metrics["loop"] == "python" and py.metrics["loop_why"] == "simulation.loop is 'python'"
    return py, c


def stepped(path, loop, t_end):
    """A scenario with external inputs, stepped in pieces with those inputs set between them."""
    sim = cosim.Simulation(path, {"simulation.loop": loop}, t_end=t_end, log=False).start()
    for i, t in enumerate(np.arange(0.25, t_end + 1e-9, 0.25)):
        for b, p in sim.scenario.external:
            sim.set(f"{b}.{p}", np.full(sim.get(f"{b}.{p}").size, np.sin(i)))
        sim.advance_to(t)
    return sim.close()


def same(a, b) -> None:
    assert a.status == b.status and a.message == b.message
    assert a.time.shape == b.time.shape and np.array_equal(a.time, b.time)
    assert a.data.shape == b.data.shape
    bad = np.argwhere(a.data.view(np.int64) != b.data.view(np.int64))
    assert not bad.size, f"first difference at t = {a.time[bad[0][0]]}, column {bad[0][1]}"
    assert [(e.t, e.kind, e.message) for e in a.events] == [(e.t, e.kind, e.message) for e in b.events]


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: str(p.relative_to(ROOT / "scenarios")))
def test_every_shipped_scenario_gives_the_same_bits_in_both_loops(path):
    """2.5 s of each (all of it where shorter): several chunks, checkpoints, a recorder chunk."""
    t_end = min(2.5, load(path).t_end)
    if load(path).external:   # stepped, its inputs set between steps
        py, c = (stepped(path, loop, t_end) for loop in ("python", "auto"))
    else:
        py, c = both(path, t_end=t_end)
    same(py, c)
    name = path.stem
    if name in COMPILED:
        assert c.metrics["loop"] == "compiled", c.metrics.get("loop_why")
    else:
        assert c.metrics["loop"] == "python" and "has no C step" in c.metrics["loop_why"]


def test_multi_rate_graph():
    """The law every 2nd step, the reference every 3rd: six phases, held values in between."""
    py, c = both(ROOT / "scenarios/slotine_li_2link.toml", t_end=1.5,
                 overrides={"controller.rate": 2, "reference.rate": 3})
    assert c.metrics["loop"] == "compiled"
    same(py, c)
    tau = c["controller.tau"]
    assert np.array_equal(tau[1::2], tau[0:-1:2])    # held over two steps


def test_discard_is_retaken_the_same_way(tmp_path, fault_fmus):
    """Discards in [0.5, 0.6) s: the compiled loop stops at the refused call and Python rolls
    back and retakes the step with substeps, as in the Python loop."""
    s = scenario(tmp_path / "s.toml", fault_fmus[2], fault="discard")
    s.write_text(s.read_text().replace("fault = 2", "fault = 2, max_step = 0.0005, duration = 0.0995"))
    py, c = both(s)
    assert c.metrics["loop"] == "compiled" and c.status == "completed"
    assert len([e for e in c.events if e.kind == "step rejected"]) == 100
    same(py, c)


def test_halting_monitor_and_divergence(tmp_path):
    """A monitor that halts the run, and a bound the run exceeds: the same last row and message."""
    src = (ROOT / "scenarios/slotine_li_2link.toml").read_text()
    halt = tmp_path / "halt.toml"
    halt.write_text(src + '\n[[monitors]]\nname = "big"\nport = "controller.tau"\ncheck = "abs_below"\n'
                          'bound = 30.0\nhalt = true\n')
    py, c = both(halt, t_end=3.0)
    assert c.metrics["loop"] == "compiled" and c.status == "halted"
    same(py, c)
    py, c = both(ROOT / "scenarios/slotine_li_2link.toml", t_end=3.0,
                 overrides={"simulation.diverge_bound": 40.0})
    assert c.status == "diverged" and "controller.tau exceeds 40" in c.message
    same(py, c)


def test_stepped_run_save_restore_and_gains_between_steps():
    """cosim.Simulation in pieces of several sizes, a save and a restore, a gain set between
    steps: the compiled loop gives the rows of the Python loop."""
    path = ROOT / "scenarios/slotine_li_2link.toml"
    out = {}
    for loop in ("python", "auto"):
        sim = cosim.Simulation(path, {"simulation.loop": loop}, t_end=2.0, log=False)
        sim.start()
        sim.step(3)
        sim.advance_to(0.4)
        s = sim.save()
        q_saved = sim.get("robot.q").copy()
        sim.advance_to(0.9)
        sim.restore(s)
        assert np.array_equal(sim.get("robot.q"), q_saved)
        sim.set("controller.params.K_D", [60.0, 60.0])
        sim.step(777)
        sim.advance_to(2.0)
        out[loop] = sim.close()
    assert out["auto"].metrics["loop"] == "compiled"
    same(out["python"], out["auto"])


def test_sigint_in_a_chunk_closes_the_log_within_a_chunk(tmp_path):
    """SIGINT while the compiled loop runs: exit 130, the log verified, its last row at most one
    chunk (1000 steps, 1 s) before the time the run says it stopped at."""
    d = tmp_path
    s = d / "s.toml"
    s.write_text((ROOT / "scenarios/slotine_li_2link.toml").read_text().replace("t_end = 10.0", "t_end = 36000.0")
                 .replace('dir = "runs"', 'dir = "out"'))
    p = spawn(["run", str(s), "-q"], d)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not list((d / "out").glob("*.rrd")):
        time.sleep(0.2)
    time.sleep(2.0)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    t_stop = float(err.split("interrupted by SIGINT at t = ")[1].split(" s")[0])
    f = rrd(d)
    verify(f)
    t, _ = read_scalars(f, "/robot/q/1")
    assert t_stop > 1.0 and t_stop - 1.0 <= t[-1] <= t_stop + 1e-9


def test_check_says_which_loop_and_why(capsys):
    from cosim.cli import main
    assert main(["check", str(ROOT / "scenarios/slotine_li_2link.toml")]) == 0
    assert "loop: compiled" in capsys.readouterr().out
    assert main(["check", str(ROOT / "scenarios/slotine_li_2link.toml"), "--set", "simulation.loop=python"]) == 0
    assert "loop: python (simulation.loop is 'python')" in capsys.readouterr().out
    assert main(["check", str(ROOT / "scenarios/slotine_li_2link.toml"), "--set", "simulation.loop=fast"]) == 2
    err = capsys.readouterr().err
    assert "simulation.loop" in err and "'auto', 'python'" in err and "Traceback" not in err


def test_a_master_without_recorder(fmu_cache):
    """Master.run with no recorder (the API's bare use): the compiled loop ends where the Python
    loop does, with the same state."""
    from cosim import fmu_build
    from cosim.fmu import FMUBlock
    from cosim.master import Master

    path = fmu_build.resolve("slotine_li_2link", 2)
    out = {}
    for loop in ("python", "auto"):
        m = Master([FMUBlock("robot", path)], [], 1e-3, constants={("robot", "tau"): [0.1, -0.1]})
        m.loop = loop
        stats = m.run(2.345)
        assert stats.status == "completed" and stats.steps == 2345
        out[loop] = (m.vals[m.slot[("robot", "q")]].copy(), m._c_refusal)
    assert out["python"][1] == "simulation.loop is 'python'" and out["auto"][1] is None
    assert np.array_equal(out["python"][0], out["auto"][0])


@pytest.mark.parametrize("v", [2, 3], ids=["fmi2", "fmi3"])
def test_model_exchange_in_the_compiled_loop(tmp_path, v):
    """ME FMUs without event indicators take their RK4 substeps in the compiled loop: the
    stair's time events are steps the chunks leave to Python, its terminate request halts the
    run; the stiff system's step event (FMI 2.0) stops the substeps in C, MEBlock handles it in
    Python and the loop takes the rest of the step; the arm FMU as ME. All as in the Python loop, bit for
    bit; the bouncing ball (event indicators) takes the Python loop and says why."""
    from me_fmus import build as build_me

    def me_scenario(d: Path, fmu: Path, t_end: float, step: float, extra: str) -> Path:
        d.mkdir()
        (d / "s.toml").write_text(f'[simulation]\nt_end = {t_end}\nstep = {step}\n[components.m]\n'
                                  f'fmu = "{fmu}"\n{extra}\n[logging]\nenabled = false\n')
        return d / "s.toml"

    fmus = {m: build_me(m, tmp_path / f"fmu{v}", v) for m in ("stair", "stiff", "bouncing_ball")}
    cases = {
        "stair": me_scenario(tmp_path / "stair", fmus["stair"], 10.0, 0.1, "params = { period = 0.37, stop_at = 20 }"),
        "stiff": me_scenario(tmp_path / "stiff", fmus["stiff"], 2.0, 0.01,
                             'inputs = { u = 1.0 }\ninterface = "model_exchange"\nn_substeps = 16\n'
                             'params = { step_level = 0.5 }'),
        "ball": me_scenario(tmp_path / "ball", fmus["bouncing_ball"], 3.0, 0.01, ""),
    }
    for name, path in cases.items():
        py, c = both(path)
        same(py, c)
        if name == "ball":
            assert c.metrics["loop"] == "python" and "event indicators" in c.metrics["loop_why"]
        elif name == "stiff" and v == 3:   # its counter output is an Int32: the Python step reads it
            assert c.metrics["loop"] == "python" and "not all Real" in c.metrics["loop_why"]
        else:
            assert c.metrics["loop"] == "compiled", (name, c.metrics.get("loop_why"))
        assert c.status == ("halted" if name == "stair" else "completed"), c.message
    py, c = both(ROOT / "scenarios/slotine_li_2link.toml", t_end=2.0,
                 overrides={"components.robot.interface": "model_exchange", "components.robot.n_substeps": 1})
    assert c.metrics["loop"] == "compiled"
    same(py, c)


def test_every_nth_row_a_late_start_and_a_progress_callback():
    """logging.every = 7, t_start = 0.25 s, a progress callback (the chunks stop at its steps):
    the rows and the reports of the Python loop."""
    seen = {}
    for loop in ("python", "auto"):
        ticks = []
        r = cosim.run(ROOT / "scenarios/slotine_li_2link.toml", t_end=2.0, log=False, progress=ticks.append,
                      overrides={"simulation.loop": loop, "logging.every": 7, "simulation.t_start": 0.25})
        seen[loop] = (r, ticks)
    (py, tp), (c, tc) = seen["python"], seen["auto"]
    assert c.metrics["loop"] == "compiled" and len(c.time) == len(np.arange(0, 1750, 7)) + 1
    assert c.time[0] == 0.25 and c.time[-1] == pytest.approx(2.0)
    same(py, c)
    assert tp == tc and len(tp) > 10


def test_rates_with_too_many_phases_take_the_python_loop():
    """A rate of 4099 (prime) makes 4099 phases, beyond Master.MAX_PHASES: the run takes the
    Python loop, says why, and gives the rows it gives with the loop set to Python."""
    py, c = both(ROOT / "scenarios/slotine_li_2link.toml", t_end=0.5, overrides={"reference.rate": 4099})
    assert c.metrics["loop"] == "python" and "4099 phases" in c.metrics["loop_why"]
    same(py, c)
