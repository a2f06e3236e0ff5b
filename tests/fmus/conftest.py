"""Fixtures for the FMU tests: a private build cache, the built arm FMUs, and a thin handle on one
FMU instance through FMPy's low-level classes that reads and writes variables by their model.toml
name for either FMI version."""

from __future__ import annotations

import shutil
from pathlib import Path

import fmpy
import numpy as np
import pytest
from fmpy import calloc, free
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
from fmpy.fmi3 import FMU3Slave

from cosim.fmu_build import FMUS_DIR, build, load_model

ARM = "slotine_li_2link"


@pytest.fixture(scope="session")
def arm_fmus(fmu_cache) -> dict[int, Path]:
    """The arm built as FMI 2.0 and FMI 3.0, once per session."""
    return {v: build(ARM, fmi_version=v) for v in (2, 3)}


class Instance:
    """One instance of a project FMU, FMI 2 or 3, with variables addressed by model.toml name
    (``get("q")`` returns both elements whatever the FMI version). Log messages are collected."""

    def __init__(self, path: Path, fmi_version: int, *, guid: str | None = None,
                 model: str = ARM) -> None:
        self.fmi_version = fmi_version
        self.spec = load_model(FMUS_DIR / model, name=model)
        md = fmpy.read_model_description(str(path))
        self.unzipdir = fmpy.extract(str(path))
        self.messages: list[tuple[int, str]] = []
        token = guid or (md.guid if fmi_version == 2 else md.instantiationToken)
        if fmi_version == 2:
            self.fmu = FMU2Slave(guid=token, unzipDirectory=self.unzipdir,
                                 modelIdentifier=model, instanceName="arm")
            cb = fmi2CallbackFunctions()
            cb.logger = fmi2CallbackLoggerTYPE(self._log2)
            cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
            cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
            self._callbacks = cb
        else:
            self.fmu = FMU3Slave(guid=token, unzipDirectory=self.unzipdir,
                                 modelIdentifier=model, instanceName="arm")
        try:
            if fmi_version == 2:
                self.fmu.instantiate(callbacks=self._callbacks)
            else:
                self.fmu.instantiate(logMessage=self._log3)
        except Exception:
            self.fmu.freeLibrary()
            shutil.rmtree(self.unzipdir, ignore_errors=True)
            raise
        self.t = 0.0

    def _log2(self, env, name, status, category, message):
        self.messages.append((status, message.decode()))

    def _log3(self, env, status, category, message):
        self.messages.append((status, message.decode()))

    @property
    def log_text(self) -> str:
        return "\n".join(m for _, m in self.messages)

    def _refs(self, name: str):
        v = self.spec.variable(name)
        if v is None:
            raise KeyError(name)
        if self.fmi_version == 2:
            return v, list(range(v.vr, v.vr + v.size))
        return v, [v.vr]

    def get(self, name: str) -> np.ndarray:
        v, vrs = self._refs(name)
        if self.fmi_version == 2:
            getter = self.fmu.getReal if v.type == "float64" else self.fmu.getInteger
            return np.array(getter(vrs))
        getter = self.fmu.getFloat64 if v.type == "float64" else self.fmu.getInt32
        return np.array(getter(vrs, nValues=v.size))

    def set(self, name: str, values) -> None:
        v, vrs = self._refs(name)
        values = list(np.atleast_1d(values))
        if self.fmi_version == 2:
            setter = self.fmu.setReal if v.type == "float64" else self.fmu.setInteger
        else:
            setter = self.fmu.setFloat64 if v.type == "float64" else self.fmu.setInt32
        if v.type == "int32":
            values = [int(x) for x in values]
        setter(vrs, values)

    def enter_initialization(self, t0: float = 0.0) -> None:
        self.t = t0
        if self.fmi_version == 2:
            self.fmu.setupExperiment(startTime=t0)
            self.fmu.enterInitializationMode()
        else:
            self.fmu.enterInitializationMode(startTime=t0)

    def initialize(self, t0: float = 0.0, **start_values) -> None:
        self.enter_initialization(t0)
        for name, value in start_values.items():
            self.set(name, value)
        self.fmu.exitInitializationMode()

    def step(self, h: float) -> None:
        self.fmu.doStep(currentCommunicationPoint=self.t, communicationStepSize=h)
        self.t += h

    def close(self) -> None:
        try:
            self.fmu.freeInstance()
        finally:
            shutil.rmtree(self.unzipdir, ignore_errors=True)


@pytest.fixture
def open_instance(arm_fmus):
    """Factory: ``open_instance(fmi_version, **kw)`` -> :class:`Instance`, freed after the test."""
    opened: list[Instance] = []

    def _open(fmi_version: int, **kw) -> Instance:
        inst = Instance(arm_fmus[fmi_version], fmi_version, **kw)
        opened.append(inst)
        return inst

    yield _open
    for inst in opened:
        inst.close()
