"""A law's compiled twin (controllers/kernels/<name>.c, interface in kernels/law.h), bound per step.

A law's Python file is the law; a twin is the same equations in C for the per-step path. The law
names it with ``kernel = Kernel("slotine_li", args=("Lambda", "K_D"))``: the C file, and the
block attributes its ``c->arg[i]`` (arrays) and ``c->k[i]`` (scalars) are, in that order. The
block runs the twin in place of its ``io`` and ``advance`` when ``kernel_refusal()`` finds no
reason not to (a feature only the Python law has, a model without a C form, ``compiled = false``);
it gives the same outputs and states (tests/laws/test_kernels.py). An instant at which the
twin returns non-zero is computed by the Python law, which then reports what is wrong.
"""

from __future__ import annotations

import ctypes
import warnings
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from cosim.cbuild import FMUS_DIR, cached, compile_c, compiler, BASE_CFLAGS, LDLIBS
from cosim.errors import BuildError

KERNELS = Path(__file__).resolve().parent / "kernels"
ARM_DIR = FMUS_DIR / "serial_arm"
COMMON = FMUS_DIR / "common"
MAX_ARGS = 16
MAX_P = 256        # LAW_MAX_P
MODEL_TWOLINK, MODEL_SERIAL, MODEL_TWOLINK_ELASTIC = 1, 2, 3

_D = ctypes.c_double
_P = ctypes.c_void_p


@dataclass(frozen=True)
class Kernel:
    """The twin of a law: ``controllers/kernels/<name>.c``; ``args``, ``scalars``: the block
    attributes (or parameters) it reads, as ``c->arg[i]`` and ``c->k[i]``."""

    name: str
    args: tuple[Any, ...] = ()      # attribute names (dotted), or callables of the block
    scalars: tuple[Any, ...] = ()


class LawModel(ctypes.Structure):
    """Mirror of ``law_model`` (law.h)."""

    _fields_ = [("kind", ctypes.c_int), ("n", ctypes.c_int), ("p", ctypes.c_int),
                ("arm", _P), ("flags", ctypes.c_int), ("nfull", ctypes.c_int),
                ("cols", _P), ("E", _P), ("theta_last", _P), ("full_last", _P)]


class LawBlock(ctypes.Structure):
    """Mirror of ``law_block`` (law.h)."""

    _fields_ = [("c", _P), ("h", _D), ("ux", _P), ("y", _P), ("dx", _P), ("x_next", _P),
                ("nu", ctypes.c_int)]


class LawLoop(ctypes.Structure):
    """Mirror of ``law_loop`` (law.h): a bound twin as a block of the compiled loop."""

    _fields_ = [("b", _P), ("nx", ctypes.c_int), ("periodic", ctypes.c_int), ("count", ctypes.c_int),
                ("k", ctypes.c_long)]


class LawUpdate(ctypes.Structure):
    """Mirror of ``law_update`` (law.h)."""

    _fields_ = [("sigma", _D), ("sigma0", _D), ("M0", _D), ("dead_zone", _D), ("theta_c", _P),
                ("theta_min", _P), ("theta_max", _P), ("Gamma_P", _P), ("period", ctypes.c_int),
                ("k", ctypes.c_long), ("theta_I", _P), ("rho", _D * MAX_P)]


class LawCtx(ctypes.Structure):
    """Mirror of ``law_ctx`` (law.h)."""

    _fields_ = [("n", ctypes.c_int), ("p", ctypes.c_int), ("nx", ctypes.c_int),
                ("has_ddq", ctypes.c_int), ("model", _P), ("theta", _P), ("Gamma_inv", _P),
                ("Gamma", _P), ("V_theta_scale", _D), ("arg", _P * MAX_ARGS),
                ("k", _D * MAX_ARGS), ("upd", _P)]


