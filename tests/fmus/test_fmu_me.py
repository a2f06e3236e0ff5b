"""Model Exchange FMUs (cosim.fmu.me.MEBlock), integrated by the master over each communication
step, on FMUs written in C for these tests (tests/me_fmus.py), FMI 2.0 and 3.0: a bouncing ball (state events), a
stair (time events, a terminate request) and a stiff linear system with an input (a step event).
RK4 is checked against the analytic solutions, CVODE against fmpy's own Model Exchange
simulation (simulate_fmu, CVode) at the same tolerances, event times included."""

from __future__ import annotations

import math
from pathlib import Path

import fmpy
import numpy as np
import pytest

import cosim
from cosim.errors import ScenarioError
from cosim.fmu.me import MEBlock
from cosim.fmu_build import build

from me_fmus import MODELS
from me_fmus import build as build_me

TESTS = Path(__file__).resolve().parent
G, E, H0, V_MIN = 9.81, 0.7, 1.0, 0.1


@pytest.fixture(scope="module", params=[2, 3], ids=["fmi2", "fmi3"])
def me(request, tmp_path_factory) -> dict[str, Path]:
    """The test FMUs of one FMI version (every test that takes them runs for both)."""
    out = tmp_path_factory.mktemp(f"me_fmus{request.param}")
    return {"v": request.param, **{m: build_me(m, out, request.param) for m in MODELS}}


def scenario(tmp_path: Path, fmu: Path, t_end: float, step: float, extra: str = "",
             name: str = "m", more: str = "", connections: str = "") -> Path:
    p = tmp_path / "s.toml"
    p.write_text(f'{connections}\n[scenario]\nname = "me"\n[simulation]\nt_end = {t_end}\nstep = {step}\n'
                 f'[components.{name}]\nfmu = "{fmu}"\n{extra}\n{more}\n[logging]\nenabled = false\n')
    return p


def ball_analytic(t: np.ndarray):
    """Impact times, and h, v at t, of the ball (restitution E, at rest once slower than V_MIN)."""
    t1 = math.sqrt(2 * H0 / G)
    impacts, speeds = [t1], [E * G * t1]
    while speeds[-1] >= V_MIN:
        impacts.append(impacts[-1] + 2 * speeds[-1] / G)
        speeds.append(E * speeds[-1])
    h = np.where(t < t1, H0 - G * t ** 2 / 2, 0.0)
    v = np.where(t < t1, -G * t, 0.0)
    for k in range(len(impacts) - 1):
        s = t - impacts[k]
        inside = (t >= impacts[k]) & (t < impacts[k + 1])
        h = np.where(inside, speeds[k] * s - G * s ** 2 / 2, h)
        v = np.where(inside, speeds[k] - G * s, v)
    return np.array(impacts), h, v


def drive(block: MEBlock, t_end: float, step: float, outputs: int):
    """The block alone, as the master drives a block without inputs: rows of its outputs."""
    vals = [np.zeros(p.size) for p in block.outputs] + [np.zeros(p.size) for p in block.inputs]
    block.bind(vals, list(range(outputs, outputs + len(block.inputs))), list(range(outputs)))
    block.comm_step = step
    block.start(0.0)
    block.finish_start(0.0)
    rows = [np.concatenate(vals[:outputs])]
    n = round(t_end / step)
    try:
        for k in range(n):
            block.io(k * step)
            block.advance(k * step, step)
            block.refresh((k + 1) * step)
            rows.append(np.concatenate(vals[:outputs]))
    finally:
        block.close()
    return np.array(rows)


def fmpy_me(fmu: Path, t_end: float, step: float, rtol: float, **start):
    """fmpy's Model Exchange simulation (CVode): the rows on the output grid (after an event
    there) and the event times (fmpy records a row before and after each event)."""
    r = fmpy.simulate_fmu(str(fmu), fmi_type="ModelExchange", solver="CVode", relative_tolerance=rtol,
                          output_interval=step, stop_time=t_end, start_values=start)
    t = r["time"]
    last = np.r_[t[1:] != t[:-1], True]
    events = t[:-1][t[1:] == t[:-1]]
    on_grid = np.isclose(t / step, np.round(t / step), rtol=0, atol=1e-7) & last
    return r[on_grid], events


