"""Run logs in Rerun: the one package of ours that imports ``rerun``.

Every output port of every block is logged as one scalar entity per component, on a ``sim_time``
timeline (a duration, in seconds), together with what the scenario declares (tracked pairs and
their errors, efforts, estimates beside their true values, a 3D arm, named panels) and a viewer
layout (blueprint), so that opening the ``.rrd`` file shows the run at once::

    from cosim.log import Arm, Estimate, Layout, Panel, RunLog, Signal, Track

    signals = [Signal("robot.q", 2, "rad"), Signal("reference.q_d", 2, "rad"),
               Signal("controller.tau", 2, "N.m"), Signal("controller.theta_hat", 4)]
    layout = Layout(tracks=[Track("robot.q", "reference.q_d")], effort=["controller.tau"],
                    estimates=[Estimate("controller.theta_hat", true=[3.34, 0.97, 1.0392, 0.6],
                                        names=("a1", "a2", "a3", "a4"))],
                    arm=Arm(q="robot.q", fk=fk, desired="reference.q_d"))
    with RunLog(signals, layout=layout, path="runs/x.rrd", recording_name="slotine_li") as log:
        for k in range(n):
            log.append(t[k], [q[k], q_d[k], tau[k], theta_hat[k]])   # in `signals` order
        log.event(t_end, "done")

Entity paths
    ``/{block}/{port}/{i}``       each component (1-based) of each signal, ``rr.Scalars``,
                                  named ``port[i]`` (``port`` if the signal has one component)
    ``/tracking/{name}/{i}``      e = actual - desired of each track, computed per chunk
    ``/{block}/{port}/true/{i}``  the true values of an estimate: red diamonds over the run
    ``/world``                    static world frame (right-handed, z up)
    ``/world/arm``                the arm (``LineStrips3D`` + ``Points3D``), at most
                                  ``arm_fps`` frames per simulated second
    ``/world/arm_d``              a translucent ghost arm at the desired angles, if declared
    ``/events``                   ``rr.TextLog`` entries (``event()``, start, end, errors)
    ``/scenario``                 ``rr.TextDocument``: scenario name, parameters, scenario file
    recording properties          ``metadata`` (flattened) under the property ``cosim``

Modules: :mod:`.spec` (signals, layout, planning), :mod:`.stream` (the recording, sending,
flushing), :mod:`.layout` (blueprint), :mod:`.arm` (3D arm), :mod:`.readback` (reading files),
:mod:`.process` (the log written by a child process, as ``cosim run`` does: the run's process
never imports rerun).

The names below are loaded on first use, so that ``cosim.log.process`` starts the writer process
before numpy is imported.
"""

import importlib

_NAMES = {"read_scalars": "readback", "SIM_TIME": "spec", "Arm": "spec", "Estimate": "spec",
          "Layout": "spec", "Panel": "spec", "Signal": "spec", "Track": "spec", "RunLog": "stream",
          "check_connect": "stream", "check_spawn": "stream"}

__all__ = ["Arm", "Estimate", "Layout", "Panel", "RunLog", "Signal", "SIM_TIME", "Track",
           "check_connect", "check_spawn", "read_scalars"]


def __getattr__(name: str):
    mod = _NAMES.get(name)
    if mod is None:
        raise AttributeError(f"module 'cosim.log' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{mod}", __name__), name)
    globals()[name] = value
    return value