@lru_cache(maxsize=None)
def library(name: str) -> ctypes.CDLL:
    """The twin ``kernels/<name>.c`` with law.c and the arm kernels, compiled (cached) and loaded."""
    src = KERNELS / f"{name}.c"
    if not src.is_file():
        raise BuildError(f"no compiled twin {src} for the law '{name}'")
    files = [src, KERNELS / "law.c"]
    # every header of kernels/ (law.h, and any a family of twins shares) is part of the build
    inputs = [*files, *sorted(KERNELS.glob("*.h")), ARM_DIR / "arm_dynamics.c",
              ARM_DIR / "arm_dynamics.h", COMMON / "friction.h"]
    cc = compiler(f"the compiled twin of the law '{name}'")
    flags = (*BASE_CFLAGS, "-fno-math-errno")
    path = cached(f"law_{name}", f"law_{name}.so", [" ".join(cc), " ".join(flags + LDLIBS)], inputs,
                  lambda part: compile_c(cc, [*files, ARM_DIR / "arm_dynamics.c"], part,
                                         what=f"the compiled twin of the law '{name}'",
                                         include_dirs=(KERNELS, ARM_DIR, COMMON), cflags=flags))
    lib = ctypes.CDLL(str(path))
    lib.law_run.restype = ctypes.c_int
    lib.law_run.argtypes = (_P, _D)
    return lib


def _addr(a: np.ndarray) -> int:
    return a.ctypes.data


def c_model(model: Any, keep: list) -> LawModel | None:
    """The C form of a dynamics model (``law_model``), or None when it has none."""
    from cosim.robots.flexible import SlotineLi2LinkFlexible
    from cosim.robots.serial import BaseParameterModel, SerialArm
    from cosim.robots.twolink import SlotineLi2Link

    m = LawModel()
    m.n, m.p = model.n, len(model.theta)
    if type(model) is SlotineLi2Link:
        m.kind = MODEL_TWOLINK
        return m
    if type(model) is SlotineLi2LinkFlexible and type(model.arm) is SlotineLi2Link:
        m.kind = MODEL_TWOLINK_ELASTIC
        return m
    if type(model) is BaseParameterModel and type(model.model) is SerialArm:
        arm: SerialArm = model.model
        cols = np.ascontiguousarray(model.base.columns, dtype=np.intc)
        E = np.ascontiguousarray(model.base.E, dtype=float)
        if m.p > MAX_P or E.shape != (len(arm.theta), m.p):
            return None
        # the cache of the last E theta; NaN never equals a theta, so the first call computes it
        last, full = np.full(m.p, np.nan), np.zeros(len(arm.theta))
        keep += [cols, E, arm, last, full]
        m.theta_last, m.full_last = _addr(last), _addr(full)
        m.kind = MODEL_SERIAL
        m.arm = ctypes.addressof(arm._model)
        m.flags = arm.flags
        m.nfull = len(arm.theta)
        m.cols, m.E = _addr(cols), _addr(E)
        return m
    return None


def context(block: Any, spec: Kernel, nx: int) -> tuple[ctypes.CDLL, LawCtx, list] | str:
    """The twin's library and its ``law_ctx`` for ``block`` (with the arrays it points into, to
    keep alive), or why there is none."""
    model_keep: list = []
    m = c_model(block.model, model_keep)
    if m is None:
        return f"the model {block.params.model} has no C form"
    try:
        lib = library(spec.name)
    except BuildError as exc:
        warnings.warn(f"block '{block.name}': the Python law runs (its compiled twin did not build: {exc})",
                      stacklevel=3)
        return str(exc)
    keep: list = [m, *model_keep]

    def arr(a) -> np.ndarray:
        a = np.ascontiguousarray(a, dtype=float)
        keep.append(a)
        return a

    c = LawCtx()
    c.n, c.p, c.nx = block.n, block.p, nx
    c.has_ddq = int(block._ddq)
    c.model = ctypes.addressof(m)
    c.theta = _addr(arr(block.model.theta))
    if hasattr(block, "Gamma_inv"):   # adaptive
        c.Gamma_inv = _addr(arr(block.Gamma_inv))
        c.Gamma = _addr(arr(block.Gamma))
        c.V_theta_scale = float(block.V_theta_scale)
    if len(spec.args) > MAX_ARGS or len(spec.scalars) > MAX_ARGS:
        raise ValueError(f"kernel {spec.name}: at most {MAX_ARGS} args and scalars")
    for i, name in enumerate(spec.args):
        c.arg[i] = _addr(arr(_attr(block, name)))
    for i, name in enumerate(spec.scalars):
        c.k[i] = float(_attr(block, name))
    upd = update_options(block, arr)
    if upd is not None:
        c.upd = ctypes.addressof(upd)
        keep.append(upd)
    keep.append(c)
    return lib, c, keep


