"""The steps of FMU blocks in the compiled loop (cosim.cloop): the C functions the one-call steps
of cosim.fmu.calls already call, with the block's own buffers, as ops of the loop's program."""

from __future__ import annotations

import ctypes

from .calls import _StepCall, _rk4_library, _step_library


def c_step(self):
    """The FMU's step in the compiled loop (cosim.cloop): the copies of its Real inputs into
    their buffer and the one-call step of bind_step_call, made from C (the same FMI calls, in
    the same order, on the same buffers); or why it has none."""
    parts = self.__dict__.get("_c_parts")
    if parts is None:
        return "has no C step (its ports are not all Real, or the FMU step helper did not build)"
    from ..cloop import CStep
    lib, v2, p_call, call, ft, publish, names, fail, step_failed = parts
    loop_fn = ctypes.cast(lib.cosim_fmi2_loop if v2 else lib.cosim_fmi3_loop, ctypes.c_void_p).value
    ins = [("in", s, view.ctypes.data, view.size) for view, s in self._in_pairs]
    outs = lambda pub: [("out", s, part.ctypes.data, part.size) for s, part in pub.outs]
    io = ins if ft is None else [*ins, ("call", loop_fn, ft[0], names[0]), *outs(ft[2])]

    def failed(where: str, rc: int, t: float, H: float) -> None:
        st = rc & 0xFF
        if where == "io":
            fail(names[ft[1].failed], st, t)
        c = call
        step_failed(t, H, st, names[c.failed], c.event, c.terminate, c.early, c.last_t)

    return CStep(io=io, advance=[("call", loop_fn, p_call, names[1])], refresh=outs(publish), failed=failed)


class _MELoopStep(ctypes.Structure):
    """Mirror of ``cosim_me_loop_step`` (fmus/common/fmi_me.c)."""

    _fields_ = [("call", ctypes.c_void_p), ("n", ctypes.c_int)]


def me_c_step(self):
    """A Model Exchange FMU's step in the compiled loop (cosim.cloop): its inputs copied into
    their buffer and the RK4 substeps of cosim_me_loop (fmi_me.c: the one-call step of
    bind_me_fast_advance, made from C); a step with a time event, or of a block of rate > 1, is
    left to Python (the chunk ends before it), and an event the substeps stop at is handled by
    MEBlock in Python, after which the loop goes on. None without the one-call step."""
    parts = self.__dict__.get("_me_c_parts")
    if parts is None or self.rate != 1:
        why = ("rate > 1" if parts is not None else
               "event indicators, its state events are located in Python" if self.nz else
               f"solver = '{self.solver}'" if self.solver != "rk4" else
               "its inputs or outputs are not all Real, or an output depends on an input")
        return f"has no C step (a Model Exchange FMU: {why})"
    from ..cloop import CStep
    one, p_one, fetch, result, rest, fill = parts
    step = _MELoopStep(p_one, int(self.n_substeps))
    addr = lambda f: ctypes.cast(f, ctypes.c_void_p).value
    fn = addr(_rk4_library().cosim_me_loop)
    me, h = self, self.comm_step
    ins = [("in", s, view.ctypes.data, view.size) for view, s in self._in_pairs]
    outs = [("out", s, part.ctypes.data, part.size) for s, part in fetch.publish.outs]
    keep = [step]
    if fill is None:   # no inputs: the outputs are got after the step, by a call of their own
        lib = _step_library()
        if lib is None:
            return "has no C step (the FMU step helper did not build)"
        vr, nvr, val, n = fetch.buffer
        get = _StepCall(None, None, addr(fetch.get_f), self._fmu.component if isinstance(self._fmu.component, int)
                        else addr(self._fmu.component), None, 0, 0, None, vr, nvr, n, val)
        keep.append(get)
        loop_fn = addr(lib.cosim_fmi2_loop if self.fmi_version == 2 else lib.cosim_fmi3_loop)
        outs = [("call", loop_fn, ctypes.addressof(get), f"fmi{self.fmi_version}Get"
                 f"{'Real' if self.fmi_version == 2 else 'Float64'}"), *outs]
    t0 = me._t   # asked at the start of the run: its first time, the master's grid t0 + k h

    def before(k: int) -> int | None:
        """The chunk ends before the step in which the next time event falls (Python's)."""
        ne = me._next_event
        if ne == float("inf"):
            return None
        # the step k' whose end t0 + (k' + 1) h reaches the event, or one or two earlier (rounding)
        return max(k, int((ne - t0) / h) - 2)

    def after(k0: int, k1: int) -> None:
        if k1 > k0:   # as the Python step leaves them: t_end = t + H
            me._H, me._t = h, (t0 + (k1 - 1) * h) + h

    def failed(where: str, rc: int, t: float, H: float) -> bool:
        """An error is raised as the Python step raises it; an event is handled as it handles
        it, which then finishes the step (the loop goes on after it)."""
        me._H, me._t = H, t
        t_end = t + H
        if where != "advance":   # the outputs' get failed: as the Python refresh reports it
            fetch(t)
            return None
        if result(rc if rc < 256 else 0, one):
            me._t = t_end
        else:
            rest(me._t, t_end, H)
            if fill is not None:
                fill(t_end)
        return True

    return CStep(io=ins, advance=[("call", fn, ctypes.addressof(step), me._fn["step"])], refresh=outs,
                 before=before, after=after, failed=failed, keep=tuple(keep))
