"""Fixtures for the plant tests: a private FMU build cache and the serial arm FMU of every shipped
robot, built once per session for FMI 2.0 and 3.0 (helpers: serial_helpers.py)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from cosim.fmu_build import build


@pytest.fixture(scope="session", autouse=True)
def plant_fmu_cache(tmp_path_factory) -> Path:
    """Builds of this test session go to a fresh cache, never the user's."""
    path = tmp_path_factory.mktemp("plant_fmu_cache")
    old = os.environ.get("COSIM_FMU_CACHE")
    os.environ["COSIM_FMU_CACHE"] = str(path)
    yield path
    if old is None:
        os.environ.pop("COSIM_FMU_CACHE", None)
    else:
        os.environ["COSIM_FMU_CACHE"] = old


@pytest.fixture(scope="session")
def serial_fmu(plant_fmu_cache):
    """``serial_fmu(robot, fmi_version)`` -> the path of the built FMU (built once)."""
    built: dict[tuple[str, int], Path] = {}

    def get(robot: str, fmi_version: int = 2) -> Path:
        key = (robot, fmi_version)
        if key not in built:
            built[key] = build("serial_arm", fmi_version=fmi_version, robot=robot)
        return built[key]

    return get