def update_options(block: Any, arr) -> LawUpdate | None:
    """The ``law_update`` of an adaptive block whose update is more than theta_hat' = Gamma^-1 rho
    (robust modifications, box, proportional-integral, a discrete update), else None."""
    if not hasattr(block, "Gamma_inv"):
        return None
    P = block.params
    if not (block._robust or block._box or block._pi or P.update_period != 1):
        return None
    u = LawUpdate()
    u.sigma, u.sigma0, u.dead_zone = float(P.sigma), float(P.sigma0), float(P.dead_zone)
    u.M0 = float(P.M0) if P.M0 is not None else 0.0
    u.theta_c = _addr(arr(block.theta_c))
    if block._box:
        u.theta_min, u.theta_max = _addr(arr(block.theta_min)), _addr(arr(block.theta_max))
    if block._pi:
        u.Gamma_P = _addr(arr(block.Gamma_P))
    u.period = int(P.update_period)
    return u


def evaluate(block: Any, t: float, x: np.ndarray, u: tuple, h: float = 0.0):
    """The twin at one instant, outside a run (for tests): (outputs as in ``block.output``, the
    state's rates dx, the return code)."""
    got = context(block, block.kernel, x.size)
    if isinstance(got, str):
        raise ValueError(got)
    lib, c, keep = got
    f = lib.law_step
    f.restype = ctypes.c_int
    f.argtypes = (_P, _D, _D, _P, _P, _P, _P, _P)
    uu = np.concatenate([np.asarray(v, float).ravel() for v in u])
    xx = np.array(x, dtype=float).reshape(-1) if x.size else np.zeros(1)
    y = np.zeros(sum(p.size for p in block.outputs))
    dx, xn = np.zeros_like(xx), np.zeros_like(xx)
    rc = f(ctypes.addressof(c), t, h, _addr(uu), _addr(xx), _addr(y), _addr(dx), _addr(xn))
    ends = np.cumsum([p.size for p in block.outputs]).tolist()
    outs = tuple(y[e - p.size:e] for p, e in zip(block.outputs, ends))
    return outs, dx[:x.size], rc


def bind(block: Any, spec: Kernel) -> str | None:
    """Run ``block``'s twin in its ``io`` and ``advance`` from now on (called at its start, after
    its state and the master's slots exist). Returns why not (the Python law runs then), or None."""
    got = context(block, spec, block.x.size)
    if isinstance(got, str):
        return got
    lib, c, keep = got
    sizes_out = [pt.size for pt in block.outputs]
    nu, nx = sum(pt.size for pt in block.inputs), block.x.size
    ux_buf = np.zeros(nu + max(nx, 1))   # the inputs, then x: filled by one concatenate a step
    y_buf = np.zeros(sum(sizes_out))
    dx_buf = np.zeros(max(nx, 1))
    xn_buf = np.zeros_like(dx_buf)
    x_view = ux_buf[nu:nu + nx]
    if not nx:
        ux_buf = ux_buf[:nu]
    keep += [ux_buf, y_buf, dx_buf, xn_buf]
    H0 = block.rate * block.comm_step
    b = LawBlock()
    b.c, b.h, b.ux, b.y, b.dx, b.x_next, b.nu = (ctypes.addressof(c), H0, _addr(ux_buf), _addr(y_buf),
                                                 _addr(dx_buf), _addr(xn_buf), nu)
    keep.append(b)
    ends = np.cumsum(sizes_out).tolist()
    spans = [(slot, slice(e - z, e)) for slot, z, e in zip(block._out_slots, sizes_out, ends)]
    run = lib.law_run
    pb = ctypes.addressof(b)
    vals = block._vals
    get_u = block._get_u
    concat = np.concatenate
    py_io, py_advance = type(block).io, type(block).advance
    state = [False]    # this instant was computed by the Python law
    fresh = hasattr(block, "_fresh")
    upd = next((k for k in keep if isinstance(k, LawUpdate)), None)
    periodic = upd is not None and upd.period > 1
    # x + H dx is the update for a step H other than H0 unless it is discrete or boxed (rare: Python)
    other_H_in_c = upd is None or not (periodic or upd.theta_min)

    def io(t: float) -> None:
        block.u = u = get_u(vals)
        if fresh and block._fresh:   # extra states from the first measurements: the Python base
            block._fresh = False
            block.x = block._initial_x(block.signals(t, u))
        concat(u + (block.x,) if nx else u, out=ux_buf)
        if periodic:
            upd.k = block._k
        if run(pb, t):
            state[0] = True
            py_io(block, t)
            return
        state[0] = False
        y = y_buf.copy()
        for slot, part in spans:
            vals[slot] = y[part]

    def advance(t: float, H: float) -> None:
        if not nx:
            return
        if state[0] or (H != H0 and not other_H_in_c):
            py_advance(block, t, H)
            return
        block.x = xn_buf.copy() if H == H0 else x_view + H * dx_buf
        if fresh:
            block._k += 1

    block.io = io
    block.advance = advance
    block._kernel_keep = keep
    lp = LawLoop(pb, nx, int(periodic), int(fresh and nx > 0), 0)
    keep.append(lp)
    block._c_parts = (lib, lp, ux_buf, y_buf, nu, nx, fresh)
    return None


