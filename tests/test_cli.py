"""`cosim run / check / fmu build` end to end: real FMUs, real .rrd files checked by Rerun's tools."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

import cosim
from cosim.cli import main
from cosim.log import read_scalars

ROOT = Path(__file__).parent.parent
SCEN = ROOT / "scenarios" / "slotine_li_2link.toml"


def rerun_verify(path: Path) -> subprocess.CompletedProcess:
    exe = shutil.which("rerun")
    cmd = [exe] if exe else [sys.executable, "-m", "rerun"]
    env = dict(os.environ, CI="1")  # no analytics prompt
    return subprocess.run(cmd + ["rrd", "verify", str(path)], capture_output=True, text=True, env=env)


def test_run_writes_a_verified_rrd_with_the_signals(tmp_path, capsys):
    rc = main(["run", str(SCEN), "--t-end", "2", "--out", str(tmp_path), "-q"])
    out = capsys.readouterr().out
    assert rc == 0
    assert "completed" in out and "RMS error q deg" in out and "real time" in out
    files = list(tmp_path.glob("*.rrd"))
    assert len(files) == 1
    v = rerun_verify(files[0])
    assert v.returncode == 0, v.stdout + v.stderr
    # the logged q matches what the Python API computes for the same scenario
    ref = cosim.run(SCEN, t_end=2.0, log=False)
    for i in (1, 2):
        t, y = read_scalars(files[0], f"/robot/q/{i}")
        np.testing.assert_allclose(t, ref.time, atol=1e-9)
        np.testing.assert_allclose(y, ref["robot.q"][:, i - 1], rtol=0, atol=1e-12)
    t, e = read_scalars(files[0], "/tracking/q/1")
    np.testing.assert_allclose(e, ref["robot.q"][:, 0] - ref["reference.q_d"][:, 0], atol=1e-12)
    t, th = read_scalars(files[0], "/controller/theta_hat/3")
    np.testing.assert_allclose(th, ref["controller.theta_hat"][:, 2], atol=1e-12)


def test_no_log_writes_nothing(tmp_path, capsys):
    assert main(["run", str(SCEN), "--t-end", "0.5", "--out", str(tmp_path), "--no-log", "-q"]) == 0
    assert not list(tmp_path.iterdir())


def test_diverged_loop_is_a_result_and_its_log_is_readable(tmp_path, capsys):
    # at h = 50 ms the sampled loop with K_D = 100 is unstable
    rc = main(["run", str(SCEN), "--step", "0.05", "--out", str(tmp_path), "-q"])
    out = capsys.readouterr().out
    assert rc == 0
    assert "DIVERGED" in out and "diverged at t = 0.15 s" in out
    f = next(tmp_path.glob("*.rrd"))
    assert rerun_verify(f).returncode == 0
    t, y = read_scalars(f, "/robot/q/1")
    assert t[-1] <= 0.2 and len(t) >= 3      # logged up to the divergence
    assert main(["run", str(SCEN), "--step", "0.05", "--out", str(tmp_path), "-q", "--strict"]) == 1


def test_python_api_result():
    res = cosim.run(SCEN, t_end=1.0, step=1e-3, overrides={"controller.params.Lambda": [10.0, 10.0]}, log=False)
    assert res.ok and res.time.shape == (1001,)
    assert res["robot.q"].shape == (1001, 2) and res["controller.theta_hat"].shape == (1001, 4)
    for k in ("rms_e", "max_e", "max_tau", "wall_time", "real_time_factor"):
        assert k in res.metrics
    with pytest.raises(KeyError, match="no signal"):
        res["robot.nope"]


def test_check_prints_the_structure(capsys):
    assert main(["check", str(SCEN)]) == 0
    out = capsys.readouterr().out
    assert "ok" in out and "robot" in out and "fmu" in out


def test_swap_robot_to_python_block_by_one_entry():
    a = cosim.run(SCEN, t_end=1.0, log=False)
    b = cosim.run(SCEN, t_end=1.0, log=False, overrides={"components.robot.block": "slotine_li_2link"})
    assert a.components["robot"] == "fmu slotine_li_2link.fmu (FMI 2.0)"
    assert b.components["robot"] == "python slotine_li_2link"
    assert np.abs(a["robot.q"] - b["robot.q"]).max() < 1e-9


def test_a_later_override_of_a_components_kind_replaces_an_earlier_one(capsys):
    """--set robot.block=X then --set robot.fmu=Y: the kinds replace each other, the last given
    is the one (no KeyError traceback on the replaced one)."""
    rc = main(["run", str(SCEN), "--t-end", "0.05", "--no-log", "-q",
               "--set", "components.robot.block=slotine_li_2link", "--set", "components.robot.fmu=slotine_li_2link"])
    assert rc == 0, capsys.readouterr().err
    rc = main(["check", str(SCEN), "--set", "components.robot.fmu=slotine_li_2link",
               "--set", "components.robot.block=slotine_li_2link"])
    robot = next(ln.split() for ln in capsys.readouterr().out.splitlines() if ln.startswith("  robot "))
    assert rc == 0 and robot[1] == "python"


def test_fmi3_build_of_the_arm_runs_through_the_master():
    a = cosim.run(SCEN, t_end=1.0, log=False)
    b = cosim.run(SCEN, t_end=1.0, log=False, overrides={"components.robot.fmi_version": 3})
    assert b.components["robot"] == "fmu slotine_li_2link_fmi3.fmu (FMI 3.0)"
    assert np.abs(a["robot.q"] - b["robot.q"]).max() < 1e-12


def test_fmu_build_command(tmp_path, capsys):
    import fmpy.validation
    assert main(["fmu", "build", "--out", str(tmp_path), "--fmi", "2"]) == 0
    fmus = sorted(tmp_path.glob("*.fmu"))
    assert any(f.name == "slotine_li_2link.fmu" for f in fmus)
    for f in fmus:
        assert zipfile.is_zipfile(f)
        assert fmpy.validation.validate_fmu(str(f)) == []


def test_fmu_build_never_overwrites_without_force(tmp_path, capsys):
    from cosim import fmu_build
    assert main(["fmu", "build", "--out", str(tmp_path), "--fmi", "3"]) == 0
    written = sorted(Path(p) for p in capsys.readouterr().out.split())
    assert written and sorted(fmu_build.existing(tmp_path, (3,))) == written  # the names foreseen
    assert fmu_build.existing(tmp_path, (2,)) == []
    mine = written[0]
    mine.write_bytes(b"someone's FMU")          # a file of the same name, not ours to replace
    before = {p: p.stat().st_mtime_ns for p in written}
    assert main(["fmu", "build", "--out", str(tmp_path), "--fmi", "3"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert err.startswith(f"error: --out {tmp_path}: {written[0]} and {len(written) - 1} more .fmu files "
                          "already exist; a build never overwrites an FMU") and "--force" in err, err
    assert {p: p.stat().st_mtime_ns for p in written} == before and mine.read_bytes() == b"someone's FMU"
    assert main(["fmu", "build", "--out", str(tmp_path), "--fmi", "2"]) == 0   # other names: fine
    capsys.readouterr()
    assert main(["fmu", "build", "--out", str(tmp_path), "--fmi", "3", "--force"]) == 0
    assert zipfile.is_zipfile(mine)
    with pytest.raises(cosim.UserError, match="overwrite=True"):
        fmu_build.build_all(tmp_path, fmi_versions=(3,))


@pytest.mark.parametrize("out, needle", [
    ("/proc/x", "pseudo file system"), ("/dev/null", "pseudo file system"),
    ("@FILE@", "is a file, not a folder"), ("@FILE@/x", "is a file, not a folder"),
])
def test_fmu_build_refuses_an_out_that_is_not_a_folder(tmp_path, capsys, out, needle):
    f = tmp_path / "a_file"
    f.write_text("keep")
    before = sorted(tmp_path.rglob("*"))
    assert main(["fmu", "build", "--out", out.replace("@FILE@", str(f)), "--fmi", "2"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --out ") and needle in err and "Traceback" not in err
    assert sorted(tmp_path.rglob("*")) == before and f.read_text() == "keep"


def test_user_fmu_by_path_with_explicit_port_mapping(tmp_path):
    """An FMU from elsewhere is named by path; its variables can be grouped into ports by name."""
    from cosim import fmu_build
    src = fmu_build.resolve("slotine_li_2link", 2)
    fmu = tmp_path / "arm.fmu"
    shutil.copy(src, fmu)
    text = SCEN.read_text().replace('fmu = "slotine_li_2link"', 'fmu = "arm.fmu"\nports = { angles = ["q[1]", "q[2]"] }')
    text = text.replace('"robot.q -> controller.q"', '"robot.angles -> controller.q"')
    # a foreign FMU: its angles, its true parameters and the model it is drawn with are declared
    text = text.replace('actual = "robot.q"', 'actual = "robot.angles"')
    text = text.replace('true = "robot"', 'true = [3.34, 0.97, 1.0392305, 0.6]')
    text = text.replace('component = "robot"', 'component = "robot"\nq = "angles"\nmodel = "slotine_li_2link"')
    p = tmp_path / "s.toml"
    p.write_text(text)
    res = cosim.run(p, t_end=0.5, out_dir=tmp_path)
    ref = cosim.run(SCEN, t_end=0.5, log=False)
    np.testing.assert_allclose(res["robot.angles"], ref["robot.q"], atol=1e-14)
    np.testing.assert_allclose(res.metrics["rms_e"], ref.metrics["rms_e"], atol=1e-14)
    assert rerun_verify(res.rrd).returncode == 0
    assert read_scalars(res.rrd, "/controller/theta_hat/true/1")[1][0] == 3.34


def test_puma_run_logs_the_arm_and_its_link_frames(tmp_path):
    import rerun as rr
    res = cosim.run(ROOT / "scenarios" / "computed_torque_puma560.toml", t_end=0.5, out_dir=tmp_path)
    assert res.ok and rerun_verify(res.rrd).returncode == 0
    entities = {c.entity_path for c in rr.chunk.RrdReader(res.rrd).stream()}
    assert {"/world/arm", "/world/arm/frames", "/robot/q/6", "/tracking/q/6"} <= entities


def test_ctrl_c_keeps_the_log_readable_up_to_the_interrupt(tmp_path):
    def progress(t):
        if t > 0.5:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        cosim.run(SCEN, out_dir=tmp_path, progress=progress, keep=False)
    f = next(tmp_path.glob("*.rrd"))
    assert rerun_verify(f).returncode == 0
    t, y = read_scalars(f, "/robot/q/1")
    assert 0.5 <= t[-1] < 1.0 and len(t) > 500


def test_true_parameters_come_from_the_plant_or_the_scenario(tmp_path):
    """true = "robot": the FMU's a1..a4 as its Python twin computes them from the FMU's
    parameters (here me changed, a1..a4 written out from Slotine & Li, Example 9.1); true = [...]
    gives them; a foreign FMU (a path) cannot report them and is refused naming the field."""
    from cosim import runner, scenario
    m1, l1, me, de, I1, lc1, Ie, lce = 1.0, 1.0, 3.0, np.radians(30), 0.12, 0.5, 0.25, 0.6
    a = [I1 + m1 * lc1**2 + Ie + me * lce**2 + me * l1**2, Ie + me * lce**2,
         me * l1 * lce * np.cos(de), me * l1 * lce * np.sin(de)]
    changed = runner.build(scenario.load(SCEN, {"components.robot.params.me": me}))
    given = runner.build(scenario.load(SCEN, {"components.robot.params.me": me,
                                              "logging.estimate": [{"estimate": "controller.theta_hat",
                                                                    "true": [4.0, 1.3, 1.5, 0.9]}]}))
    try:
        est, true, names = changed.shows.estimates[0]
        np.testing.assert_allclose(true, a, rtol=1e-12)
        assert names == ("a1", "a2", "a3", "a4")
        np.testing.assert_allclose(given.shows.estimates[0][1], [4.0, 1.3, 1.5, 0.9])
    finally:
        for b in (changed, given):
            b.close()
    from cosim import fmu_build
    shutil.copy(fmu_build.resolve("slotine_li_2link", 2), tmp_path / "arm.fmu")
    p = tmp_path / "s.toml"
    p.write_text(SCEN.read_text().replace('fmu = "slotine_li_2link"', 'fmu = "arm.fmu"'))
    with pytest.raises(cosim.errors.ScenarioError, match=r"logging\.estimate\[0\]\.true.*does not report"):
        runner.build(scenario.load(p))


def test_block_output_of_the_wrong_shape_is_named():
    from cosim.block import Port, PythonBlock
    from cosim.master import Master

    class Bad(PythonBlock):
        outputs = (Port("y", 2),)

        def output(self, t, x, u):
            return (np.zeros(3),)

    with pytest.raises(cosim.CosimError, match="block 'bad': output 'y' must be a 1-D array of 2 values"):
        Master([Bad("bad")], [], 0.1).run(1.0)


def test_fmu_with_mixed_feedthrough_outputs_keeps_its_state_outputs_fresh(tmp_path):
    """An FMU whose ddq depends directly on tau (declared in model.toml) and whose q, dq do not:
    q and dq must still follow the state when nothing reads them before the FMU's io."""
    from cosim import fmu_build
    from cosim.fmu import FMUBlock
    from cosim.master import Master, Recorder
    from cosim.results import MemorySink

    src = shutil.copytree(fmu_build.FMUS_DIR / "slotine_li_2link", tmp_path / "slotine_li_2link")
    toml = src / "model.toml"
    text = toml.read_text()
    line = next(l for l in text.splitlines() if l.startswith("ddq "))
    toml.write_text(text.replace(line, line.replace("description =", 'depends_on = ["tau"], description =')))
    path = fmu_build.build("slotine_li_2link", source_dir=src, out_dir=tmp_path / "out")
    blk = FMUBlock("robot", path)
    assert blk.feedthrough == {"q": (), "dq": (), "ddq": ("tau",), "tau_f": ()}
    m = Master([blk], [], 1e-3, constants={("robot", "tau"): [1.0, 0.0]})
    mem = MemorySink()
    rec = Recorder(["robot.q", "robot.ddq"], [2, 2], [mem], chunk=64)
    assert m.run(0.2, recorder=rec).status == "completed"
    t, d = mem.arrays(4)
    assert np.all(np.diff(d[:, 0])[1:] > 0)          # q1 keeps moving under a constant torque
    ref = cosim.run(SCEN, t_end=0.2, log=False, overrides={
        "connections": [], "components.robot.inputs": {"tau": [1.0, 0.0]},
        "controller.block": "constant", "controller.params": {"value": [0.0]},
        "reference.generator": "constant", "reference.params": {"value": [0.0]},
        "logging": {}})   # the scenario's declarations name the ports replaced here
    np.testing.assert_allclose(d[:, :2], ref["robot.q"], atol=1e-12)


