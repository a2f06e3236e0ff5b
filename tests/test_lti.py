"""The lti block and cosim.lti.realise against python-control's own responses of the same systems:
realisation (frequency response), discretisation (c2d), step response and steady-state sine
response through scenarios run by the master."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

import cosim
from cosim.cli import main
from cosim.errors import UserError
from cosim.lti import LTI, discretise, realise

H = 1e-3

# (name, python-control system, lti params as TOML)
SYSTEMS = [
    ("second_order", control.tf([100.0], [1.0, 6.0, 100.0]), "num = [100.0], den = [1.0, 6.0, 100.0]"),
    ("lead", control.tf([1.0, 2.0], [1.0, 10.0]), "num = [1.0, 2.0], den = [1.0, 10.0]"),  # D = 1
    ("third_order", control.tf([2.0, 1.0, 3.0], [1.0, 4.0, 6.0, 4.0]),
     "num = [2.0, 1.0, 3.0], den = [1.0, 4.0, 6.0, 4.0]"),
    ("mimo_ss", control.ss([[0.0, 1.0], [-4.0, -0.8]], [[0.0, 1.0], [1.0, 0.5]], [[1.0, 0.0], [0.3, 1.0]],
                           [[0.0, 0.0], [0.2, 0.0]]),
     "A = [[0.0, 1.0], [-4.0, -0.8]], B = [[0.0, 1.0], [1.0, 0.5]], C = [[1.0, 0.0], [0.3, 1.0]], "
     "D = [[0.0, 0.0], [0.2, 0.0]]"),
]


def spec_of(toml_params: str) -> dict:
    import tomllib
    return tomllib.loads(f"p = {{ {toml_params} }}")["p"]


def scenario(tmp_path, source: str, params: str, *, t_end=3.0, rate=1, name="f.toml"):
    p = tmp_path / name
    p.write_text(f'''
connections = ["src.y -> f.u"]
[simulation]
t_end = {t_end}
step = {H}
[components.src]
{source}
[components.f]
block = "lti"
rate = {rate}
params = {{ {params} }}
[logging]
enabled = false
''')
    return p


@pytest.mark.parametrize("name, sys, params", SYSTEMS, ids=[s[0] for s in SYSTEMS])
def test_realisation_has_the_frequency_response_of_the_system(name, sys, params):
    A, B, C, D = realise(spec_of(params))
    w = np.logspace(-1, 2, 13)
    G = np.array([C @ np.linalg.solve(1j * wi * np.eye(A.shape[0]) - A, B) + D for wi in w])  # (w, p, m)
    ref = control.frequency_response(sys, w)
    Gc = ref.complex if ref.complex.ndim == 3 else ref.complex.reshape(1, 1, -1)
    np.testing.assert_allclose(G, np.moveaxis(Gc, -1, 0), rtol=1e-10, atol=1e-12)
    # and the discretisation is control.c2d's zero-order hold
    Ad, Bd = discretise(A, B, H)
    d = control.c2d(control.ss(A, B, C, D), H, "zoh")
    np.testing.assert_allclose(Ad, d.A, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(Bd, d.B, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("name, sys, params", SYSTEMS, ids=[s[0] for s in SYSTEMS])
def test_step_response_in_a_scenario_is_control_step_response(tmp_path, name, sys, params):
    # a held step is exactly what the zero-order-hold discretisation assumes: equal to roundoff
    m = sys.ninputs
    T = np.arange(3001) * H
    ref = control.step_response(sys, T)
    for j in range(m):
        u = [0.0] * m
        u[j] = 1.0
        res = cosim.run(scenario(tmp_path, f'block = "constant"\nparams = {{ value = {u} }}', params))
        assert res.ok
        y = res["f.y"]
        yr = ref.outputs.reshape(sys.noutputs, m, -1)[:, j, :].T
        np.testing.assert_allclose(y, yr, rtol=1e-9, atol=1e-10)
    if name == "lead":  # D = 1: the output jumps with the input at t = 0 (feedthrough)
        assert res["f.y"][0, 0] == pytest.approx(1.0)


@pytest.mark.parametrize("w", [2.0, 20.0, 100.0])
def test_sine_steady_state_is_control_frequency_response(tmp_path, w):
    sys = SYSTEMS[0][1]
    f = w / (2 * math.pi)
    periods = max(1, int(round(1.0 * f)))
    t_end = 4.0 + periods / f
    t_end = round(t_end / H) * H
    res = cosim.run(scenario(tmp_path, f'block = "sine"\nparams = {{ amplitude = [1.0], frequency = {f!r} }}',
                             SYSTEMS[0][2], t_end=t_end))
    t, y = res.time, res["f.y"][:, 0]
    keep = t >= 4.0   # the transient (decay rate 3 /s) is below 1e-5 after 4 s
    X = np.column_stack([np.sin(w * t[keep]), np.cos(w * t[keep])])
    a, b = np.linalg.lstsq(X, y[keep], rcond=None)[0]
    got = a + 1j * b                                # y = Im(got e^{jwt})
    disc = control.frequency_response(control.c2d(sys, H, "zoh"), [w]).complex.ravel()[0]
    assert abs(got - disc) < 1e-4 * abs(disc)       # the sampled loop, exactly (up to the transient)
    # the continuous G(jw), delayed by the half step that holding the input costs
    cont = control.frequency_response(sys, [w]).complex.ravel()[0] * np.exp(-0.5j * w * H)
    assert abs(got - cont) < 2e-3 * abs(cont)
    assert abs(got - cont) < abs(got - cont * np.exp(0.5j * w * H)) or w * H < 1e-2


def test_feedthrough_only_with_d_and_rate(tmp_path):
    f = LTI("f", LTI.Params(num=(np.array([1.0]),), den=(np.array([1.0, 1.0]),)))
    assert f.feedthrough == {"y": ()} and not f.feedthrough_outputs and f.A.shape == (1, 1)
    # in a feedback loop: strictly proper breaks the loop, D != 0 closes an algebraic one
    from cosim.errors import AlgebraicLoopError
    from cosim.master import Connection, Master
    from cosim.signals import Gain
    loop = [Connection.parse("f.y -> k.u"), Connection.parse("k.y -> f.u")]
    Master([f, Gain("k", Gain.Params(k=np.array([-1.0])))], loop, H)
    lead = LTI("f", LTI.Params(num=(np.array([1.0, 2.0]),), den=(np.array([1.0, 10.0]),)))
    with pytest.raises(AlgebraicLoopError, match="f.u -> f.y"):
        Master([lead, Gain("k", Gain.Params(k=np.array([-1.0])))], loop, H)
    g = LTI("g", LTI.Params(num=(np.array([2.0]),), den=(np.array([1.0]),), n=3))
    assert g.feedthrough == {"y": ("u",)} and g.A.shape == (0, 0) and g.inputs[0].size == 3
    # a static gain as an lti passes u through at the same instant, like the gain block
    res = cosim.run(scenario(tmp_path, 'block = "sine"\nparams = { amplitude = [1.0] }', "num = [2.0], den = [1.0]"))
    np.testing.assert_allclose(res["f.y"], 2 * res["src.y"], atol=1e-15)
    # rate 4: discretised at 4 h, held in between
    sys = SYSTEMS[0][1]
    res = cosim.run(scenario(tmp_path, 'block = "constant"\nparams = { value = [1.0] }', SYSTEMS[0][2], rate=4))
    ref = control.step_response(sys, np.arange(0, 3.0 + 1e-9, 4 * H))
    y = res["f.y"][:, 0]
    np.testing.assert_allclose(y[::4], ref.outputs.ravel()[:len(y[::4])], rtol=1e-9, atol=1e-10)
    np.testing.assert_array_equal(y[1::4], y[0:-1:4])


def test_per_channel_filters_and_initial_state():
    A, B, C, D = realise({"num": [[1.0], [3.0, 0.0]], "den": [[1.0, 1.0], [1.0, 5.0]]})
    assert A.shape == (2, 2) and B.shape == (2, 2) and np.count_nonzero(A - np.diag(np.diag(A))) == 0
    for i, sys in enumerate([control.tf([1.0], [1.0, 1.0]), control.tf([3.0, 0.0], [1.0, 5.0])]):
        s = control.ss(A, B[:, [i]], C[[i], :], D[[i]][:, [i]])
        np.testing.assert_allclose(control.frequency_response(s, [0.7]).complex,
                                   control.frequency_response(sys, [0.7]).complex, rtol=1e-12)
        assert not np.any(C[1 - i] @ B[:, i])  # no cross-coupling
    # the same polynomial for every channel
    A, B, C, D = realise({"num": [1.0], "den": [1.0, 2.0]}, 3)
    assert A.shape == (3, 3) and np.allclose(np.diag(A), -2.0)
    # a python-control object and renamed keys
    np.testing.assert_allclose(realise(control.tf([1.0], [1.0, 2.0]))[0], [[-2.0]])
    A, *_ = realise({"K_num": [1.0], "K_den": [1.0, 2.0, 3.0]}, names={"num": "K_num", "den": "K_den"})
    assert A.shape == (2, 2)
    with pytest.raises(UserError, match=r"^K_num of channel 2 has degree 2 > 1, the degree of K_den"):
        realise({"K_num": [[1.0], [1.0, 0.0, 0.0]], "K_den": [1.0, 1.0]}, names={"num": "K_num", "den": "K_den"})
    # x0: free decay of x' = -x
    b = LTI("b", LTI.Params(A=np.array([[-1.0]]), B=np.array([[1.0]]), C=np.array([[1.0]]), x0=np.array([2.0])))
    x = b.update(0.0, b.initial_state(), (np.zeros(1),), 0.5)
    assert x[0] == pytest.approx(2.0 * math.exp(-0.5), rel=1e-12)


@pytest.mark.parametrize("spec, n, message", [
    ({"num": [1.0, 0.0, 0.0], "den": [1.0, 1.0]}, None, "num has degree 2 > 1, the degree of den: the transfer function is improper"),
    ({"num": [1.0], "den": [0.0, 0.0]}, None, "den is zero"),
    ({"num": [1.0]}, None, "den is missing"),
    ({"num": [[1.0], [1.0], [1.0]], "den": [[1.0, 1.0], [1.0, 2.0]]}, None, "num has 3 polynomials but den has 2"),
    ({"num": [[1.0], [1.0]], "den": [1.0, 1.0]}, 3, "num has 2 polynomials for n = 3 channels"),
    ({"A": [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]], "B": [[1.0], [1.0]], "C": [[1.0, 1.0]]}, None, "A must be square, got 2 x 3"),
    ({"A": [[1.0, 0.0], [0.0, 1.0]], "B": [[1.0]], "C": [[1.0, 1.0]]}, None, "B must have 2 rows"),
    ({"A": [[1.0, 0.0], [0.0, 1.0]], "B": [[1.0], [0.0]], "C": [[1.0]]}, None, "C must have 2 columns"),
    ({"A": [[-1.0]], "B": [[1.0]], "C": [[1.0]], "D": [[1.0, 0.0]]}, None, "D must be 1 x 1"),
    ({"A": [[-1.0]], "B": [[1.0]]}, None, "C is missing"),
    ({"A": [[-1.0]], "B": [[1.0]], "C": [[1.0]]}, 2, "n = 2 but B has 1 columns"),
    ({}, None, "num and den (transfer functions) or A, B, C (a state-space model) must be given"),
])
def test_realise_refuses_bad_systems_in_one_line(spec, n, message):
    with pytest.raises(UserError) as e:
        realise(spec, n)
    assert str(e.value).startswith(message) and "\n" not in str(e.value)


def test_a_discrete_time_system_is_refused():
    with pytest.raises(UserError, match="discrete-time"):
        realise(control.c2d(control.tf([1.0], [1.0, 1.0]), 0.1))


def test_blocks_lists_lti(capsys):
    assert main(["blocks"]) == 0
    out = capsys.readouterr().out
    i = out.index("\nlti: ")
    part = out[i:].split("\n")[1:10]
    names = [l.split()[0] for l in part if l.startswith("    ")]
    assert names[:8] == ["num", "den", "n", "A", "B", "C", "D", "x0"]
