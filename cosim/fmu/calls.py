"""The per-step FMI calls of an :class:`~cosim.fmu.FMUBlock`, bound once at start as closures over
preallocated ctypes buffers: straight to the functions fmpy loaded, several in one ctypes call
where the ports allow it (fmus/common/fmi_step.c). A step costs little more than its FMI calls."""

from __future__ import annotations

import ctypes
from functools import lru_cache

import numpy as np

from ..errors import BuildError, FMUError, StepRejected
from .description import _HEALTH, _STATUS2, _STATUS3


class _StepCall(ctypes.Structure):
    """Mirror of ``cosim_step_call`` (fmus/common/fmi_step.c)."""

    _P, _N = ctypes.c_void_p, ctypes.c_size_t
    _fields_ = [("set", _P), ("step", _P), ("get", _P), ("instance", _P), ("vr_in", _P),
                ("n_vr_in", _N), ("n_in", _N), ("u", _P), ("vr_out", _P), ("n_vr_out", _N),
                ("n_out", _N), ("y", _P), ("failed", ctypes.c_int), ("event", ctypes.c_bool),
                ("terminate", ctypes.c_bool), ("early", ctypes.c_bool), ("last_t", ctypes.c_double)]


@lru_cache(maxsize=None)
def _step_library():
    """fmus/common/fmi_step.c compiled (once, cached like the FMUs) and loaded; None when it cannot
    be built (no C compiler: FMUs from other tools need none), and the FMI calls stay separate."""
    from ..cbuild import FMUS_DIR, shared_library
    try:
        lib = ctypes.CDLL(str(shared_library("fmi_step", FMUS_DIR / "common", ("fmi_step.c",),
                                             what="the FMU step helper")))
    except (BuildError, OSError):
        return None
    for f in (lib.cosim_fmi2_calls, lib.cosim_fmi3_calls):
        f.argtypes, f.restype = (ctypes.c_void_p, ctypes.c_double, ctypes.c_double), ctypes.c_int
    return lib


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