def _cosim_process(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", "cosim.cli", *args], capture_output=True, text=True,
                          env=env, cwd=cwd)


def test_command_line_process_ends_with_its_output_and_log_complete(tmp_path):
    """The command line leaves through os._exit (no interpreter teardown): the summary must still
    reach the pipe and the .rrd must be complete, and bad input still exits 2 with one line."""
    p = _cosim_process("run", str(SCEN), "--t-end", "0.3", "--out", str(tmp_path), "-q", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert "completed" in p.stdout and p.stdout.rstrip().splitlines()[-1].lstrip().startswith("log:")
    files = list(tmp_path.glob("*.rrd"))
    assert len(files) == 1
    v = rerun_verify(files[0])
    assert v.returncode == 0, v.stdout + v.stderr
    t, _ = read_scalars(files[0], "/robot/q/1")
    assert t.size == 301 and t[-1] == pytest.approx(0.3)
    out = tmp_path / "bad"
    p = _cosim_process("run", str(SCEN), "--set", "simulation.step=-1", "--out", str(out), cwd=tmp_path)
    assert p.returncode == 2
    assert p.stderr.count("\n") == 1 and "simulation.step" in p.stderr
    assert not out.exists()


def test_a_run_of_the_default_scenario_imports_neither_scipy_nor_control_nor_tqdm_nor_rerun(tmp_path):
    """Start-up time: these cost 0.3-1 s to import and a run of the Slotine-Li scenario needs none
    of them (the progress bar is off without a terminal; the log is written by a child process,
    cosim.log.process, which imports rerun meanwhile): the log is still complete."""
    code = ("import sys; from cosim.cli import main; "
            f"rc = main(['run', {str(SCEN)!r}, '--t-end', '0.1', '--out', {str(tmp_path)!r}]); "
            "print(rc, *sorted(m for m in ('scipy', 'control', 'tqdm', 'rerun') if m in sys.modules))")
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split()[-1:] == ["0"], p.stdout
    f = next(tmp_path.glob("*.rrd"))
    assert rerun_verify(f).returncode == 0
    assert read_scalars(f, "/robot/q/1")[0].size == 101


def test_check_takes_a_sweep_file(tmp_path, capsys):
    """`cosim check` on a sweep or study file checks every run as `cosim sweep` does first (it
    said "unknown key 'cases'"); a bad run is named; --set is refused."""
    assert main(["check", str(ROOT / "scenarios/studies/drift.toml")]) == 0
    out = capsys.readouterr().out
    assert "ok (a sweep of 12 runs of" in out and "drift_base.toml" in out
    bad = tmp_path / "bad.toml"
    bad.write_text(f'[sweep]\nname = "bad"\nbase = "{ROOT / "scenarios/slotine_li_2link.toml"}"\n'
                   '[grid]\n"controller.params.K_D" = [[100.0, 100.0], [1.0]]\n')
    assert main(["check", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "K_D" in err and "Traceback" not in err
    assert main(["check", str(ROOT / "scenarios/studies/drift.toml"), "--set", "simulation.t_end=1"]) == 2
    assert "--set applies to a scenario" in capsys.readouterr().err
