"""C steps of small Python blocks for the compiled loop (:mod:`cosim.cloop`): blocks.c here.

A run whose every block has a C step takes its steps in C; a shipped scenario with a drive, the
damping of eq. 118, a gain or a sum between its FMUs and its law would otherwise take the Python
loop for that one block. Each block's ``c_step`` builds its step here from its parameters: its
inputs copied into a buffer, one call of its function in blocks.c, its outputs copied out. The
functions do the IEEE operations of the blocks' numpy code in the same order, so a run gives the
same bits in either loop (tests/test_cloop_blocks.py).
"""

from __future__ import annotations

import ctypes
from functools import lru_cache
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..errors import BuildError

HERE = Path(__file__).resolve().parent
_P, _L = ctypes.c_void_p, ctypes.c_long


class Simple(ctypes.Structure):
    """Mirror of ``cb_simple`` (blocks.c)."""
    _fields_ = [("u", _P), ("y", _P), ("p", _P), ("n", _L)]


class SensorC(ctypes.Structure):
    """Mirror of ``cb_sensor`` (blocks.c)."""
    _fields_ = [("u", _P), ("y", _P), ("x", _P), ("xprev", _P), ("sigma", _P), ("delta", _P), ("qidx", _P),
                ("table", _P), ("row", _L), ("rows", _L), ("n", _L), ("d", _L), ("nq", _L)]


@lru_cache(maxsize=None)
def library() -> ctypes.CDLL:
    """blocks.c compiled (cached like the FMUs) and loaded; BuildError without a C compiler."""
    from ..cbuild import exact_library
    path = exact_library("cblocks", HERE / "blocks.c", "the blocks' C steps")
    return ctypes.CDLL(str(path))


def function(name: str) -> int | str:
    """The address of blocks.c's ``name``, or why there is none (a c_step refusal)."""
    try:
        lib = library()
    except (BuildError, OSError) as exc:
        return f"has no C step (its C library did not build: {exc})"
    return ctypes.cast(getattr(lib, name), _P).value


def simple(block: Any, name: str, params: Sequence[Any]) -> Any:
    """The C step of a stateless block whose io is ``name`` in blocks.c over a ``cb_simple``:
    its inputs, the call, its outputs; ``params`` (floats or arrays) one after the other in p.
    The held inputs come back to ``block.u`` after a chunk (as its Python io would leave them)."""
    from ..cloop import CStep, inputs_in, outputs_out
    fn = function(name)
    if isinstance(fn, str):
        return fn
    u = np.zeros(max(sum(p.size for p in block.inputs), 1))
    y = np.zeros(max(sum(p.size for p in block.outputs), 1))
    p = np.ascontiguousarray(np.concatenate([np.atleast_1d(np.asarray(v, float)) for v in params]))
    s = Simple(u.ctypes.data, y.ctypes.data, p.ctypes.data, block.outputs[0].size)
    ins, spans = inputs_in(block, u)

    def after(k0: int, k1: int) -> None:
        block.u = tuple(u[a:b].copy() for a, b in spans)

    return CStep(io=[*ins, ("call", fn, ctypes.addressof(s), f"its C io ({name})"), *outputs_out(block, y)],
                 after=after, keep=(s, u, y, p))