def bind_fast_calls(self) -> None:
    """Bind refresh/io/advance as closures over preallocated ctypes buffers.

    The FMI functions are called through prototypes taking plain addresses (c_void_p), which
    ctypes converts faster than the typed pointers fmpy declares; the buffers are allocated
    once, and each port is a slice of one buffer per FMI type (Real ports, the common case,
    all go through one get and one set call).
    """
    v2 = self.fmi_version == 2
    lib = self._fmu.dll
    P = ctypes.c_void_p
    pre = "fmi2" if v2 else "fmi3"
    real = "Real" if v2 else "Float64"
    step_name = f"{pre}DoStep"
    self._protos = []  # keep alive

    def proto(fname, *argtypes):
        addr = ctypes.cast(getattr(lib, fname), P).value
        f = ctypes.CFUNCTYPE(ctypes.c_int, *argtypes)(addr)
        self._protos.append(f)
        return f

    acc = (P, P, ctypes.c_size_t, P) if v2 else (P, P, ctypes.c_size_t, P, ctypes.c_size_t)
    if self.interface == "model_exchange":
        step_f = None   # no fmi2DoStep: cosim.fmu.me binds its own advance
    elif v2:
        step_f = proto(step_name, P, ctypes.c_double, ctypes.c_double, ctypes.c_int)
    else:
        step_f = proto(step_name, P, ctypes.c_double, ctypes.c_double, ctypes.c_bool, P, P, P, P)
    c = self._fmu.component
    c = c if isinstance(c, int) else ctypes.cast(c, P).value
    status = _STATUS2 if v2 else _STATUS3
    block = self.name
    me = self

    def fail(function, st, t):
        me._health = _HEALTH.get(st, me._health)
        raise FMUError("the FMU reported an error (its log messages, if any, are printed above)", block=block,
                       function=function, status=status.get(st, str(st)), time=t)

    self._keep = []

    def buffers(kind, ports, idx, ctype):
        vrs, sizes = [], []
        for i in idx:
            for v in self._port_vars[f"{kind}:{ports[i].name}"]:
                vrs.append(v.valueReference)  # an FMI 3.0 array: one reference, many values
            sizes.append(ports[i].size)
        total = sum(sizes)
        vr_arr = (ctypes.c_uint32 * max(len(vrs), 1))(*vrs)
        val_arr = (ctype * max(total, 1))()
        np_all = np.ctypeslib.as_array(val_arr)[:total]
        views, k = [], 0
        for n in sizes:
            views.append(np_all[k:k + n])
            k += n
        self._keep.extend([vr_arr, val_arr])
        return ctypes.addressof(vr_arr), len(vrs), ctypes.addressof(val_arr), total, np_all, views

    def by_api(kind, ports, idx):
        """{api: [port indices]}, Real first."""
        out: dict[str, list[int]] = {}
        for i in idx:
            out.setdefault(self._api[self._port_types[f"{kind}:{ports[i].name}"]][0], []).append(i)
        return dict(sorted(out.items(), key=lambda kv: kv[0] != real))

    vals = self._vals

    def getter_of(api, idx):
        ctype = dict(self._api.values())[api]
        fname = f"{pre}Get{api}"
        get_f = proto(fname, *acc)
        vr, nvr, val, n, np_all, views = buffers("output", self.outputs, idx, ctype)
        pairs = list(zip([self._out_slots[i] for i in idx], views))
        if not nvr:
            return None
        # One copy of the buffer per call, each port a slice of it (a copy: held values must not
        # change under readers; one copy instead of one per port saves numpy calls per step).
        ends = np.cumsum([v.size for v in views]).tolist()
        spans = [(s, slice(b - v.size, b)) for (s, v), b in zip(pairs, ends)]
        if api == real:
            def publish(t):
                """The outputs the buffer holds (filled by get or by the step call)."""
                y = np_all.copy()
                for s, part in spans:
                    vals[s] = y[part]

            if v2:
                def fill(t):
                    """The outputs into the buffer (published by publish())."""
                    st = get_f(c, vr, nvr, val)
                    if st > 1:
                        fail(fname, st, t)
            else:
                def fill(t):
                    st = get_f(c, vr, nvr, val, n)
                    if st > 1:
                        fail(fname, st, t)

            def get(t):
                fill(t)
                publish(t)
            get.publish, get.fill, get.get_f, get.buffer = publish, fill, get_f, (vr, nvr, val, n)
            publish.outs = [(s, np_all[part]) for s, part in spans]   # for the compiled loop
        else:
            def get(t):
                st = get_f(c, vr, nvr, val) if v2 else get_f(c, vr, nvr, val, n)
                if st > 1:
                    fail(fname, st, t)
                for s, view in pairs:
                    vals[s] = view.astype(float)
        return get

    def getter(idx):
        gets = [g for api, ix in by_api("output", self.outputs, idx).items()
                if (g := getter_of(api, ix)) is not None]
        if not gets:
            return lambda t: None
        if len(gets) == 1:
            return gets[0]
        def get_all(t):
            for g in gets:
                g(t)
        return get_all

    fetch = getter(self.state_outputs)
    self.refresh = fetch  # type: ignore[method-assign]
    get_ft = getter(self.feedthrough_outputs)
    has_ft = bool(self.feedthrough_outputs)

    groups = by_api("input", self.inputs, range(len(self.inputs)))
    real_idx = groups.pop(real, [])
    set_real = proto(f"{pre}Set{real}", *acc)
    set_name = f"{pre}Set{real}"
    vr_in, nvr_in, val_in, n_in, np_in, in_views = buffers("input", self.inputs, real_idx, ctypes.c_double)
    in_pairs = list(zip(in_views, [self._in_slots[i] for i in real_idx]))
    others = []
    for api, ix in groups.items():
        ctype = dict(self._api.values())[api]
        fname = f"{pre}Set{api}"
        f = proto(fname, *acc)
        vr, nvr, val, n, _, views = buffers("input", self.inputs, ix, ctype)
        conv = ((lambda x: x != 0) if api == "Boolean" else
                (lambda x: x) if api in ("Float32", "Float64", "Real") else np.rint)
        others.append((f, fname, vr, nvr, val, n, list(zip(views, [self._in_slots[i] for i in ix])), conv))

    def set_others(t):
        for f, fname, vr, nvr, val, n, pairs, conv in others:
            for dst, s in pairs:
                dst[:] = conv(vals[s])
            st = f(c, vr, nvr, val) if v2 else f(c, vr, nvr, val, n)
            if st > 1:
                fail(fname, st, t)

    self._in_pairs = in_pairs   # (buffer view, slot) per Real input: the compiled loop's copies
    if len(in_pairs) == 1:   # one input port (the arms' tau): no loop
        (dst1, s1), = in_pairs

        def copy_in(t):
            dst1[:] = vals[s1]
    else:
        def copy_in(t):
            for dst, s in in_pairs:
                dst[:] = vals[s]

    if nvr_in and not others:
        def io(t):
            copy_in(t)
            st = set_real(c, vr_in, nvr_in, val_in) if v2 else set_real(c, vr_in, nvr_in, val_in, n_in)
            if st > 1:
                fail(set_name, st, t)
            if has_ft:
                get_ft(t)
    elif others:
        def io(t):
            if nvr_in:
                for dst, s in in_pairs:
                    dst[:] = vals[s]
                st = set_real(c, vr_in, nvr_in, val_in) if v2 else set_real(c, vr_in, nvr_in, val_in, n_in)
                if st > 1:
                    fail(set_name, st, t)
            set_others(t)
            if has_ft:
                get_ft(t)
    else:
        def io(t):
            if has_ft:
                get_ft(t)
    self.io = self._set_inputs = io  # type: ignore[method-assign]
    io.fmi_call = (block, set_name if nvr_in else f"{pre}Get{real}")
    fetch.fmi_call = (block, f"{pre}Get{real}")  # for the watchdog's message (cosim.guard)

    def reject(t, H, st, why):
        me._t = t
        if st == 2:
            me._health = "discard"
        raise StepRejected(why, block=block, function=step_name, status=status.get(st, str(st)),
                           time=t, step=H)

    def step_failed(t, H, st, function, event=False, terminate=False, early=False, last_t=0.0):
        """Raise for a step call that returned above Warning, or (FMI 3.0) whose step asked
        for an event or for termination or returned early."""
        me._t = t
        if st == 2 and function == step_name:
            reject(t, H, st, f"the FMU refused the step of {H:g} s")
        if st > 1:
            fail(function, st, t)
        if terminate:
            raise FMUError("the FMU asked to terminate the simulation "
                           "(terminateSimulation = true)", block=block, function=function, time=t)
        reject(t, H, st, f"the FMU returned early at t = {last_t:.6g} s "
                         f"(earlyReturn = {early}, eventHandlingNeeded = {event})")

    if v2:
        def advance(t, H):
            st = step_f(c, t, H, 1)
            if st > 1:
                step_failed(t, H, st, step_name)
    else:
        flags = [ctypes.c_bool(), ctypes.c_bool(), ctypes.c_bool(), ctypes.c_double()]
        self._keep.extend(flags)
        a1, a2, a3, a4 = (ctypes.addressof(x) for x in flags)
        event, terminate, early, last_t = flags

        def advance(t, H):
            st = step_f(c, t, H, True, a1, a2, a3, a4)
            if st > 1 or terminate.value or early.value or event.value:
                step_failed(t, H, st, step_name, event.value, terminate.value, early.value, last_t.value)
    self.advance = advance  # type: ignore[method-assign]
    advance.fmi_call = (block, step_name)
    self._fetch = fetch
    self._in_buffer = np_in
    # what Model Exchange's one-call step (cosim.fmu.me) takes over: the Real inputs' buffer
    # and its copy, the setter, and the state outputs' getter (None where it cannot)
    self._io_parts = ((set_real, (vr_in, nvr_in, val_in, n_in), copy_in, fetch)
                      if nvr_in and not others and not has_ft and hasattr(fetch, "publish") else None)
    if nvr_in and not others:
        bind_step_call(self, set_real, step_f, fetch, get_ft if has_ft else None,
                             (vr_in, nvr_in, val_in, n_in), copy_in, c, fail, step_failed)

