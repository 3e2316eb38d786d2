"""The runs a live session has finished: the last :data:`MAX_RUNS`, in memory, and the one pinned as A.

A run enters the list when it ends at its duration, or when it is reset or
replaced (a preset loaded) after it produced samples. Each entry is a
:class:`RunSummary`: the run id, the preset's name, a settings summary (the
key gains, and the fields that differ from the shipped preset of that name),
the end time, the metrics of ``controller.metrics.summarize`` as the session
computes them for the running run, and the record (the filled part only) for
download.

Records are large (about 0.65 KB a base sample: 65 MB for 10 s at dt = 0.1 ms),
so the kept records share a budget of :data:`MAX_RECORD_BYTES`: past it, the
oldest records are dropped (their summaries and metrics stay, ``has_record``
false); the pinned run's record is dropped last, and one alone over the
budget is not kept. A classroom seat's records are on disk (``server.engine.record.Spill``),
and their budget is the seat's share of the disk.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from server.engine.record import RunRecord, is_spilled, json_safe, release_pages
from server.schema import Preset, preset_from_dict
from server.schema.lineage import TUNED_SUFFIX, changed_against, derived_description, is_shipped, lineage_of, shipped_preset
from server.schema.paths import split_path

__all__ = [
    "MAX_RUNS",
    "MAX_RECORD_BYTES",
    "RunSummary",
    "RunHistory",
    "RunNotKept",
    "NothingPinned",
    "settings_summary",
    "trimmed_record",
]

MAX_RUNS = 20
"""Finished runs kept (the oldest leaves first)."""

MAX_RECORD_BYTES = 512 * 1024 * 1024
"""[bytes] The kept records together at most (summaries and metrics are always kept)."""

_KEY_PATHS = (
    ("rho", ("controller", "rho")),
    ("omega", ("controller", "omega")),
    ("gamma1", ("controller", "gamma1")),
    ("gamma2", ("controller", "gamma2")),
    ("T", ("controller", "T")),
    ("alpha", ("trigger", "alpha")),
    ("beta0", ("trigger", "beta0")),
    ("h", ("trigger", "h")),
)


class RunNotKept(KeyError):
    """No kept run has that id (or its record was dropped to bound memory)."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else "no such run"


class NothingPinned(LookupError):
    """A comparison asked for while no run is pinned as A."""


def trimmed_record(rec: RunRecord) -> RunRecord:
    """A copy of the filled part of ``rec`` (the preallocated rest is not kept).

    A spilled record (``RunRecord.spill``, a classroom seat) stays on disk: an array filled to its end is kept
    as it is (the run writes it no more), as is the shared reference; the filled parts of the others, small
    ones too, are copied into one new spilled file (:meth:`~server.engine.record.Spill.pack`). Their resident
    pages are given back (:func:`release_pages`): a seat's kept runs then take disk, not the process's memory.
    """
    spill = rec.spill
    arrays: dict[str, np.ndarray] = {}
    if spill is None:
        arrays = {k: np.array(v, copy=True) for k, v in rec.view().items()}
    else:
        copied = {}
        for k, v in rec.view().items():
            whole = rec.arrays[k]
            if is_spilled(whole) and (not whole.flags.writeable or v.shape == whole.shape):
                arrays[k] = v  # on disk already, and written no more (the shared reference, or filled to its end)
            else:
                copied[k] = v
        arrays.update(spill.pack(copied))  # one file for the rest, small arrays too
        for k, a in arrays.items():
            if rec.arrays[k].flags.writeable or k in copied:  # not the reference the running seats share
                release_pages(a)  # on disk, out of the process's RSS, until a pin or an export reads it again
    return RunRecord(
        arrays=arrays,
        params=rec.params,
        n_samples=rec.n_samples,
        n_monitor=rec.n_monitor,
        param_changes=list(rec.param_changes),
        spill=spill,
    )


def _short(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list) and len(v) > 3:
        return "[" + ", ".join(_short(x) for x in v[:3]) + ", ...]"
    if isinstance(v, list):
        return "[" + ", ".join(_short(x) for x in v) + "]"
    return str(v)


def _k_scale(base: Preset | None, res: dict[str, Any]) -> float | None:
    """K over the shipped preset's K when every joint is scaled alike, else None."""
    if base is None:
        return None
    k0 = np.asarray(base.resolved()["controller"]["K"], dtype=float)
    k1 = np.asarray(res["controller"]["K"], dtype=float)
    if k0.shape == k1.shape and np.all(k0 > 0):
        r = k1 / k0
        if np.allclose(r, r[0], rtol=1e-9):
            return float(r[0])
    return None


def _leaf_names(paths: Any) -> str:
    """``controller.omega, trigger.alpha`` as ``omega, alpha`` (the whole path where two leaves share a name)."""
    paths = list(paths)
    leaves = [split_path(p)[-1] for p in paths]
    return ", ".join(leaf if leaves.count(leaf) == 1 else p for p, leaf in zip(paths, leaves, strict=True))


