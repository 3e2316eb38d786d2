"""The workers that run a study's trials: one trial's runs (:func:`evaluate`), on local processes or on Ray.

:func:`evaluate` runs one trial: a closed-loop run of the preset with the
trial's settings on the compiled loop, or one run per scenario. It is a pure
function of its task, so :class:`LocalPool` (worker processes, started from
:func:`server.studies._pool.mp_context`) and :class:`RayPool` (Ray tasks,
one CPU each) give the same numbers; :func:`make_pool` picks the one a
:class:`~server.studies.tune.study.TuneConfig` asks for. Both pools have
``jobs`` (their workers), ``where`` (what ``petc tune`` says they are),
``map(tasks, on_result, stop)`` and ``close()``.

A task is plain data, as it crosses to a worker process or a Ray node:
``base`` (the preset's JSON data), ``settings`` (field path -> value),
``scenarios`` (``[name, [[path, value], ...]]`` each) and ``duration``
[s] (None: the preset's). The pools send :func:`evaluate` by reference (its
module path), so it stays a module-level function of this module.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import multiprocessing.connection
import os
import socket
import threading
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import TYPE_CHECKING, Any

from server.schema import PresetError
from server.studies._pool import mp_context
from server.studies.tune.errors import TuneError
from server.studies.tune.scenarios import Scenario, _data_with

if TYPE_CHECKING:
    from server.studies.tune.study import TuneConfig


_METRIC_KEYS = (
    "transmission_pct",
    "events",
    "iet_min_s",
    "iet_mean_s",
    "rmse_q_deg",
    "rmse_dq_deg_s",
    "violations",
    "violations_steady",
    "barrier_breaches",
    "max_xi_over_omega",
    "u_energy",
    "settle_s",
    "sim_s",
    "max_abs_e_steady_deg",
    "wall_s",
)


def evaluate(task: Mapping[str, Any]) -> dict[str, Any]:
    """Run one trial: the preset data ``task["base"]`` with ``task["settings"]``, once per scenario.

    Returns ``{"runs": [metrics of each scenario], "error": ""}``, or an
    ``error`` (the physics diverged, a preset refused) and no runs. Pure
    function of the task: the local pool and Ray give the same numbers.
    """
    from server.engine.simulation import SimulationError, simulate
    from server.schema.loading import preset_from_dict

    runs = []
    scenarios = [Scenario(s[0], tuple((k, v) for k, v in s[1])) for s in task["scenarios"]] or [None]
    try:
        for sc in scenarios:
            data = _data_with(task["base"], sc, task["settings"])
            preset = preset_from_dict(data, source=sc.name if sc else "trial")
            m = simulate(preset, duration=task.get("duration")).metrics
            runs.append({k: m[k] for k in _METRIC_KEYS})
    except (SimulationError, PresetError) as e:
        return {"runs": [], "error": f"{sc.name + ': ' if sc else ''}{e}"}
    return {"runs": runs, "error": ""}


def _worker_init(nice: int) -> None:
    import signal

    # Ctrl+C reaches the whole process group: the study (the parent) stops the round and tells what
    # finished; a worker that died of it would break the pool instead.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # A worker whose study process is gone (killed, or ended before the pool was shut down) exits
    # instead of idling forever on its task queue.
    parent = multiprocessing.parent_process()
    if parent is not None:

        def watch() -> None:
            multiprocessing.connection.wait([parent.sentinel])
            os._exit(0)

        threading.Thread(target=watch, name="petc-tune-parent", daemon=True).start()
    if nice:
        with contextlib.suppress(OSError):
            os.nice(nice)


class LocalPool:
    """Trials on ``jobs`` local worker processes (1: in this process), at niceness ``nice``."""

    def __init__(self, jobs: int, *, nice: int = 0, in_process: bool = True) -> None:
        self.jobs = max(1, int(jobs))
        self.where = f"{self.jobs} local worker{'s' if self.jobs > 1 else ''}"
        self._pool = None
        if self.jobs > 1 or not in_process:
            self._pool = ProcessPoolExecutor(
                max_workers=self.jobs, mp_context=mp_context(), initializer=_worker_init, initargs=(nice,)
            )

    def map(
        self,
        tasks: Sequence[Mapping[str, Any]],
        on_result: Callable[[int, dict[str, Any]], None] | None = None,
        stop: threading.Event | None = None,
    ) -> list[dict[str, Any] | None]:
        """The results of ``tasks`` in order; None for a task not run because ``stop`` was set.

        ``on_result(i, result)`` is called in this thread as each task finishes (in the order they finish).
        """
        if self._pool is None:
            out: list[dict[str, Any] | None] = []
            for i, t in enumerate(tasks):
                out.append(None if stop is not None and stop.is_set() else evaluate(t))
                if on_result is not None and out[-1] is not None:
                    on_result(i, out[-1])
            return out
        futures = [self._pool.submit(evaluate, t) for t in tasks]
        index = {f: i for i, f in enumerate(futures)}
        pending = set(futures)
        try:
            while pending:
                done, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                if on_result is not None:
                    for f in sorted(done, key=index.__getitem__):
                        on_result(index[f], f.result())
                if stop is not None and stop.is_set():
                    for f in pending:
                        f.cancel()
                    break
        except BaseException:
            for f in pending:
                f.cancel()
            raise
        return [f.result() if f.done() and not f.cancelled() else None for f in futures]

    def close(self) -> None:
        """Stop the workers: queued trials are dropped, a running one is waited for (a trial lasts seconds)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


