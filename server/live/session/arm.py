"""A real arm under the live session: what the runner does differently when its plant moves a robot.

``petc serve --robot fr3`` (``ui/app.py``) drives an FR3 through
``server.robot.FrankaPlant``; the session takes it as an :class:`ArmMode`
(``LiveSession(preset, arm=ArmMode(plant, ...))``). The settings, the
archive, the metrics and the pages stay as they are; the runner's loop
changes in these points, all held by :class:`ArmDriver`:

- **No pacing.** The arm paces the run itself (its ``apply`` returns after n
  of its own cycles); the runner calls it back to back in segments of
  :attr:`ArmMode.segment_s`, and holds no state lock while it runs (a
  settings change never delays the next cycle; the segment's commands are
  taken between two segments, at a monitoring instant, as in simulation).
- **The approach, off the lock.** A run's start (``Plant.reset``: a slow
  move to the initial posture, seconds) happens when the loop is about to
  run it, never under the state lock; the snapshot says "moving to the
  start posture" meanwhile (:attr:`ArmStatus.state`), its posture is
  published every 0.1 s (the scene follows the arm), and the page stays
  live. A new session starts paused: nothing moves until the user presses
  Start (resume) or Reset.
- **A stop ends the run.** The Stop button, ``POST /api/stop``, a pause, a
  guard, the watchdog, a lost connection or a reflex (``server.robot``
  raises ``RobotStop``, a ``SimulationError``) end the motion: the run is kept
  in the archive as it is, said stopped with the reason, and does not resume;
  Reset starts a new run (the approach first). Nothing recovers on its own.
- **The motion is finished whenever the loop stops applying** (a run at its
  end, a pause, a new run swapped in): ``finish()`` answers the robot with
  ``motion_finished``, so it never waits for a command that will not come.
- **The twin.** When a run starts, the same settings (the preset as it is,
  its simulated noise included) are simulated on the MuJoCo FR3 in a worker
  process (:class:`Twins`, niced), before the arm moves ("simulating its
  twin": on a loaded machine its CPU would delay the arm's answers), kept in
  the archive beside it and pinned as A: the violet ghost, A's traces and the
  A/B table then show the gap between the model and the arm.
- **Step and kick are refused** on a real arm (a kick would push it; a step
  would leave it with no command between two periods).
"""

from __future__ import annotations

import gc
import logging
import math
import os
import threading
import time
from collections.abc import Callable, Mapping
from concurrent.futures import CancelledError, ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

from server.engine.plant import Plant, SimulationError
from server.engine.record import RunRecord
from server.live.runs import RunSummary, settings_summary, trimmed_record
from server.live.session.archive import labelled
from server.schema import Preset

if TYPE_CHECKING:
    from server.engine.simulation import Simulation
    from server.live.session.runner import Runner

__all__ = [
    "ArmMode",
    "ArmDriver",
    "ArmStatus",
    "RealArm",
    "Twins",
    "CONNECTED",
    "PREPARING",
    "APPROACH",
    "MOVING",
    "STOPPED",
    "ENDED",
]

log = logging.getLogger(__name__)

CONNECTED = "connected"
"""A real arm is connected and nothing moves (a run not started yet)."""
PREPARING = "simulating its twin"
"""A run was started; its twin is simulated before the arm moves (the arm is still)."""
APPROACH = "moving to the start posture"
"""The arm moves slowly to the run's initial posture (``Plant.reset``)."""
MOVING = "moving"
"""The law drives the arm."""
STOPPED = "stopped"
"""The motion was ended before the run's end (:attr:`ArmStatus.reason` says why)."""
ENDED = "ended"
"""The run reached its end and the motion was finished."""

_FOLLOW_S = 0.1  # [s] between two snapshots of the arm during the approach
_TWIN_NICE = 10  # the twin's worker process yields the cores to the arm's loop and its peer


@runtime_checkable
class RealArm(Plant, Protocol):
    """What the session needs of a real arm beyond :class:`~server.engine.plant.Plant` (``server.robot.FrankaPlant``)."""

    host: str
    moving: bool

    def request_stop(self, why: str = "stop button") -> None:
        """End the motion at the next cycle; the running ``apply`` or ``reset`` then raises (any thread)."""

    def finish(self) -> None:
        """End the motion under way, if any (``motion_finished``); the loop's thread."""

    @property
    def counters(self) -> Mapping[str, float]:
        """cycles, clipped, rate_limited, success_rate, worst_gap_s of the run so far."""


