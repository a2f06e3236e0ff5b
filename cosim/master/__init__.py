"""The fixed-step co-simulation master.

Every block sits on one time grid t_k = t0 + k h. A block of ``rate`` m is active every m-th
step and is advanced by m h; between its steps its outputs and inputs are held (zero-order hold).
One communication step k does, in this order:

1. ``io(t_k)`` of each active block, in an order derived from direct feedthrough (a block whose
   feedthrough output feeds another comes first): the block reads its inputs and publishes the
   outputs that depend on them. Outputs that do not (the state outputs) were published before.
2. record the signals at t_k;
3. ``advance(t_k, m h)`` of each active block, with its inputs held;
4. ``refresh(t_k+1)`` of each block whose step ends at t_k+1: it publishes its new state outputs.

Feedback through a block without feedthrough (a plant) is therefore a Gauss-Seidel sweep in
which the controller sees the plant's outputs at t_k, as on a real sampled loop. A cycle of
direct-feedthrough connections (an algebraic loop) has no such order and is refused before the run.
Results are deterministic: nothing depends on timing, threads or dictionary order.
"""

from __future__ import annotations

from typing import Callable

from ..block import Block
from ..results import Event
from .connection import Connection
from .loop import Run, RunStats
from .recorder import Recorder
from .rollback import Rollback
from .schedule import Schedule, find_cycle

__all__ = ["Connection", "Master", "Recorder", "Run", "RunStats", "find_cycle"]


class Master(Schedule, Rollback):
    """Runs blocks connected by ``connections`` with communication step ``h``.

    ``constants`` gives values for inputs that are not connected ({(block, port): value}); every
    other input must be connected exactly once.

    ``loop``: "auto" takes the compiled loop (:mod:`cosim.cloop`) when every block has a C step
    (``_c_refusal`` says why not after the start), "python" always the Python loop.
    """

    loop = "auto"
    _c_refusal: str | None = None

    def run(self, t_end: float, *, t0: float = 0.0, recorder: Recorder | None = None,
            record_every: int = 1, progress: Callable[[float], None] | None = None,
            diverge_bound: float = 1e6, check_every: int = 100,
            flush_interval: float = 0.5,
            on_event: Callable[[Event], None] | None = None) -> RunStats:
        """Run from t0 to t_end (rounded to the step grid). Always closes the blocks and the
        recorder; a diverged loop is reported in the returned stats, not raised. Rejected steps
        are retaken (:meth:`_retake`) and recorded in :attr:`events`, each also passed to
        ``on_event``.

        The recorder hands its rows to the sinks when its chunk is full and at least every
        ``flush_interval`` seconds of wall time, so that a process killed midway loses no more.
        A stop request (:data:`cosim.guard.STOP`, set by SIGINT/SIGTERM) ends the run after
        the row of the current step, raising :class:`RunInterrupted`."""
        run = self.start(t_end, t0=t0, recorder=recorder, record_every=record_every, progress=progress,
                         diverge_bound=diverge_bound, check_every=check_every,
                         flush_interval=flush_interval, on_event=on_event)
        run.advance(run.n_steps)
        return run.finish()

    def start(self, t_end: float, **kw) -> Run:
        """Start a run (the arguments of :meth:`run`) and return it, paused before its first
        step: :meth:`Run.advance` takes it on, :meth:`Run.finish` ends it."""
        run = Run(self, t_end, **kw)
        run.start()
        return run

    def _finish_start(self, t0: float) -> None:
        """After every block started (and published its state outputs), in the order of a step:
        blocks that take their inputs during initialisation (FMUs in initialization mode) read
        them here, and the blocks before them publish their feedthrough outputs at t0, so that
        the outputs at t0 use the connected values."""
        pending = [i for i, b in enumerate(self.order) if type(b).finish_start is not Block.finish_start]
        if not pending:
            return
        for b in self.order[:pending[-1] + 1]:
            if type(b).finish_start is not Block.finish_start:
                b.finish_start(t0)
            elif b.feedthrough_outputs and b.needs_io():
                b.io(t0)