# ---------- state events: the bouncing ball ----------
def test_ball_rk4_is_the_analytic_solution_bounces_included(me, tmp_path):
    # between impacts the ball is a parabola, which RK4 integrates exactly: what is left is where
    # the impacts are found (bisection to 1e-12 s)
    r = cosim.run(scenario(tmp_path, me["bouncing_ball"], 3.0, 0.01, name="ball"), log=False)
    assert r.ok, r.message
    impacts, h, v = ball_analytic(r.time)
    assert np.abs(r["ball.h"].ravel() - h).max() < 1e-9
    assert np.abs(r["ball.v"].ravel() - v).max() < 1e-9
    b = MEBlock("ball", me["bouncing_ball"])
    drive(b, 3.0, 0.01, 2)
    found = np.array([t for t, why in b.events if why == "state"])
    assert len(found) == len(impacts) == 11
    assert np.abs(found - impacts).max() < 1e-10


def test_ball_cvode_matches_fmpy_model_exchange_at_the_same_tolerance(me, tmp_path):
    rtol = 1e-8
    r = cosim.run(scenario(tmp_path, me["bouncing_ball"], 3.0, 0.01, name="ball",
                           extra=f'solver = "cvode"\nrtol = {rtol}'), log=False)
    assert r.ok, r.message
    ref, ref_events = fmpy_me(me["bouncing_ball"], 3.0, 0.01, rtol)
    assert np.array_equal(ref["time"], r.time)
    assert np.abs(ref["h"] - r["ball.h"].ravel()).max() < 1e-6
    b = MEBlock("ball", me["bouncing_ball"], solver="cvode", rtol=rtol)
    drive(b, 3.0, 0.01, 2)
    found = np.array([t for t, why in b.events if why == "state"])
    impacts, _, _ = ball_analytic(np.zeros(1))
    assert len(found) == len(ref_events) == len(impacts)
    assert np.abs(found - ref_events).max() < 1e-6
    # against the exact impacts both drift the same way: each impact's speed error delays the next
    assert np.abs(found - impacts).max() < 1e-5 and np.abs(ref_events - impacts).max() < 1e-5


# ---------- time events and a terminate request: the stair ----------
@pytest.mark.parametrize("solver", ["rk4", "cvode"])
def test_stair_steps_at_its_time_events_between_communication_points(me, solver):
    b = MEBlock("stair", me["stair"], solver=solver, params={"period": 0.37})
    rows = drive(b, 5.0, 0.1, 1)
    t = np.arange(51) * 0.1
    assert np.array_equal(rows[:, 0], np.floor(t / 0.37 + 1e-9))
    found = [t for t, why in b.events if why == "time"]
    ref, ref_events = fmpy_me(me["stair"], 5.0, 0.1, 1e-6, period=0.37)
    assert found == [k * 0.37 for k in range(1, 14)]          # exactly at nextEventTime
    assert np.allclose(found, ref_events, rtol=0, atol=1e-12)
    assert np.array_equal(ref["y"], rows[:, 0])


def test_the_event_list_keeps_the_first_thousand_and_counts_them_all(me):
    """A time event every 0.37 ms over 0.5 s: 1351 events; events keeps the first MAX_EVENTS (1000),
    exactly at k period, n_events counts all, the output still steps at each, and a restored
    state takes its count back."""
    from cosim.fmu import me as me_mod
    period, step = 0.37e-3, 0.01
    b = MEBlock("stair", me["stair"], params={"period": period})
    vals = [np.zeros(1)]
    b.bind(vals, [], [0])
    b.comm_step = step
    b.start(0.0)
    b.finish_start(0.0)
    try:
        for k in range(50):
            if k == 40:
                saved, at = b.get_state(), b.n_events
            b.io(k * step)
            b.advance(k * step, step)
            b.refresh((k + 1) * step)
        assert vals[0][0] == np.floor(0.5 / period + 1e-9) == 1351
        assert me_mod.MAX_EVENTS == 1000 and len(b.events) == 1000
        assert b.n_events == 1351                # one event a stair step
        assert [t for t, _ in b.events] == [k * period for k in range(1, 1001)]
        b.set_state(saved)
        assert b.n_events == at == np.floor(0.4 / period + 1e-9) and len(b.events) == 1000
    finally:
        b.close()