def settings_summary(preset: Preset, origin: Preset | None = None) -> dict[str, Any]:
    """What sets a run apart, labelled by where its settings came from.

    Args:
        preset: The settings of the run.
        origin: The preset as it was loaded for the run (a study point, a user preset, a shipped one);
            the fields the run changed against it are ``edited``. None, or another preset's name: none.

    Returns:
        ``key``: K scale, rho, omega, gamma1, gamma2, T, alpha, beta0, h, the controller; ``shipped``: the
        shipped preset the settings descend from (``server.schema.lineage``; None when none is known);
        ``origin``: where they came from (``"study point #226"``, ``"user preset mine"``, the shipped
        name); ``changed``: every dotted path that differs from the shipped preset, ``[shipped, run]``;
        ``edited``: the paths changed against ``origin``; ``label``: where they came from and what was changed
        against it, short (``"study point #226, omega changed"``); ``text``: the label and every change against
        the shipped preset with its values, one line. ``K_scale`` is K
        over the shipped K when every joint is scaled alike (None otherwise, or with no shipped preset).
    """
    res = preset.resolved()
    lin = lineage_of(preset)
    base = shipped_preset(lin.shipped) if lin is not None else None
    key: dict[str, Any] = {"K_scale": _k_scale(base, res)}
    for name, path in _KEY_PATHS:
        v: Any = res
        for p in path:
            v = v[p]
        key[name] = v
    baseline = res.get("baseline")
    key["controller"] = baseline["kind"] if isinstance(baseline, dict) and baseline.get("kind") else "petc"
    changed = changed_against(base, res) if base is not None else {}
    edited = changed_against(origin, res) if origin is not None and origin.name == preset.name else {}
    shown = ", ".join(f"{p} {_short(a)} -> {_short(b)}" for p, (a, b) in changed.items()) or "as shipped"
    if lin is None:
        label = f"user preset {preset.name} (no shipped preset in its lineage)"
        text = f"{label}: " + ", ".join(f"{k} {_short(v)}" for k, v in key.items() if v is not None)
    elif not lin.via:
        label = f"{', '.join(changed)} changed" if changed else "as shipped"
        text = shown
    else:
        label = lin.origin + (f", {_leaf_names(edited)} changed" if edited else "")
        text = f"{lin.origin} of {lin.shipped}" + (f", {_leaf_names(edited)} changed" if edited else "")
        text += f"; against {lin.shipped}: {shown}"
    return json_safe(
        {
            "key": key,
            "shipped": lin.shipped if lin is not None else None,
            "origin": lin.origin if lin is not None else f"user preset {preset.name}",
            "lineage": lin.text() if lin is not None else None,
            "changed": changed,
            "edited": edited,
            "label": label,
            "text": text,
        }
    )


@dataclass
class RunSummary:
    """One finished run.

    Attributes:
        run_id: The session's run id (increments at every reset).
        preset: The preset's name.
        settings: :func:`settings_summary` of the settings in force at its end.
        ended: Why it left the running slot: ``"end"`` (its duration), ``"reset"``, ``"replaced"``.
        end_time: [s] Wall-clock time (``time.time()``) it ended.
        sim_s: [s] Simulated time it reached.
        metrics: ``controller.metrics.summarize`` of the run, as ``LiveSession.metrics`` gives it.
        record: The filled part of its record; None once dropped to bound memory.
        config: The settings in force at its end ("Use these settings", ``GET /api/runs/{run_id}/preset.yaml``);
            None for a summary made without them.
        notes: Why ``petc simulate`` of :meth:`preset_yaml` would not give its metrics exactly (retuned
            while it ran, kicked, cut short, another plant); empty: it does.
    """

    run_id: int
    preset: str
    settings: dict[str, Any]
    ended: str
    end_time: float
    sim_s: float
    metrics: dict[str, Any]
    record: RunRecord | None = field(default=None, repr=False)
    config: Preset | None = field(default=None, repr=False)
    notes: tuple[str, ...] = ()

    @property
    def record_bytes(self) -> int:
        return sum(int(a.nbytes) for a in self.record.arrays.values()) if self.record is not None else 0

    def to_json(self) -> dict[str, Any]:
        """The JSON of ``GET /api/runs`` (metrics NaN as null; the record as ``has_record``)."""
        return json_safe(
            {
                "run_id": self.run_id,
                "preset": self.preset,
                "settings": self.settings,
                "ended": self.ended,
                "end_time": self.end_time,
                "end_time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(self.end_time)),
                "sim_s": self.sim_s,
                "has_record": self.record is not None,
                "reproducible": self.config is not None and not self.notes,
                "notes": list(self.notes),
                "metrics": self.metrics,
            }
        )

    def npz_bytes(self) -> bytes:
        """The run's record as ``.npz`` (format of ``petc simulate --out``).

        Raises:
            RunNotKept: the record was dropped to bound memory.
        """
        rec = self.record
        if rec is None:
            raise RunNotKept(
                f"run {self.run_id}'s record was dropped to keep the kept records under "
                f"{MAX_RECORD_BYTES // 2**20} MB (its metrics are kept)"
            )
        return rec.npz_bytes()

    def exported_preset(self) -> Preset:
        """The run's settings as a preset to keep: its lineage in the description, every changed field named.

        A shipped name whose settings differ from the shipped file is renamed ``<name>-tuned``, so the file is
        never taken for the shipped preset. Raises :class:`RunNotKept` for a summary kept without its settings.
        """
        conf = self.config
        if conf is None:
            raise RunNotKept(f"run {self.run_id} was kept without its settings")
        data = conf.model_dump(mode="json")
        desc = derived_description(conf)
        if desc is not None and (not is_shipped(conf.name) or self.settings.get("changed")):
            data["description"] = desc
        if is_shipped(conf.name) and self.settings.get("changed"):
            data["name"] = conf.name + TUNED_SUFFIX
        return preset_from_dict(data, source=f"run {self.run_id}")

    def preset_yaml(self) -> str:
        """:meth:`exported_preset` as YAML, its first lines saying which run it is and whether
        ``petc simulate`` on it gives the run's metrics exactly (:attr:`notes` say why not)."""
        preset = self.exported_preset()
        head = [
            f"# the settings of run {self.run_id} ({self.preset}) of the live session, ended "
            f"{time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime(self.end_time))} at t = {self.sim_s:.6g} s",
        ]
        if self.notes:
            head.append("# petc simulate on this file does not give the run's metrics exactly:")
            head += [f"#   - {n}" for n in self.notes]
        else:
            head.append("# petc simulate --preset <this file> reproduces the run's metrics")
        return "\n".join(head) + "\n" + preset.to_yaml()


