"""Which of two bit-identical compiled kernels runs a batch: the serial one below :data:`PARALLEL_MIN` rows,
above it whichever of the serial and the multithreaded one has lately been the faster (:class:`FastestOf`).

Used by the plant's step (:class:`ffarm.environments.batch.ArmBatch`) and the compiled DSC
(:class:`ffarm.control.dsc.DSCController`). Why a race and not a threshold on the batch size: which kernel
wins follows the machine's load, not the size. Measured on the project's 2-core machine shared by other
jobs (load average 6-9), ``nice -n 10``, numba's 2 threads, best of 3 runs of 300 calls of
``DSCController.predict`` on ``FreeFloatingArm-v0`` observations: the parallel kernel took 7.5, 7.4, 5.0 and
2.2 times the serial one's time at n = 64, 256, 1024 and 4096 (a parallel call waits for its slower thread,
which a busy core deschedules for a time slice), the race 2.9, 1.8, 1.5 and 0.92 times; the plant's
vector-env step alike (race 2.0, 1.9, 1.5 and 0.68 times serial). In moments when the second core was free
the parallel DSC kernel won from 32-48 rows on (median over 300 calls at n = 64: 43-54 us against 58-62 us),
and a parallel launch cost 3-5 us. A threshold that picks the parallel kernel is thus several times slower
on a loaded machine, one that never does twice slower on idle cores. ``NUMBA_NUM_THREADS=1`` (numba's own
setting) makes the parallel kernel cost what the serial one does; with one thread (:func:`one_thread`, as
``ffarm score`` sets in worker processes that fill every CPU) :func:`kernel_for` gives the serial one alone.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

# Batches at least this large may use the multithreaded kernel; below it a parallel launch costs more than it saves.
PARALLEL_MIN = 64


class FastestOf:
    """Calls whichever of several equivalent functions has lately been the fastest.

    The serial and the multithreaded step kernels compute bit-identical results, but which is
    faster depends on the machine's load at the moment: two threads finish a batch in about
    half the time on idle cores, yet take longer than one when other processes keep a core
    busy (each parallel step waits for its slower thread). So both are timed: each is tried
    first, then the faster one runs and the other is re-timed every :attr:`probe_every` calls.
    """

    probe_every = 64

    def __init__(self, *functions: Callable[..., Any]) -> None:
        self.functions = functions
        self.cost = [math.inf] * len(functions)  # moving average of seconds per call
        self.calls = [0] * len(functions)

    def __call__(self, *args: Any) -> Any:
        if len(self.functions) == 1:
            return self.functions[0](*args)
        untimed = [k for k, n in enumerate(self.calls) if n < 2]  # the first call of each is a warm-up
        best = min(range(len(self.cost)), key=self.cost.__getitem__)
        if untimed:
            k = untimed[0]
        elif sum(self.calls) % self.probe_every == 0:
            k = min((k for k in range(len(self.cost)) if k != best), key=self.cost.__getitem__)
        else:
            k = best
        start = time.perf_counter()
        out = self.functions[k](*args)
        elapsed = time.perf_counter() - start
        if self.calls[k]:
            self.cost[k] = elapsed if math.isinf(self.cost[k]) else 0.7 * self.cost[k] + 0.3 * elapsed
        self.calls[k] += 1
        return out


def kernel_for(n: int, serial: Callable[..., Any], parallel: Callable[..., Any]) -> Callable[..., Any]:
    """The kernel of a batch of ``n`` rows: ``serial`` below :data:`PARALLEL_MIN` rows or when numba has one
    thread, else a :class:`FastestOf` the two (they compute the same numbers)."""
    import numba

    return serial if n < PARALLEL_MIN or numba.get_num_threads() == 1 else FastestOf(serial, parallel)


def one_thread() -> None:
    """Give the kernels of this process one thread (numba's ``set_num_threads``): for a worker process
    beside others that keep the other CPUs busy, where a parallel step would wait for a descheduled thread."""
    import numba

    numba.set_num_threads(1)
