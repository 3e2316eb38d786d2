"""The live run behind the dashboard: one simulation thread, paced to the wall clock.

:class:`LiveSession` owns a :class:`server.engine.simulation.Simulation` and the only
thread that writes it. Everything else (viser callbacks, HTTP routes, the
rerun pump) talks to it through thread-safe methods that validate and queue:

- :meth:`LiveSession.patch` takes a partial nested body such as
  ``{"trigger": {"alpha": 0.05}}``, validates the whole resulting preset with
  the one schema (``server.schema``) plus the checks that depend on the
  running state (omega above the current ||xi||), and queues it. Fields under
  :data:`LIVE_PATHS` apply at the next monitoring instant (the loop only stops
  between instants); every other field is stored as pending and applies on
  reset (T, robot, reference, initial offset, grid, noise).
- :meth:`~LiveSession.pause`, :meth:`~LiveSession.resume`,
  :meth:`~LiveSession.step` (one monitoring period), :meth:`~LiveSession.reset`,
  :meth:`~LiveSession.set_speed`, :meth:`~LiveSession.kick`.

What the loop must do travels to it as a queue of typed commands
(:class:`Reset`, :class:`Step`, :class:`Kick`, :class:`ApplyLive`): the
methods above validate and append one; the loop drains the queue at the
monitoring instant it next simulates from (a reset at once) and applies the
commands in the order they came. Pause, resume and the speed are settings
the loop reads, not commands.
- :meth:`LiveSession.snapshot` returns an immutable :class:`Snapshot`; the
  record's rows below ``n_samples`` / ``n_monitor`` are final (the loop only
  appends), so readers may use them without a lock.

Each retune is logged in the record's ``param_changes`` with the full
resolved preset, so ``GET /api/run.npz`` can be checked instant by instant
against the law with the parameters in force there (``server.engine.record_check``).
"""

from __future__ import annotations

import copy
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from controller.metrics import RunningMetrics, summarize
from server.engine.record import RunRecord
from server.engine.simulation import Simulation, SimulationError
from server.live.runs import NothingPinned, RunHistory, RunNotKept, RunSummary, settings_summary, trimmed_record
from server.schema import LIVE_PATHS, Preset, PresetError, check_structure, is_live_path, preset_from_dict, read_path, set_path
from server.schema.paths import PathError, field_info
from server.studies.compare import compare_metrics

__all__ = [
    "LIVE_PATHS",
    "MAX_LIVE_SAMPLES",
    "check_live_run",
    "SPEED_MIN",
    "SPEED_MAX",
    "STEP_PERIODS_MAX",
    "KICK_MAX_S",
    "LiveSession",
    "Snapshot",
    "AppliedChange",
    "Command",
    "Reset",
    "Step",
    "Kick",
    "ApplyLive",
    "is_live_path",
    "RunNotKept",
    "RunSummary",
    "NothingPinned",
    "FieldLocked",
    "check_lock_paths",
]

log = logging.getLogger(__name__)


SPEED_MIN = 0.1
SPEED_MAX = 100.0
_TICK_S = 0.01  # [s] wall time between loop segments when paced (a change waiting starts one at once)
_MAX_CHUNK_S = 0.05  # [s] of simulated time per paced loop iteration at most
_FAST_CHUNK_S = 0.1  # [s] per iteration when unpaced: few GIL hand-overs per simulated second
_BEHIND_S = 0.25  # [s] of lag after which pacing gives up catching up
_RTF_WINDOW_S = 0.5  # [s] of wall time per real-time-factor measurement
_KICK_FRACTION = 0.25  # default kick: this share of each joint's torque limit
STEP_PERIODS_MAX = 10_000
"""Most monitoring periods one :meth:`LiveSession.step` advances."""
KICK_MAX_S = 1.0
"""[s] Longest kick (:meth:`LiveSession.kick`)."""

MAX_LIVE_SAMPLES = 1_000_000
"""Most base samples of a live run (simulation.duration / simulation.dt).

A run's record is allocated whole at a reset, about 0.65 KB a sample (plus
the reference), so this bounds a live run at about 1 GB: 100 s at dt = 0.1 ms,
1000 s at 1 ms. Without it a REST body within the schema's ranges (3600 s at
dt = 1 us) asked for terabytes. ``petc simulate`` has no such limit."""


def check_live_run(preset: Preset) -> None:
    """Refuse a preset too long to run live (:data:`MAX_LIVE_SAMPLES`).

    Raises:
        PresetError: naming ``simulation.duration`` and the longest allowed at its dt.
    """
    dt, duration = preset.simulation.dt, preset.simulation.duration
    samples = int(round(duration / dt))
    if samples <= MAX_LIVE_SAMPLES:
        return
    line = (
        f"simulation.duration = {duration:g}: with simulation.dt = {dt:g} s the run has {samples:,} samples, "
        f"and a live run holds at most MAX_LIVE_SAMPLES = {MAX_LIVE_SAMPLES:,} (about 1 GB of record); "
        f"allowed: (0, {MAX_LIVE_SAMPLES * dt:g}] s at this dt (petc simulate runs longer ones)"
    )
    raise PresetError.one(line)


@dataclass(frozen=True)
class AppliedChange:
    """A retune as the loop applied it (for the latency benchmark and the API).

    Attributes:
        version: The settings version it came from.
        mon_index: The first monitoring row that used it.
        t: [s] Simulated time of that instant.
        requested_wall: [s] ``time.perf_counter()`` when it was accepted.
        applied_wall: [s] ``time.perf_counter()`` after the segment that began
            with that instant was computed.
    """

    version: int
    mon_index: int
    t: float
    requested_wall: float
    applied_wall: float


