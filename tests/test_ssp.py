"""SSP 1.0 in and out (cosim.ssp): hand-written SSPs of the dc_motor FMU checked against the values
they must produce, and the round trip scenario -> cosim ssp export -> fmpy's SSD reader -> import
-> the same run, bit for bit.

The dc_motor FMU steps exactly for a held input (fmus/dc_motor/README.md): with dq = 0 and a
constant u, i(t) = u / R_a (1 - exp(-R_a t / L_a)), and u_a reports the voltage applied over the
last step. That gives each binding, start value and transformation a value to check."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pytest

import cosim
import ssp_xml as X
from cosim.cli import main
from cosim.errors import ScenarioError
from cosim.fmu_build import build
from cosim.scenario import load

ROOT = Path(__file__).resolve().parents[1]
L_A = 0.33e-3      # H, dc_motor's default
MOTOR = [("u[1]", "input"), ("u[2]", "input"), ("u_a[1]", "output"), ("u_a[2]", "output"),
         ("i[1]", "output"), ("R_a[1]", "parameter")]


@pytest.fixture(scope="module")
def motor_fmu(fmu_cache) -> Path:
    return build("dc_motor", fmi_version=2)


def step_response(u: float, R: float, t: np.ndarray) -> np.ndarray:
    return u / R * (1.0 - np.exp(-R * t / L_A))


def flat(tmp: Path, fmu: Path, archive: bool = True) -> Path:
    """a: R_a[1] = 2 and u[1] = 12 bound inline; b: u[1] = 0.5 a.u_a[1] + 1, u[2] on its bound
    start value 3 (the port is partly driven)."""
    top = X.system("top", [
        X.component("a", "resources/dc_motor.fmu", X.connectors(*MOTOR),
                    X.bindings(X.binding({"R_a[1]": 2.0, "u[1]": 12.0}))),
        X.component("b", "resources/dc_motor.fmu", X.connectors(*MOTOR), X.bindings(X.binding({"u[2]": 3.0}))),
    ], [X.connection("a.u_a[1]", "b.u[1]", 0.5, 1.0)])
    return X.write(tmp / "flat", X.ssd(top, stop=0.01, step=1e-4), {"dc_motor.fmu": fmu}, archive=archive)


def test_flat_bindings_start_values_and_linear_transformation(tmp_path, motor_fmu):
    r = cosim.run(flat(tmp_path, motor_fmu), log=False)
    assert r.ok and len(r.time) == 101              # DefaultExperiment stop 0.01, annotated step 1e-4
    np.testing.assert_allclose(r["a.i"][:, 0], step_response(12.0, 2.0, r.time), rtol=1e-12, atol=1e-15)
    assert np.all(r["a.i"][:, 1] == 0.0)            # u[2] on the FMU's start value 0
    assert np.all(r["a.u_a"][1:, 0] == 12.0)
    # b.u[1] = 0.5 * 12 + 1 from the second step on; b.u[2] keeps the bound start value
    assert np.all(r["b.u_a"][2:] == [7.0, 3.0])
    np.testing.assert_allclose(r["b.i"][-1], [7.0 / 1.16, 3.0 / 1.16], rtol=1e-12)


def test_ssd_beside_resources_runs_as_the_archive(tmp_path, motor_fmu):
    a = cosim.run(flat(tmp_path / "z", motor_fmu), log=False)
    b = cosim.run(flat(tmp_path / "d", motor_fmu, archive=False), log=False)
    assert a.signals == b.signals
    for s in a.signals:
        assert np.array_equal(a[s], b[s]), s


def nested(tmp: Path, fmu: Path, suppress: bool = False) -> Path:
    """Top: motor a (u[1] = 12 V) drives system sub's connector vin (in mV), which drives the
    motor sub/m's u[1] (V): the two unit conversions cancel, unless the outer one is suppressed.
    sub/m's R_a[1] is set three times: 99 by its own binding, then 2.5 by the top system's .ssv
    (resistance_mOhm = 2500 mapped by the .ssm to sub.m.R_a[1] with a factor 1e-3), the outer
    system having the last word."""
    m = X.component("m", "resources/dc_motor.fmu", X.connectors(*MOTOR), X.bindings(X.binding({"R_a[1]": 99.0})))
    sub = X.system("sub", [m], [X.connection("vin", "m.u[1]")], conns=X.connectors(("vin", "input", "mV")))
    a = X.component("a", "resources/dc_motor.fmu", X.connectors(*MOTOR), X.bindings(X.binding({"u[1]": 12.0})))
    top = X.system("top", [a, sub], [X.connection("a.u_a[1]", "sub.vin", suppress=suppress)],
                   binds=X.bindings(X.binding(source="resources/motor.ssv", mapping="resources/motor.ssm")))
    mv = X.units(("mV", {"kg": 1, "m": 2, "s": -3, "A": -1, "factor": 1e-3}),
                 ("V", {"kg": 1, "m": 2, "s": -3, "A": -1}))
    files = {"resources/motor.ssv": X.ssv({"resistance_mOhm": 2500.0}),
             "resources/motor.ssm": X.ssm([("resistance_mOhm", "sub.m.R_a[1]", 1e-3, 0.0)])}
    return X.write(tmp / ("nested_s" if suppress else "nested"), X.ssd(top, stop=0.005, step=1e-4, units=mv),
                   {"dc_motor.fmu": fmu}, files)


def test_nested_system_ssv_ssm_and_unit_conversion(tmp_path, motor_fmu):
    r = cosim.run(nested(tmp_path, motor_fmu), log=False)
    assert "sub/m.i" in r.signals                   # named by its path
    assert np.all(r["sub/m.u_a"][2:, 0] == 12.0)     # V -> mV -> V
    # R_a = 2500 mOhm * 1e-3 from the .ssv through the .ssm, over the component's own 99
    np.testing.assert_allclose(r["sub/m.i"][-1, 0], 12.0 / 2.5, rtol=1e-12)
    # the outer conversion suppressed: 12 read as 12 mV, converted to 0.012 V inside
    s = cosim.run(nested(tmp_path, motor_fmu, suppress=True), log=False)
    np.testing.assert_allclose(s["sub/m.u_a"][2:, 0], 12.0e-3, rtol=1e-15)



def test_a_component_connector_unit_does_not_change_what_its_fmu_reads(tmp_path, motor_fmu):
    """b.u[1] declared in mV on the SSD, while the FMU's u is in V: the FMU reads volts (12 V in,
    12 V applied, not 12,000); a connector unit of another dimension than its variable's is refused."""
    mv = X.units(("mV", {"kg": 1, "m": 2, "s": -3, "A": -1, "factor": 1e-3}),
                 ("V", {"kg": 1, "m": 2, "s": -3, "A": -1}))

    def ssp(unit: str, name: str) -> Path:
        a = X.component("a", "resources/dc_motor.fmu", X.connectors(*MOTOR), X.bindings(X.binding({"u[1]": 12.0})))
        b = X.component("b", "resources/dc_motor.fmu", X.connectors(("u[1]", "input", unit), ("u_a[1]", "output")))
        top = X.system("top", [a, b], [X.connection("a.u_a[1]", "b.u[1]")])
        return X.write(tmp_path / name, X.ssd(top, stop=0.005, step=1e-3, units=mv), {"dc_motor.fmu": motor_fmu})

    r = cosim.run(ssp("mV", "mv"), log=False)
    assert np.all(r["b.u_a"][2:, 0] == 12.0)
    e = err_of(ssp("kg", "kg"))
    assert e.field == "component b, connector u[1]" and "'kg'" in e.reason and "'V'" in e.reason


