"""The live session's read side: the metrics and the health verdict of the run so far.

Both are computed by the caller's thread (the page's refresh, a REST route),
outside the loop's lock, from a snapshot, with the parameters in force at
each instant. Each run gets one :class:`controller.scan.RunScan`: every
refresh reads only the rows added since the last, once, and hands them to
both the run's :class:`controller.metrics.RunningMetrics` and its
:class:`server.engine.health.HealthMonitor`; so a long run costs no more per
refresh than a short one, and the two never disagree on a limit box.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from controller.metrics import RunningMetrics, summarize
from controller.scan import RunScan
from server.engine.health import Health, HealthMonitor
from server.engine.simulation import Simulation
from server.live.session.snapshot import Snapshot
from server.schema import PresetError, load_preset

__all__ = ["metrics_of", "RunReader"]


def metrics_of(
    sim: Simulation, view: Mapping[str, np.ndarray], n_monitor: int, t: float, running: RunningMetrics | None = None
) -> dict[str, Any]:
    """The metrics of ``sim``'s run over ``view`` (its first ``n_monitor`` instants), as :meth:`LiveSession.metrics` gives them.

    ``running``: the run's :class:`RunningMetrics`, fed already with the rows of ``view`` (None: all rows afresh).
    """
    if running is None:
        retunes = [(j, p) for j, p in list(sim.retunes) if j <= n_monitor]
        m = summarize(view, sim.params0, changes=retunes)
    else:
        m = running.result()
    m["evaluated_with"] = "the limits and omega in force at each instant"
    m["actuator_clips"] = int(sim.plant.clips)
    m["sim_s"] = t
    m["engine"] = sim.engine
    m["retunes"] = len(sim.record.param_changes)
    return m


@dataclass
class _RunRead:
    """One run's scan and its two readers, and where they have read to."""

    run_id: int
    scan: RunScan
    metrics: RunningMetrics
    health: HealthMonitor
    key: tuple[int, int] = (-1, -1)  # (n_samples, n_monitor) read


def _paper_h(snap: Snapshot) -> float | None:
    """[s] The shipped h of a paper case (a red verdict's cause compares with it), else None."""
    if snap.preset.paper is None:
        return None
    try:
        return load_preset(snap.preset.name).trigger.h
    except (PresetError, OSError):
        return None


class RunReader:
    """The metrics and the verdict of the live run, read incrementally and cached.

    Args:
        snapshot_and_run: Gives the latest snapshot and the run it is of.
    """

    def __init__(self, snapshot_and_run: Callable[[], tuple[Snapshot, Simulation]]) -> None:
        self._now = snapshot_and_run
        self._lock = threading.Lock()
        self._run: _RunRead | None = None
        self._metrics: tuple[tuple[int, int], float, dict[str, Any]] | None = None  # ((run, samples), when, metrics)
        self._verdict: tuple[tuple[int, int, int], Health] | None = None  # ((run, samples, rows), verdict)

    def _read(self, snap: Snapshot, sim: Simulation) -> _RunRead:
        """Feed the rows of ``snap`` not read yet to the run's scan, and from it to both readers (lock held)."""
        r = self._run
        if r is None or r.run_id != snap.run_id:
            baseline = snap.preset.baseline.kind if snap.preset.baseline is not None else None
            r = self._run = _RunRead(
                snap.run_id,
                RunScan(sim.params0),
                RunningMetrics(sim.params0),
                HealthMonitor(sim.params0, paper_h=_paper_h(snap), baseline=baseline, duration=sim.duration),
            )
        key = (snap.n_samples, snap.n_monitor)
        if r.key != key:
            changes = [(j, p) for j, p in list(sim.retunes) if j <= snap.n_monitor]
            r.health.changes = changes
            new = r.scan.feed(snap.record.arrays, changes, snap.n_samples, snap.n_monitor)
            r.metrics.take(snap.view(), new)
            r.health.take(snap.record.arrays, new)
            r.key = key
        return r

    def metrics(self, max_age_s: float = 0.25) -> dict[str, Any]:
        """:func:`controller.metrics.summarize` of the run so far, cached for ``max_age_s`` [s]."""
        with self._lock:
            snap, sim = self._now()
            now = time.perf_counter()
            c = self._metrics
            if c is not None and c[0] == (snap.run_id, snap.n_samples):
                return c[2]
            if c is not None and c[0][0] == snap.run_id and now - c[1] < max_age_s:
                return c[2]
            r = self._read(snap, sim)
            m = metrics_of(sim, snap.view(), snap.n_monitor, snap.t, running=r.metrics)
            self._metrics = ((snap.run_id, snap.n_samples), now, m)
            return m

    def health(self) -> Health:
        """The health verdict of the run so far, cached per snapshot."""
        with self._lock:
            snap, sim = self._now()
            key = (snap.run_id, snap.n_samples, snap.n_monitor)
            if self._verdict is not None and self._verdict[0] == key:
                return self._verdict[1]
            verdict = self._read(snap, sim).health.verdict()
            self._verdict = (key, verdict)
            return verdict
