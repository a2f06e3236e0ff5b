"""The schedule of a master: blocks, ports and connections checked; the order of the blocks within
a step (direct feedthrough), algebraic loops refused; the signal slots; and the per-step call lists
of each phase of a multi-rate graph.

Connections that take one element of a port, feed the elements of one port, or transform a value
are carried out by hidden wire blocks (:mod:`cosim.master.wires`), added to the graph here. Ports
in different units of one dimension are converted (:mod:`cosim.units`, a factor and offset on the
connection, so also a wire); ports of different dimensions are refused.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Sequence

import numpy as np

from ..block import Block, Port
from ..errors import AlgebraicLoopError, ConnectionError_, ScenarioError
from ..results import Event
from .connection import Connection
from .wires import WIRE_PREFIX, is_wire, wire


class Schedule:
    """Blocks connected by ``connections`` with communication step ``h``, checked and ordered.

    ``constants`` gives values for inputs that are not connected ({(block, port): value}); every
    other input must be connected exactly once.
    """

    def __init__(self, blocks: Sequence[Block], connections: Sequence[Connection], h: float, *,
                 constants: dict[tuple[str, str], Any] | None = None, file: str | None = None) -> None:
        if not (h > 0 and math.isfinite(h)):
            raise ScenarioError(f"step must be > 0, got {h}", file=file, field="simulation.step")
        self.h = float(h)
        self.file = file
        self.blocks = list(blocks)
        self.by_name: dict[str, Block] = {}
        for b in self.blocks:
            if b.name in self.by_name:
                raise ScenarioError(f"two blocks are named '{b.name}'", file=file, field=f"components.{b.name}")
            if not (isinstance(b.rate, int) and b.rate >= 1):
                raise ScenarioError(f"rate must be a whole number >= 1 (a multiple of the step), got {b.rate}",
                                    file=file, field=f"components.{b.name}.rate")
            self.by_name[b.name] = b
            b.comm_step = self.h
        self.connections = list(connections)
        self.constants = dict(constants or {})
        self.events: list[Event] = []
        used = {(c.dst, c.dst_port) for c in self.connections} | set(self.constants)
        for b in self.blocks:  # optional inputs nothing connects keep the block's own value
            unused = {n for n in getattr(b, "optional_inputs", ()) if (b.name, n) not in used}
            if unused:
                b.drop_inputs(unused)
                for n in unused:  # a port the block keeps (a Python block's) reads 0
                    if (p := b.in_port(n)) is not None:
                        self.constants[(b.name, n)] = np.zeros(p.size)
        # ports in units of one dimension are converted (a factor on the connection), others refused
        self.connections = [self._converted(c) for c in self.connections]
        # connections of an element or with a transformation go through wire blocks
        self.wired, self.wires = wire(self.connections, self._port, lambda n: self.by_name[n].rate, file)
        for w in self.wires:
            self.blocks.append(w)
            self.by_name[w.name] = w
            w.comm_step = self.h
        self._check_connections()
        self.order = self._order()
        self._allocate()

    # ---------- structure ----------
    def _port(self, c: Connection, end: str) -> Port:
        bname, pname = (c.src, c.src_port) if end == "src" else (c.dst, c.dst_port)
        b = self.by_name.get(bname)
        if b is None:
            raise ConnectionError_(f"{c}: no block named '{bname}' (blocks: {', '.join(self.by_name)})",
                                   file=self.file, field=c.where)
        p = b.out_port(pname) if end == "src" else b.in_port(pname)
        if p is None:
            kind, have = ("output", b.outputs) if end == "src" else ("input", b.inputs)
            other = b.in_port(pname) if end == "src" else b.out_port(pname)
            hint = f" ('{pname}' is an {'input' if end == 'src' else 'output'})" if other else ""
            raise ConnectionError_(f"{c}: block '{bname}' has no {kind} '{pname}'{hint} "
                                   f"({kind}s: {', '.join(q.name for q in have) or 'none'})",
                                   file=self.file, field=c.where)
        return p

    def _converted(self, c: Connection) -> Connection:
        """``c`` with the unit conversion between its ports composed into its factor and offset.
        As SSP says of a connection's linear transformation (SystemStructureCommon.xsd,
        LinearTransformation), the units are converted first: dst = factor (a src + b) + offset."""
        sp, dp = self._port(c, "src"), self._port(c, "dst")
        if not c.convert_units or not sp.unit or not dp.unit:
            return c   # converted already (an SSP's), or a port without a unit: connects to anything
        if sp.unit == dp.unit and not self._units_differ(c):
            return c
        from ..units import UnitMismatch, conversion
        try:
            a, b = conversion(sp.unit, self.by_name[c.src].unit_of(sp.unit), dp.unit,
                              self.by_name[c.dst].unit_of(dp.unit))
        except UnitMismatch as exc:
            raise ConnectionError_(f"{c}: unit mismatch: {c.src}.{c.src_port} is in '{sp.unit}', "
                                   f"{c.dst}.{c.dst_port} expects '{dp.unit}' ({exc})", file=self.file,
                                   field=c.where) from None
        if b and (self.by_name[c.src].relative_quantity(c.src_port, True)
                  or self.by_name[c.dst].relative_quantity(c.dst_port, False)):
            b = 0.0   # a difference of temperatures: the offsets cancel
        if a == 1.0 and b == 0.0:
            return c
        return dataclasses.replace(c, factor=c.factor * a, offset=c.factor * b + c.offset)

    def _units_differ(self, c: Connection) -> bool:
        """Whether one unit name means two things in the two blocks (two FMUs' UnitDefinitions)."""
        sb, db = self.by_name[c.src], self.by_name[c.dst]
        if type(sb).unit_of is Block.unit_of and type(db).unit_of is Block.unit_of:
            return False   # read from the name alike
        u = self._port(c, "src").unit
        a, b = sb.unit_of(u), db.unit_of(u)
        return a is not None and b is not None and a != dataclasses.replace(b, name=a.name)

    def _check_connections(self) -> None:
        self.source: dict[tuple[str, str], tuple[str, str]] = {}
        for c in self.wired:
            sp, dp = self._port(c, "src"), self._port(c, "dst")
            if sp.size != dp.size:
                hint = ""
                model = getattr(self.by_name[c.dst], "params", None)
                if isinstance(getattr(model, "model", None), str):
                    hint = f" (block '{c.dst}' is sized by its model '{model.model}': set params.model to match)"
                raise ConnectionError_(f"{c}: size mismatch: {c.src}.{c.src_port} has size {sp.size}, "
                                       f"{c.dst}.{c.dst_port} expects {dp.size}{hint}", file=self.file, field=c.where)
            key = (c.dst, c.dst_port)
            if key in self.source:
                prev = self.source[key]
                raise ConnectionError_(f"{c}: input {c.dst}.{c.dst_port} is already connected to "
                                       f"{prev[0]}.{prev[1]}", file=self.file, field=c.where)
            if key in self.constants:
                raise ConnectionError_(f"{c}: input {c.dst}.{c.dst_port} is connected and also given a "
                                       f"constant value", file=self.file, field=c.where)
            self.source[key] = (c.src, c.src_port)
        for b in self.blocks:
            for p in b.inputs:
                key = (b.name, p.name)
                if key not in self.source and key not in self.constants:
                    what = f", {p.description}" if p.description else ""
                    start = (f", or keep the FMU's start value (components.{b.name}.inputs = "
                             f"{{ {p.name} = \"start\" }})" if b.kind == "fmu" else "")
                    raise ConnectionError_(
                        f"input {b.name}.{p.name} (size {p.size}{what}) is not connected; connect it "
                        f"(\"block.port -> {b.name}.{p.name}\") or give it a value in "
                        f"components.{b.name}.inputs{start}", file=self.file, field="connections")
        for (bn, pn), v in self.constants.items():
            b = self.by_name.get(bn)
            p = b.in_port(pn) if b else None
            if p is None:
                raise ConnectionError_(f"block '{bn}' has no input '{pn}'", file=self.file,
                                       field=f"components.{bn}.inputs.{pn}")
            arr = np.atleast_1d(np.asarray(v, dtype=float))
            if arr.shape != (p.size,):
                raise ConnectionError_(f"expected {p.size} values, got {arr.size}", file=self.file,
                                       field=f"components.{bn}.inputs.{pn}")
            self.constants[(bn, pn)] = arr

    def _order(self) -> list[Block]:
        # Port graph: output -> connected inputs; input -> outputs of the same block that depend on it.
        def deps(b: Block, out: str) -> tuple[str, ...]:
            return b.depends_on(out)

        # Find an algebraic loop (a cycle through feedthrough) and name it.
        # An input node carries a marker: a block may have an input and an output of one name
        # (a sensor's q in and q out), which are different nodes.
        succ: dict[str, list[str]] = {}
        for (dst, dport), (src, sport) in self.source.items():
            succ.setdefault(f"{src}.{sport}", []).append(f"{dst}.{dport}{_IN}")
        for b in self.blocks:
            for p in b.outputs:
                for u in deps(b, p.name):
                    succ.setdefault(f"{b.name}.{u}{_IN}", []).append(f"{b.name}.{p.name}")
        cycle = find_cycle(succ)
        if cycle:
            cycle = [n.removesuffix(_IN) for n in cycle if not n.startswith(WIRE_PREFIX)]
            blocks = list(dict.fromkeys(n.split(".")[0] for n in cycle))
            raise AlgebraicLoopError(
                f"algebraic loop: {' -> '.join(cycle + [cycle[0]])}; every block on it "
                f"({', '.join(blocks)}) passes its input to its output at the same instant. Break it "
                f"with a block without direct feedthrough (a plant, or a 'delay' block)",
                file=self.file, field="connections")
        # Block order: A before B when a feedthrough output of A feeds B.
        edges: dict[str, set[str]] = {b.name: set() for b in self.blocks}
        for (dst, dport), (src, sport) in self.source.items():
            if deps(self.by_name[src], sport) and src != dst:
                edges[src].add(dst)
        order: list[Block] = []
        indeg = {n: 0 for n in edges}
        for a, bs in edges.items():
            for b in bs:
                indeg[b] += 1
        ready = [b.name for b in self.blocks if indeg[b.name] == 0]  # stable: scenario order
        while ready:
            n = ready.pop(0)
            order.append(self.by_name[n])
            for m in sorted(edges[n], key=[b.name for b in self.blocks].index):
                indeg[m] -= 1
                if indeg[m] == 0:
                    ready.append(m)
        if len(order) != len(self.blocks):
            left = [n for n, d in indeg.items() if d > 0]
            raise AlgebraicLoopError(
                f"blocks {', '.join(left)} feed each other's feedthrough outputs and cannot be "
                f"ordered within a step", file=self.file, field="connections")
        return order

    def _allocate(self) -> None:
        vals: list[Any] = []
        self.slot: dict[tuple[str, str], int] = {}
        for b in self.blocks:
            for p in b.outputs:
                self.slot[(b.name, p.name)] = len(vals)
                vals.append(np.zeros(p.size))
        self.n_outputs = len(vals)
        const_slot: dict[tuple[str, str], int] = {}
        for key, v in self.constants.items():
            const_slot[key] = len(vals)
            vals.append(v)
        self.vals = vals
        self.const_slot = const_slot   # the unconnected inputs' values (cosim.Simulation.set)
        for b in self.blocks:
            ins = []
            for p in b.inputs:
                key = (b.name, p.name)
                ins.append(self.slot[self.source[key]] if key in self.source else const_slot[key])
            b.bind(vals, ins, [self.slot[(b.name, p.name)] for p in b.outputs])

    def signals(self) -> list[tuple[str, Port]]:
        """Every output port as ("block.port", Port), in block order (the wires' are not signals)."""
        return [(f"{b.name}.{p.name}", p) for b in self.blocks if not is_wire(b) for p in b.outputs]

    # ---------- running ----------

    MAX_PHASES = 4096

    def _schedule(self) -> list[tuple[list, list, list]]:
        """Per-step call lists for each phase k mod P, P the least common multiple of the rates:
        which blocks do io and advance at step k, and which publish their state at step k + 1.
        Blocks that have nothing to do in a call (no inputs, no state) are left out. For rates
        whose P is huge, only the placeholder list is returned and :meth:`_phase` computes each
        step's lists on the fly."""
        P = math.lcm(*(b.rate for b in self.blocks)) if self.blocks else 1
        self._refreshers = [b for b in self.blocks if self._needs_refresh(b)]
        self._io_blocks = [b for b in self.order if b.needs_io()]
        self._adv_blocks = [b for b in self.blocks if b.needs_advance()]
        if P > self.MAX_PHASES:
            return [None] * P  # type: ignore[list-item]
        return [self._phase(j) for j in range(P)]

    def _phase(self, j: int) -> tuple[list, list, list]:
        io, adv, ref = self._phase_blocks(j)
        return ([b.io for b in io], [(b.advance, b.rate * self.h) for b in adv], [b.refresh for b in ref])

    def _phase_blocks(self, j: int) -> tuple[list[Block], list[Block], list[Block]]:
        """The blocks that do io and advance at step j (mod P), and that refresh at j + 1: the
        Python loop's call lists and the compiled loop's program (cosim.cloop) are made of them."""
        return ([b for b in self._io_blocks if j % b.rate == 0],
                [b for b in self._adv_blocks if j % b.rate == 0],
                [b for b in self._refreshers if (j + 1) % b.rate == 0])

    def _needs_refresh(self, b: Block) -> bool:
        """A block's state outputs must be published after its step, unless the block also has
        feedthrough outputs and every reader of its state outputs runs after its ``io`` (which
        publishes all of its outputs again)."""
        if not b.state_outputs:
            return False
        if not b.feedthrough_outputs or not b.io_publishes_state:
            return True
        pos = {blk.name: i for i, blk in enumerate(self.order)}
        state = {b.outputs[i].name for i in b.state_outputs}
        for (dst, _), (src, sport) in self.source.items():
            if src == b.name and sport in state and pos[dst] <= pos[b.name]:
                return True
        return False


    def _key_of_slot(self, i: int) -> tuple[str, str]:
        return next(key for key, j in self.slot.items() if j == i)

    def _port_of_slot(self, i: int) -> Port:
        b, p = self._key_of_slot(i)
        return self.by_name[b].out_port(p)



_IN = "\x00in"   # the suffix of an input's node in the port graph of Master._order


def find_cycle(succ: dict[str, list[str]]) -> list[str] | None:
    color: dict[str, int] = {}
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        color[n] = 1
        stack.append(n)
        for m in succ.get(n, ()):
            c = color.get(m, 0)
            if c == 1:
                return stack[stack.index(m):]
            if c == 0:
                found = visit(m)
                if found:
                    return found
        stack.pop()
        color[n] = 2
        return None

    for n in sorted(succ):
        if color.get(n, 0) == 0:
            found = visit(n)
            if found:
                return found
    return None