def units_by_name(tmp: Path, motor: Path, joint: Path, suppress: bool = True) -> Path:
    """Units that no ssd:Units defines, read from their names as a scenario's ports are: a (12 V)
    drives sub's connector ang in deg (the V -> deg conversion suppressed: 12 deg), which drives
    the flexible joint's q[1] in rad; its tau_link[1] in N.m drives sub's connector tl in mN.m,
    read as volts by b.u[1] (suppressed again). With K[1] = 1 and d = 0, tau_link = q_m - q."""
    motor_ports = X.connectors(("u[1]", "input"), ("u_a[1]", "output"))
    a = X.component("a", "resources/dc_motor.fmu", motor_ports, X.bindings(X.binding({"u[1]": 12.0})))
    b = X.component("b", "resources/dc_motor.fmu", motor_ports)
    j = X.component("j", "resources/joint.fmu",
                    X.connectors(("q[1]", "input"), ("tau_link[1]", "output"), ("q_m[1]", "output"),
                                 ("K[1]", "parameter")), X.bindings(X.binding({"K[1]": 1.0})))
    sub = X.system("sub", [j], [X.connection("ang", "j.q[1]"), X.connection("j.tau_link[1]", "tl")],
                   conns=X.connectors(("ang", "input", "deg"), ("tl", "output", "mN.m")))
    top = X.system("top", [a, sub, b], [X.connection("a.u_a[1]", "sub.ang", suppress=suppress),
                                        X.connection("sub.tl", "b.u[1]", suppress=True)])
    return X.write(tmp / f"byname{int(suppress)}", X.ssd(top, stop=0.005, step=1e-3),
                   {"dc_motor.fmu": motor, "joint.fmu": joint})


