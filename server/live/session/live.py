""":class:`LiveSession`: a run simulated live, composed of its parts.

=====================  ==============================================================
part                   its job
=====================  ==============================================================
:class:`Settings`      configured / in force / pending until reset, locks, last change
:class:`Runner`        the loop thread, the command queue, segments, pacing, the run
:class:`RunArchive`    the kept runs, the pin (A) and the A/B comparison
:class:`RunReader`     metrics and the health verdict, read once per new row
=====================  ==============================================================

The session validates what callers ask, under one state lock, and hands it
to the part whose job it is; its public methods are what the REST routes,
the panels and the classroom call.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Mapping, Sequence
from typing import Any

import mujoco

from server.engine.health import Health
from server.engine.plant import Plant, SimulationError
from server.engine.record import RunRecord, Spill
from server.engine.simulation import Simulation
from server.live.runs import RunHistory, RunNotKept, RunSummary
from server.live.session.archive import RunArchive, RunB
from server.live.session.arm import ArmMode
from server.live.session.commands import AppliedChange, ApplyLive, Command, check_speed
from server.live.session.pace import Share
from server.live.session.reading import RunReader
from server.live.session.runner import MAX_CHUNK_S, TICK_S, PlantFactory, Runner
from server.live.session.settings import Settings, check_live_run
from server.live.session.snapshot import Snapshot
from server.schema import Preset

__all__ = ["LiveSession"]

log = logging.getLogger(__name__)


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
        plant: Builds each run's plant (:class:`server.engine.plant.Plant`) from
            its settings, at every reset; None: the MuJoCo plant the preset describes.
        spill: Allocate each run's record on disk (``server.engine.record.Spill``: a classroom seat, whose
            memory then holds no record); None: in memory (single-user). :meth:`set_spill` changes it for the next runs.
        arm: Drive a real arm (``petc serve --robot``, :mod:`server.live.session.arm`): every run on
            ``arm.plant`` (``plant`` must be None), on the reference path, paced by the arm; its twin pinned as A.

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
        tick_s: float = TICK_S,
        plant: PlantFactory | None = None,
        spill: Spill | None = None,
        arm: ArmMode | None = None,
    ) -> None:
        check_speed(speed)
        if arm is not None:
            if plant is not None:
                raise ValueError("a session drives either a real arm (arm) or the plants of a factory (plant), not both")
            plant, engine = _arm_factory(arm), arm.engine_for(engine)
        if not 0.001 <= tick_s <= MAX_CHUNK_S:
            raise ValueError(f"tick_s must be in [0.001, {MAX_CHUNK_S}] s, not {tick_s}")
        check_live_run(preset)
        self.engine = engine
        self._lock = threading.RLock()
        self._settings = Settings(preset)
        self._archive = RunArchive()
        self._runner = Runner(
            preset,
            self._settings,
            self._archive,
            self._lock,
            engine=engine,
            plant=plant,
            speed=speed,
            loop_runs=loop_runs,
            paused=paused,
            tick_s=tick_s,
            spill=spill,
            arm=arm,
        )
        self._reader = RunReader(self._snapshot_and_run)
        self._max_bytes: int | None = None  # a run's record at most (limit_memory)
        self._held_on: str | None = None  # what holds it, for the refusal (limit_memory)

    # -- lifecycle ----------------------------------------------------------

    def start(self) -> None:
        """Start the simulation thread (idempotent)."""
        self._runner.start()

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the simulation thread and wait for it (a real arm's motion ends first)."""
        if self._runner.arm is not None:
            self._runner.arm.close()
        self._runner.stop(timeout)

    @property
    def thread_alive(self) -> bool:
        """Whether the simulation thread runs (started, not stopped, not ended)."""
        return self._runner.thread_alive

    def __enter__(self) -> LiveSession:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- reads --------------------------------------------------------------

    def snapshot(self) -> Snapshot:
        """The run as of the loop's last segment."""
        return self._runner.snapshot

    def queued_commands(self) -> tuple[Command, ...]:
        """The commands waiting for the loop, oldest first."""
        with self._lock:
            return tuple(self._runner.queue)

    @property
    def plant_model(self) -> mujoco.MjModel:
        """The current run's MuJoCo model (a new object after a reset to another plant)."""
        return self._runner.sim.plant.model

    @property
    def simulation(self) -> Simulation:
        """The current run (read it only through :meth:`snapshot` from other threads)."""
        return self._runner.sim

    @property
    def changes(self) -> list[AppliedChange]:
        """The retunes as the loop applied them (the last 1000)."""
        return self._runner.changes

    @property
    def last_change(self) -> tuple[float, str] | None:
        """(``time.time()``, what) of the last accepted change of the settings, or None."""
        return self._settings.last_change

    def _snapshot_and_run(self) -> tuple[Snapshot, Simulation]:
        """The snapshot and the run it is of (read without the loop's lock: after a reset,
        the new run's snapshot follows at once, so a mismatch is waited out)."""
        r = self._runner
        snap, sim = r.snapshot, r.sim
        for _ in range(1000):
            if sim.record is snap.record:
                break
            time.sleep(0.001)
            snap, sim = r.snapshot, r.sim
        return snap, sim

    def metrics(self, max_age_s: float = 0.25) -> dict[str, Any]:
        """:func:`controller.metrics.summarize` of the run so far, cached for ``max_age_s``.

        Computed outside the loop's lock from a snapshot (the loop does not
        wait for it), with the parameters in force now; incrementally (each
        call reads only the rows added since the last, once for the metrics
        and the verdict together), so a long run costs no more per refresh
        than a short one.
        """
        return self._reader.metrics(max_age_s)

    def health(self) -> Health:
        """The health verdict (``server.engine.health.Health``) of the run so far.

        Read incrementally and cached per snapshot; computed by the caller's
        thread, outside the loop's lock. For a shipped preset with a
        ``paper`` block, a red verdict's cause compares h with the shipped one.
        """
        return self._reader.health()

    # -- finished runs (A/B) ---------------------------------------------------

    @property
    def runs(self) -> RunHistory:
        """The last finished runs (:mod:`server.live.runs`) and the one pinned as A."""
        return self._archive.runs

    def pin(self, run_id: int) -> RunSummary:
        """Pin the kept run ``run_id`` as A (:attr:`runs`).

        Raises:
            RunNotKept: no kept run has that id (the message lists the kept ones).
        """
        run = self._archive.pin(run_id)
        self._bump()
        return run

    def unpin(self) -> None:
        """Pin no run as A."""
        self._archive.unpin()
        self._bump()

    def pinned(self) -> RunSummary | None:
        """The run pinned as A (its summary, metrics and record), or None."""
        return self._archive.pinned

    def pinned_record(self) -> RunRecord | None:
        """The record of the run pinned as A (filled part only: ``arrays["t"]``, ``q``, ...), or None.

        For A's ghost arm and traces: the row of A at sim time t is
        ``min(round(t / dt), n_samples - 1)``; the arrays are never written again.
        """
        return self._archive.pinned_record()

    def run_b(self) -> RunB | None:
        """(metrics, preset name, run id, which, record) of B: the running run if it has samples, else the last finished.

        ``which`` is ``"running"`` or ``"last finished"``; None when there is neither.
        """
        snap = self._runner.snapshot
        if snap.n_samples > 0 and snap.run_id != self._archive.kept_id:
            return self.metrics(), snap.preset.name, snap.run_id, "running", snap.record
        return self._archive.last_finished()

    def compare(self) -> dict[str, Any]:
        """The A/B table: the pinned run (A) against B (:meth:`run_b`), one row per metric (``compare_metrics``).

        Raises:
            NothingPinned: no run is pinned as A (pin one with :meth:`pin`).
        """
        return self._archive.compare(self.run_b)

    def _bump(self) -> None:
        with self._lock:
            self._runner.bump()

    # -- exports ------------------------------------------------------------------

    def export_npz(self) -> bytes:
        """The current run's record as ``.npz`` bytes (format of ``petc simulate --out``)."""
        with self._lock:
            rec = self._runner.sim.record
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
        return self._settings.configured

    @property
    def loaded(self) -> Preset:
        """The preset last loaded whole (:meth:`load`, or the first): what the configured settings were edited from."""
        return self._settings.loaded

    @property
    def loads(self) -> int:
        """How many presets were loaded whole so far (:meth:`load`; 0: the first one only)."""
        return self._settings.loads

    def export_yaml(self) -> str:
        """The configured settings as preset YAML (import it to run the same again)."""
        return self._settings.configured.to_yaml()

    # -- settings -----------------------------------------------------------------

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
        settings, runner = self._settings, self._runner
        with self._lock:
            configured = settings.merged(body)
            if not override_locks:
                settings.check_locks(configured)
            check_live_run(configured, self._max_bytes, held_on=self._held_on)
            snap = runner.snapshot
            under_way = not snap.done and runner.sim.k > 0
            in_force = settings.accept(
                configured, pending_live=runner.queue.pending_live, xi_norm=snap.xi_norm if under_way else None
            )
            runner.accepted(in_force, time.perf_counter())
            return runner.snapshot

    @property
    def locks(self) -> frozenset[str]:
        """The dotted paths of the settings locked against :meth:`patch` and :meth:`load` (empty: none)."""
        return self._settings.locks

    def set_locks(self, paths: Sequence[str]) -> None:
        """Lock these settings (dotted paths of the schema, e.g. ``"trigger.alpha"``, or a whole section) for
        everyone but a caller passing ``override_locks``; an empty list unlocks all.

        Raises:
            PresetError: a path that is not a field or section of the schema (nothing changes).
        """
        with self._lock:
            self._settings.set_locks(paths)
            self._runner.bump()

    def load(self, preset: Preset, *, override_locks: bool = False) -> None:
        """Replace all settings with ``preset`` and reset.

        Raises:
            FieldLocked: the preset differs from the settings at a locked path (``override_locks``: allowed).
            PresetError: the run would be too long to hold live (:data:`MAX_LIVE_SAMPLES`).
        """
        check_live_run(preset, self._max_bytes, held_on=self._held_on)
        settings, runner = self._settings, self._runner
        with self._lock:
            if not override_locks:
                settings.check_locks(preset)
            settings.configured = preset
            settings.loaded = preset
            settings.loads += 1
            runner.queue.drop(ApplyLive)  # the reset runs the new settings whole
            runner.queue.queue_reset()
            settings.update_pending_reset(runner.queue.pending_live)
            runner.bump()
        runner.wake()

    def load_and_pin(self, preset: Preset, *, timeout_s: float = 30.0) -> int | None:
        """:meth:`load` ``preset`` as a new run, with a run pinned as A (the A/B view).

        A run the user pinned stays A (their reference, say the shipped preset's run); with none pinned,
        the run it replaces is pinned. Returns A's id; None when nothing was pinned and the replaced run
        had no samples (nothing to keep) or was not kept within ``timeout_s`` (the loop keeps it at the
        reset it runs).

        Raises:
            As :meth:`load`.
        """
        snap = self.snapshot()
        rid = snap.run_id if snap.n_samples > 0 else None
        self.load(preset)
        pinned = self.pinned()
        if pinned is not None:
            return pinned.run_id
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

    # -- the loop's state -----------------------------------------------------------

    @property
    def loop_runs(self) -> bool:
        """A finished run starts again (True) or holds at its end, paused, metrics kept (False)."""
        return self._runner.loop_runs

    @loop_runs.setter
    def loop_runs(self, on: bool) -> None:
        self.set_loop_runs(on)

    def set_loop_runs(self, on: bool) -> None:
        """Loop runs (a finished run starts again) or hold each at its end (paused, metrics kept).

        Turned on while a run holds at its end (paused by its end, not by the user), the next run starts at once.

        Raises:
            ValueError: ``on`` is not a bool.
        """
        self._runner.set_loop_runs(on)

    def reset(self) -> None:
        """Start the run again from t = 0 with the configured settings (done by the loop).

        The new run is built off the loop thread: the old one goes on until it
        is ready (its snapshot says ``starting``), then the two are swapped at
        once; a reset asked again meanwhile builds the latest settings, once.
        The run it ends enters :attr:`runs` if it has samples (moments after
        the new one starts). A run that held at its end runs on after the
        reset; one the user paused stays paused.
        """
        self._runner.reset()

    def pause(self) -> None:
        """Hold the run where it is; on a real arm the motion ends (:meth:`stop_motion`): a run cannot hold an arm still."""
        self.stop_motion("paused")

    def stop_motion(self, why: str = "stop button") -> bool:
        """End the motion and pause: on a real arm at its next cycle, the run kept as it is and said stopped
        (``why``), never resumed (Reset starts a new run, the approach first); on a simulated plant, a pause.

        Returns whether a real arm was moving.
        """
        arm = self._runner.arm
        moving = arm.request_stop(why) if arm is not None else False
        self._runner.pause()
        return moving

    @property
    def real_arm(self) -> bool:
        """Whether the runs drive a real arm (``petc serve --robot``)."""
        return self._runner.arm is not None

    def resume(self) -> bool:
        """Run on, paced at the target speed. Returns False, and changes nothing, for a run at its end:
        it is finished (:meth:`reset` starts a new run), and resuming it would only run it again."""
        return self._runner.resume()

    def step(self, periods: int = 1) -> None:
        """While paused, advance ``periods`` monitoring periods (pauses if running). Not on a real arm (ValueError)."""
        if self.real_arm:
            raise ValueError("step is for a simulated arm: a real arm cannot wait for its command between two periods")
        self._runner.step(periods)

    def limit_memory(self, run_bytes: int, kept_bytes: int, *, held_on: str | None = None) -> None:
        """Bound what this session holds (a classroom seat's share of the machine's memory, or of the disk
        its records spill to).

        Args:
            run_bytes: [bytes] A run's record at most: a change or a preset asking more is refused
                (``check_live_run``), naming the longest duration allowed.
            kept_bytes: [bytes] The finished runs' records together at most (the oldest dropped first).
            held_on: What the bytes are of, for the refusal (``check_live_run``); None: the machine's memory.

        Raises:
            PresetError: the run configured now asks more than ``run_bytes`` (nothing changes).
        """
        check_live_run(self._settings.configured, run_bytes, held_on=held_on)
        self._max_bytes = int(run_bytes)
        self._held_on = held_on
        self._archive.runs.max_record_bytes = int(kept_bytes)

    @property
    def spill(self) -> Spill | None:
        """Where the next runs' records are allocated (None: in memory)."""
        return self._runner.spill

    def set_spill(self, spill: Spill | None) -> None:
        """Allocate the next runs' records on disk (``server.engine.record.Spill``); None: in memory.
        The running run keeps its own."""
        self._runner.spill = spill

    def set_pace(self, share: Share | None) -> None:
        """Pace the loop within ``share`` of a budget the classroom's seats share (``server.live.session.pace``);
        None: at its own speed alone. The share is left when the session stops."""
        old, self._runner.pace = self._runner.pace, share
        if old is not None and old is not share:
            old.leave()
        self._runner.wake()

    def set_speed(self, speed: float) -> None:
        """Target real-time factor: [0.1, 100], or ``math.inf`` for as fast as possible."""
        self._runner.set_speed(speed)

    def kick(self, torque: Sequence[float] | None = None, duration_s: float = 0.05) -> None:
        """Add a short torque impulse to the disturbance.

        Args:
            torque: [N m] Per joint; None: a quarter of each joint's torque
                limit, alternating in sign from joint to joint.
            duration_s: [s] In (0, 1].

        Raises:
            ValueError: a bad torque or duration; on a real arm, always (push it by hand).
        """
        if self.real_arm:
            raise ValueError("kick pushes a simulated arm only: a real arm is pushed by hand")
        self._runner.kick(torque, duration_s)


def _arm_factory(arm: ArmMode) -> PlantFactory:
    """The plant factory of a real arm: its one plant for every run whose preset is for that arm."""
    plant = arm.plant

    def factory(preset: Preset) -> Plant:
        if preset.plant.model != "fr3" or preset.simulation.dt != plant.dt:
            raise SimulationError(
                f"the {arm.name} runs FR3 presets at dt = {plant.dt:g} s: {preset.name} has plant.model "
                f"{preset.plant.model!r} and dt = {preset.simulation.dt:g} s"
            )
        return plant

    return factory
