"""Connections that are more than a shared value: one element of a port, several connections into
the elements of one port, a linear transformation (``dst = factor * src + offset``).

Each destination port fed by such connections gets one hidden :class:`Wire` block of the master:
its inputs are the source ports, its output is the destination's whole value. Being a block, it is
ordered, held, rolled back and compiled like any other (it has direct feedthrough and no state);
it is left out of the signals a run records. A plain connection (whole port to whole port,
unchanged) needs no wire: the destination reads the source's slot.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ..block import Block, Port, PythonBlock
from ..errors import ConnectionError_
from .connection import Connection

WIRE_PREFIX = "~"   # a wire's block name is "~dst.port": no scenario block name starts with it


class Wire(PythonBlock):
    """The value of one destination port, made from its connections. ``terms`` is a list of
    (destination elements, input index, source elements, factor, offset), the elements as slices.
    A PythonBlock for its ports and binding; it has no state, so the rest is overridden."""

    kind = "wire"

    def __init__(self, dst: str, dst_port: Port, sources: Sequence[tuple[str, Port]],
                 terms: Sequence[tuple[slice, int, slice, float, float]], connections: Sequence[Connection],
                 rate: int) -> None:
        super().__init__(WIRE_PREFIX + dst, rate=rate)
        self.inputs = tuple(Port(f"u{i}", p.size, p.unit) for i, (_, p) in enumerate(sources))
        self.outputs = (Port("y", dst_port.size, dst_port.unit),)
        self.feedthrough = {"y": tuple(p.name for p in self.inputs)}
        self.terms = list(terms)
        self.connections = list(connections)
        self.size = dst_port.size
        # per step, elements are indexed as scalars (a slice of one element costs several times
        # more), unscaled ones without the arithmetic; only longer runs go through numpy slices
        one = lambda d, s: d.stop - d.start == 1 and s.stop - s.start == 1
        self._copy = [(d.start, i, s.start) for d, i, s, f, o in self.terms if one(d, s) and f == 1.0 and o == 0.0]
        self._scale = [(d.start, i, s.start, f, o) for d, i, s, f, o in self.terms
                       if one(d, s) and not (f == 1.0 and o == 0.0)]
        self._runs = [t for t in self.terms if not one(t[0], t[2])]

    def _fill(self, vals, ins) -> np.ndarray:
        """The destination's value, input i being ``vals[ins[i]]`` (the master's slots in io, the
        linearizer's inputs in output)."""
        y = np.empty(self.size)   # a new array each step: a held or saved value must not change
        for d, i, s in self._copy:
            y[d] = vals[ins[i]][s]
        for d, i, s, f, o in self._scale:
            y[d] = f * vals[ins[i]][s] + o
        for d, i, s, f, o in self._runs:
            y[d] = f * vals[ins[i]][s] + o
        return y

    def start(self, t0: float) -> None:
        pass

    def finish_start(self, t0: float) -> None:
        self.io(t0)

    def needs_advance(self) -> bool:
        return False

    def rollback_refusal(self) -> str | None:
        return None

    def get_state(self):
        return None

    def set_state(self, state) -> None:
        pass

    def refresh(self, t: float) -> None:
        pass

    def advance(self, t: float, H: float) -> None:
        pass

    def io(self, t: float) -> None:
        vals = self._vals
        vals[self._out_slots[0]] = self._fill(vals, self._in_slots)

    def c_step(self):
        """The same copies in C, bus to bus, as _fill makes them (an unscaled element copied, the
        others f x + o)."""
        from ..cloop import CStep
        y, ins = self._out_slots[0], self._in_slots
        return CStep(io=[*(("bus", y, d, ins[i], s, 1, None, None) for d, i, s in self._copy),
                         *(("bus", y, d, ins[i], s, 1, f, o) for d, i, s, f, o in self._scale),
                         *(("bus", y, d.start, ins[i], s.start, d.stop - d.start, f, o)
                           for d, i, s, f, o in self._runs)])

    def output(self, t: float, x: np.ndarray, u: tuple) -> tuple:
        """The same value from the inputs ``u`` (for the linearizer, which evaluates blocks so)."""
        return (self._fill([np.asarray(v, float) for v in u], range(len(u))),)

    def element_map(self) -> list[str]:
        """'controller.tau[1] -> m1.tau' per connection, for ``cosim check``."""
        return [str(c) for c in self.connections]