def test_units_no_ssd_defines_are_read_from_their_names(tmp_path, motor_fmu):
    """deg into rad and N.m into mN.m convert (the SSD defines neither, nor do the FMUs: read as
    cosim.units reads a port's unit); V into deg is still refused, naming both connectors."""
    joint = build("flexible_joint", fmi_version=2)
    r = cosim.run(units_by_name(tmp_path, motor_fmu, joint), log=False)
    assert r.ok and len(r.time) == 6
    tau, q_m = r["sub/j.tau_link"][:, 0], r["sub/j.q_m"][:, 0]
    np.testing.assert_allclose(tau, q_m - 12.0 * np.pi / 180, rtol=1e-12)      # q = 12 deg in rad
    assert np.ptp(q_m) > 1e-6                                                  # the joint moved
    np.testing.assert_allclose(r["b.u_a"][1:, 0], 1e3 * tau[:-1], rtol=1e-12)  # N.m -> mN.m
    e = err_of(units_by_name(tmp_path, motor_fmu, joint, suppress=False))
    assert e.field == "system top" and "a.u_a[1] -> sub.ang" in e.reason
    assert "different dimensions" in e.reason and "'V'" in e.reason and "'deg' is rad" in e.reason


def test_one_unit_name_defined_two_ways_is_read_by_each_files_definition(tmp_path, motor_fmu):
    """The SSD defines 'V' as a millivolt, the dc_motor FMU as the volt: sub's connector vin is
    in the SSD's V, sub/m.u[1] in the FMU's. 12 read as 12 SSD-V (the outer conversion
    suppressed) are 0.012 FMU-V inside (were taken as one unit: 12)."""
    m = X.component("m", "resources/dc_motor.fmu", X.connectors(("u[1]", "input"), ("u_a[1]", "output")))
    sub = X.system("sub", [m], [X.connection("vin", "m.u[1]")], conns=X.connectors(("vin", "input", "V")))
    a = X.component("a", "resources/dc_motor.fmu", X.connectors(("u_a[1]", "output")),
                    X.bindings(X.binding({"u[1]": 12.0})))
    top = X.system("top", [a, sub], [X.connection("a.u_a[1]", "sub.vin", suppress=True)])
    milli = X.units(("V", {"kg": 1, "m": 2, "s": -3, "A": -1, "factor": 1e-3}))
    r = cosim.run(X.write(tmp_path / "v", X.ssd(top, stop=0.003, step=1e-3, units=milli),
                          {"dc_motor.fmu": motor_fmu}), log=False)
    np.testing.assert_allclose(r["sub/m.u_a"][1:, 0], 12.0e-3, rtol=1e-15)


def test_the_log_names_a_nested_fmu_by_its_path(tmp_path, motor_fmu):
    import rerun as rr
    res = cosim.run(nested(tmp_path, motor_fmu), out_dir=tmp_path / "log")
    ents = {c.entity_path for c in rr.chunk.RrdReader(res.rrd).stream()}
    # one entity part "sub/m" (the log escapes the slash), beside the top-level motor a
    assert {"/sub\\/m/i/1", "/sub\\/m/u_a/2", "/a/i/1"} <= ents


FMUS_ONLY = """\
connections = ["motor.tau -> robot.tau", "robot.dq -> motor.dq", "robot.dq[2] -> gain.dq[1]",
               "robot.dq[1] -> gain.dq[2]"]
[simulation]
t_end = 0.3
step = 1e-3
[components.robot]
fmu = "slotine_li_2link"
params = { n_substeps = 1 }
[components.motor]
fmu = "dc_motor"
params = { R_a = [1.2, 1.16], G = [50.0, 100.0] }
inputs = { u = [1.0, -0.5] }
[components.gain]
fmu = "dc_motor"
params = { K_e = [0.1, 0.2] }
inputs = { u = [0.0, 2.0] }
"""