@pytest.mark.parametrize("step", [0.01, 0.001])
def test_time_events_that_rounding_puts_just_after_a_communication_point(me, tmp_path, step):
    """10 x 0.37 = 3.7000000000000002, a few ulps after the communication point 3.7 (370 steps
    of 0.01): the event is due within the tolerance there, and the FMU fires it only at its own
    time, which the importer sets (it said the event was not after the one it just had)."""
    r = cosim.run(scenario(tmp_path, me["stair"], 10.0, step, name="stair",
                           extra="params = { period = 0.37, stop_at = 20 }"), log=False)
    assert r.status == "halted" and "t = 7.4 s" in r.message
    k = np.floor(r.time / 0.37 + 1e-9)   # the stair's value: the events passed
    assert np.array_equal(r["stair.y"][:, 0], k), np.flatnonzero(r["stair.y"][:, 0] != k)[:5]


def test_a_terminate_request_ends_the_run_as_a_result_naming_block_function_and_time(me, tmp_path):
    r = cosim.run(scenario(tmp_path, me["stair"], 10.0, 0.1, name="stair",
                           extra="params = { period = 0.37, stop_at = 20 }"), log=False)
    assert r.status == "halted"
    update = "fmi2NewDiscreteStates" if me["v"] == 2 else "fmi3UpdateDiscreteStates"
    assert "block 'stair'" in r.message and update in r.message
    assert "terminateSimulation" in r.message and "t = 7.4 s" in r.message
    assert r.time[-1] == pytest.approx(7.3) and r["stair.y"][-1, 0] == 19


# ---------- a stiff linear system with an input, and a step event ----------
def stiff_analytic(t, u=1.0, lam=1000.0):
    c1 = lam * -u / (lam - 1)
    return u - u * np.exp(-t), u + c1 * np.exp(-t) + (-u - c1) * np.exp(-lam * t)


def test_stiff_rk4_converges_to_the_analytic_solution_at_fourth_order(me, tmp_path):
    errs = []
    for n in (16, 32):   # lam * dt = 0.625, 0.3125 (RK4 is stable up to 2.78)
        r = cosim.run(scenario(tmp_path, me["stiff"], 2.0, 0.01, name="sys",
                               extra=f'inputs = {{ u = 1.0 }}\ninterface = "model_exchange"\nn_substeps = {n}'), log=False)
        assert r.ok, r.message
        x1, x2 = stiff_analytic(r.time)
        assert np.abs(r["sys.y1"].ravel() - x1).max() < 1e-9
        errs.append(np.abs(r["sys.y2"].ravel() - x2).max())
    assert errs[1] < 1e-10 and 10 < errs[0] / errs[1] < 40   # 2^4 = 16 for a fourth-order method


def test_stiff_cvode_matches_fmpy_and_the_analytic_solution_step_event_included(me, tmp_path):
    rtol = 1e-6
    r = cosim.run(scenario(tmp_path, me["stiff"], 2.0, 0.01, name="sys",
                           extra=f'inputs = {{ u = 1.0 }}\ninterface = "model_exchange"\nsolver = "cvode"\nrtol = {rtol}\n'
                                 'params = { step_level = 0.5 }'), log=False)
    assert r.ok, r.message
    ref, _ = fmpy_me(me["stiff"], 2.0, 0.01, rtol, u=1.0, step_level=0.5)
    _, x2 = stiff_analytic(r.time)
    assert np.abs(r["sys.y2"].ravel() - x2).max() < 20 * rtol
    assert np.abs(ref["y2"] - r["sys.y2"].ravel()).max() < 20 * rtol
    # one step event, once x2 passed 0.5 (t = ln 2 for the slow mode)
    ours = r["sys.n_step_events"].ravel()
    assert ours[-1] == ref["n_step_events"][-1] == 1
    t_ours, t_ref = r.time[np.argmax(ours)], ref["time"][np.argmax(ref["n_step_events"])]
    assert abs(t_ours - t_ref) <= 0.01 + 1e-9 and abs(t_ours - math.log(2)) < 0.05