def bind_step_call(self, set_f, step_f, get_state, get_ft, in_buffer, copy_in, c, fail,
                    step_failed) -> None:
    """Fewer ctypes calls a step, for an FMU whose inputs and outputs are all Real: the FMI
    calls of a step are made from C (fmus/common/fmi_step.c), several in one ctypes call (a
    call costs more than the two-link arm's whole step). An FMU whose outputs depend on no
    input (a plant) takes one call a step: io() only copies the inputs into their buffer,
    advance() sets them, does the step and gets the outputs, refresh() publishes them. With
    direct feedthrough, io() sets the inputs and gets the feedthrough outputs in one call,
    advance() does the step and gets the state outputs in another. Nothing reads the FMU
    between its io and its step, nor changes it between its step and its refresh (the master's
    order), so the FMI calls are the same, in the same order; only a failing fmi2SetReal of a
    plant is reported by advance instead of io. Without a C compiler (the helper is compiled
    on first use) the calls stay separate."""
    publish = getattr(get_state, "publish", None)
    if get_ft is not None and getattr(get_ft, "publish", None) is None:
        return
    lib = _step_library() if self.one_call_step and publish is not None else None
    if lib is None:
        return
    v2 = self.fmi_version == 2
    pre, real = ("fmi2", "Real") if v2 else ("fmi3", "Float64")
    names = (f"{pre}Set{real}", f"{pre}DoStep", f"{pre}Get{real}")
    calls = lib.cosim_fmi2_calls if v2 else lib.cosim_fmi3_calls
    addr = lambda f: ctypes.cast(f, ctypes.c_void_p).value
    block = self.name

    def prepared(set_, step, get):
        """A cosim_step_call of the calls given (None: not made), kept alive by the block."""
        out = get.buffer if get is not None else (None, 0, None, 0)
        call = _StepCall(set_ and addr(set_f), step and addr(step_f), get and addr(get.get_f), c,
                         *in_buffer[:2], in_buffer[3], in_buffer[2], *out[:2], out[3], out[2])
        self._keep.append(call)
        return call, ctypes.addressof(call)

    if get_ft is None:
        call, p_call = prepared(True, True, get_state)
        io = copy_in
    else:
        ft, p_ft = prepared(True, None, get_ft)
        publish_ft = get_ft.publish
        call, p_call = prepared(None, True, get_state)

        def io(t):
            copy_in(t)
            st = calls(p_ft, t, 0.0)
            if st > 1:
                fail(names[ft.failed], st, t)
            publish_ft(t)

    def advance(t, H):
        st = calls(p_call, t, H)
        if st > 1 or (not v2 and (call.event or call.terminate or call.early)):
            step_failed(t, H, st, names[call.failed], call.event, call.terminate, call.early,
                        call.last_t)

    # for the watchdog's message (cosim.guard): the call of each that does the work
    io.fmi_call, advance.fmi_call, publish.fmi_call = ((block, names[0]), (block, names[1]),
                                                       (block, names[2]))
    self._c_parts = (lib, v2, p_call, call, None if get_ft is None else (p_ft, ft, get_ft.publish),
                     publish, names, fail, step_failed)
    self.io, self.advance, self.refresh = io, advance, publish  # type: ignore[method-assign]


