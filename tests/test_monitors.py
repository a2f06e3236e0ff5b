"""Monitors: each violation reported once when it starts and once when it ends, at the times the
signal itself says (computed here from the signal's formula), whatever the chunking; halt stops
the run at the violating row, on Python blocks and on the arm FMU, through the API and the CLI."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import cosim
from cosim import monitors as mon_mod
from cosim.cli import main

from test_cli import rerun_verify
from test_log import chunks, column

ROOT = Path(__file__).parent.parent
SCEN = ROOT / "scenarios" / "slotine_li_2link.toml"
H = 1e-3

SINE = '''
connections = []
[simulation]
t_end = {t_end}
step = 1e-3
[components.w]
block = "sine"
params = {{ amplitude = [{amp}], frequency = {freq}, offset = [{offset}] }}
{monitors}
[logging]
enabled = false
{logging}
'''


def sine(tmp_path, monitors, *, t_end=2.0, amp=1.0, freq=1.0, offset=0.0, logging="", name="s.toml"):
    p = tmp_path / name
    p.write_text(SINE.format(t_end=t_end, amp=amp, freq=freq, offset=offset, monitors=monitors,
                             logging=logging))
    return p


def mon(**kw):
    body = "\n".join(f"{k} = {v!r}".replace("'", '"').replace("True", "true").replace("False", "false")
                     for k, v in kw.items())
    return f"[[monitors]]\n{body}\n"


def episodes(t, bad):
    """(start time, end time or None, rows) of each run of True in bad."""
    out, i, n = [], 0, len(bad)
    while i < n:
        if bad[i]:
            j = i
            while j < n and bad[j]:
                j += 1
            out.append((t[i], t[j] if j < n else None, j - i))
            i = j
        else:
            i += 1
    return out


def reported(res, name):
    """The same triples from the events of one monitor."""
    ev = [e for e in res.events if e.source == name]
    out = []
    for e in ev:
        if e.kind == "violation":
            out.append([e.t, None])
        else:
            assert e.kind == "violation_end" and out and out[-1][1] is None
            out[-1][1] = e.t
    return [tuple(x) for x in out]


def test_violations_start_and_end_where_the_signal_says(tmp_path):
    p = sine(tmp_path, mon(name="sat", port="w.y", check="abs_below", bound=0.5)
             + mon(name="dec", port="w.y", check="non_increasing")
             + mon(name="norm", port="w.y", check="norm_below", bound=0.9)
             + mon(name="fin", port="w.y", check="finite"),
             logging="chunk_rows = 37")  # chunks cut through the violations
    res = cosim.run(p)
    assert res.status == "completed"
    t = np.arange(2001) * H
    y = np.sin(2 * math.pi * t)
    expect = {"sat": np.abs(y) > 0.5, "dec": np.r_[False, np.diff(y) > 0], "norm": np.abs(y) > 0.9,
              "fin": np.zeros(t.size, bool)}
    for name, bad in expect.items():
        eps = episodes(t, bad)
        got = reported(res, name)
        assert len(got) == len(eps), name
        np.testing.assert_allclose([g[0] for g in got], [e[0] for e in eps], atol=1e-12)
        np.testing.assert_allclose([math.nan if g[1] is None else g[1] for g in got],
                                   [math.nan if e[1] is None else e[1] for e in eps], atol=1e-12)
        r = res.monitors[name]
        assert r["violations"] == len(eps) and r["samples"] == int(bad.sum())
        assert r["open"] == bool(bad[-1])
    # |sin| > 0.5 first at 1/12 s; it rises on [0, 1/4), (3/4, 5/4), (7/4, 2]
    assert res.monitors["sat"]["first"] == pytest.approx(0.084)
    assert res.monitors["sat"]["worst"] == pytest.approx(1.0)
    assert reported(res, "dec")[:2] == [(pytest.approx(0.001), pytest.approx(0.251)),
                                        (pytest.approx(0.751), pytest.approx(1.251))]
    assert res.monitors["fin"]["violations"] == 0 and math.isnan(res.monitors["fin"]["worst"])
    # the events are in time order and say what was exceeded
    assert [e.t for e in res.events] == sorted(e.t for e in res.events)
    first = next(e for e in res.events if e.source == "sat")
    assert first.message == "monitor 'sat': |w.y| = 0.503623 exceeds 0.5 at t = 0.084 s"


def test_events_do_not_depend_on_chunking(tmp_path):
    ms = (mon(port="w.y", check="non_increasing", tol=1e-3) + mon(port="w.y", check="abs_below", bound=0.7)
          + mon(port="w.y", check="norm_below", bound=0.3, halt=False))
    runs = [cosim.run(sine(tmp_path, ms, freq=1.7, logging=f"chunk_rows = {c}", name=f"c{c}.toml"))
            for c in (1, 5, 64, 10000)]
    for r in runs[1:]:
        assert r.events == runs[0].events
        assert r.monitors == runs[0].monitors
    assert len(runs[0].events) > 10


def test_absolute_and_relative_tolerance(tmp_path):
    # sin rises by at most 2 pi h per step (at its zeros): 6.2832e-3
    steep = 2 * math.pi * H
    r = cosim.run(sine(tmp_path, mon(name="a", port="w.y", check="non_increasing", tol=steep * 1.0001)))
    assert r.monitors["a"]["violations"] == 0
    r = cosim.run(sine(tmp_path, mon(name="a", port="w.y", check="non_increasing", tol=steep * 0.999)))
    v = r.monitors["a"]
    assert v["violations"] == 2 + 1 and v["worst"] == pytest.approx(steep, rel=1e-5)  # at t = 0, 1, 2
    # y = 1 + 0.1 sin: the increase relative to y is at most 0.1 * 2 pi h / 1 ~ 6.28e-4 (at y ~ 1)
    r = cosim.run(sine(tmp_path, mon(name="r", port="w.y", check="non_increasing", rtol=7e-4),
                       amp=0.1, offset=1.0))
    assert r.monitors["r"]["violations"] == 0
    r = cosim.run(sine(tmp_path, mon(name="r", port="w.y", check="non_increasing", rtol=5e-4),
                       amp=0.1, offset=1.0))
    assert r.monitors["r"]["violations"] == 3


def test_a_flickering_violation_is_counted_not_logged_each_time(tmp_path):
    # 250 Hz sampled at 1 kHz: 0, 1, 0, -1, 0, ... rises at rows 1, 4-5, 8-9, ..., 996-997, 1000
    r = cosim.run(sine(tmp_path, mon(name="f", port="w.y", check="non_increasing", tol=1e-9),
                       freq=250.0, t_end=1.0))
    m = r.monitors["f"]
    assert m["violations"] == 251 and m["samples"] == 500
    ev = [e for e in r.events if e.source == "f"]
    assert len(ev) == mon_mod.MAX_EVENTS + 1 and ev[-1].kind == "events_dropped"
    assert m["events_dropped"] == 2 * 251 - 1 - mon_mod.MAX_EVENTS  # the last one stays open


@pytest.mark.parametrize("chunk", [3, 50, 64, 200, 10000])
def test_halt_ends_the_run_at_the_violating_row(tmp_path, chunk):
    ms = mon(name="V_bound", port="w.y", check="abs_below", bound=0.95, halt=True)
    full = cosim.run(sine(tmp_path, ms.replace("true", "false"), name="full.toml"))
    first = full.time[np.argmax(np.abs(full["w.y"][:, 0]) > 0.95)]
    res = cosim.run(sine(tmp_path, ms, logging=f"chunk_rows = {chunk}"))
    assert res.status == "halted"
    assert res.message == (f"monitor 'V_bound' halted the run at t = {first:.6g} s: "
                           f"|w.y| = {np.abs(full['w.y'][full.time == first][0, 0]):.6g} exceeds 0.95")
    assert res.time[-1] == first                                   # the result ends at that row
    np.testing.assert_array_equal(res.data, full.data[:len(res.time)])
    assert res.metrics["sim_time"] == pytest.approx(first) and res.metrics["steps"] == round(first / H)
    assert res.monitors["V_bound"]["violations"] == 1 and res.monitors["V_bound"]["samples"] == 1


def test_halt_in_the_last_rows_and_the_earliest_of_two(tmp_path):
    # sin > 0.9999 only from t = 0.248 s: in the rows after the last full scan
    r = cosim.run(sine(tmp_path, mon(port="w.y", check="abs_below", bound=0.9999, halt=True), t_end=0.25))
    assert r.status == "halted" and r.time[-1] == pytest.approx(0.248)
    two = (mon(name="late", port="w.y", check="abs_below", bound=0.9, halt=True)
           + mon(name="early", port="w.y", check="abs_below", bound=0.5, halt=True))
    r = cosim.run(sine(tmp_path, two))
    assert r.status == "halted" and "monitor 'early'" in r.message and r.time[-1] == pytest.approx(0.084)
    assert r.monitors["late"]["violations"] == 0


def test_halt_on_the_arm_fmu_through_the_cli(tmp_path, capsys):
    text = SCEN.read_text() + '''
[[monitors]]
name = "theta_bound"
port = "controller.theta_hat"
check = "norm_below"
bound = 2.2
halt = true

[[monitors]]
name = "tau_sat"
port = "controller.tau"
check = "abs_below"
bound = 1000.0
'''
    scn = tmp_path / "arm.toml"
    scn.write_text(text)
    ref = cosim.run(SCEN, t_end=2.0, log=False)
    nrm = np.linalg.norm(ref["controller.theta_hat"], axis=1)
    first = ref.time[np.argmax(nrm > 2.2)]
    assert 0.1 < first < 1.9
    assert main(["run", str(scn), "--out", str(tmp_path / "runs"), "-q"]) == 0
    out = capsys.readouterr().out
    assert f"HALTED: monitor 'theta_bound' halted the run at t = {first:.6g} s: ||controller.theta_hat||" in out
    assert "monitors" in out and "theta_bound" in out and "tau_sat" in out
    f = next((tmp_path / "runs").glob("*.rrd"))
    assert rerun_verify(f).returncode == 0
    from cosim.log import read_scalars
    t, th = read_scalars(f, "/controller/theta_hat/1")
    assert t[-1] == pytest.approx(first, abs=1e-9)                 # logged up to the violating row
    np.testing.assert_allclose(th, ref["controller.theta_hat"][:len(t), 0], atol=1e-12)
    texts = [x for c in chunks(f) if c.entity_path == "/events" for x in column(c, "TextLog:text")]
    levels = [x for c in chunks(f) if c.entity_path == "/events" for x in column(c, "TextLog:level")]
    i = next(i for i, x in enumerate(texts) if x.startswith("monitor 'theta_bound': ||controller.theta_hat||"))
    assert levels[i] == "WARN"
    assert any(x.startswith("monitor 'theta_bound' halted the run") for x in texts)
    assert main(["run", str(scn), "-q", "--strict", "--no-log"]) == 1


def test_a_halt_before_a_divergence_is_the_result(tmp_path):
    # at h = 50 ms the loop diverges at t = 0.15 s (tau 1.3e7); |tau| passes 1000 at t = 0.1 s
    def run(bound, halt):
        m = mon(name="tau", port="controller.tau", check="abs_below", bound=bound, halt=halt)
        p = tmp_path / "d.toml"
        p.write_text(SCEN.read_text().replace("[logging]", m + "\n[logging]"))
        return cosim.run(p, step=0.05, log=False)
    r = run(1000.0, True)
    assert r.status == "halted" and r.time[-1] == pytest.approx(0.1) and "t = 0.1 s" in r.message
    r = run(1e8, True)
    assert r.status == "diverged" and "t = 0.15 s" in r.message
    r = run(1000.0, False)
    assert r.status == "diverged" and r.monitors["tau"]["first"] == pytest.approx(0.1)
    assert r.events[0].t == pytest.approx(0.1) and r.events[0].kind == "violation"


def test_check_validates_monitored_ports(tmp_path, capsys):
    p = sine(tmp_path, mon(port="w.z", check="finite"))
    assert main(["check", str(p)]) == 2
    err = capsys.readouterr().err
    assert f"{p}: monitors[0].port: no output port 'w.z' (outputs: w.y)" in err