@pytest.mark.parametrize("model, extra", [
    ("bouncing_ball", ""),
    ("stiff", 'inputs = { u = 1.0 }\ninterface = "model_exchange"\nparams = { step_level = 0.5 }')])
def test_rk4_substeps_in_c_give_the_numbers_of_the_python_ones(me, tmp_path, monkeypatch, model, extra):
    # fmus/common/fmi_me.c takes a communication step's substeps in one ctypes call
    from cosim.fmu import me as me_module
    assert me_module._rk4_library() is not None
    runs = []
    for c_rk4 in (True, False):
        monkeypatch.setattr(MEBlock, "c_rk4", c_rk4)
        runs.append(cosim.run(scenario(tmp_path, me[model], 3.0, 0.01, name="m", extra=extra), log=False))
        assert runs[-1].ok, runs[-1].message
    for sig in runs[0].signals:
        assert np.array_equal(runs[0][sig], runs[1][sig]), sig


# ---------- one FMU with both interfaces ----------
@pytest.mark.parametrize("n", [4, 7])   # lam * dt = 2.5, 1.43: inside RK4's stability interval
def test_an_fmu_with_both_interfaces_runs_as_cs_unless_asked_and_rk4_agrees_bit_for_bit(tmp_path, n):
    # the stiff system as FMI 2.0 also has Co-Simulation: RK4 in n_substeps (its parameter) with
    # the arithmetic of cosim.fmu.me; as ME the master's RK4 in as many substeps
    from cosim.fmu import FMUBlock
    from cosim.scenario import build_block, load
    fmu = build_me("stiff", tmp_path / "fmu", 2)
    for d in ("cs", "me"):
        (tmp_path / d).mkdir()
    cs = scenario(tmp_path / "cs", fmu, 2.0, 0.01, name="sys",
                  extra=f"inputs = {{ u = 1.0 }}\nparams = {{ n_substeps = {n} }}")
    me_ = scenario(tmp_path / "me", fmu, 2.0, 0.01, name="sys",
                   extra=f'inputs = {{ u = 1.0 }}\ninterface = "model_exchange"\nn_substeps = {n}')
    kinds = [type(build_block(load(p).components[0], str(p))) for p in (cs, me_)]
    assert kinds == [FMUBlock, MEBlock]
    a, b = cosim.run(cs, log=False), cosim.run(me_, log=False)
    assert a.ok and b.ok, (a.message, b.message)
    for sig in ("sys.y1", "sys.y2"):
        assert np.array_equal(a[sig], b[sig]), sig


def test_an_me_block_of_rate_2_holds_its_outputs_between_its_steps(tmp_path):
    """rate = 2: the block steps 2 h at every other step and its outputs stay those of its last
    step until its refresh (its one-call step must not publish them from advance)."""
    fmu = build_me("stiff", tmp_path / "fmu", 2)
    p = scenario(tmp_path, fmu, 0.2, 0.01, name="sys",
                 extra='inputs = { u = 1.0 }\ninterface = "model_exchange"\nn_substeps = 4\nrate = 2')
    r = cosim.run(p, log=False)
    assert r.ok, r.message
    y = r["sys.y1"]
    assert np.array_equal(y[1::2], y[0:-1:2]) and not np.array_equal(y[2::2], y[0:-2:2])


