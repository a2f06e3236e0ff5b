"""Faults of FMUs and of the process: the fault-injection FMU of tests/fmus/fault (FMI 2.0 and 3.0)
that returns Error or Discard, writes NaN, segfaults, aborts, exits or hangs at t = 0.5 s; what a
run reports for each, in process and isolated in a child process; and what signals and kill -9
leave behind."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import cosim
from conftest import FAULTS

VERSIONS = pytest.mark.parametrize("fmi_version", [2, 3], ids=["fmi2", "fmi3"])


def scenario(tmp_path: Path, fmu: Path, *, fault: str = "none", t_end: float = 1.0,
             step: float = 1e-3, extra: str = "", plant: str = "") -> Path:
    """A one-block scenario: the fault FMU as 'plant', u = 0."""
    p = tmp_path / "fault.toml"
    p.write_text(f"""{extra}
[simulation]
t_end = {t_end}
step = {step}

[components.plant]
fmu = "{fmu}"
inputs = {{ u = 0.0 }}
params = {{ fault = {FAULTS[fault]} }}
{plant}
""")
    return p


@VERSIONS
def test_fault_fmu_without_fault_is_a_harmonic_oscillator(tmp_path, fault_fmus, fmi_version):
    """x = cos(2 pi t), v = -2 pi sin(2 pi t), a = -(2 pi)^2 x with x0 = 1, v0 = 0, u = 0."""
    res = cosim.run(scenario(tmp_path, fault_fmus[fmi_version]), log=False)
    assert res.status == "completed" and res.time[-1] == pytest.approx(1.0)
    w = 2 * math.pi
    np.testing.assert_allclose(res["plant.x"][:, 0], np.cos(w * res.time), atol=1e-9)
    np.testing.assert_allclose(res["plant.v"][:, 0], -w * np.sin(w * res.time), atol=1e-8)
    np.testing.assert_allclose(res["plant.a"][:, 0], -w * w * res["plant.x"][:, 0], atol=1e-9)