def c_step(block: Any):
    """The bound twin's step in the compiled loop (cosim.cloop): the inputs copied into its
    buffer, law_loop_io and law_loop_advance (law.c), the outputs copied out; or why none."""
    parts = block.__dict__.get("_c_parts")
    if parts is None or block.__dict__.get("_kernel_keep") is None:
        why = block.kernel_refusal() or "its compiled twin is not bound"
        return f"has no C step (its Python law runs: {why})"
    from cosim.cloop import CStep, inputs_in, outputs_out
    lib, lp, ux_buf, y_buf, nu, nx, fresh = parts
    fn = lambda f: ctypes.cast(f, _P).value
    me = ctypes.addressof(lp)
    ins, at = inputs_in(block, ux_buf)   # ux: the inputs one after the other, then x
    outs = outputs_out(block, y_buf)
    x_view = ux_buf[nu:nu + nx]

    def before(k: int) -> int | None:
        if fresh and block._fresh:   # the first step sets extra states from the measurements
            return k
        if nx:
            x_view[:] = block.x
        lp.k = block._k if fresh else 0
        return None

    def after(k0: int, k1: int) -> None:
        if nx:
            block.x = x_view.copy()
        if fresh:
            block._k = lp.k
        block.u = tuple(ux_buf[a:b].copy() for a, b in at)
        if hasattr(block, "_law_cache"):
            block._law_cache = block._rate_cache = None

    def failed(where: str, rc: int, t: float, H: float) -> None:
        """The twin declined this instant: the Python law takes the step (and reports what is wrong)."""

    return CStep(io=[*ins, ("call", fn(lib.law_loop_io), me), *outs],
                 advance=[("call", fn(lib.law_loop_advance), me)] if nx else [],
                 before=before, after=after, failed=failed)


def _attr(block: Any, name: Any) -> Any:
    """A block attribute by (dotted) name, else a parameter; or ``name(block)`` for a callable."""
    if callable(name):
        return name(block)
    obj = block if hasattr(block, name.split(".")[0]) else block.params
    for part in name.split("."):
        obj = getattr(obj, part)
    return obj


def retune(block: Any) -> None:
    """After a gain changed between steps: the bound twin's ``law_ctx`` filled again in place
    (the master holds its io and advance; the context holds no state of the run)."""
    keep = block.__dict__.get("_kernel_keep")
    if keep is None:
        return
    got = context(block, block.kernel, block.x.size)
    if isinstance(got, str):
        raise ValueError(got)
    _, c_new, new_keep = got
    c_old = next(k for k in keep if isinstance(k, LawCtx))
    ctypes.memmove(ctypes.addressof(c_old), ctypes.addressof(c_new), ctypes.sizeof(LawCtx))
    # the update's options stay in the bound law_update (bind's io sets its step count there);
    # which options are on is no gain, so both contexts have one or neither
    u_old = next((k for k in keep if isinstance(k, LawUpdate)), None)
    u_new = next((k for k in new_keep if isinstance(k, LawUpdate)), None)
    if u_old is not None and u_new is not None:
        u_new.k = u_old.k
        ctypes.memmove(ctypes.addressof(u_old), ctypes.addressof(u_new), ctypes.sizeof(LawUpdate))
        c_old.upd = ctypes.addressof(u_old)
    # the bound structs now point into the new arrays only: keep those, let an earlier refill go
    # (a gain set every step would otherwise keep one model and context per step)
    block._kernel_refill = new_keep


def unbind(block: Any) -> None:
    """Back to the Python law (the class's io and advance)."""
    for k in ("io", "advance", "_kernel_keep", "_kernel_refill", "_c_parts"):
        block.__dict__.pop(k, None)