# ---------- rollback, and what the scenario refuses ----------
@pytest.mark.parametrize("solver, tol", [('"rk4"', 1e-12), ('"cvode"\nrtol = 1e-8', 1e-6)])
def test_rollback_of_an_me_fmu_after_a_discard_of_another_block(me, tmp_path, fmu_cache, solver, tol):
    # RK4 integrates the ball's parabolas exactly, in any substeps; CVODE restarts where the master
    # saved the states (after the retaken step too), so it agrees within its tolerance
    stepper = build("stepper", fmi_version=2, source_dir=TESTS / "models" / "stepper")
    more = (f'[components.s]\nfmu = "{stepper}"\nparams = {{ mode = MODE, h_max = 0.004, t_lo = 1.0, '
            f't_hi = 1.05 }}\n')
    runs = []
    for mode in (0, 1):
        p = scenario(tmp_path, me["bouncing_ball"], 3.0, 0.01, name="ball", more=more.replace("MODE", str(mode)),
                     connections='connections = ["ball.h -> s.u"]', extra=f"solver = {solver}")
        runs.append(cosim.run(p, log=False))
        assert runs[-1].ok, runs[-1].message
    plain, retaken = runs
    assert any(ev.kind == "step rejected" for ev in retaken.events)
    assert not any(ev.kind == "step rejected" for ev in plain.events)
    assert np.abs(plain["ball.h"] - retaken["ball.h"]).max() < tol
    # the stepper samples the ball at the substeps (its ZOH input differs from then on), the same before
    before = plain.time <= 1.0
    assert np.array_equal(plain["s.x"][before], retaken["s.x"][before])


@pytest.mark.parametrize("model, extra", [("bouncing_ball", 'solver = "cvode"'),
                                          ("stiff", 'inputs = { u = 1.0 }\ninterface = "model_exchange"\n'
                                                    'params = { step_level = 0.5 }')])
def test_an_isolated_me_fmu_gives_the_numbers_of_the_one_in_process(me, tmp_path, model, extra):
    runs = [cosim.run(scenario(tmp_path, me[model], 2.0, 0.01, name="m", extra=f"{extra}\nisolate = {iso}"),
                      log=False) for iso in ("false", "true")]
    assert all(r.ok for r in runs), [r.message for r in runs]
    for s in runs[0].signals:
        assert np.array_equal(runs[0][s], runs[1][s]), s


def test_an_isolated_me_fmu_that_asks_to_terminate_halts_the_run(me, tmp_path):
    r = cosim.run(scenario(tmp_path, me["stair"], 10.0, 0.1, name="stair",
                           extra="params = { period = 0.37, stop_at = 20 }\nisolate = true"), log=False)
    assert r.status == "halted" and "block 'stair'" in r.message and "t = 7.4 s" in r.message


@pytest.mark.parametrize("solver", ["rk4", "cvode"])
def test_save_and_restore_retake_the_same_me_run(me, tmp_path, solver):
    p = scenario(tmp_path, me["bouncing_ball"], 3.0, 0.01, name="ball", extra=f'solver = "{solver}"')
    with cosim.Simulation(p, log=False) as sim:
        sim.advance_to(0.4)
        saved = sim.save()
        sim.advance_to(1.5)
        first = sim.get("ball.h").copy()
        sim.restore(saved)
        assert sim.time == pytest.approx(0.4) and not np.array_equal(sim.get("ball.h"), first)   # back there
        sim.advance_to(1.5)
        assert np.array_equal(sim.get("ball.h"), first)


@pytest.mark.parametrize("extra, field, message", [
    ('interface = "me"', "interface", 'interface must be "co_simulation" or "model_exchange"'),
    ('solver = "euler"', "solver", 'solver must be "rk4"'),
    ("n_substeps = 0", "n_substeps", "n_substeps must be a whole number"),
    ("rtol = 1e-6", "rtol", "'rtol' applies to solver = \"cvode\""),
    ('solver = "cvode"\nn_substeps = 4', "n_substeps", "'n_substeps' applies to solver = \"rk4\""),
    ('solver = "cvode"\natol = -1', "atol", "atol must be a number between 0 and 1"),
])
def test_bad_me_entries_are_refused_naming_the_field(me, tmp_path, extra, field, message):
    p = scenario(tmp_path, me["bouncing_ball"], 1.0, 0.01, name="ball", extra=extra)
    with pytest.raises(ScenarioError) as exc:
        cosim.run(p, log=False)
    assert f"components.ball.{field}" in str(exc.value) and message in str(exc.value)
    assert str(exc.value).count("\n") == 0