# ---------- Model Exchange (cosim.fmu.me): the RK4 substeps of a step in C ----------
class _RK4Call(ctypes.Structure):
    """Mirror of ``cosim_me_call`` (fmus/common/fmi_me.c)."""

    _P, _N, _I, _D = ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int, ctypes.c_double
    _fields_ = [("set_time", _P), ("set_x", _P), ("get_dx", _P), ("get_z", _P), ("completed", _P),
                ("instance", _P), ("fmi3", _I), ("nx", _N), ("nz", _N), ("x", _P), ("work", _P),
                ("z", _P), ("zpos", _P), ("failed", _I), ("event", _I), ("t_reached", _D),
                ("t_before", _D), ("x_before", _P),
                ("set_in", _P), ("get_out", _P), ("vr_in", _P), ("n_vr_in", _N), ("n_in", _N), ("u", _P),
                ("vr_out", _P), ("n_vr_out", _N), ("n_out", _N), ("y", _P)]


@lru_cache(maxsize=None)
def _rk4_library():
    """fmus/common/fmi_me.c compiled (once, cached like the FMUs) and loaded; None without a C
    compiler, and the substeps are taken in Python (the same numbers, slower)."""
    from ..cbuild import FMUS_DIR, shared_library
    try:
        lib = ctypes.CDLL(str(shared_library("fmi_me", FMUS_DIR / "common", ("fmi_me.c",),
                                             what="the Model Exchange RK4 helper")))
    except (BuildError, OSError):
        return None
    lib.cosim_me_rk4.argtypes = (ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int)
    lib.cosim_me_rk4.restype = ctypes.c_int
    return lib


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