def test_round_trip_export_fmpy_import_same_run(tmp_path, fmu_cache):
    from fmpy.ssp.ssd import read_ssd
    toml = tmp_path / "plant.toml"
    toml.write_text(FMUS_ONLY)
    out = tmp_path / "plant.ssp"
    assert main(["ssp", "export", str(toml), str(out)]) == 0
    ssd = read_ssd(str(out), validate=True)          # fmpy's reader, against the SSP 1.0 schema
    assert [e.name for e in ssd.system.elements] == ["robot", "motor", "gain"]
    assert len(ssd.system.connections) == 2 + 2 + 2   # one per element
    a = cosim.run(toml, log=False)
    b = cosim.run(out, log=False)
    assert b.time.shape == a.time.shape and np.array_equal(a.time, b.time)
    assert set(a.signals) <= set(b.signals)
    for s in a.signals:
        assert np.array_equal(a[s], b[s]), s


def test_fmus_only_export_taken_back_as_a_component(tmp_path, fmu_cache):
    """The motor scenario's FMU subsystem exported alone, then a scenario of its Python blocks
    and ``ssp = ...`` runs the same numbers, bit for bit."""
    out = tmp_path / "plant.ssp"
    assert main(["ssp", "export", str(ROOT / "scenarios/slotine_li_2link_motor.toml"), str(out),
                 "--fmus-only"]) == 0
    src = (ROOT / "scenarios/slotine_li_2link_motor.toml").read_text()
    body = src[src.index("[components.drive]"):src.index("[logging]")]
    toml = tmp_path / "with_plant.toml"
    toml.write_text(X.motor_loop_around("plant.ssp", body, 0.3))
    a = cosim.run(ROOT / "scenarios/slotine_li_2link_motor.toml", t_end=0.3, log=False)
    b = cosim.run(toml, log=False)
    # on its own, nothing drives the system's inputs: the motors' u stay on their start value 0
    alone = cosim.run(out, t_end=0.05, log=False)
    assert np.all(alone["motor.u_a"] == 0.0) and np.all(alone["motor.i"] == 0.0)
    for s in a.signals:
        t = s if s in b.signals else f"plant/{s}"
        assert np.array_equal(a[s], b[t]), s


def test_cli_run_and_check_take_an_ssp(tmp_path, motor_fmu, capsys):
    p = flat(tmp_path, motor_fmu)
    assert main(["check", str(p)]) == 0
    out = capsys.readouterr().out
    assert "b.u is fed by: b~u~start.y[1] -> b.u[2]; a.u_a[1] -> b.u[1] (x 0.5 + 1)" in out
    assert main(["run", str(p), "--no-log", "-q"]) == 0


def err_of(path) -> ScenarioError:
    with pytest.raises(ScenarioError) as e:
        load(path)
    return e.value


