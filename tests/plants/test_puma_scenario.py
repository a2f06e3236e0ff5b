"""The Puma 560 computed-torque scenario, and the scenario key ``robot`` of the serial arm FMU."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import cosim
from cosim import scenario
from cosim.errors import ScenarioError
from cosim.robots import load

ROOT = Path(__file__).resolve().parents[2]
PUMA = ROOT / "scenarios" / "computed_torque_puma560.toml"
START = np.radians([-60, 20, 90, 0, -110, 0])
END = np.radians([60, -70, -35, 45, 110, 45])


def as_block(text: str) -> str:
    """The scenario with the Python block instead of the FMU (the swap its comment describes)."""
    assert 'fmu = "serial_arm"' in text and 'robot = "puma560"' in text
    text = text.replace('fmu = "serial_arm"', 'block = "serial_arm"', 1)
    text = text.replace('robot = "puma560"', "", 1)
    return text.replace("[components.robot.params]\n",
                        '[components.robot.params]\nrobot = "puma560"\n', 1)


@pytest.fixture(scope="module")
def puma_run(fmu_cache):
    return cosim.run(PUMA, log=False)


def test_puma_tracks_the_quintic_move(puma_run):
    r = puma_run
    assert r.status == "completed", r.message
    q, q_d = r.data[:, r.columns["robot.q"]], r.data[:, r.columns["reference.q_d"]]
    assert r.time[-1] == pytest.approx(3.0)
    np.testing.assert_allclose(q[0], START, atol=1e-15)
    np.testing.assert_allclose(q_d[-1], END, atol=1e-12)
    err = np.abs(q - q_d).max()
    assert err < 1e-3, err
    np.testing.assert_allclose(q[-1], END, atol=1e-4)          # the end pose is reached and held
    assert np.abs(r.data[-1, r.columns["robot.dq"]]).max() < 1e-3
    assert r.metrics["max_e"].max() == pytest.approx(err)
    assert r.metrics["max_tau"][1] > 10.0                      # joint 2 carries the arm's weight


def test_python_plant_gives_the_same_run(puma_run, tmp_path):
    path = tmp_path / "puma_block.toml"
    path.write_text(as_block(PUMA.read_text()))
    r = cosim.run(path, log=False)
    c = puma_run.columns["robot.q"]
    assert np.abs(r.data[:, c] - puma_run.data[:, c]).max() < 1e-9


def test_one_rk4_substep_is_converged(puma_run):
    """The scenario's n_substeps = 1 gives the run of the FMU's default 10 to far below the error."""
    r = cosim.run(PUMA, log=False, overrides={"components.robot.params.n_substeps": 10})
    c = puma_run.columns["robot.q"]
    assert np.abs(r.data[:, c] - puma_run.data[:, c]).max() < 1e-9


BASE = """
connections = ["controller.tau -> robot.tau", "robot.q -> controller.q", "robot.dq -> controller.dq",
  "reference.q_d -> controller.q_d", "reference.dq_d -> controller.dq_d",
  "reference.ddq_d -> controller.ddq_d"]
[simulation]
t_end = 0.01
step = 1e-3
[components.robot]
fmu = "serial_arm"
robot = ROBOT
inputs = { tau_ext = [0.0, 0.0, 0.0] }
[controller]
block = "computed_torque"
params = { model = "planar3", K_p = [100.0, 100.0, 100.0], K_v = [20.0, 20.0, 20.0] }
[reference]
generator = "quintic"
params = { q_start = [0.0, 0.0, 0.0], q_end = [10.0, 20.0, 30.0], duration = 0.01, unit = "deg" }
"""


def write(tmp_path, robot_line='"planar3"', text=BASE) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(text.replace("ROBOT", robot_line))
    return p


def test_a_description_file_relative_to_the_scenario(tmp_path):
    (tmp_path / "arms").mkdir()
    src = Path(load("planar3").description.source).read_text()
    (tmp_path / "arms" / "my_arm.toml").write_text(src.replace('name = "planar3"', 'name = "my_arm"'))
    path = write(tmp_path, '"arms/my_arm.toml"', BASE.replace('model = "planar3"',
                                                              f'model = "{tmp_path / "arms" / "my_arm.toml"}"'))
    scn = scenario.load(path)
    assert scn.components[0].robot == str(tmp_path / "arms" / "my_arm.toml")
    from cosim.runner import build
    built = build(scn)
    try:
        assert built.master.by_name["robot"].path.name == "serial_arm_my_arm.fmu"
    finally:
        for b in built.blocks:
            b.close()
    r = cosim.run(path, log=False)
    assert r.status == "completed"
    q = r.data[-1, r.columns["robot.q"]]
    assert np.all(q > 0.5 * np.radians([10, 20, 30]))        # on its way to the target


@pytest.mark.parametrize("edit, field, message", [
    (lambda t: t.replace("ROBOT", '"puma"'), "components.robot.robot", "no shipped robot 'puma'"),
    (lambda t: t.replace("ROBOT", "3"), "components.robot.robot", "expected a string"),
    (lambda t: t.replace("ROBOT", '"missing.toml"'), "components.robot.robot", "no such file"),
    (lambda t: t.replace("ROBOT", '"bad.toml"'), "components.robot.robot", "mass must be >= 0"),
    (lambda t: t.replace('robot = ROBOT\n', ""), "components.robot.robot", "generated per robot"),
    (lambda t: t.replace('fmu = "serial_arm"', 'fmu = "slotine_li_2link"').replace("ROBOT", '"puma560"'),
     "components.robot.robot", "applies only to a plant generated per robot"),
    (lambda t: t.replace('fmu = "serial_arm"', 'block = "slotine_li_2link"').replace("ROBOT", '"puma560"'),
     "components.robot.robot", "or a block with a robot parameter"),
])
def test_robot_key_errors_name_the_field(tmp_path, edit, field, message):
    src = Path(load("planar3").description.source).read_text()
    (tmp_path / "bad.toml").write_text(src.replace("mass = 3.0", "mass = -3.0", 1))
    path = tmp_path / "s.toml"
    path.write_text(edit(BASE))
    with pytest.raises(ScenarioError, match=message) as info:
        scenario.load(path)
    assert info.value.field == field
    assert str(path) in str(info.value)


def test_scenario_peak_speed_and_acceleration(puma_run):
    """The largest move is axis 5, 220 deg in 2 s: the quintic peaks at 15/8 d / T = 3.6 rad/s
    and 10 / sqrt(3) d / T^2 = 5.5 rad/s^2 (the header comment of the scenario)."""
    d = np.abs(END - START)
    assert d.max() == pytest.approx(math.radians(220)) and d.argmax() == 4
    dq_d = puma_run.data[:, puma_run.columns["reference.dq_d"]]
    ddq_d = puma_run.data[:, puma_run.columns["reference.ddq_d"]]
    assert np.abs(dq_d[:, 4]).max() == pytest.approx(1.875 * d[4] / 2.0, rel=1e-5)
    assert np.abs(ddq_d[:, 4]).max() == pytest.approx(10 / math.sqrt(3) * d[4] / 4.0, rel=1e-4)


def test_swapping_the_arm_fmu_for_the_python_block_is_one_edit():
    """`robot = ...` serves the FMU and the Python block alike, so only the kind changes."""
    import cosim
    path = Path(__file__).parents[2] / "scenarios" / "computed_torque_puma560.toml"
    a = cosim.run(path, t_end=0.3, log=False)
    b = cosim.run(path, t_end=0.3, log=False, overrides={"components.robot.block": "serial_arm"})
    assert np.abs(a["robot.q"] - b["robot.q"]).max() < 1e-9
