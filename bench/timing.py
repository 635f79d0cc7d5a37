"""Timing helpers shared by the benchmark scripts (not part of the package).

:data:`CLOCK` is the clock of :func:`paired`: wall time, or with a script's ``--clock cpu``
this thread's CPU time (on a machine shared with other jobs, the time they take the core from
us is then not counted; the timed work must run on this thread only). :func:`best_of` takes
its clock as an argument (wall time by default).

Importing it (before numpy) pins BLAS to one thread, so that every figure is of one core, as
its floor is: the enhanced query's products are BLAS calls, which a second thread makes about
10 % faster here.
"""

from __future__ import annotations

import os
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

CLOCK = time.perf_counter


def use_cpu_clock(cpu: bool) -> None:
    """Time :func:`paired` by this thread's CPU time (True) or the wall clock (False)."""
    global CLOCK
    CLOCK = time.thread_time if cpu else time.perf_counter


def best_of(fn, repeat=3, clock=time.perf_counter):
    """(best time of ``repeat`` runs of ``fn``, its last result)."""
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = clock()
        out = fn()
        best = min(best, clock() - t0)
    return best, out


def paired(fns, repeat=3):
    """Best time of each function, the functions run in turn in every round (a busy machine
    then slows them alike); by :data:`CLOCK`."""
    best, outs = [float("inf")] * len(fns), [None] * len(fns)
    for _ in range(repeat):
        for k, fn in enumerate(fns):
            t0 = CLOCK()
            outs[k] = fn()
            best[k] = min(best[k], CLOCK() - t0)
    return best, outs