def test_refusals_by_name(tmp_path, motor_fmu, capsys):
    fmus = {"dc_motor.fmu": motor_fmu}
    comp = X.component("a", "resources/dc_motor.fmu", X.connectors(*MOTOR))
    # a signal dictionary
    sd = X.ssd(X.system("top", [comp]).replace(
        "</ssd:Elements>", '<ssd:SignalDictionaryReference name="d" dictionary="dict"/></ssd:Elements>'), stop=0.01)
    e = err_of(X.write(tmp_path / "sd", sd, fmus))
    assert "signal dictionary" in e.reason and "SignalDictionaryReference" in e.reason
    # connectors of different dimensions: an output in N.m into an input in V
    b = X.component("b", "resources/dc_motor.fmu", X.connectors(*MOTOR, ("tau[1]", "output")))
    dim = X.ssd(X.system("top", [comp, b], [X.connection("b.tau[1]", "a.u[1]")]), stop=0.01)
    e = err_of(X.write(tmp_path / "dim", dim, fmus))
    assert "'N.m'" in e.reason and "'V'" in e.reason and "different dimensions" in e.reason
    assert "b.tau[1] -> a.u[1]" in e.reason
    # a Model Exchange implementation of a CS-only FMU (the conformance tests' stepper: no
    # states; dc_motor has both interfaces), and a component that is not an FMU
    stepper = build("stepper", fmi_version=2, source_dir=ROOT / "tests/fmus/models/stepper")
    cs_only = X.component("a", "resources/stepper.fmu", X.connectors(("u", "input"), ("x", "output")))
    me = X.ssd(X.system("top", [cs_only.replace('type=', 'implementation="ModelExchange" type=')]), stop=0.01)
    e = err_of(X.write(tmp_path / "me", me, {"stepper.fmu": stepper}))
    assert e.field == "component a" and "no Model Exchange interface" in e.reason
    me_ok = X.ssd(X.system("top", [comp.replace('type=', 'implementation="ModelExchange" type=')]), stop=0.01)
    load(X.write(tmp_path / "me_ok", me_ok, fmus))   # the motor has both interfaces: taken as ME
    sub = X.ssd(X.system("top", [comp.replace("application/x-fmu-sharedlibrary", "application/x-ssp-package")]),
                stop=0.01)
    e = err_of(X.write(tmp_path / "sub", sub, fmus))
    assert e.field == "component a" and "application/x-ssp-package" in e.reason
    # a connector typed Integer on a Real variable
    it = X.ssd(X.system("top", [comp.replace("<ssc:Real/>", "<ssc:Integer/>", 1)]), stop=0.01)
    e = err_of(X.write(tmp_path / "int", it, fmus))
    assert e.field == "component a, connector u[1]" and "type Integer" in e.reason and "type Real" in e.reason
    # an FMU in resources/ that is not one: named as the SSD names it, not by the unpacked folder
    bad = tmp_path / "not_an.fmu"
    bad.write_bytes(b"not a zip")
    e = err_of(X.write(tmp_path / "bad", X.ssd(X.system("top", [comp]), stop=0.01), {"dc_motor.fmu": bad}))
    assert e.field == "component a" and "source 'resources/dc_motor.fmu': not an FMU" in e.reason
    # a binding on an FMI 3.0 array parameter (R_a has one element per motor): SSP 1.0 values are scalars
    arr = X.component("a", "resources/dc_motor3.fmu", X.connectors(("u", "input"), ("R_a", "parameter")),
                      X.bindings(X.binding({"R_a": 2.0})))
    e = err_of(X.write(tmp_path / "arr", X.ssd(X.system("top", [arr]), stop=0.01),
                       {"dc_motor3.fmu": build("dc_motor", fmi_version=3)}))
    assert e.field == "component a, parameter binding" and "'R_a'" in e.reason and "of 2 elements" in e.reason
    # a Python block in an export, without --fmus-only
    rc = main(["ssp", "export", str(ROOT / "scenarios/slotine_li_2link_motor.toml"), str(tmp_path / "x.ssp")])
    err = capsys.readouterr().err
    assert rc == 2 and "drive (torque_drive)" in err and "--fmus-only" in err
    # a port the SSP component does not have
    toml = tmp_path / "s.toml"
    X.write(tmp_path / "p", X.ssd(X.system("top", [comp], conns=X.connectors(("U", "input"))), stop=0.01), fmus)
    toml.write_text('connections = ["c.y -> m.W"]\n[simulation]\nt_end = 0.01\nstep = 1e-3\n'
                    '[components.m]\nssp = "p.ssp"\n[components.c]\nblock = "constant"\nparams = { value = [1.0] }\n')
    e = err_of(toml)
    assert e.field == "connections[0]" and "no input connector 'W'" in e.reason and "U" in e.reason


def test_an_imported_ssp_exported_again_keeps_its_transformations(tmp_path, motor_fmu):
    """cosim ssp export takes an SSP too: the linear transformations and the bound values are
    written back, and the copy runs the same numbers."""
    top = X.system("top", [
        X.component("a", "resources/dc_motor.fmu", X.connectors(*MOTOR),
                    X.bindings(X.binding({"R_a[1]": 2.0, "u[1]": 12.0, "u[2]": -4.0}))),
        X.component("b", "resources/dc_motor.fmu", X.connectors(*MOTOR)),
    ], [X.connection("a.u_a[1]", "b.u[2]", 0.5, 1.0), X.connection("a.u_a[2]", "b.u[1]", -2.0)])
    p = X.write(tmp_path / "t", X.ssd(top, stop=0.01, step=1e-3), {"dc_motor.fmu": motor_fmu})
    out = tmp_path / "again.ssp"
    assert main(["ssp", "export", str(p), str(out)]) == 0
    with zipfile.ZipFile(out) as z:
        text = z.read("SystemStructure.ssd").decode()
    assert text.count("<ssc:LinearTransformation") == 2 and 'factor="-2.0" offset="0.0"' in text
    a, b = cosim.run(p, log=False), cosim.run(out, log=False)
    assert np.all(a["b.u_a"][2:] == [8.0, 7.0])
    for s in a.signals:
        assert np.array_equal(a[s], b[s]), s