@dataclass(frozen=True)
class Reset:
    """Start the run again from t = 0 with the configured settings.

    It supersedes the commands queued before it: their steps and kick belong
    to the run it ends, and the configured settings include their live changes.
    """


@dataclass(frozen=True)
class Step:
    """Advance ``periods`` monitoring periods while paused (steps queued one after another add up)."""

    periods: int


@dataclass(frozen=True)
class Kick:
    """A torque impulse added to the disturbance.

    Attributes:
        tau: [N m] Per joint.
        duration_s: [s] How long it lasts (rounded to whole samples, at least one).
    """

    tau: tuple[float, ...]
    duration_s: float


@dataclass(frozen=True)
class ApplyLive:
    """Run on with ``preset``'s live sections from the instant the loop next simulates from.

    Attributes:
        preset: The settings in force after it (the running ones with the live fields changed).
        version: The settings version it came from.
        requested_wall: [s] ``time.perf_counter()`` when it was accepted.
    """

    preset: Preset
    version: int
    requested_wall: float


Command = Reset | Step | Kick | ApplyLive
"""A request to the simulation loop (:meth:`LiveSession.queued_commands`)."""


@dataclass(frozen=True)
class Snapshot:
    """The live run at the end of the loop's last segment (immutable; arrays are copies).

    Attributes:
        run_id: Increments at every reset.
        version: Increments at every accepted settings change.
        t: [s] Simulated time of the next sample.
        q, dq, q_ref, dq_ref: [rad], [rad/s] Latest sample, shape (n,).
        record: The run's record; rows below ``n_samples`` / ``n_monitor`` are final.
        n_samples, n_monitor: Filled rows.
        events: Events (transmissions) so far in this run.
        last_event_t: [s] Time of the last event (nan before the first).
        xi_norm: ||xi|| at the last monitoring instant.
        preset: The settings in force.
        configured: The settings as the user set them (incl. pending reset-only changes).
        pending_reset: Dotted paths whose change waits for a reset.
        paused, speed, rtf, done: Loop state; ``speed`` is the target
            real-time factor (inf: as fast as possible), ``rtf`` the achieved one.
        joint_names: Joint names, base to flange.
        message: The last problem the loop met (empty if none).
        loop_runs: A finished run starts again (True) or holds at its end (False).
    """

    run_id: int
    version: int
    t: float
    q: np.ndarray
    dq: np.ndarray
    q_ref: np.ndarray
    dq_ref: np.ndarray
    record: RunRecord
    n_samples: int
    n_monitor: int
    events: int
    last_event_t: float
    xi_norm: float
    preset: Preset
    configured: Preset
    pending_reset: tuple[str, ...]
    paused: bool
    speed: float
    rtf: float
    done: bool
    joint_names: tuple[str, ...]
    message: str = ""
    loop_runs: bool = False

    @property
    def qpos_ref(self) -> np.ndarray:
        """The reference posture (for the ghost arm); same as ``q_ref``."""
        return self.q_ref

    def view(self) -> dict[str, np.ndarray]:
        """The filled part of every record array (no copy)."""
        a = self.record.arrays
        out = {}
        for k, v in a.items():
            out[k] = v[: self.n_monitor] if k in _MONITOR_KEYS else v[: self.n_samples]
        return out


class FieldLocked(PresetError):
    """A change of a setting the instructor locked (REST: 403)."""


def check_lock_paths(paths: Sequence[str]) -> None:
    """Raise a ``PresetError`` naming each of ``paths`` that is not a field or section of the preset schema."""
    bad = []
    for p in paths:
        try:
            field_info(p)
        except (KeyError, PathError, TypeError, AttributeError):
            bad.append(p)
    if bad:
        raise PresetError.one(f"locks: {', '.join(map(repr, bad))}: not a field of the schema (e.g. 'trigger.alpha')")


_MONITOR_KEYS = frozenset(("mon_idx", "u_c", "chi", "event", "xi", "psi_lo", "psi_hi"))


def _metrics_of(
    sim: Simulation, view: Mapping[str, np.ndarray], n_monitor: int, t: float, running: RunningMetrics | None = None
) -> dict[str, Any]:
    """The metrics of ``sim``'s run over ``view`` (its first ``n_monitor`` instants), as :meth:`LiveSession.metrics` gives them.

    ``running``: the run's :class:`RunningMetrics`, fed with the rows added since it was last (None: all rows afresh).
    """
    retunes = [(j, p) for j, p in list(sim.retunes) if j <= n_monitor]
    if running is None:
        m = summarize(view, sim.params0, changes=retunes)
    else:
        m = running.feed(view, retunes).result()
    m["evaluated_with"] = "the limits and omega in force at each instant"
    m["actuator_clips"] = int(sim.plant.clips)
    m["sim_s"] = t
    m["engine"] = sim.engine
    m["retunes"] = len(sim.record.param_changes)
    return m