@dataclass(frozen=True)
class ArmMode:
    """How the live session drives a real arm.

    Attributes:
        plant: The connected arm; every run drives it (the session's plant factory hands it back).
        name: What the page calls it ("FR3 at 172.16.0.2").
        run_preset: The settings a run on the arm uses, from the session's (``server.robot.robot_preset``: without
            the simulated sensor noise); the twin runs the session's as they are.
        attach: Puts the arm's own arrays in a finished run's record (``u_sent``: the torque written), or None.
        segment_s: [s] Of the arm's time per ``apply`` segment (a stop loses at most that much of the record).
        twin: Simulate each run's twin and pin it as A.
        twin_wait_s: [s] How long a run's start waits for its twin before the arm moves (then it moves anyway; the
            twin is pinned when it arrives).
        nice: The loop thread's nice value while it drives the arm (where allowed; a real arm with libfranka's
            ``kEnforce`` gets a realtime priority from libfranka itself); None: unchanged. The page, the API and
            a browser on the same machine then wait for the arm's cycles, not the other way round.
        prepare: Work the page will do for a run the first time it shows it (the Concepts tab's model constants:
            pinocchio sampled over the box, tenths of a second), done for each run before the arm moves: in
            another thread during the motion it held the interpreter lock for longer than the FCI's 20 lost
            cycles. None: nothing.
    """

    plant: RealArm
    name: str
    run_preset: Callable[[Preset], Preset] = lambda p: p
    attach: Callable[[RunRecord], None] | None = None
    segment_s: float = 0.01
    twin: bool = True
    twin_wait_s: float = 30.0
    nice: int | None = -10
    prepare: Callable[[Preset], None] | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.segment_s, (int, float)) and 0.001 <= self.segment_s <= 0.05):
            raise ValueError(f"segment_s = {self.segment_s!r} must be in [0.001, 0.05] s")

    @staticmethod
    def engine_for(engine: str) -> str:
        """The engine of a run on the arm: "auto" is the kernel's law a sample at a time where numba is (tens of
        microseconds of the arm's 1 ms cycle, against a few hundred for the reference loop)."""
        from server.engine.kernel import HAVE_NUMBA

        return "compiled" if engine == "auto" and HAVE_NUMBA else engine


@dataclass(frozen=True)
class ArmStatus:
    """The real arm as a snapshot shows it.

    Attributes:
        name: :attr:`ArmMode.name`.
        state: :data:`CONNECTED`, :data:`APPROACH`, :data:`MOVING`, :data:`STOPPED` or :data:`ENDED`.
        reason: Why it stopped (``RobotStop.reason`` or the request's), "" otherwise.
        counters: The arm's counts for the run (cycles, clipped, rate_limited, success_rate, worst_gap_s).
        twin: The run id of the running run's twin (None: none asked for).
        robot_mode: What the robot last said its mode was (libfranka's ``RobotMode``: ``Idle``, ``Move``,
            ``Reflex``, ...; "" where the arm does not say). A ``Reflex`` must be cleared at the robot (on an FR3,
            in Desk) before Reset can move it again.
    """

    name: str
    state: str
    reason: str = ""
    counters: Mapping[str, float] = field(default_factory=dict)
    twin: int | None = None
    robot_mode: str = ""

    @property
    def moving(self) -> bool:
        """The arm moves (the approach or the law)."""
        return self.state in (APPROACH, MOVING)

    def to_json(self) -> dict[str, Any]:
        c = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in self.counters.items()}
        return {
            "name": self.name,
            "state": self.state,
            "moving": self.moving,
            "reason": self.reason,
            "counters": c,
            "twin": self.twin,
            "robot_mode": self.robot_mode,
        }


def _nice() -> None:
    try:
        os.nice(_TWIN_NICE)
    except OSError:  # not allowed: the twin runs at the normal priority
        pass


def simulate_twin(preset: Preset) -> tuple[RunRecord, dict[str, Any], float]:
    """The twin of a robot run: ``preset`` simulated whole on its MuJoCo plant (a worker process).

    Returns its trimmed record, its metrics (as the live session gives them) and the simulated time [s].
    """
    from server.engine.simulation import Simulation
    from server.live.session.reading import metrics_of

    sim = Simulation(preset)
    sim.run()
    rec = sim.record
    return trimmed_record(rec), metrics_of(sim, rec.view(), rec.n_monitor, sim.k * sim.dt), sim.k * sim.dt