def _reachable(address: str) -> None:
    """Refuse, in seconds rather than Ray's minutes, a ``host:port`` that nothing answers."""
    hostport = address.split("://", 1)[-1]
    host, sep, port = hostport.rpartition(":")
    if not sep or not port.isdigit():
        raise TuneError(f"--ray {address!r}: expected auto, HOST:PORT or ray://HOST:PORT")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=3.0).close()
    except OSError as e:
        raise TuneError(
            f"--ray {address}: no Ray cluster answers there ({e.strerror or e}); start one with `ray start --head`"
        ) from None


class RayPool:
    """Trials as Ray tasks (one CPU each) on the cluster at ``address`` (``auto``: the one running here).

    A Ray instance already started in this process (``ray.init(...)``) is used as it is.
    """

    def __init__(self, address: str) -> None:
        try:
            import ray
        except ImportError:
            raise TuneError("--ray needs Ray, which is not installed: pip install '.[cluster]'") from None
        self._ray = ray
        if not ray.is_initialized():
            if address != "auto":
                _reachable(address)
            try:
                ray.init(address=address, log_to_driver=False, include_dashboard=False)
            except Exception as e:  # ConnectionError, RuntimeError, ValueError: Ray's own words
                raise TuneError(f"--ray {address}: cannot connect ({type(e).__name__}: {str(e).splitlines()[0][:300]})") from None
            self._owned = True
        else:
            self._owned = False
        cpus = int(ray.cluster_resources().get("CPU", 0))
        self.jobs = max(1, cpus)
        self.where = f"Ray ({cpus} CPUs)"
        self._remote = ray.remote(num_cpus=1)(evaluate)

    def map(
        self,
        tasks: Sequence[Mapping[str, Any]],
        on_result: Callable[[int, dict[str, Any]], None] | None = None,
        stop: threading.Event | None = None,
    ) -> list[dict[str, Any] | None]:
        """As :meth:`LocalPool.map`."""
        ray = self._ray
        refs = [self._remote.remote(dict(t)) for t in tasks]
        index = {r: i for i, r in enumerate(refs)}
        results: list[dict[str, Any] | None] = [None] * len(refs)
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=len(pending), timeout=0.2)
            for r in sorted(done, key=index.__getitem__):
                results[index[r]] = ray.get(r)
                if on_result is not None:
                    on_result(index[r], results[index[r]])
            if stop is not None and stop.is_set():
                for r in pending:
                    ray.cancel(r, force=True)
                break
        return results

    def close(self) -> None:
        if self._owned:
            self._ray.shutdown()


def make_pool(cfg: TuneConfig, *, in_process: bool = True) -> LocalPool | RayPool:
    """The workers ``cfg`` asks for: Ray at ``cfg.ray``, else ``cfg.jobs`` local processes (default: all cores)."""
    if cfg.ray:
        return RayPool(cfg.ray)
    return LocalPool(cfg.jobs or os.cpu_count() or 1, nice=cfg.nice, in_process=in_process)
