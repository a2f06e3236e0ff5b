"""Fixtures for the whole suite."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from fault_modes import FAULT_DIR

os.environ.setdefault("CI", "1")  # Rerun's CLI and viewer collect no analytics under CI
# no resident log server: each test's `cosim run` makes its own writer, and none is left behind
# (tests/test_log_server.py starts servers of its own)
os.environ["COSIM_LOG_SERVER"] = "0"


@pytest.fixture(scope="session", autouse=True)
def fmu_cache(tmp_path_factory) -> Path:
    """FMUs and native libraries built in this session go to a fresh cache, never the user's, so
    every run of the suite also tests building them from the sources. Under pytest-xdist (if
    installed) the workers of one run share it (a build takes a lock per key, so each FMU is
    compiled once)."""
    if os.environ.get("PYTEST_XDIST_WORKER"):
        path = tmp_path_factory.getbasetemp().parent / "fmu_cache"   # the run's, not the worker's
        path.mkdir(exist_ok=True)
    else:
        path = tmp_path_factory.mktemp("fmu_cache")
    old = os.environ.get("COSIM_FMU_CACHE")
    os.environ["COSIM_FMU_CACHE"] = str(path)
    yield path
    if old is None:
        os.environ.pop("COSIM_FMU_CACHE", None)
    else:
        os.environ["COSIM_FMU_CACHE"] = old


@pytest.fixture(scope="session")
def fault_fmus(fmu_cache) -> dict[int, Path]:
    """The fault-injection FMU built from tests/fmus/fault as FMI 2.0 and 3.0, once per session
    (the fault mode is a parameter: ``params = { fault = FAULTS["segfault"] }``)."""
    from cosim.fmu_build import build
    return {v: build("fault", fmi_version=v, source_dir=FAULT_DIR) for v in (2, 3)}
