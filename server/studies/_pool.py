"""The multiprocessing context that the studies' worker pools start their processes with.

``petc sweep-h`` (:mod:`server.studies.sweep`), ``petc tune``
(:mod:`server.studies.tune`) and ``petc reproduce``
(:mod:`server.studies.reproduce`) run closed-loop simulations in worker
processes; all take the context from :func:`mp_context`, so that they start
workers the same way.
"""

from __future__ import annotations

import multiprocessing
import multiprocessing.context
import sys
from collections.abc import Sequence

__all__ = ["mp_context"]


def mp_context(preload: Sequence[str] = ("server.engine.simulation",)) -> multiprocessing.context.BaseContext:
    """The context for a worker pool: forkserver on Linux, else spawn.

    Forking a process that has threads (numba's, BLAS's, a server's) can
    deadlock the child; the forkserver forks each worker from a clean
    single-threaded process that has imported the simulator once (each worker
    starts with it imported). Where there is no forkserver, spawn starts each
    worker afresh.

    Args:
        preload: The modules the forkserver imports before it forks a worker.
            There is one forkserver per process: the list counts only until it
            first starts.
    """
    if sys.platform.startswith("linux") and "forkserver" in multiprocessing.get_all_start_methods():
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(list(preload))
        return ctx
    return multiprocessing.get_context("spawn")
