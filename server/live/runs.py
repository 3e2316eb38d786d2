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

import functools
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from server.engine.record import RunRecord, is_spilled, json_safe, release_pages
from server.schema import Preset, load_preset, shipped_dir
from server.schema.paths import leaf_values, split_path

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
    ("alpha", ("trigger", "alpha")),
    ("beta0", ("trigger", "beta0")),
    ("h", ("trigger", "h")),
)
_SKIP = ("name", "description", "paper")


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


@functools.lru_cache(maxsize=64)
def _shipped(name: str) -> dict[str, Any] | None:
    """The resolved shipped preset ``name`` (None if there is none): presets are immutable, so read once."""
    if not name or not shipped_dir().joinpath(f"{name}.yaml").is_file():
        return None
    try:
        return load_preset(name).resolved()
    except Exception:  # a shipped file that does not load: no diff, the key gains still
        return None


def _short(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list) and len(v) > 3:
        return "[" + ", ".join(_short(x) for x in v[:3]) + ", ...]"
    if isinstance(v, list):
        return "[" + ", ".join(_short(x) for x in v) + "]"
    return str(v)


def settings_summary(preset: Preset) -> dict[str, Any]:
    """What sets a run apart: ``key`` (K scale, rho, omega, alpha, beta0, h, controller), ``changed``, ``text``.

    ``changed`` maps each dotted path that differs from the shipped preset of
    the same name to ``[shipped value, run value]`` (empty when it is a user
    preset or as shipped); ``K_scale`` is K over the shipped K when every
    joint is scaled alike (None otherwise); ``text`` is one line for a list.
    """
    res = preset.resolved()
    base = _shipped(preset.name)
    key: dict[str, Any] = {}
    k_scale = None
    if base is not None:
        k0 = np.asarray(base["controller"]["K"], dtype=float)
        k1 = np.asarray(res["controller"]["K"], dtype=float)
        if k0.shape == k1.shape and np.all(k0 > 0):
            r = k1 / k0
            if np.allclose(r, r[0], rtol=1e-9):
                k_scale = float(r[0])
    key["K_scale"] = k_scale
    for name, path in _KEY_PATHS:
        v: Any = res
        for p in path:
            v = v[p]
        key[name] = v
    baseline = res.get("baseline")
    key["controller"] = baseline["kind"] if isinstance(baseline, dict) and baseline.get("kind") else "petc"
    changed: dict[str, list[Any]] = {}
    if base is not None:
        la, lb = leaf_values(base), leaf_values(res)
        for p in sorted(la.keys() | lb.keys()):
            if split_path(p)[0] in _SKIP:
                continue
            if la.get(p) != lb.get(p):
                changed[p] = [la.get(p), lb.get(p)]
    if base is None:
        text = "user preset: " + ", ".join(f"{k} {_short(v)}" for k, v in key.items() if v is not None)
    elif not changed:
        text = "as shipped"
    else:
        text = ", ".join(f"{p} {_short(a)} -> {_short(b)}" for p, (a, b) in changed.items())
    return json_safe({"key": key, "changed": changed, "text": text})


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
    """

    run_id: int
    preset: str
    settings: dict[str, Any]
    ended: str
    end_time: float
    sim_s: float
    metrics: dict[str, Any]
    record: RunRecord | None = field(default=None, repr=False)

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
