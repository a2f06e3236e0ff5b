"""Fixtures for the plant tests: the serial arm FMU of every shipped
robot, built once per session for FMI 2.0 and 3.0 (helpers: serial_helpers.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from cosim.fmu_build import build


@pytest.fixture(scope="session")
def serial_fmu(fmu_cache):
    """``serial_fmu(robot, fmi_version)`` -> the path of the built FMU (built once)."""
    built: dict[tuple[str, int], Path] = {}

    def get(robot: str, fmi_version: int = 2) -> Path:
        key = (robot, fmi_version)
        if key not in built:
            built[key] = build("serial_arm", fmi_version=fmi_version, robot=robot)
        return built[key]

    return get
