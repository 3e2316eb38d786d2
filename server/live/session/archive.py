"""The live session's finished runs: kept as each ends, one pinned as A, compared with B.

The runner hands a run to :meth:`RunArchive.keep` when it ends at its
duration, or when a reset or a loaded preset replaces it after it produced
samples (in the runner's keeper thread, one run after another, so that
the next run need not wait for the last one's metrics); the list itself
(last 20, records under a memory budget) is
:class:`server.live.runs.RunHistory`. B of the A/B view is the running run
while it has samples, else the last finished. The A/B table says which
settings differ (``server.studies.compare.settings_diff``, as ``petc compare``
does), those in force at the end of each run (its last retune's, else its
start's; the running B's now), read from the runs' records.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from typing import Any

from server.engine.plant import MujocoPlant
from server.engine.record import RunRecord
from server.engine.simulation import Simulation
from server.live.runs import NothingPinned, RunHistory, RunNotKept, RunSummary, settings_summary, trimmed_record
from server.live.session.reading import metrics_of
from server.schema import Preset
from server.schema.lineage import changed_against
from server.studies.compare import compare_metrics, settings_diff

__all__ = ["RunArchive", "RunB", "labelled", "settings_in_force", "reproduction_notes"]

log = logging.getLogger(__name__)

RunB = tuple[dict[str, Any], str, int, str, RunRecord | None]
"""(metrics, preset name, run id, which, record) of the run compared as B; ``which``: ``"running"`` or
``"last finished"``; its record (None: dropped) gives its settings."""


def settings_in_force(rec: RunRecord | None) -> dict[str, Any] | None:
    """The resolved settings in force at the end of a record so far (its last retune's, else its start's); None: no record."""
    if rec is None:
        return None
    changes = list(rec.param_changes)
    return changes[-1]["params"] if changes else rec.params


def reproduction_notes(sim: Simulation, ended: str, kicks: Sequence[float] = (), where: str | None = None) -> tuple[str, ...]:
    """Why ``petc simulate`` of a run's settings (those in force at its end) would not give its metrics exactly.

    A live change while it ran (the record's ``param_changes``), a kick, a run cut short by a reset or a load,
    a plant other than the preset's MuJoCo model. Empty: the file reproduces the run.
    """
    notes = []
    rec = sim.record
    if rec.param_changes:
        t_at = []
        for c in rec.param_changes:
            j = int(c["mon_index"])
            mon = rec.arrays.get("mon_idx")
            k = int(mon[j]) if mon is not None and j < rec.n_monitor else sim.k
            t_at.append(f"{k * sim.dt:.4g}")
        first = changed_against(rec.params, rec.param_changes[0]["params"])
        what = ", ".join(first) or "no field"
        notes.append(
            f"retuned while it ran (at t = {', '.join(t_at[:5])}{' ...' if len(t_at) > 5 else ''} s; first {what}): "
            "the file holds the settings in force at its end, from t = 0"
        )
    if kicks:
        notes.append(f"kicked at t = {', '.join(f'{t:.4g}' for t in list(kicks)[:5])} s (a kick is not a setting)")
    if ended != "end" and sim.k < sim.n_samples:
        how = "load" if ended == "replaced" else "reset" if ended == "reset" else ended  # "stopped: <reason>" (a real arm)
        notes.append(
            f"cut short by a {how} at t = {sim.k * sim.dt:.4g} s of "
            f"{sim.duration:g} s: petc simulate runs the whole {sim.duration:g} s"
        )
    if where:
        notes.append(f"ran on the {where}, and petc simulate runs the preset's MuJoCo model")
    elif not isinstance(sim.plant, MujocoPlant):
        notes.append(f"ran on a {type(sim.plant).__name__}, and petc simulate runs the preset's MuJoCo model")
    return tuple(notes)


def labelled(settings: dict[str, Any], what: str | None) -> dict[str, Any]:
    """A run's settings summary (``settings_summary``) whose label and text start with ``what`` (None: as it is)."""
    if not what:
        return settings
    return settings | {"label": f"{what}: {settings.get('label', '')}", "text": f"{what}: {settings.get('text', '')}"}


class RunArchive:
    """The kept runs of one live session and the one pinned as A.

    Thread-safe: :class:`~server.live.runs.RunHistory` has its own lock; only
    the runner's thread calls :meth:`keep`.
    """

    def __init__(self) -> None:
        self.runs = RunHistory()
        """The last finished runs (:mod:`server.live.runs`) and the one pinned as A."""
        self.kept_id = -1
        """The run id last kept (or given up on): each run is kept once."""

    def keep(
        self,
        sim: Simulation,
        preset: Preset,
        ended: str,
        run_id: int,
        *,
        origin: Preset | None = None,
        kicks: Sequence[float] = (),
        where: str | None = None,
    ) -> None:
        """Keep ``sim``'s run (once per run id; not a run without samples). Runner thread.

        Args:
            sim: The run.
            preset: The settings in force at its end.
            ended: ``"end"``, ``"reset"``, ``"replaced"`` or, on a real arm, ``"stopped: <reason>"``.
            run_id: Its id.
            origin: The preset it was loaded as (its summary names the fields changed against it).
            kicks: [s] When each kick it was given started.
            where: The real arm it ran on (its label says so); None: simulated.
        """
        rec = sim.record
        if run_id == self.kept_id or rec.n_samples == 0:
            return
        try:
            m = metrics_of(sim, rec.view(), rec.n_monitor, sim.k * sim.dt)
            summary = RunSummary(
                run_id=run_id,
                preset=preset.name,
                settings=labelled(settings_summary(preset, origin), f"on the {where}" if where else None),
                ended=ended,
                end_time=time.time(),
                sim_s=sim.k * sim.dt,
                metrics=m,
                record=trimmed_record(rec),
                config=preset,
                notes=reproduction_notes(sim, ended, kicks, where),
            )
        except Exception:  # keeping a finished run must never stop the loop
            log.exception("keeping run %d in the run list failed", run_id)
            return
        self.kept_id = run_id
        self.runs.add(summary)

    def pin(self, run_id: int) -> RunSummary:
        """Pin the kept run ``run_id`` as A.

        Raises:
            RunNotKept: no kept run has that id (the message lists the kept ones).
        """
        if isinstance(run_id, bool) or not isinstance(run_id, int):
            raise RunNotKept(f"run_id = {run_id!r} must be a whole number (a run_id of GET /api/runs)")
        return self.runs.pin(run_id)

    def unpin(self) -> None:
        self.runs.unpin()

    @property
    def pinned(self) -> RunSummary | None:
        """The run pinned as A (its summary, metrics and record), or None."""
        return self.runs.pinned

    def pinned_record(self) -> RunRecord | None:
        """The record of the run pinned as A (filled part only), or None."""
        run = self.runs.pinned
        return run.record if run is not None else None

    def last_finished(self) -> RunB | None:
        """B as the last finished run, or None when none finished."""
        last = self.runs.latest()
        if last is None:
            return None
        return last.metrics, last.preset, last.run_id, "last finished", last.record

    def compare(self, run_b: Callable[[], RunB | None]) -> dict[str, Any]:
        """The A/B table: the pinned run (A) against ``run_b()``, one row per metric (``compare_metrics``),
        and ``settings_diff``: ``{"path", "a", "b"}`` per setting that differs (in force at each run's end;
        None when a run's record, which holds its settings, was dropped).

        Raises:
            NothingPinned: no run is pinned as A.
        """
        a = self.runs.pinned
        if a is None:
            raise NothingPinned(
                "no run is pinned as A: pin a kept run first (POST /api/runs/{run_id}/pin, or the Runs tab's Pin as A); "
                "GET /api/runs lists them"
            )
        b = run_b()
        if b is None:  # A is a kept run, so there is always a last finished one
            b = (a.metrics, a.preset, a.run_id, "last finished", a.record)
        m_b, preset_b, id_b, which, rec_b = b
        sa, sb = settings_in_force(a.record), settings_in_force(rec_b)
        diff = None if sa is None or sb is None else [{"path": p, "a": va, "b": vb} for p, va, vb in settings_diff(sa, sb)]
        return {
            "a": {"run_id": a.run_id, "preset": a.preset, "settings": a.settings},
            "b": {"run_id": id_b, "preset": preset_b, "which": which},
            "same_run": id_b == a.run_id,
            "settings_diff": diff,
            "rows": compare_metrics(a.metrics, m_b),
        }