def test_me_keys_on_a_co_simulation_fmu_and_me_of_a_cs_only_fmu_are_refused(tmp_path, fmu_cache):
    stepper = build("stepper", fmi_version=2, source_dir=TESTS / "models" / "stepper")
    p = scenario(tmp_path, stepper, 1.0, 0.01, name="s", extra='solver = "cvode"\ninputs = { u = 0.0 }')
    with pytest.raises(ScenarioError, match=r"components\.s\.solver: 'solver' applies to Model Exchange, "
                                            r"and the FMU runs as Co-Simulation"):
        cosim.run(p, log=False)
    p = scenario(tmp_path, stepper, 1.0, 0.01, name="s", extra='interface = "model_exchange"\ninputs = { u = 0.0 }')
    with pytest.raises(ScenarioError, match=r"components\.s\.fmu: .*stepper\.fmu: the FMU has no Model "
                                            r"Exchange interface"):
        cosim.run(p, log=False)


def test_an_fmu_declaring_model_exchange_its_binary_lacks_fails_in_one_line(tmp_path, fmu_cache, capsys):
    # the typed test FMU (Co-Simulation) with its CoSimulation element renamed: it now runs as ME,
    # and its binary refuses the ME instantiation
    import re
    import zipfile
    from cosim import cli
    src = build("typed", fmi_version=3, source_dir=TESTS / "models" / "typed")
    fmu = tmp_path / "me-only.fmu"
    with zipfile.ZipFile(src) as zi, zipfile.ZipFile(fmu, "w") as zo:
        for n in zi.namelist():
            d = zi.read(n)
            if n == "modelDescription.xml":
                d = re.sub(r"<CoSimulation[^>]*?(/>|>.*?</CoSimulation>)", '<ModelExchange modelIdentifier="typed"/>',
                           d.decode(), flags=re.S).encode()
            zo.writestr(n, d)
    rc = cli.main(["run", str(scenario(tmp_path, fmu, 0.1, 0.01, name="p", extra="inputs = { u = 0.0 }"))])
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert rc == 1 and "block 'p' fmi3InstantiateModelExchange" in err and "Traceback" not in err


def test_ssp_components_run_as_model_exchange_as_the_ssd_says(me, tmp_path):
    # an ME-only FMU (implementation "any") runs as ME; the stiff system (FMI 2.0 with both
    # interfaces) runs as the SSD's implementation says, and its two interfaces agree bit for bit
    import ssp_xml as X
    ball = X.component("ball", "resources/ball.fmu", X.connectors(("h", "output"), ("v", "output")))
    ssp = X.write(tmp_path / "ball", X.ssd(X.system("top", [ball]), stop=1.0, step=0.01),
                  {"ball.fmu": me["bouncing_ball"]})
    r = cosim.run(ssp, log=False)
    ref = cosim.run(scenario(tmp_path, me["bouncing_ball"], 1.0, 0.01, name="ball"), log=False)
    assert r.ok and np.array_equal(r["ball.h"], ref["ball.h"])
    if me["v"] == 3:
        return
    fmu = build_me("stiff", tmp_path / "fmu", 2)
    runs = []
    for impl in ("ModelExchange", "CoSimulation"):
        comp = X.component("sys", "resources/stiff.fmu", X.connectors(("y1", "output"), ("y2", "output")),
                           X.bindings(X.binding({"x1": 1.0}))).replace("type=", f'implementation="{impl}" type=')
        runs.append(cosim.run(X.write(tmp_path / impl, X.ssd(X.system("top", [comp]), stop=1.0, step=0.01),
                                      {"stiff.fmu": fmu}), log=False))
        assert runs[-1].ok, runs[-1].message
    assert np.array_equal(runs[0]["sys.y2"], runs[1]["sys.y2"])
    assert runs[0]["sys.y1"][-1, 0] == pytest.approx(math.exp(-1.0), abs=1e-9)   # x1' = -x1 from 1


