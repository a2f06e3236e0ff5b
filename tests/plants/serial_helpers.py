"""Helpers of the plant tests: running an FMU through fmpy.simulate_fmu with any number of
joints, whatever the FMI version; a scenario's variants, each run once."""

from __future__ import annotations

from pathlib import Path

import fmpy
import numpy as np

import cosim
from cosim.robots import shipped

ROBOTS = shipped()            # slotine_li_2link, puma560, planar3 (and any added later)
VERSIONS = (2, 3)


def start_values(fmi_version: int, **values) -> dict:
    """fmpy start values: FMI 2.0 scalars ``q0[1]`` .. for vectors, FMI 3.0 arrays as lists."""
    out = {}
    for name, v in values.items():
        if np.ndim(v) == 0:
            out[name] = v
        elif fmi_version == 3:
            out[name] = [float(x) for x in v]
        else:
            out.update({f"{name}[{i}]": float(x) for i, x in enumerate(v, start=1)})
    return out


def input_table(fmi_version: int, t: np.ndarray, **signals) -> np.ndarray:
    """An fmpy input table with columns time and each signal (rows for each t, n columns)."""
    n_of = {k: np.atleast_2d(np.asarray(v, float).T).T.shape[1] for k, v in signals.items()}
    if fmi_version == 2:
        dtype = [("time", float)] + [(f"{k}[{i}]", float) for k in signals for i in range(1, n_of[k] + 1)]
    else:
        dtype = [("time", float)] + [(k, float, (n_of[k],)) for k in signals]
    sig = np.zeros(t.size, dtype=dtype)
    sig["time"] = t
    for k, v in signals.items():
        v = np.asarray(v, float).reshape(t.size, n_of[k])
        if fmi_version == 2:
            for i in range(n_of[k]):
                sig[f"{k}[{i + 1}]"] = v[:, i]
        else:
            sig[k] = v
    return sig


def simulate(path: Path, fmi_version: int, n: int, t_end: float, h: float, *, inputs=None,
             **params) -> np.ndarray:
    """Rows (t, q_1..q_n, dq_1..dq_n, ddq_1..ddq_n) every h, through fmpy.simulate_fmu."""
    names = ["q", "dq", "ddq"] if fmi_version == 3 else [
        f"{v}[{i}]" for v in ("q", "dq", "ddq") for i in range(1, n + 1)]
    r = fmpy.simulate_fmu(str(path), stop_time=t_end, step_size=h, output_interval=h, output=names,
                          input=inputs, start_values=start_values(fmi_version, **params))
    cols = [r["time"][:, None]] + [np.asarray(r[nm]).reshape(len(r), -1) for nm in names]
    return np.hstack(cols)


def initialization_messages(path: Path, **params) -> tuple[bool, list[str]]:
    """Instantiate the FMI 2.0 FMU at ``path``, set ``params`` and initialize: (succeeded, the log
    messages). Frees the instance and the library whatever happens (fmpy.simulate_fmu does not
    free an instance whose initialization failed, which leaves the logger callback dangling)."""
    import shutil

    from fmpy import calloc, free
    from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                           fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)

    md = fmpy.read_model_description(str(path))
    unzipdir = fmpy.extract(str(path))
    messages: list[str] = []
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir,
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="arm")
    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(lambda env, name, status, cat, msg: messages.append(msg.decode()))
    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    vrs = {v.name: v for v in md.modelVariables}
    ok = True
    try:
        fmu.instantiate(callbacks=cb)
        try:
            for name, value in start_values(2, **params).items():
                v = vrs[name]
                (fmu.setInteger if v.type == "Integer" else fmu.setReal)([v.valueReference], [value])
            fmu.setupExperiment(startTime=0.0)
            fmu.enterInitializationMode()
            fmu.exitInitializationMode()
        except Exception:
            ok = False
        finally:
            fmu.freeInstance()
    finally:
        fmu.freeLibrary()
        shutil.rmtree(unzipdir, ignore_errors=True)
    return ok, messages


def scenario_runs(scenario: Path, t_end: float, frictions: dict[str, dict],
                  plants: dict[str, dict]):
    """``get(friction, plant)``: ``scenario`` run for ``t_end`` s with the overrides of
    ``frictions[friction]`` and ``plants[plant]``, no log, run once each (for a module fixture)."""
    done = {}

    def get(friction: str, plant: str):
        if (friction, plant) not in done:
            res = cosim.run(scenario, t_end=t_end, log=False,
                            overrides={**frictions[friction], **plants[plant]})
            assert res.status == "completed", res.message
            done[friction, plant] = res
        return done[friction, plant]
    return get