def bind_me_fast_advance(self) -> None:
    """The common step of an FMU without event indicators, RK4 in C: one ctypes call and
    no Python loop when no time event falls in the step (else the general path)."""
    rk4, call, p_call, _, _ = self._rk4_c
    n, me, slow, result, rest = self.n_substeps, self, self._advance, self._c_result, self._rest
    parts = getattr(self, "_io_parts", None)
    if parts is None:   # inputs of other types, or feedthrough outputs: set and got apart
        def advance(t: float, H: float) -> None:
            me._H = H
            t_end = t + H
            if H != me.comm_step or me._next_event <= t_end + 1e-9 * H:
                return slow(t, H)
            me._t = t
            if result(rk4(p_call, t, t_end, n)):
                me._t = t_end
            else:
                rest(me._t, t_end, H)
        fetch = self._fetch
        if not self.inputs and not self.feedthrough_outputs and hasattr(fetch, "get_f"):
            self._me_c_parts = (call, p_call, fetch, result, rest, None)   # me_c_step: a source
    else:
        # One ctypes call a step, as a Co-Simulation step (fmi_step.c): io() only copies the
        # inputs into their buffer, the call sets them, takes the substeps and gets the
        # outputs into the buffer that refresh() publishes. Nothing reads the FMU between
        # its io and its step (the master's order), so the FMI calls are the same.
        set_f, (vr_in, nvr_in, val_in, n_in), copy_in, fetch = parts
        (vr_out, nvr_out, val_out, n_out), set_inputs, fill = fetch.buffer, self._set_inputs, fetch.fill
        addr = lambda f: ctypes.cast(f, ctypes.c_void_p).value
        one = _RK4Call.from_buffer_copy(call)
        one.set_in, one.get_out, one.vr_in, one.n_vr_in, one.n_in, one.u = (
            addr(set_f), addr(fetch.get_f), vr_in, nvr_in, n_in, val_in)
        one.vr_out, one.n_vr_out, one.n_out, one.y = vr_out, nvr_out, n_out, val_out
        self._keep.append(one)
        p_one = ctypes.addressof(one)

        def advance(t: float, H: float) -> None:
            me._H = H
            t_end = t + H
            # the outputs only into the buffer: refresh() publishes them (a block of rate > 1
            # holds its outputs until then, and H is rate x the base step, so takes this path)
            if H != me.comm_step or me._next_event <= t_end + 1e-9 * H:
                set_inputs(t)
                slow(t, H)
                fill(t_end)
                return
            me._t = t
            if result(rk4(p_one, t, t_end, n), one):
                me._t = t_end
            else:
                rest(me._t, t_end, H)
                fill(t_end)
        self.io, self.refresh = copy_in, fetch.publish  # type: ignore[method-assign]
        self._me_c_parts = (one, p_one, fetch, result, rest, fill)   # me_c_step
    advance.fmi_call = (self.name, self._fn["step"])   # for the watchdog's message (cosim.guard)
    self.advance = advance  # type: ignore[method-assign]
