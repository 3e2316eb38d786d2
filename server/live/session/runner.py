"""The live session's runner: the one thread that advances the run, paced to the wall clock.

The runner owns the run being simulated (a
:class:`server.engine.simulation.Simulation`, which drives its plant through
:class:`server.engine.plant.Plant`) and is its only writer. It drains the
:class:`~server.live.session.commands.CommandQueue` at the monitoring
instant it next simulates from (a reset at once), simulates in segments of
about ``tick_s`` of wall time (at most :data:`MAX_CHUNK_S` of simulated time
at 1x), paces them to the target speed, measures the achieved real-time
factor, and publishes a :class:`~server.live.session.snapshot.Snapshot`
after each segment. A run that ends holds at its end (paused, metrics kept)
or, with ``loop_runs``, starts again; either way it is kept in the
:class:`~server.live.session.archive.RunArchive` (by a thread of its own,
so that the next run need not wait for the metrics of the last).

A reset does not stand the arm still: the new run is built off the loop
thread (:class:`~server.live.session.building.RunBuilder`, the latest
settings winning), the old run goes on meanwhile (its snapshot says
``starting``), and the two are swapped at once when the new one is ready;
the commands queued after the reset wait for the new run. With
``loop_runs`` the next run is built ahead, shortly before the end. On a real arm, what changes is
:class:`~server.live.session.arm.ArmDriver`'s.

In a classroom the seats share the machine: the runner then holds a
:class:`~server.live.session.pace.Share` of a budget (:attr:`Runner.pace`),
asks it the speed to pace at, and tells it what each segment cost, so that
seats the machine cannot all hold at real time slow alike (``rate`` below 1)
rather than each falling behind its own way. A single-user session has none.

Pause, resume, step, the speed, a kick and the loop toggle are set here; the
settings (what a reset runs, what a live change puts in force) come from
:class:`~server.live.session.settings.Settings`.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from server.engine.plant import MujocoPlant, Plant
from server.engine.record import Spill
from server.engine.simulation import Simulation, SimulationError, plant_config
from server.live.session.archive import RunArchive
from server.live.session.arm import ArmDriver, ArmMode
from server.live.session.building import Built, RunBuilder, reference_elsewhere
from server.live.session.commands import (
    STEP_PERIODS_MAX,
    AppliedChange,
    ApplyLive,
    CommandQueue,
    Kick,
    Reset,
    Step,
    check_speed,
)
from server.live.session.pace import Share
from server.live.session.settings import Settings, changed_paths
from server.live.session.snapshot import EventCount, Snapshot, take_snapshot
from server.schema import Preset, is_live_path

__all__ = ["Runner", "PlantFactory", "TICK_S", "MAX_CHUNK_S"]

log = logging.getLogger(__name__)

TICK_S = 0.01
"""[s] Wall time between loop segments when paced, by default (a change waiting starts one at once)."""
MAX_CHUNK_S = 0.05
"""[s] Simulated time per paced segment at most (times the speed above 1x)."""
_FAST_CHUNK_S = 0.1  # [s] per iteration when unpaced: few GIL hand-overs per simulated second
_BEHIND_S = 0.25  # [s] of lag after which pacing gives up catching up (the lag is dropped, the segment still runs)
_RTF_WINDOW_S = 0.5  # [s] of wall time per real-time-factor measurement
_AHEAD_S = 1.0  # [s] of wall time before a run's end (at least twice the last build's) to build the next with loop_runs

PlantFactory = Callable[[Preset], Plant]
"""Builds the plant of a run from its settings; called at every reset, in the builder's thread (it may hand
back the same plant: the new run puts it at its start only when the old run has stopped driving it)."""


class Runner:
    """The simulation thread of one live session and the loop state it reads.

    Args:
        preset: The settings of the first run (built here, in the caller's thread).
        settings: The session's settings (read at a reset and a retune).
        archive: Where finished runs are kept.
        lock: The session's state lock (the settings, the queue and the loop state share it).
        engine: The :class:`~server.engine.simulation.Simulation` engine.
        plant: Builds each run's plant; None: the MuJoCo plant the preset describes.
        speed, loop_runs, paused, tick_s, spill: As for :class:`~server.live.session.LiveSession`.

    The thread (:meth:`start`) is the only writer of the run; the methods
    that change the loop state take the lock and return at once.
    """

    def __init__(
        self,
        preset: Preset,
        settings: Settings,
        archive: RunArchive,
        lock: threading.RLock,
        *,
        engine: str,
        plant: PlantFactory | None,
        speed: float,
        loop_runs: bool,
        paused: bool,
        tick_s: float,
        spill: Spill | None = None,
        arm: ArmMode | None = None,
    ) -> None:
        self.settings = settings
        self.archive = archive
        self.engine = engine
        self._plant = plant
        self._lock = lock
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._tick_s = float(tick_s)
        self.spill = spill
        """Where the next runs' records are allocated (``server.engine.record.Spill``); None: in memory."""
        self.arm = ArmDriver(arm, self) if arm is not None else None  # a real arm's side of the loop
        self.sim = self._build(preset, reset_plant=self.arm is None)  # a real arm moves when the run starts
        self._builder = RunBuilder(self._build, self._wake.set)
        self._keeper = ThreadPoolExecutor(max_workers=1, thread_name_prefix="petc-keep")  # runs enter the archive in order
        self.queue = CommandQueue()
        """The commands waiting for the loop (lock held)."""
        # The loop's own state (only the simulation thread touches it):
        self._steps = 0  # monitoring periods still to step
        self._kick: tuple[np.ndarray, int] | None = None  # (torque, samples left)
        self._applied: tuple[ApplyLive, int] | None = None  # retuned at monitoring row j, logged after the segment
        # The loop state (lock held):
        self.paused = paused
        self.speed = float(speed)
        self.loop_runs = bool(loop_runs)
        self.rtf = 0.0
        self.rate = 1.0
        """The share of the asked speed the shared budget gives (1: as asked, or no budget)."""
        self.pace: Share | None = None
        """The session's share of a classroom's budget (None: paced at its own speed alone)."""
        self.version = 0
        self.run_id = 0 if self.arm is None else 1  # on a real arm run i's twin is run i - 1
        self.message = ""
        self.held = False  # the run ended and holds (paused by its end, not by the user)
        self.starting = False  # a reset waits for its new run to be built (the loop thread sets it)
        self.changes: list[AppliedChange] = []
        """The retunes as applied (the last 1000), for the latency benchmark."""
        self._events = EventCount()
        self.origin: Preset | None = settings.loaded
        """The preset the running run was loaded as (a study point, a user preset): what its summary's ``edited`` is against."""
        self.kicks: list[float] = []
        """[s] When each kick of the running run started (its summary says it was kicked)."""
        self._snapshot = self._take()

    def _build(self, preset: Preset, *, reset_plant: bool = False) -> Simulation:
        """A run of ``preset`` (the builder's thread; the first run in the caller's).

        ``reset_plant`` False (a build off the loop thread): the plant is put at the run's start when
        the run starts (:meth:`Simulation.begin`), since the factory may hand back the plant the old
        run still drives; an expensive reference is computed in a worker process (:func:`reference_elsewhere`).
        """
        plant = MujocoPlant(plant_config(preset)) if self._plant is None else self._plant(preset)
        if self.arm is not None:
            preset = self.arm.mode.run_preset(preset)
        if not reset_plant:  # off the loop thread: the long part in a worker process, clear of the interpreter lock
            reference_elsewhere(preset, plant)
        engine = self.engine if self.arm is None else self.arm.mode.engine_for(self.engine)
        return Simulation(preset, engine=engine, plant=plant, reset_plant=reset_plant, spill=self.spill)

    # -- lifecycle -----------------------------------------------------------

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
        if self.pace is not None:
            self.pace.leave()

    @property
    def thread_alive(self) -> bool:
        """Whether the simulation thread runs (started, not stopped, not ended)."""
        t = self._thread
        return t is not None and t.is_alive()

    # -- the published state ---------------------------------------------------

    @property
    def snapshot(self) -> Snapshot:
        """The run as of the loop's last segment (no lock)."""
        return self._snapshot

    def _take(self) -> Snapshot:
        s = self.settings
        return take_snapshot(
            self.sim,
            self._events,
            run_id=self.run_id,
            version=self.version,
            preset=s.running,
            configured=s.configured,
            pending_reset=s.pending_reset,
            paused=self.paused,
            speed=self.speed,
            rtf=self.rtf,
            message=self.message,
            loop_runs=self.loop_runs,
            starting=self.starting,
            rate=self.rate,
            arm=self.arm.status if self.arm is not None else None,
        )

    def publish(self) -> None:
        """Take a new snapshot (lock held)."""
        self._snapshot = self._take()

    def bump(self) -> None:
        """A new version of the state, published (lock held)."""
        self.version += 1
        self.publish()

    def wake(self) -> None:
        """Let the loop look at the queue and the loop state now."""
        self._wake.set()

    def accepted(self, in_force: Preset | None, since: float) -> None:
        """A settings change was accepted (lock held): a new version, and its live part queued.

        Args:
            in_force: What the change puts in force at the next monitoring instant (None: nothing live).
            since: [s] ``time.perf_counter()`` when it was accepted.
        """
        self.version += 1
        if in_force is not None:
            self.queue.drop(ApplyLive)  # the new one holds its changes too (it was built on it)
            self.queue.append(ApplyLive(in_force, self.version, since))
        self.settings.update_pending_reset(self.queue.pending_live)
        if self.starting or self._builder.wanted is not None:  # a run being built: the latest settings win
            self._builder.request(self.settings.configured)
        self.publish()
        self._wake.set()

    # -- the loop state, set from other threads --------------------------------

    def set_loop_runs(self, on: bool) -> None:
        """Loop runs (a finished run starts again) or hold each at its end; turned on while a run holds, the next starts."""
        if not isinstance(on, bool):
            raise ValueError(f"loop = {on!r} must be true or false")
        with self._lock:
            self.loop_runs = on
            if on and self.sim.done and self.held:
                self.paused = False  # the loop starts the next run
            if not on and not self.starting:
                self._builder.discard()  # a run built ahead is not needed
            self.bump()
        self._wake.set()

    def reset(self) -> None:
        """Start the run again from t = 0 with the configured settings (done by the loop)."""
        with self._lock:
            self.queue.queue_reset()
        self._wake.set()

    def pause(self) -> None:
        with self._lock:
            self.held = False
            self.paused = True
            self.bump()
        self._wake.set()

    def resume(self) -> bool:
        """Run on, paced at the target speed; returns False for a run at its end, which stays as it is
        (a reset starts a new run: resuming it would only run the same settings again). After a reset
        asked for (the new run on its way), the new run runs."""
        with self._lock:
            if self.sim.done or (self.arm is not None and self.arm.stopped(self.sim)):
                if not (self.starting or self.queue.has(Reset)):  # no new run on its way
                    return False
                self.held = True  # the end holds it until the new run starts, which then runs
            self.paused = False
            self.bump()
        self._wake.set()
        return True

    def step(self, periods: int = 1) -> None:
        """While paused, advance ``periods`` monitoring periods (pauses if running)."""
        if not (isinstance(periods, int) and 1 <= periods <= STEP_PERIODS_MAX):
            raise ValueError(f"periods = {periods!r} must be a whole number in [1, {STEP_PERIODS_MAX}]")
        with self._lock:
            self.paused = True
            self.queue.append(Step(periods))
        self._wake.set()

    def set_speed(self, speed: float) -> None:
        """Target real-time factor: [0.1, 100], or ``math.inf`` for as fast as possible."""
        check_speed(speed)
        with self._lock:
            self.speed = float(speed)
            self.bump()
        self._wake.set()

    def kick(self, torque: Sequence[float] | None = None, duration_s: float = 0.05) -> None:
        """Add a short torque impulse to the disturbance (see :meth:`LiveSession.kick`)."""
        plant = self.sim.plant
        kick = Kick.checked(torque, duration_s, plant.torque_lo, plant.torque_hi)
        with self._lock:
            self.queue.append(kick)
        self._wake.set()

    # -- the loop (simulation thread) ------------------------------------------

    def _apply_commands(self) -> bool:
        """Take the queued commands and apply them in order, at the instant the loop is at.

        A :class:`Step` adds to the periods still to step, a :class:`Kick`
        starts (replacing one under way), an :class:`ApplyLive` retunes the
        run from this instant (it waits for the next one if the run is not at
        an instant), a :class:`Reset` asks for the new run (:meth:`_do_reset`);
        the commands after it wait in the queue for the new run. Commands
        that come in meanwhile wait for the next instant. Returns whether a
        reset was among them (the caller then begins its iteration again).
        """
        with self._lock:
            batch = self.queue.take_all()
            if not self.starting and any(isinstance(c, Reset) for c in batch):
                self.starting = True  # taken from the queue: a resume meanwhile knows a new run is on its way
                self.publish()
        kept: ApplyLive | None = None
        for i, cmd in enumerate(batch):
            if isinstance(cmd, Reset):
                self._do_reset()
                with self._lock:
                    for later in reversed(batch[i + 1 :]):
                        self.queue.put_back(later)
                return True
            with self._lock:
                if isinstance(cmd, Step):
                    self._steps += cmd.periods
                elif isinstance(cmd, Kick):
                    self._kick = (np.asarray(cmd.tau, dtype=float), max(1, int(round(cmd.duration_s / self.sim.dt))))
                    self.kicks.append(self.sim.k * self.sim.dt)
                else:
                    kept = self._retune(cmd)
        if kept is not None:
            with self._lock:
                if self.queue.pending_live is None:  # else a newer one, built on it, came in
                    self.queue.put_back(kept)
        return False

    def _retune(self, cmd: ApplyLive) -> ApplyLive | None:
        """Put ``cmd`` in force from this instant (lock held); returns it back if the run is not at an instant."""
        sim = self.sim
        if not sim.at_instant:
            return cmd
        try:
            j = sim.retune(cmd.preset)
        except ValueError as e:  # cannot happen with a validated preset; keep running
            self.message = f"retune refused: {e}"
            log.warning("retune refused: %s", e)
            return None
        self.settings.running = cmd.preset
        self._applied = (cmd, j)
        return None

    def _drop_steps(self) -> None:
        """Forget the periods still to step, queued ones included."""
        with self._lock:
            self._steps = 0
            self.queue.drop(Step)

    def _do_reset(self) -> None:
        """Ask for a new run with the configured settings (loop thread).

        It is built off the loop thread (:class:`RunBuilder`; asked again,
        the latest settings win) and started by :meth:`_start_built`; the
        old run goes on meanwhile and the snapshot says ``starting``.
        """
        with self._lock:
            self._builder.request(self.settings.configured)
            if not self.starting:
                self.starting = True
                self.publish()

    def _build_ahead(self, sim: Simulation, speed: float) -> None:
        """With ``loop_runs``, build the next run shortly before this one ends (loop thread)."""
        if not self.loop_runs or self.starting or self._builder.wanted is not None:
            return
        rate = speed if not math.isinf(speed) else max(self.rtf, 1.0)
        left_s = (sim.n_samples - sim.k) * sim.dt / rate
        if left_s <= max(_AHEAD_S, 2.0 * self._builder.last_wall_s):
            self._builder.request(self.settings.configured)

    def _start_built(self) -> bool:
        """Start the new run if the builder has finished it (loop thread); returns whether the run changed.

        A build that failed leaves the previous run going, paused, with the message.
        """
        if not self.starting:  # a run built ahead waits for the end of this one
            return False
        built = self._builder.take()
        if built is None:
            return False
        if built.sim is None:
            self._build_failed(built)
            return False
        sim, preset = built.sim, built.preset
        old, running, old_id = self.sim, self.settings.running, self.run_id
        old_origin, old_kicks = self.origin, self.kicks
        ended = "end" if old.done else ("replaced" if preset.name != running.name else "reset")
        if self.arm is not None:
            self.arm.swapped(old)  # its motion finished; the new run's approach is run by the loop
        with self._lock:
            if self.arm is None:  # the old run drives its plant no more (the factory may have handed back the same)
                sim.begin()
            self.sim = sim
            self.settings.running = preset
            # A queued live change was built on the previous run's settings; the new run has the
            # configured ones. One accepted while the run was built is not in it: build again.
            self.queue.drop(ApplyLive)
            configured = self.settings.configured
            rebuild = configured is not preset and not self.queue.has(Reset)
            if rebuild and any(is_live_path(p) for p in changed_paths(preset, configured)):
                self.queue.put_back(Reset())
            self._steps = 0
            self._kick = None
            self._applied = None
            loaded = self.settings.loaded
            self.origin = loaded if loaded is not None and loaded.name == preset.name else None
            self.kicks = []
            if self.held:  # the run held at its end: the new one runs
                self.held, self.paused = False, False
            self.starting = False
            self.run_id += 1 if self.arm is None else 2  # (a real arm's run and its twin)
            self.version += 1
            self.message = ""
            self._events.restart()
            self.settings.update_pending_reset(self.queue.pending_live)
            self.publish()
        self._keep(old, running, ended, old_id, origin=old_origin, kicks=old_kicks)
        return True

    def _build_failed(self, built: Built) -> None:
        """A new run could not be built: the previous one goes on (paused), with the message."""
        e = built.error
        with self._lock:
            self.starting = False
            self.message = f"reset failed, the previous run goes on: {e}"
            self.paused = True
            self.publish()
        if isinstance(e, (SimulationError, ValueError)):
            log.warning("reset failed: %s", e)
        else:
            log.error("reset failed", exc_info=e)

    def _keep(
        self,
        sim: Simulation,
        preset: Preset,
        ended: str,
        run_id: int,
        *,
        origin: Preset | None = None,
        kicks: Sequence[float] = (),
        wait: bool = False,
    ) -> None:
        """Keep a run in the archive, in the keeper's thread (one after another, in order); ``wait``: until it is kept.

        ``origin``: the preset it was loaded as; ``kicks``: [s] when each kick started.
        """
        on = self.arm.mode.name if self.arm is not None else None  # the real arm it ran on
        future = self._keeper.submit(self.archive.keep, sim, preset, ended, run_id, origin=origin, kicks=tuple(kicks), where=on)
        if wait:
            future.result()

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
                    self.message = f"internal error, the run is paused: {type(e).__name__}: {e}"
                    self.paused = True
                    self._drop_steps()
                    self._applied = None
                    self.publish()
                self._stop.wait(0.2)  # an error that repeats does not spin

    def _at_end(self, sim: Simulation, paused: bool) -> None:
        """The run is at its end: hold it (paused, kept in the archive) or, with ``loop_runs``, start the next.

        ``paused``: the pause as this iteration of the loop read it. With
        ``loop_runs`` the next run (built ahead, most often) starts at once and
        the ended one is kept as it is replaced; while it is still being
        built, the ended run holds its last sample.
        """
        if self.arm is not None:
            self.arm.at_end(sim)
        if self.loop_runs and not paused:
            if not self.starting:
                self.reset()
            else:
                self._wake.wait(0.1)
                self._wake.clear()
            return
        # The loop toggle is read under the lock, not from the top of the iteration: turned on
        # meanwhile (set_loop_runs unpauses a held run), the next iteration starts the next run.
        if self.archive.kept_id != self.run_id:  # just ended: hold first, then keep it in the list
            with self._lock:
                if not self.loop_runs:
                    if not self.paused:
                        self.held = True  # paused by the end, not by the user: a reset or resume runs on
                        self.version += 1  # the page shows the new state (Resume)
                    self.paused = True
                self._drop_steps()
                self.rtf = 0.0
                self.publish()
            self._keep(sim, self.settings.running, "end", self.run_id, origin=self.origin, kicks=self.kicks, wait=True)
            if self.archive.kept_id != self.run_id:  # keeping it failed (logged): do not try every 0.1 s
                self.archive.kept_id = self.run_id
        with self._lock:
            if not self.loop_runs:
                self.paused = True
            self._drop_steps()
            self.rtf = 0.0
            self.publish()
        self._wake.wait(0.1)
        self._wake.clear()

    def _run(self) -> None:
        anchor_wall = time.perf_counter()
        anchor_t = self.sim.k * self.sim.dt
        # The achieved real-time factor: simulated seconds over wall seconds in a window of
        # _RTF_WINDOW_S. The window runs on across resets (runs shorter than it would
        # otherwise never complete one), and restarts at a pause or a change of speed.
        win_wall, win_sim = anchor_wall, 0.0
        last_speed = last_pace = self.speed
        while not self._stop.is_set():
            if self._start_built():
                self._hold_pace()
                anchor_wall, anchor_t = time.perf_counter(), 0.0
                continue
            with self._lock:
                queued = tuple(self.queue)
                paused, speed, starting = self.paused, self.speed, self.starting
            if any(isinstance(c, Reset) for c in queued):
                self._apply_commands()
                self._hold_pace()
                continue
            if starting:
                queued = ()  # they wait for the new run; the old one goes on meanwhile
            sim = self.sim
            steps = self._steps + sum(c.periods for c in queued if isinstance(c, Step))
            if sim.done:
                self._hold_pace()
                self._at_end(sim, paused)
                continue
            now = time.perf_counter()
            if paused and steps == 0:  # the queued commands wait for the next step or the resume
                if self.arm is not None:
                    self.arm.idle(sim)
                self._hold_pace()
                if self.rtf != 0.0:
                    with self._lock:
                        self.rtf = 0.0
                        self.publish()
                self._wake.wait(0.1)
                self._wake.clear()
                anchor_wall, anchor_t = time.perf_counter(), sim.k * sim.dt
                win_wall, win_sim = anchor_wall, 0.0
                continue
            t_sim = sim.k * sim.dt
            if speed != last_speed:  # pace (and measure) the new speed from here, not from the start
                anchor_wall, anchor_t, last_speed = now, t_sim, speed
                win_wall, win_sim = now, 0.0
            pace = speed if self.pace is None or steps else self._paced(speed)
            if pace != last_pace:  # the budget's rate changed: pace from here (the measurement goes on)
                anchor_wall, anchor_t, last_pace = now, t_sim, pace
            if steps:
                n = 0  # one monitoring period, below
            elif self.arm is not None:  # the arm paces the run: segment after segment
                if self.arm.stopped(sim) or not self.arm.begin(sim):
                    continue
                n = max(1, int(round(self.arm.mode.segment_s / sim.dt)))
            elif math.isinf(pace):
                n = int(round(_FAST_CHUNK_S / sim.dt))
            else:
                due = anchor_t + pace * (now - anchor_wall)
                lag = due - t_sim
                if lag > _BEHIND_S * max(pace, 1.0):
                    # Too slow to keep up: drop the lag, but simulate this segment all the same. (Setting
                    # the lag to 0 and waiting a tick stalled a loop for good whenever its thread took over
                    # _BEHIND_S to come back, as 30 seats of iiwa14_paper contending for the GIL did.)
                    lag = max(self._tick_s * pace, sim.dt * sim.steps_per_monitor)
                    anchor_wall, anchor_t = now, t_sim + lag
                # Simulate in chunks of about tick_s of wall time (fewer, larger
                # segments cost less), but at once when a command waits (a retune, a kick).
                urgent = bool(queued)
                if lag < sim.dt * sim.steps_per_monitor or (lag < self._tick_s * pace and not urgent):
                    self._wake.wait(max(self._tick_s - lag / pace, 0.0005))
                    self._wake.clear()
                    continue
                n = int(min(lag, MAX_CHUNK_S * max(pace, 1.0)) / sim.dt)
            if not starting and self._apply_commands():  # a reset came in meanwhile: begin the iteration again
                self._hold_pace()
                continue
            self._build_ahead(sim, speed)
            one_period = self._steps > 0
            k0, cpu0 = sim.k, time.thread_time()
            self._segment(n, one_period=one_period)
            win_sim += (sim.k - k0) * sim.dt
            if self.pace is not None:
                self.pace.spent((sim.k - k0) * sim.dt, time.thread_time() - cpu0)
            if one_period:
                self._steps = max(0, self._steps - 1)
            now = time.perf_counter()
            if now - win_wall >= _RTF_WINDOW_S:
                with self._lock:
                    self.rtf = win_sim / (now - win_wall)
                win_wall, win_sim = now, 0.0

    def _hold_pace(self) -> None:
        """Not simulating for a while (paused, a new run built): the share measures afresh after it."""
        if self.pace is not None:
            self.pace.hold()

    def _paced(self, speed: float) -> float:
        """The speed the budget gives for the asked ``speed``; a new rate is published (the page shows it)."""
        assert self.pace is not None
        pace = self.pace.speed(speed)
        rate = self.pace.rate
        if abs(rate - self.rate) > 0.005:
            with self._lock:
                self.rate = rate
                self.publish()
        return pace

    def _segment(self, n: int, *, one_period: bool) -> None:
        """Simulate one segment from the instant the loop is at (its commands already applied)."""
        sim = self.sim
        n = sim.steps_to_instant(n if not one_period else 1)
        kick = self._kick
        if kick is not None:
            tau, left = kick
            n = min(n, sim.steps_to_instant(left)) if left > 0 else n
            sim.plant.set_disturbance(self.settings.running.resolved()["disturbance"]["d"], tau)
        try:
            with self._lock if self.arm is None else contextlib.nullcontext():  # a real arm's cycles wait for no lock
                sim.advance(n)
        except SimulationError as e:
            if self.arm is not None:
                self.arm.ended(sim, e)
                return
            with self._lock:
                self.message = str(e)
                self.paused = True
                self._applied = None
                self.publish()
            log.warning("%s", e)
            return
        with self._lock:
            if kick is not None:
                tau, left = kick
                left -= n
                if left <= 0:
                    sim.plant.set_disturbance(self.settings.running.resolved()["disturbance"]["d"])
                    self._kick = None
                else:
                    self._kick = (tau, left)
            if self._applied is not None:
                cmd, j = self._applied
                self._applied = None
                t_j = float(sim.t[sim.record.arrays["mon_idx"][j]])
                self.changes.append(AppliedChange(cmd.version, j, t_j, cmd.requested_wall, time.perf_counter()))
                del self.changes[:-1000]
            self.publish()