@pytest.mark.parametrize("extra, line", [("", "Model Exchange, RK4 in 10 substeps a step"),
                                         ('solver = "cvode"\nrtol = 1e-8', "Model Exchange, CVODE, rtol 1e-08, "
                                          "atol rtol times each state's nominal"),
                                         ('n_substeps = 3\nisolate = true', "Model Exchange, RK4 in 3 substeps"),
                                         ("isolate = true", "Model Exchange, RK4 in 10 substeps a step")])
def test_check_says_how_the_master_integrates_an_me_fmu(me, tmp_path, capsys, extra, line):
    from cosim import cli
    assert cli.main(["check", str(scenario(tmp_path, me["bouncing_ball"], 1.0, 0.01, name="ball", extra=extra))]) == 0
    assert line in capsys.readouterr().out


def test_a_discard_of_the_me_fmu_itself_is_retaken_in_substeps(me, tmp_path):
    # one RK4 substep of 0.01 s is unstable for lam = 1000 (lam dt = 10): x2 overshoots, the FMU
    # refuses states with |x2| > 1 with Discard (x2 stays below 0.4 until 0.5 s), and the master
    # retakes those steps in 2, 4, ... substeps
    p = scenario(tmp_path, me["stiff"], 0.5, 0.01, name="sys",
                 extra='inputs = { u = 1.0 }\ninterface = "model_exchange"\nn_substeps = 1\n'
                       'params = { x_max = 1.0 }')
    r = cosim.run(p, log=False)
    assert r.ok, r.message
    rejected = [ev for ev in r.events if ev.kind == "step rejected"]
    assert rejected and all(ev.source == "sys" for ev in rejected)
    assert f"fmi{me['v']}SetContinuousStates returned fmi{me['v']}Discard" in rejected[0].message
    # the retaken steps keep the states in the FMU's domain; without it the run diverges
    assert np.abs(r["sys.y2"]).max() <= 1.0
    unbounded = cosim.run(p, log=False, overrides={"components.sys.params.x_max": 1e300})
    assert unbounded.status == "diverged"


def test_a_discard_inside_cvode_ends_the_run_naming_the_call_not_silently(me, tmp_path):
    # x2 passes 0.3 near t = 0.36 s: from there every state is refused, whatever the substeps
    p = scenario(tmp_path, me["stiff"], 0.5, 0.01, name="sys",
                 extra='inputs = { u = 1.0 }\ninterface = "model_exchange"\nsolver = "cvode"\n'
                       'params = { x_max = 0.3 }')
    from cosim.errors import FMUError
    with pytest.raises(FMUError) as exc:
        cosim.run(p, log=False)
    msg = str(exc.value)
    assert f"fmi{me['v']}SetContinuousStates returned fmi{me['v']}Discard" in msg and "still refused with 64" in msg


def test_an_me_component_without_me_keys_takes_the_me_blocks_defaults(me, tmp_path):
    """One source of the defaults (cosim.fmu.me.DEFAULTS): the scenario checks the keys it is
    given against them (a cvode solver without atol is fine: atol None, rtol times each state's
    nominal) and the block built from a component without keys runs on them."""
    from cosim.fmu.me import DEFAULTS
    from cosim.scenario import build_block, load
    assert DEFAULTS == {"solver": "rk4", "n_substeps": 10, "rtol": 1e-6, "atol": None}
    for extra, want in (("", ("rk4", 10, 1e-6, None)), ('solver = "cvode"', ("cvode", 10, 1e-6, None))):
        scn = load(scenario(tmp_path, me["bouncing_ball"], 1.0, 0.01, name="ball", extra=extra))
        b = build_block(scn.components[0], scn.file)
        try:
            assert isinstance(b, MEBlock) and (b.solver, b.n_substeps, b.rtol, b.atol) == want
        finally:
            b.close()
