"""Fixtures for the whole suite."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("CI", "1")  # Rerun's CLI and viewer collect no analytics under CI


@pytest.fixture(scope="session", autouse=True)
def fmu_cache(tmp_path_factory) -> Path:
    """FMUs and native libraries built in this session go to a fresh cache, never the user's, so
    every run of the suite also tests building them from the sources."""
    path = tmp_path_factory.mktemp("fmu_cache")
    old = os.environ.get("COSIM_FMU_CACHE")
    os.environ["COSIM_FMU_CACHE"] = str(path)
    yield path
    if old is None:
        os.environ.pop("COSIM_FMU_CACHE", None)
    else:
        os.environ["COSIM_FMU_CACHE"] = old