def is_wire(b: Block) -> bool:
    return isinstance(b, Wire)


def wire(connections: Sequence[Connection], port_of, rate_of, file: str | None) -> tuple[list[Connection], list[Wire]]:
    """Replace the connections that need a wire by connections to and from :class:`Wire` blocks.

    ``port_of(connection, "src" | "dst")`` is the port at that end (it raises for a bad name), and
    ``rate_of(block)`` a block's rate. Returns the connections the master then checks as usual
    (plain ones, unchanged) and the wires."""
    plain: list[Connection] = []
    by_dst: dict[tuple[str, str], list[Connection]] = {}
    for c in connections:
        if c.plain:
            plain.append(c)
        else:
            by_dst.setdefault((c.dst, c.dst_port), []).append(c)
    if not by_dst:
        return plain, []
    fed_whole = {(c.dst, c.dst_port): c for c in plain}
    out = list(plain)
    wires: list[Wire] = []
    for (dst, dport), conns in by_dst.items():
        dp = port_of(conns[0], "dst")
        whole = [c for c in conns if c.dst_index is None]
        if (dst, dport) in fed_whole or (whole and len(conns) > 1):
            other = fed_whole.get((dst, dport)) or next(c for c in conns if c is not whole[0])
            raise ConnectionError_(f"{whole[0] if whole else conns[0]}: input {dst}.{dport} is already "
                                   f"connected by {other}", file=file, field=(whole or conns)[0].where)
        sources: list[tuple[str, Port]] = []
        index: dict[tuple[str, str], int] = {}
        terms = []
        covered: dict[int, Connection] = {}
        for c in conns:
            sp = port_of(c, "src")
            if c.src_index is not None and c.src_index >= sp.size:
                raise ConnectionError_(f"{c}: {c.src}.{c.src_port} has {sp.size} element"
                                       f"{'s' if sp.size > 1 else ''}, no [{c.src_index + 1}]", file=file,
                                       field=c.where)
            if c.dst_index is not None and c.dst_index >= dp.size:
                raise ConnectionError_(f"{c}: {dst}.{dport} has {dp.size} element"
                                       f"{'s' if dp.size > 1 else ''}, no [{c.dst_index + 1}]", file=file,
                                       field=c.where)
            n_src = 1 if c.src_index is not None else sp.size
            n_dst = 1 if c.dst_index is not None else dp.size
            if n_src != n_dst:
                raise ConnectionError_(f"{c}: size mismatch: {c.end('src')} has size {n_src}, {c.end('dst')} "
                                       f"expects {n_dst}", file=file, field=c.where)
            key = (c.src, c.src_port)
            if key not in index:
                index[key] = len(sources)
                sources.append((f"{c.src}.{c.src_port}", sp))
            d0 = c.dst_index or 0
            s0 = c.src_index or 0
            for j in range(d0, d0 + n_dst):
                if j in covered:
                    raise ConnectionError_(f"{c}: element {dst}.{dport}[{j + 1}] is already connected by "
                                           f"{covered[j]}", file=file, field=c.where)
                covered[j] = c
            terms.append((slice(d0, d0 + n_dst), index[key], slice(s0, s0 + n_src), float(c.factor),
                          float(c.offset)))
        missing = [j + 1 for j in range(dp.size) if j not in covered]
        if missing:
            raise ConnectionError_(f"input {dst}.{dport} (size {dp.size}) is fed element by element, but "
                                   f"element{'s' if len(missing) > 1 else ''} "
                                   f"{', '.join(f'[{j}]' for j in missing)} "
                                   f"{'are' if len(missing) > 1 else 'is'} not connected", file=file,
                                   field=conns[0].where)
        w = Wire(f"{dst}.{dport}", dp, sources, terms, conns, rate_of(dst))
        wires.append(w)
        for (src, sport), i in index.items():
            first = next(c for c in conns if (c.src, c.src_port) == (src, sport))
            out.append(Connection(src, sport, w.name, f"u{i}", first.where))
        out.append(Connection(w.name, "y", dst, dport, conns[0].where))
    return out, wires