def _merge(base: dict[str, Any], body: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` with ``body`` merged in, section by section (a new ``kind`` of reference or baseline replaces the section)."""
    out = copy.deepcopy(base)
    for k, v in body.items():
        cur = out.get(k)
        if isinstance(v, Mapping) and isinstance(cur, dict):
            if "kind" in v and v["kind"] != cur.get("kind"):  # another reference or baseline kind: a new section
                out[k] = dict(v)
            else:
                out[k] = _merge(cur, v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _leaves(d: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(d, Mapping):
        out: dict[str, Any] = {}
        for k, v in d.items():
            out.update(_leaves(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    return {prefix: d}


def _shown_change(configured: Preset, path: str) -> str:
    """``path = value`` in a few characters (a long list is cut; a field the change removed, such as a
    constant of another comparison controller, reads ``removed``)."""
    try:
        v = read_path(configured, path)
    except (AttributeError, KeyError, IndexError, PathError):
        return f"{path} removed"
    text = v.model_dump_json() if hasattr(v, "model_dump_json") else str(v)
    return f"{path} = {text if len(text) <= 40 else text[:37] + '...'}"


def _changed_paths(a: Preset, b: Preset) -> list[str]:
    la, lb = _leaves(a.resolved()), _leaves(b.resolved())
    return sorted(k for k in la.keys() | lb.keys() if la.get(k) != lb.get(k))


class LiveSession:
    """A run simulated live, paced to the wall clock, retuned while it runs.

    Args:
        preset: The settings to start with.
        engine: The :class:`~server.engine.simulation.Simulation` engine.
        speed: Target real-time factor, in [:data:`SPEED_MIN`, :data:`SPEED_MAX`] or ``math.inf``.
        loop_runs: At the end of a run start a new one (True) or hold it, paused
            at its end with its metrics (False, the default); :meth:`set_loop_runs` changes it live.
        paused: Start paused.
        tick_s: [s] Wall time between the loop's segments when paced (a change
            that waits starts one at once). Each segment costs a snapshot, so
            many sessions side by side (classroom mode) take a longer tick.

    The simulation thread (:meth:`start`) is the only writer of the run; all
    methods are thread-safe and return quickly (a reset is done by the thread).
    """

    def __init__(
        self,
        preset: Preset,
        *,
        engine: str = "auto",
        speed: float = 1.0,
        loop_runs: bool = False,
        paused: bool = False,
        tick_s: float = _TICK_S,
    ) -> None:
        self._check_speed(speed)
        if not 0.001 <= tick_s <= _MAX_CHUNK_S:
            raise ValueError(f"tick_s must be in [0.001, {_MAX_CHUNK_S}] s, not {tick_s}")
        self._tick_s = float(tick_s)
        check_live_run(preset)
        self.engine = engine
        self._loop_runs = bool(loop_runs)
        self._lock = threading.RLock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._sim = Simulation(preset, engine=engine)
        self._running: Preset = preset
        self._configured: Preset = preset
        self._commands: deque[Command] = deque()  # to the loop, oldest first (lock held)
        # The loop's own state (only the simulation thread touches it):
        self._steps = 0  # monitoring periods still to step
        self._kick: tuple[np.ndarray, int] | None = None  # (torque, samples left)
        self._applied: tuple[ApplyLive, int] | None = None  # retuned at monitoring row j, logged after the segment
        self._paused = paused
        self._speed = float(speed)
        self._rtf = 0.0
        self._version = 0
        self._run_id = 0
        self._message = ""
        self.changes: list[AppliedChange] = []
        self._metrics_cache: tuple[tuple[int, int], float, dict[str, Any]] | None = None
        self._metrics_lock = threading.Lock()
        self._running_metrics: tuple[int, RunningMetrics] | None = None  # (run id, its metrics fed so far)
        self._mon_seen = 0
        self._events = 0
        self._last_event_t = math.nan
        self._pending_reset_paths: tuple[str, ...] = ()
        self.runs = RunHistory()
        """The last finished runs (:mod:`server.live.runs`) and the one pinned as A."""
        self._locks: frozenset[str] = frozenset()  # dotted paths nobody but the instructor may change
        self.last_change: tuple[float, str] | None = None
        """(``time.time()``, what) of the last accepted change of the settings, or None."""
        self._archived = -1  # the run id last put in :attr:`runs`
        self._held = False  # the run ended and holds (paused by its end, not by the user)
        self._snapshot = self._make_snapshot()

    # -- lifecycle ----------------------------------------------------------

    def start(self) -> None:
        """Start the simulation thread (idempotent)."""
        with self._lock:
            if self._thread is not None:
                return
            self._thread = threading.Thread(target=self._loop, name="petc-sim", daemon=True)
            self._thread.start()

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the simulation thread and wait for it."""
        self._stop.set()
        self._wake.set()
        t = self._thread
        if t is not None:
            t.join(timeout)
        self._thread = None

    def __enter__(self) -> LiveSession:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- reads --------------------------------------------------------------

    def snapshot(self) -> Snapshot:
        """The run as of the loop's last segment."""
        return self._snapshot

    def queued_commands(self) -> tuple[Command, ...]:
        """The commands waiting for the loop, oldest first."""
        with self._lock:
            return tuple(self._commands)

    @property
    def plant_model(self) -> mujoco.MjModel:
        """The current run's MuJoCo model (a new object after a reset to another plant)."""
        return self._sim.plant.model

    @property
    def simulation(self) -> Simulation:
        """The current run (read it only through :meth:`snapshot` from other threads)."""
        return self._sim

    def _snapshot_and_run(self) -> tuple[Snapshot, Simulation]:
        """The snapshot and the run it is of (read without the loop's lock: after a reset,
        the new run's snapshot follows at once, so a mismatch is waited out)."""
        snap, sim = self._snapshot, self._sim
        for _ in range(1000):
            if sim.record is snap.record:
                break
            time.sleep(0.001)
            snap, sim = self._snapshot, self._sim
        return snap, sim

    def metrics(self, max_age_s: float = 0.25) -> dict[str, Any]:
        """:func:`controller.metrics.summarize` of the run so far, cached for ``max_age_s``.

        Computed outside the loop's lock from a snapshot (the loop does not
        wait for it), with the parameters in force now; incrementally
        (:class:`controller.metrics.RunningMetrics`: each call reads only
        the rows added since the last), so a long run costs no more per
        refresh than a short one.
        """
        with self._metrics_lock:
            snap, sim = self._snapshot_and_run()
            now = time.perf_counter()
            c = self._metrics_cache
            if c is not None and c[0] == (snap.run_id, snap.n_samples):
                return c[2]
            if c is not None and c[0][0] == snap.run_id and now - c[1] < max_age_s:
                return c[2]
            r = self._running_metrics
            if r is None or r[0] != snap.run_id:
                r = self._running_metrics = (snap.run_id, RunningMetrics(sim.params0))
            m = _metrics_of(sim, snap.view(), snap.n_monitor, snap.t, running=r[1])
            self._metrics_cache = ((snap.run_id, snap.n_samples), now, m)
            return m

    # -- finished runs (A/B) ---------------------------------------------------

    def pin(self, run_id: int) -> RunSummary:
        """Pin the kept run ``run_id`` as A (:attr:`runs`).

        Raises:
            RunNotKept: no kept run has that id (the message lists the kept ones).
        """
        if isinstance(run_id, bool) or not isinstance(run_id, int):
            raise RunNotKept(f"run_id = {run_id!r} must be a whole number (a run_id of GET /api/runs)")
        run = self.runs.pin(run_id)
        self._bump()
        return run

    def unpin(self) -> None:
        """Pin no run as A."""
        self.runs.unpin()
        self._bump()

    def pinned(self) -> RunSummary | None:
        """The run pinned as A (its summary, metrics and record), or None."""
        return self.runs.pinned

    def pinned_record(self) -> RunRecord | None:
        """The record of the run pinned as A (filled part only: ``arrays["t"]``, ``q``, ...), or None.

        For A's ghost arm and traces: the row of A at sim time t is
        ``min(round(t / dt), n_samples - 1)``; the arrays are never written again.
        """
        run = self.runs.pinned
        return run.record if run is not None else None

    def run_b(self) -> tuple[dict[str, Any], str, int, str] | None:
        """(metrics, preset name, run id, which) of B: the running run if it has samples, else the last finished.

        ``which`` is ``"running"`` or ``"last finished"``; None when there is neither.
        """
        snap = self._snapshot
        if snap.n_samples > 0 and snap.run_id != self._archived:
            return self.metrics(), snap.preset.name, snap.run_id, "running"
        last = self.runs.latest()
        if last is None:
            return None
        return last.metrics, last.preset, last.run_id, "last finished"

    def compare(self) -> dict[str, Any]:
        """The A/B table: the pinned run (A) against B (:meth:`run_b`), one row per metric (``compare_metrics``).

        Raises:
            NothingPinned: no run is pinned as A (pin one with :meth:`pin`).
        """
        a = self.runs.pinned
        if a is None:
            raise NothingPinned(
                "no run is pinned as A: pin a kept run first (POST /api/runs/{run_id}/pin, or the Runs tab's Pin as A); "
                "GET /api/runs lists them"
            )
        b = self.run_b()
        if b is None:  # A is a kept run, so there is always a last finished one
            b = (a.metrics, a.preset, a.run_id, "last finished")
        m_b, preset_b, id_b, which = b
        return {
            "a": {"run_id": a.run_id, "preset": a.preset, "settings": a.settings},
            "b": {"run_id": id_b, "preset": preset_b, "which": which},
            "same_run": id_b == a.run_id,
            "rows": compare_metrics(a.metrics, m_b),
        }

    def _bump(self) -> None:
        with self._lock:
            self._version += 1
            self._refresh_snapshot()

    def _archive(self, sim: Simulation, preset: Preset, ended: str) -> None:
        """Keep ``sim``'s run in :attr:`runs` (once per run id; not a run without samples). Simulation thread."""
        run_id = self._run_id
        rec = sim.record
        if run_id == self._archived or rec.n_samples == 0:
            return
        try:
            m = _metrics_of(sim, rec.view(), rec.n_monitor, sim.k * sim.dt)
            summary = RunSummary(
                run_id=run_id,
                preset=preset.name,
                settings=settings_summary(preset),
                ended=ended,
                end_time=time.time(),
                sim_s=sim.k * sim.dt,
                metrics=m,
                record=trimmed_record(rec),
            )
        except Exception:  # keeping a finished run must never stop the loop
            log.exception("keeping run %d in the run list failed", run_id)
            return
        self._archived = run_id
        self.runs.add(summary)

    def export_npz(self) -> bytes:
        """The current run's record as ``.npz`` bytes (format of ``petc simulate --out``)."""
        with self._lock:
            rec = self._sim.record
            copy_ = RunRecord(
                arrays={k: v.copy() for k, v in rec.view().items()},
                params=rec.params,
                n_samples=rec.n_samples,
                n_monitor=rec.n_monitor,
                param_changes=list(rec.param_changes),
            )
        return copy_.npz_bytes()

    @property
    def configured(self) -> Preset:
        """The configured settings (what the next reset runs; live changes included)."""
        return self._configured

    def export_yaml(self) -> str:
        """The configured settings as preset YAML (import it to run the same again)."""
        return self._configured.to_yaml()

    @property
    def loop_runs(self) -> bool:
        """A finished run starts again (True) or holds at its end, paused, metrics kept (False)."""
        return self._loop_runs

    @loop_runs.setter
    def loop_runs(self, on: bool) -> None:
        self.set_loop_runs(on)

    # -- commands -----------------------------------------------------------

    def set_loop_runs(self, on: bool) -> None:
        """Loop runs (a finished run starts again) or hold each at its end (paused, metrics kept).

        Turned on while a run holds at its end (paused by its end, not by the user), the next run starts at once.

        Raises:
            ValueError: ``on`` is not a bool.
        """
        if not isinstance(on, bool):
            raise ValueError(f"loop = {on!r} must be true or false")
        with self._lock:
            self._loop_runs = on
            if on and self._sim.done and self._held:
                self._paused = False  # the loop starts the next run
            self._version += 1
            self._refresh_snapshot()
        self._wake.set()

    def patch(self, body: Mapping[str, Any], *, override_locks: bool = False) -> Snapshot:
        """Change settings with a partial nested body, e.g. ``{"trigger": {"alpha": 0.05}}``.

        The merged settings are validated whole; fields under
        :data:`LIVE_PATHS` apply at the next monitoring instant, the others
        on reset. On any problem nothing changes.

        Args:
            body: The partial settings.
            override_locks: Change locked fields too (the instructor's broadcast; :meth:`set_locks`).

        Raises:
            FieldLocked: the body would change a locked field (nothing changes).
            PresetError: naming each bad field and what is allowed.
        """
        if not isinstance(body, Mapping):
            raise PresetError(
                f"the body must be a mapping of sections, e.g. {{'trigger': {{'alpha': 0.05}}}}, got {type(body).__name__}"
            )
        check_structure(body, "patch")  # before any copy: a hostile body must not exhaust the stack
        with self._lock:
            configured = preset_from_dict(_merge(self._configured.model_dump(mode="json"), body), source="patch")
            if not override_locks:
                self._check_locks(configured)
            check_live_run(configured)
            self._accept(configured)
            return self._snapshot

    # -- locks (classroom) ----------------------------------------------------------

    @property
    def locks(self) -> frozenset[str]:
        """The dotted paths of the settings locked against :meth:`patch` and :meth:`load` (empty: none)."""
        return self._locks

    def set_locks(self, paths: Sequence[str]) -> None:
        """Lock these settings (dotted paths of the schema, e.g. ``"trigger.alpha"``, or a whole section) for
        everyone but a caller passing ``override_locks``; an empty list unlocks all.

        Raises:
            PresetError: a path that is not a field or section of the schema (nothing changes).
        """
        check_lock_paths(paths)
        with self._lock:
            self._locks = frozenset(paths)
            self._version += 1
            self._refresh_snapshot()

    def _check_locks(self, configured: Preset) -> None:
        """Raise :class:`FieldLocked` if ``configured`` differs from the configured settings at a locked path (lock held)."""
        changed = sorted(p for p in self._locks if read_path(configured, p) != read_path(self._configured, p))
        if changed:
            raise FieldLocked.one(
                f"{', '.join(changed)}: locked by the instructor during this exercise; nothing changed"
                + (f" (locked: {', '.join(sorted(self._locks))})" if set(changed) != self._locks else "")
            )

    def load(self, preset: Preset, *, override_locks: bool = False) -> None:
        """Replace all settings with ``preset`` and reset.

        Raises:
            FieldLocked: the preset differs from the settings at a locked path (``override_locks``: allowed).
            PresetError: the run would be too long to hold live (:data:`MAX_LIVE_SAMPLES`).
        """
        check_live_run(preset)
        with self._lock:
            if not override_locks:
                self._check_locks(preset)
            self._configured = preset
            self._drop(ApplyLive)  # the reset runs the new settings whole
            self._version += 1
            self._queue_reset()
            self._update_pending_reset()
            self._refresh_snapshot()
        self._wake.set()

    def load_and_pin(self, preset: Preset, *, timeout_s: float = 5.0) -> int | None:
        """:meth:`load` ``preset`` as a new run and pin the run it replaces as A (the A/B view).

        Returns the pinned run's id; None when the replaced run had no samples
        (nothing to keep) or was not kept within ``timeout_s`` (the loop keeps
        it at the reset it runs).

        Raises:
            As :meth:`load`.
        """
        snap = self.snapshot()
        rid = snap.run_id if snap.n_samples > 0 else None
        self.load(preset)
        if rid is None:
            return None
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self.pin(rid)
                return rid
            except RunNotKept:
                if time.monotonic() > deadline:
                    log.warning("run %d was not kept within %.1f s of a load: not pinned", rid, timeout_s)
                    return None
                time.sleep(0.02)

    def reset(self) -> None:
        """Start the run again from t = 0 with the configured settings (done by the loop).

        The run it ends enters :attr:`runs` if it has samples. A run that held
        at its end runs on after the reset; one the user paused stays paused.
        """
        with self._lock:
            self._queue_reset()
        self._wake.set()

    def pause(self) -> None:
        with self._lock:
            self._held = False
            self._paused = True
            self._version += 1
            self._refresh_snapshot()

    def resume(self) -> None:
        """Run on, paced at the target speed; a run that ended and holds starts again (a reset)."""
        with self._lock:
            if self._sim.done:
                self._queue_reset()
            self._paused = False
            self._version += 1
            self._refresh_snapshot()
        self._wake.set()

    def step(self, periods: int = 1) -> None:
        """While paused, advance ``periods`` monitoring periods (pauses if running)."""
        if not (isinstance(periods, int) and 1 <= periods <= STEP_PERIODS_MAX):
            raise ValueError(f"periods = {periods!r} must be a whole number in [1, {STEP_PERIODS_MAX}]")
        with self._lock:
            self._paused = True
            self._commands.append(Step(periods))
        self._wake.set()

    def set_speed(self, speed: float) -> None:
        """Target real-time factor: [0.1, 100], or ``math.inf`` for as fast as possible."""
        self._check_speed(speed)
        with self._lock:
            self._speed = float(speed)
            self._version += 1
            self._refresh_snapshot()
        self._wake.set()

    def kick(self, torque: Sequence[float] | None = None, duration_s: float = 0.05) -> None:
        """Add a short torque impulse to the disturbance.

        Args:
            torque: [N m] Per joint; None: a quarter of each joint's torque
                limit, alternating in sign from joint to joint.
            duration_s: [s] In (0, 1].
        """
        sim = self._sim
        n = sim.n
        if torque is None:
            sign = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
            tau = _KICK_FRACTION * sim.plant.torque_hi * sign
        else:
            tau = np.asarray(torque, dtype=float)
            if tau.shape != (n,) or not np.all(np.isfinite(tau)):
                raise ValueError(f"kick torque must be {n} finite numbers [N m], got {list(np.ravel(tau))}")
            lim = np.maximum(np.abs(sim.plant.torque_lo), np.abs(sim.plant.torque_hi))
            if np.any(np.abs(tau) > lim):
                raise ValueError(f"kick torque must stay within the torque limits ±{lim.tolist()} N m")
        if not (isinstance(duration_s, (int, float)) and 0 < duration_s <= KICK_MAX_S):
            raise ValueError(f"kick duration_s = {duration_s!r} must be in (0, {KICK_MAX_S:g}] s")
        with self._lock:
            self._commands.append(Kick(tuple(float(x) for x in tau), float(duration_s)))
        self._wake.set()

    # -- internals (lock held) ------------------------------------------------

    @staticmethod
    def _check_speed(speed: float) -> None:
        if isinstance(speed, bool) or not isinstance(speed, (int, float)) or math.isnan(speed):
            raise ValueError(f"speed = {speed!r} must be a number in [{SPEED_MIN}, {SPEED_MAX}] or inf")
        if not (math.isinf(speed) and speed > 0) and not SPEED_MIN <= speed <= SPEED_MAX:
            raise ValueError(f"speed = {speed!r} must be in [{SPEED_MIN}, {SPEED_MAX}] (real-time factor) or inf")

    def _accept(self, configured: Preset) -> None:
        changed = _changed_paths(self._configured, configured)
        live = [p for p in changed if is_live_path(p)]
        if live:
            base = self._pending_live or self._running
            merged = base.model_dump(mode="json")
            new = configured.model_dump(mode="json")
            for path in LIVE_PATHS:  # the live fields from the new settings, the rest as running
                set_path(merged, path, read_path(new, path))
            running = preset_from_dict(merged, source="patch")
            xi_norm = self._snapshot.xi_norm
            omega = running.controller.omega
            # Only a change of omega is checked: other changes must not be refused
            # because the run already breached the barrier.
            omega_changed = omega != base.controller.omega
            if omega_changed and not self._snapshot.done and self._sim.k > 0 and omega <= xi_norm:
                raise PresetError(
                    f"controller.omega = {omega:g} must exceed the current ||xi|| = {xi_norm:.4g} "
                    f"(the barrier of eq:petc_control_policy); the loop runs on with omega = "
                    f"{self._running.controller.omega:g}",
                    problems=[f"controller.omega = {omega:g}: allowed: > current ||xi|| = {xi_norm:.4g}"],
                )
            since = time.perf_counter()
        self._configured = configured
        self._version += 1
        if changed:
            shown = ", ".join(_shown_change(configured, p) for p in changed[:3])
            self.last_change = (time.time(), shown + (f" (+{len(changed) - 3} more)" if len(changed) > 3 else ""))
        if live:
            self._drop(ApplyLive)  # the new one holds its changes too (it was built on it)
            self._commands.append(ApplyLive(running, self._version, since))
        self._update_pending_reset()
        self._refresh_snapshot()
        self._wake.set()

    @property
    def _pending_live(self) -> Preset | None:
        """The settings the queued :class:`ApplyLive` puts in force (None if none): the base of the next live change."""
        return next((c.preset for c in reversed(self._commands) if isinstance(c, ApplyLive)), None)

    def _queue_reset(self) -> None:
        """Queue a :class:`Reset` (one right after another would build the same run again: not queued)."""
        if not (self._commands and isinstance(self._commands[-1], Reset)):
            self._commands.append(Reset())

    def _drop(self, kind: type) -> None:
        """Take the queued commands of ``kind`` out of the queue."""
        if any(isinstance(c, kind) for c in self._commands):
            self._commands = deque(c for c in self._commands if not isinstance(c, kind))

    def _update_pending_reset(self) -> None:
        base = self._pending_live or self._running
        self._pending_reset_paths = tuple(p for p in _changed_paths(base, self._configured) if not is_live_path(p))

    def _make_snapshot(self) -> Snapshot:
        sim = self._sim
        rec = sim.record
        ns, nm = rec.n_samples, rec.n_monitor
        a = rec.arrays
        k = min(sim.k, sim.n_samples - 1)
        m0 = self._mon_seen if self._mon_seen <= nm else 0
        if m0 == 0:
            self._events, self._last_event_t = 0, math.nan
        if nm > m0:  # only the new rows: the snapshot is taken after every segment
            idx = np.flatnonzero(a["event"][m0:nm])
            self._events += int(idx.size)
            if idx.size:
                self._last_event_t = float(a["t"][a["mon_idx"][m0 + idx[-1]]])
        self._mon_seen = nm
        events, last_ev = self._events, self._last_event_t
        xi_norm = float(np.linalg.norm(a["xi"][nm - 1])) if nm else 0.0
        return Snapshot(
            run_id=self._run_id,
            version=self._version,
            t=sim.k * sim.dt,
            q=sim.plant.q,
            dq=sim.plant.dq,
            q_ref=sim.q_ref[k].copy(),
            dq_ref=sim.dq_ref[k].copy(),
            record=rec,
            n_samples=ns,
            n_monitor=nm,
            events=events,
            last_event_t=last_ev,
            xi_norm=xi_norm,
            preset=self._running,
            configured=self._configured,
            pending_reset=self._pending_reset_paths,
            paused=self._paused,
            speed=self._speed,
            rtf=self._rtf,
            done=sim.done,
            joint_names=tuple(sim.plant.joint_names),
            message=self._message,
            loop_runs=self._loop_runs,
        )

    def _refresh_snapshot(self) -> None:
        self._snapshot = self._make_snapshot()

    # -- the loop (simulation thread) ----------------------------------------

    def _apply_commands(self) -> bool:
        """Take the queued commands and apply them in order, at the instant the loop is at.

        A :class:`Step` adds to the periods still to step, a :class:`Kick`
        starts (replacing one under way), an :class:`ApplyLive` retunes the
        run from this instant (it waits for the next one if the run is not at
        an instant), a :class:`Reset` builds the new run. A live change
        queued after a reset that was built is in the new run's settings
        already (the reset reads the configured ones). Commands that come
        in meanwhile wait for the next instant. Returns whether a reset was
        among them (the caller then begins its iteration again).
        """
        with self._lock:
            batch, self._commands = list(self._commands), deque()
        met_reset = built = False
        kept: ApplyLive | None = None
        for cmd in batch:
            if isinstance(cmd, Reset):  # outside the lock: building a run takes a while
                met_reset = True
                if self._do_reset():
                    built, kept = True, None
                continue
            with self._lock:
                if isinstance(cmd, Step):
                    self._steps += cmd.periods
                elif isinstance(cmd, Kick):
                    self._kick = (np.asarray(cmd.tau, dtype=float), max(1, int(round(cmd.duration_s / self._sim.dt))))
                elif not built:
                    kept = self._retune(cmd)
        if kept is not None:
            with self._lock:
                if self._pending_live is None:  # else a newer one, built on it, came in
                    self._commands.appendleft(kept)
        return met_reset

    def _retune(self, cmd: ApplyLive) -> ApplyLive | None:
        """Put ``cmd`` in force from this instant (lock held); returns it back if the run is not at an instant."""
        sim = self._sim
        if not sim.at_instant:
            return cmd
        try:
            j = sim.retune(cmd.preset)
        except ValueError as e:  # cannot happen with a validated preset; keep running
            self._message = f"retune refused: {e}"
            log.warning("retune refused: %s", e)
            return None
        self._running = cmd.preset
        self._applied = (cmd, j)
        return None

    def _drop_steps(self) -> None:
        """Forget the periods still to step, queued ones included."""
        with self._lock:
            self._steps = 0
            self._drop(Step)

    def _do_reset(self) -> bool:
        """Start a new run with the configured settings; returns whether it was built."""
        with self._lock:
            preset = self._configured
        try:
            sim = Simulation(preset, engine=self.engine)
        except Exception as e:  # a bad run (or a bug) must not end the previous one
            with self._lock:
                self._message = f"reset failed, the previous run goes on: {e}"
                self._paused = True
                self._refresh_snapshot()
            if isinstance(e, (SimulationError, ValueError)):
                log.warning("reset failed: %s", e)
            else:
                log.exception("reset failed")
            return False
        old = self._sim
        self._archive(old, self._running, "end" if old.done else ("replaced" if preset.name != self._running.name else "reset"))
        with self._lock:
            self._sim = sim
            self._running = preset
            # A queued live change was built on the previous run's settings; the new run has the
            # configured ones. One accepted while the run was built is not in it: build again.
            self._drop(ApplyLive)
            rebuild = self._configured is not preset and not any(isinstance(c, Reset) for c in self._commands)
            if rebuild and any(is_live_path(p) for p in _changed_paths(preset, self._configured)):
                self._commands.appendleft(Reset())
            self._steps = 0
            self._kick = None
            self._applied = None
            if self._held:  # the run held at its end: the new one runs
                self._held, self._paused = False, False
            self._run_id += 1
            self._version += 1
            self._message = ""
            self._metrics_cache = None
            self._mon_seen = 0
            self._update_pending_reset()
            self._refresh_snapshot()
        return True

    def _loop(self) -> None:
        """The simulation thread: :meth:`_run`, restarted paused after an unexpected error.

        An error that escaped would end the thread while the page and the API
        went on showing a run that never moves; instead it is logged, shown
        in ``message``, and the run pauses (resume or reset goes on).
        """
        while not self._stop.is_set():
            try:
                self._run()
            except Exception as e:
                log.exception("simulation loop: unexpected error; the run is paused")
                with self._lock:
                    self._message = f"internal error, the run is paused: {type(e).__name__}: {e}"
                    self._paused = True
                    self._drop_steps()
                    self._applied = None
                    self._refresh_snapshot()
                self._stop.wait(0.2)  # an error that repeats does not spin

    def _run(self) -> None:
        anchor_wall = time.perf_counter()
        anchor_t = self._sim.k * self._sim.dt
        # The achieved real-time factor: simulated seconds over wall seconds in a window of
        # _RTF_WINDOW_S. The window runs on across resets (runs shorter than it would
        # otherwise never complete one), and restarts at a pause or a change of speed.
        win_wall, win_sim = anchor_wall, 0.0
        last_speed = self._speed
        while not self._stop.is_set():
            with self._lock:
                queued = tuple(self._commands)
                paused, speed = self._paused, self._speed
            if any(isinstance(c, Reset) for c in queued):
                self._apply_commands()
                anchor_wall, anchor_t = time.perf_counter(), self._sim.k * self._sim.dt
                continue
            sim = self._sim
            steps = self._steps + sum(c.periods for c in queued if isinstance(c, Step))
            if sim.done:
                if self._loop_runs and not paused:
                    self._archive(sim, self._running, "end")
                    self.reset()
                    continue
                # The loop toggle is read under the lock, not from the top of the iteration: turned on
                # meanwhile (set_loop_runs unpauses a held run), the next iteration starts the next run.
                if self._archived != self._run_id:  # just ended: hold first, then keep it in the list
                    with self._lock:
                        if not self._loop_runs:
                            if not self._paused:
                                self._held = True  # paused by the end, not by the user: a reset or resume runs on
                                self._version += 1  # the page shows the new state (Resume)
                            self._paused = True
                        self._drop_steps()
                        self._rtf = 0.0
                        self._refresh_snapshot()
                    self._archive(sim, self._running, "end")
                    if self._archived != self._run_id:  # keeping it failed (logged): do not try every 0.1 s
                        self._archived = self._run_id
                with self._lock:
                    if not self._loop_runs:
                        self._paused = True
                    self._drop_steps()
                    self._rtf = 0.0
                    self._refresh_snapshot()
                self._wake.wait(0.1)
                self._wake.clear()
                continue
            now = time.perf_counter()
            if paused and steps == 0:  # the queued commands wait for the next step or the resume
                if self._rtf != 0.0:
                    with self._lock:
                        self._rtf = 0.0
                        self._refresh_snapshot()
                self._wake.wait(0.1)
                self._wake.clear()
                anchor_wall, anchor_t = time.perf_counter(), sim.k * sim.dt
                win_wall, win_sim = anchor_wall, 0.0
                continue
            t_sim = sim.k * sim.dt
            if speed != last_speed:  # pace (and measure) the new speed from here, not from the start
                anchor_wall, anchor_t, last_speed = now, t_sim, speed
                win_wall, win_sim = now, 0.0
            if steps:
                n = 0  # one monitoring period, below
            elif math.isinf(speed):
                n = int(round(_FAST_CHUNK_S / sim.dt))
            else:
                due = anchor_t + speed * (now - anchor_wall)
                lag = due - t_sim
                if lag > _BEHIND_S * max(speed, 1.0):  # too slow to keep up: stop trying to catch up
                    anchor_wall, anchor_t = now, t_sim
                    lag = 0.0
                # Simulate in chunks of about tick_s of wall time (fewer, larger
                # segments cost less), but at once when a command waits (a retune, a kick).
                urgent = bool(queued)
                if lag < sim.dt * sim.steps_per_monitor or (lag < self._tick_s * speed and not urgent):
                    self._wake.wait(max(self._tick_s - lag / speed, 0.0005))
                    self._wake.clear()
                    continue
                n = int(min(lag, _MAX_CHUNK_S * max(speed, 1.0)) / sim.dt)
            if self._apply_commands():  # a reset came in meanwhile: begin again with the new run
                anchor_wall, anchor_t = time.perf_counter(), self._sim.k * self._sim.dt
                continue
            one_period = self._steps > 0
            k0 = sim.k
            self._segment(n, one_period=one_period)
            win_sim += (sim.k - k0) * sim.dt
            if one_period:
                self._steps = max(0, self._steps - 1)
            now = time.perf_counter()
            if now - win_wall >= _RTF_WINDOW_S:
                with self._lock:
                    self._rtf = win_sim / (now - win_wall)
                win_wall, win_sim = now, 0.0

    def _segment(self, n: int, *, one_period: bool) -> None:
        """Simulate one segment from the instant the loop is at (its commands already applied)."""
        sim = self._sim
        n = sim.steps_to_instant(n if not one_period else 1)
        kick = self._kick
        if kick is not None:
            tau, left = kick
            n = min(n, sim.steps_to_instant(left)) if left > 0 else n
            sim.plant.set_disturbance(self._running.resolved()["disturbance"]["d"], tau)
        try:
            with self._lock:
                sim.advance(n)
        except SimulationError as e:
            with self._lock:
                self._message = str(e)
                self._paused = True
                self._applied = None
                self._refresh_snapshot()
            log.warning("%s", e)
            return
        with self._lock:
            if kick is not None:
                tau, left = kick
                left -= n
                if left <= 0:
                    sim.plant.set_disturbance(self._running.resolved()["disturbance"]["d"])
                    self._kick = None
                else:
                    self._kick = (tau, left)
            if self._applied is not None:
                cmd, j = self._applied
                self._applied = None
                t_j = float(sim.t[sim.record.arrays["mon_idx"][j]])
                self.changes.append(AppliedChange(cmd.version, j, t_j, cmd.requested_wall, time.perf_counter()))
                del self.changes[:-1000]
            self._refresh_snapshot()

    # -- the health verdict (server.engine.health) ------------------------------

    def health(self) -> Any:
        """The health verdict (``server.engine.health.Health``) of the run so far.

        Read incrementally (a ``HealthMonitor`` per run reads only the rows
        added since its last call) and cached per snapshot; computed by the
        caller's thread, outside the loop's lock. For a shipped preset with a
        ``paper`` block, a red verdict's cause compares h with the shipped one.
        """
        from server.engine.health import HealthMonitor
        from server.schema import load_preset

        lock = self.__dict__.setdefault("_health_lock", threading.Lock())
        with lock:
            snap, sim = self._snapshot_and_run()
            key = (snap.run_id, snap.n_samples, snap.n_monitor)
            state = getattr(self, "_health_state", None)
            if state is not None and state[0] == key:
                return state[2]
            if state is None or state[1][0] != snap.run_id:
                paper_h = None
                if snap.preset.paper is not None:
                    try:
                        paper_h = load_preset(snap.preset.name).trigger.h
                    except (PresetError, OSError):
                        paper_h = None
                baseline = snap.preset.baseline.kind if snap.preset.baseline is not None else None
                monitor = HealthMonitor(sim.params0, paper_h=paper_h, baseline=baseline)
            else:
                monitor = state[1][1]
            monitor.changes = [(j, p) for j, p in list(sim.retunes) if j <= snap.n_monitor]
            verdict = monitor.feed(snap.record.arrays, snap.n_samples, snap.n_monitor).verdict()
            self._health_state = (key, (snap.run_id, monitor), verdict)
            return verdict