class RunHistory:
    """The last ``max_runs`` finished runs, newest last, and the one pinned as A (thread-safe).

    Args:
        max_runs: Runs kept.
        max_record_bytes: [bytes] Records kept together at most (the oldest dropped first, the pinned last).
    """

    def __init__(self, max_runs: int = MAX_RUNS, max_record_bytes: int = MAX_RECORD_BYTES) -> None:
        self.max_runs = max_runs
        self.max_record_bytes = max_record_bytes
        self._lock = threading.Lock()
        self._runs: deque[RunSummary] = deque()
        self._pinned: RunSummary | None = None

    def add(self, run: RunSummary) -> None:
        """Keep ``run`` (the newest); the oldest leaves past ``max_runs``, old records past the byte budget."""
        with self._lock:
            self._runs = deque(r for r in self._runs if r.run_id != run.run_id)
            self._runs.append(run)
            while len(self._runs) > self.max_runs:
                self._runs.popleft()
            self._bound_bytes()

    def _bound_bytes(self) -> None:
        kept = list(self._runs)
        if self._pinned is not None and all(r is not self._pinned for r in kept):
            kept.append(self._pinned)  # a pinned run that left the list still holds its record
        total = sum(r.record_bytes for r in kept)
        newest = self._runs[-1] if self._runs else None
        if newest is not None and newest.record_bytes > self.max_record_bytes:  # alone over the budget: not kept
            total -= newest.record_bytes
            newest.record = None
        order = [r for r in kept if r is not self._pinned] + [r for r in kept if r is self._pinned]
        for r in order:  # oldest first, the pinned last; the newest is always kept
            if total <= self.max_record_bytes:
                break
            if r.record is not None and r is not newest:
                total -= r.record_bytes
                r.record = None

    def list(self) -> list[RunSummary]:
        """The kept runs, oldest first."""
        with self._lock:
            return list(self._runs)

    def latest(self) -> RunSummary | None:
        with self._lock:
            return self._runs[-1] if self._runs else None

    def get(self, run_id: int) -> RunSummary:
        """The kept run ``run_id`` (or the pinned one, kept even after it left the list).

        Raises:
            RunNotKept: naming the ids kept.
        """
        with self._lock:
            for r in self._runs:
                if r.run_id == run_id:
                    return r
            if self._pinned is not None and self._pinned.run_id == run_id:
                return self._pinned
            ids = [r.run_id for r in self._runs]
        kept = ", ".join(map(str, ids)) if ids else "none yet (a run enters the list when it ends or is reset)"
        raise RunNotKept(f"no kept run has run_id {run_id}; kept: {kept}")

    def pin(self, run_id: int) -> RunSummary:
        """Pin the kept run ``run_id`` as A (replacing the pinned one); raises :class:`RunNotKept`."""
        run = self.get(run_id)
        with self._lock:
            self._pinned = run
        return run

    def unpin(self) -> None:
        with self._lock:
            self._pinned = None

    @property
    def pinned(self) -> RunSummary | None:
        """The run pinned as A, or None."""
        return self._pinned