class Twins:
    """The twins' worker: one process (niced, started in the background at once), one twin after another.

    :meth:`submit` returns at once: the worker's start (seconds: a forkserver, the simulator's imports) never
    holds up the loop that asks for a twin.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._pool: ProcessPoolExecutor | None = None
        self._closed = False
        self._jobs: ThreadPoolExecutor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="petc-twin")
        self._jobs.submit(self._get_pool)

    def _get_pool(self) -> ProcessPoolExecutor | None:
        with self._lock:
            if self._pool is None and not self._closed:
                from server.studies._pool import mp_context

                self._pool = ProcessPoolExecutor(max_workers=1, mp_context=mp_context(), initializer=_nice)
                self._pool.submit(int).result()  # the worker started
            return self._pool

    def submit(self, preset: Preset, done: Callable[[tuple[RunRecord, dict[str, Any], float] | None], None]) -> None:
        """Simulate ``preset``'s twin; ``done(result)`` is called in the twins' thread when it is simulated
        (``done(None)``: it failed, logged)."""

        def job() -> None:
            result = None
            try:
                pool = self._get_pool()
                if pool is not None:
                    result = pool.submit(simulate_twin, preset).result()
            except CancelledError:  # the session stops
                pass
            except Exception:
                log.exception("the twin of %s failed", preset.name)
            done(result)

        if not self._closed:  # (not under the lock, which the worker's start holds)
            self._jobs.submit(job)

    def close(self) -> None:
        with self._lock:
            self._closed = True
            pool, self._pool = self._pool, None
        self._jobs.shutdown(wait=False, cancel_futures=True)
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)


class ArmDriver:
    """The runner's side of a real arm (the loop thread calls it; :meth:`request_stop` and :attr:`status` any thread).

    Args:
        mode: The arm and its options.
        runner: The session's runner (its lock, its published state, its archive).
    """

    def __init__(self, mode: ArmMode, runner: Runner) -> None:
        self.mode = mode
        self.plant = mode.plant
        self._runner = runner
        self.state = CONNECTED
        self.reason = ""
        self._begun: Simulation | None = None  # the run whose approach was done
        self._stopped: Simulation | None = None  # the run a stop ended
        self._asked = ""  # the stop asked for (the page, the API, a pause), until the loop sees it
        self.twin_id: int | None = None
        self._twins = Twins() if mode.twin else None
        self._niced = False

    # -- any thread ---------------------------------------------------------------------------------

    @property
    def status(self) -> ArmStatus:
        try:
            counters = dict(self.plant.counters)
        except Exception:  # a count the arm cannot give now: the banner goes on without it
            counters = {}
        mode = str(getattr(self.plant, "robot_mode", "") or "")
        return ArmStatus(self.mode.name, self.state, self.reason, counters, self.twin_id, mode)

    def request_stop(self, why: str) -> bool:
        """End the motion (at the arm's next cycle); returns whether one was under way."""
        self._asked = why
        moving = self.state in (APPROACH, MOVING) or bool(getattr(self.plant, "moving", False))
        if moving:
            self.plant.request_stop(why)
        return moving

    def stopped(self, sim: Simulation) -> bool:
        """Whether a stop ended ``sim`` (it does not resume; Reset starts a new run)."""
        return self._stopped is sim

    # -- the loop thread ----------------------------------------------------------------------------

    def begin(self, sim: Simulation) -> bool:
        """Start ``sim`` on the arm if not yet done: the approach (seconds, off the lock), then its twin.

        Returns whether the run may go on (False: stopped, the reason published).
        """
        if self._begun is sim:
            return True
        if self._stopped is sim:
            return False
        r = self._runner
        self._prioritise()
        with r._lock:
            self.state, self.reason = PREPARING, ""
            self._asked = ""
            r.message = ""
            r.publish()
        twin = self._twin(sim, r.settings.running, r.run_id)
        if self.mode.prepare is not None:  # while the twin is simulated and the arm is still
            try:
                self.mode.prepare(sim.preset)
            except Exception:  # the page computes it later, as in simulation
                log.exception("preparing the page's work for run %d", r.run_id)
        deadline = time.monotonic() + self.mode.twin_wait_s
        while twin is not None and not twin.wait(0.05) and not self._asked and time.monotonic() < deadline:
            pass  # simulated while the arm is still: on a loaded machine its CPU would delay the arm's answers
        if self._asked:  # stopped while the twin was simulated: nothing moved
            self.ended(sim, SimulationError(self._asked))
            return False
        with r._lock:
            self.state = APPROACH
            r.publish()
        # The collector's full passes over the process's heap (the page, the models, the presets) held the
        # interpreter lock for up to ~0.1 s in whichever thread allocated: done now, while the arm is still, and
        # the survivors frozen out of the next passes (they stay alive anyway).
        gc.collect()
        gc.freeze()
        approached = threading.Event()

        def follow() -> None:  # the snapshot (the scene, the banner) follows the arm while it moves to the start
            while not approached.wait(_FOLLOW_S):
                with r._lock:
                    r.publish()

        threading.Thread(target=follow, name="petc-arm-follow", daemon=True).start()
        try:
            sim.begin()
        except SimulationError as e:
            self.ended(sim, e)
            return False
        finally:
            approached.set()
        self._begun = sim
        with r._lock:
            self.state = MOVING
            r.publish()
        return True

    def ended(self, sim: Simulation, error: Exception) -> None:
        """A stop (or a libfranka error) ended ``sim``: finish the motion, keep the run, say why; it does not resume."""
        reason = getattr(error, "reason", "") or str(error)
        self._finish()
        r = self._runner
        self._attach(sim)
        with r._lock:
            self._stopped = sim
            self.state, self.reason = STOPPED, reason
            r.message = f"the motion stopped: {error}"
            r.held = True  # Reset starts the next run at once (the user's own act, the approach first); Start does not
            r.paused = True
            r._applied = None
            r.version += 1
            r.publish()
        log.warning("robot run %d stopped: %s", r.run_id, error)
        if sim.record.n_samples:
            r._keep(sim, r.settings.running, f"stopped: {reason}", r.run_id, origin=r.origin, kicks=r.kicks, wait=True)
        r.archive.kept_id = r.run_id

    def idle(self, sim: Simulation) -> None:
        """The loop does not apply now (paused, at the run's end): finish a motion under way, say what happened."""
        if self.state not in (APPROACH, MOVING):
            return
        if self._asked and not sim.done:
            self.ended(sim, SimulationError(self._asked))
            return
        self._finish()
        with self._runner._lock:
            self.state = ENDED if sim.done else CONNECTED
            self._runner.publish()

    def swapped(self, old: Simulation) -> None:
        """A new run replaces ``old`` (the loop thread, before the swap): the motion of ``old`` is finished."""
        if self.state in (APPROACH, MOVING):
            self._finish()
            self._attach(old)
        self.state = CONNECTED

    def at_end(self, sim: Simulation) -> None:
        """``sim`` reached its end: the motion is finished and the arm's arrays join its record."""
        if self.state in (APPROACH, MOVING):
            self._finish()
            self._attach(sim)
            self.state = ENDED

    def close(self) -> None:
        """The session stops: end any motion (at the arm's next cycle), and the twins' worker."""
        self.request_stop("the dashboard stopped")
        if self._twins is not None:
            self._twins.close()

    # -- helpers ------------------------------------------------------------------------------------

    def _prioritise(self) -> None:
        """Raise the loop thread's scheduling priority to :attr:`ArmMode.nice` (once; where the system allows it)."""
        nice = self.mode.nice
        if nice is None or self._niced:
            return
        self._niced = True
        try:
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), nice)
        except OSError as e:  # not allowed (no CAP_SYS_NICE): the loop runs at the process's priority
            log.info("the arm's loop keeps its priority (nice %d refused: %s)", nice, e)

    def _finish(self) -> None:
        try:
            self.plant.finish()
        except SimulationError as e:  # the robot had ended it already (a reflex): said, not raised
            self.reason = getattr(e, "reason", "") or str(e)
            log.warning("finishing the motion: %s", e)
        read = getattr(self.plant, "read", None)
        if read is not None:  # the robot's mode after the motion (Idle, or a Reflex to clear), for the banner
            try:
                read()
            except Exception as e:  # a lost connection: the stop's reason says it already
                log.info("reading the arm after the motion: %s", e)

    def _attach(self, sim: Simulation) -> None:
        if self.mode.attach is not None and sim.record.n_samples:
            try:
                self.mode.attach(sim.record)
            except Exception:
                log.exception("attaching the arm's arrays to the record failed")

    def _twin(self, sim: Simulation, preset: Preset, run_id: int) -> threading.Event | None:
        """Ask for the twin of run ``run_id`` (id ``run_id - 1``, kept and pinned as A when it is simulated);
        returns an event set when it is (or failed), None without twins."""
        if self._twins is None:
            return None
        finished = threading.Event()
        twin_id = run_id - 1
        self.twin_id = twin_id
        t0 = time.perf_counter()

        def done(result: tuple[RunRecord, dict[str, Any], float] | None) -> None:
            try:
                if result is not None:
                    keep(*result)
            finally:
                finished.set()

        def keep(record: RunRecord, metrics: dict[str, Any], sim_s: float) -> None:
            summary = RunSummary(
                run_id=twin_id,
                preset=preset.name,
                settings=labelled(settings_summary(preset, None), f"simulated twin of run {run_id}"),
                ended="end",
                end_time=time.time(),
                sim_s=sim_s,
                metrics=metrics,
                record=record,
                config=preset,
            )
            r = self._runner
            r.archive.runs.add(summary)
            r.archive.pin(twin_id)
            with r._lock:
                r.bump()
            log.info("twin of robot run %d simulated in %.1f s, pinned as A", run_id, time.perf_counter() - t0)

        self._twins.submit(preset, done)
        return finished
