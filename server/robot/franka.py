"""The Franka Research 3 through libfranka: the second implementation of :class:`server.engine.plant.Plant`.

The paper's FR3 experiment runs the law at 1 kHz on the robot's torque
interface, which adds the gravity torque of the arm itself (as
:class:`~server.engine.plant.MujocoPlant` does for ``fr3``). Here that
interface is ``pylibfranka``'s (the ``[robot]`` extra; protocol version 10):
``Robot(host, realtime_config)``, ``start_torque_control()``, then per 1 ms
cycle ``readOnce()`` for the state and ``writeOnce(Torques(...))`` for the
answer. :class:`FrankaPlant` keeps that rhythm: :meth:`FrankaPlant.apply`
answers the pending state with the held torque and reads the next, ``n``
times; between two calls the law computes its next command (its time is the
watchdog's). The held torque is sent again every cycle, as the FCI wants;
only the law's events count as transmissions (``eq:petc_mechanism``).

Every command passes :class:`~server.robot.safety.TorqueShaper` (clip and
rate limit, counted) and every state :class:`~server.robot.safety.StateGuard`.
A stop, for whatever reason (a guard, the watchdog, a stall, Ctrl+C, the
page's Stop button, a libfranka error), answers the robot with
``motion_finished`` where the link still stands, and raises :class:`RobotStop`
naming the reason; there is never an automatic error recovery.

Scheduling: libfranka's ``Robot(...)`` raises the thread that connects to
SCHED_FIFO at the highest priority where it may (always, with ``kEnforce``),
and every thread started after it would inherit that: a dashboard's page
threads, its twin's worker, the prediction. :meth:`FrankaPlant.connect`
gives the connecting thread its policy back; the thread that drives a motion
gets the realtime priority for the motion only (:meth:`FrankaPlant.reset` to
:meth:`FrankaPlant.finish`), where the system allows it.
"""

from __future__ import annotations

import logging
import os
import re
import socket
import threading
import time
from typing import Any

import mujoco
import numpy as np

from server.engine.plant import MujocoPlant, SimulationError
from server.robot.safety import FR3_TORQUE_LIMIT, FR3_TORQUE_RATE, MinJerk, SafetyConfig, StateGuard, TorqueShaper, min_jerk
from server.schema import Preset

__all__ = ["FCI_PORT", "FrankaPlant", "RobotStop", "import_pylibfranka"]

FCI_PORT = 1337
"""The TCP port of the robot's command server (libfranka always connects there)."""

_ERROR_NAME = re.compile(r'"([a-z_]+)"')
log = logging.getLogger(__name__)


def _policy(tid: int = 0) -> tuple[int, int] | None:
    """Thread ``tid``'s (0: the calling thread's) scheduling policy and priority; None where there is none (not Linux)."""
    try:
        return os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority
    except (AttributeError, OSError):
        return None


def _set_policy(policy: tuple[int, int] | None, tid: int = 0) -> bool:
    """Give thread ``tid`` (0: the calling one) ``policy``; returns whether the system allowed it."""
    if policy is None:
        return False
    try:
        os.sched_setscheduler(tid, policy[0], os.sched_param(policy[1]))
        return True
    except (AttributeError, OSError):
        return False


def _realtime() -> tuple[int, int] | None:
    """SCHED_FIFO at its highest priority: what libfranka gives its control thread (None where there is none)."""
    try:
        return os.SCHED_FIFO, os.sched_get_priority_max(os.SCHED_FIFO)
    except (AttributeError, OSError):
        return None


class RobotStop(SimulationError):
    """The robot run ended before its end; :attr:`reason` says why in a few words, the message in full.

    Attributes:
        reason: "interrupted", "stop button", "watchdog", "stall", "guard", "connection lost",
            "unreachable", "too far", "approach", or the libfranka error's name
            (e.g. "communication_constraints_violation").
    """

    def __init__(self, reason: str, detail: str = "") -> None:
        self.reason = reason
        self.detail = detail
        super().__init__(f"{reason}: {detail}" if detail else reason)


def import_pylibfranka() -> Any:
    """``pylibfranka``, or :class:`RobotStop` saying how to install it."""
    try:
        import pylibfranka
    except ImportError as e:
        raise RobotStop(
            "pylibfranka missing", f"the robot needs pylibfranka >= 0.18: pip install '.[robot]' in the project's folder ({e})"
        ) from None
    return pylibfranka


def _libfranka_reason(e: Exception) -> RobotStop:
    """A libfranka exception as a stop naming its error (the first ``"name"`` in its message)."""
    text = str(e).strip()
    names = _ERROR_NAME.findall(text)
    if names:
        return RobotStop(names[0], text)
    kind = type(e).__name__
    if kind == "NetworkException":
        return RobotStop("connection lost", text)
    return RobotStop(kind, text)


class FrankaPlant:
    """A real (or protocol-simulated) FR3 driven in torque control: a :class:`~server.engine.plant.Plant`.

    Build it with :meth:`connect`. Not thread-safe, except :meth:`request_stop`
    and the read-only attributes, which any thread may call or read.

    Attributes:
        n, joint_names, dt, xml, model: As the preset's MuJoCo FR3 (the scene and the reference use them).
        torque_lo, torque_hi: [N m] What may be sent: the preset's limits within the FR3's.
        host: The robot's address.
        safety: The rules (:class:`~server.robot.safety.SafetyConfig`).
        moving: A motion (the approach or the law) is under way.
        stop_reason: Why the last motion ended early (None: it did not, or none ran).
    """

    def __init__(self, robot: Any, preset: Preset, *, host: str, safety: SafetyConfig, pylibfranka: Any) -> None:
        self._pf = pylibfranka
        self._robot = robot
        self.host = host
        self.safety = safety
        twin = MujocoPlant(_plant_config(preset))
        if twin.n != 7:
            raise RobotStop("not an FR3", f"plant.model {preset.plant.model!r} has {twin.n} joints; the FR3 has 7")
        self.n = 7
        self.joint_names = twin.joint_names
        self.xml = twin.xml
        self.model: mujoco.MjModel = twin.model
        self._dt = float(preset.simulation.dt)
        if abs(self._dt - 0.001) > 1e-12:
            raise RobotStop("not 1 kHz", f"simulation.dt = {self._dt:g} s; the FR3's torque interface runs at dt = 0.001 s")
        self._shaper = TorqueShaper(-np.ones(7), np.ones(7), safety.rate_fraction * FR3_TORQUE_RATE * self._dt)
        self.configure(preset)
        # The approach starts wherever the arm is, maybe outside the preset's box: it keeps the FR3's own joint
        # ranges and a speed with room for the PD's lag above the move's own.
        rng = twin.q_range
        v = 1.5 * safety.approach_speed + safety.dq_margin
        self._approach_guard = StateGuard(rng[:, 0], rng[:, 1], -v, v, q_margin=0.0, dq_margin=0.0)
        self._active_guard = self.guard
        self._d = np.zeros(7)
        self._extra = np.zeros(7)
        self._stop = threading.Event()
        self._stop_why = ""
        self._ctrl: Any = None
        self._state: Any = None
        self._t_state = 0.0  # perf_counter when the pending state arrived
        self._samples = 0
        self._sent = np.zeros((1024, 7))
        self._compute = np.zeros(1024)  # [s] per apply(): from the state's arrival to the command (the law's time)
        self._n_compute = 0
        self.moving = False
        self.realtime_loop = False
        """Whether the last motion's thread ran at a realtime priority (SCHED_FIFO)."""
        self._priority_of: tuple[int, tuple[int, int] | None] | None = None  # (thread, its policy) while raised
        self._priority_said = False
        self.stop_reason: str | None = None
        self._counters: dict[str, float] = {}
        self._zero_counters()
        state = self._call(robot.read_once)
        self._q = np.array(state.q, dtype=float)
        self._dq = np.array(state.dq, dtype=float)
        self.robot_mode: str = state.robot_mode.name
        """The robot's mode when last read outside a motion (``Idle``, ``Reflex``, ...), ``Move`` during one."""

    def configure(self, preset: Preset) -> None:
        """Take ``preset``'s limits: what may be sent (its ``u_lo``/``u_hi`` within the FR3's) and the guard's box.

        A run calls it as it starts and at each retune (``server.engine.simulation``), from the thread that
        drives the plant, so the clip and the guard always follow the settings in force. The torque last sent
        is kept: the rate limit goes on from it.

        Raises:
            RobotStop: "guard" when a margin leaves no room inside the preset's box.
        """
        lim = preset.limits
        fr3 = np.asarray(FR3_TORQUE_LIMIT)
        lo = np.maximum(np.broadcast_to(np.asarray(lim.u_lo, dtype=float), (7,)), -fr3)
        hi = np.minimum(np.broadcast_to(np.asarray(lim.u_hi, dtype=float), (7,)), fr3)
        s = self.safety
        try:
            guard = StateGuard(lim.q_lo, lim.q_hi, lim.dq_lo, lim.dq_hi, q_margin=s.q_margin, dq_margin=s.dq_margin)
        except ValueError as e:
            raise RobotStop("guard", f"the preset's limits: {e}") from None
        self.torque_lo, self.torque_hi = lo, hi
        self._shaper.lo, self._shaper.hi = lo.copy(), hi.copy()
        if getattr(self, "_active_guard", None) is getattr(self, "guard", None):
            self._active_guard = guard
        self.guard = guard

    # -- building --------------------------------------------------------------------------------
    @classmethod
    def connect(cls, host: str, preset: Preset, *, realtime: bool = True, safety: SafetyConfig | None = None) -> FrankaPlant:
        """Connect to the robot at ``host`` (``realtime``: libfranka's ``kEnforce``, else ``kIgnore``).

        Raises:
            RobotStop: "unreachable" when nothing answers on TCP 1337 within
                ``safety.connect_timeout_s``; libfranka's error otherwise (a realtime
                kernel missing, another protocol version, ...).
        """
        safety = safety or SafetyConfig()
        pf = import_pylibfranka()
        try:  # libfranka itself waits a minute for a host that does not answer
            socket.create_connection((host, FCI_PORT), timeout=safety.connect_timeout_s).close()
        except OSError as e:
            raise RobotStop(
                "unreachable", f"nothing answers at {host}:{FCI_PORT} within {safety.connect_timeout_s:g} s ({e})"
            ) from None
        mode = pf.RealtimeConfig.kEnforce if realtime else pf.RealtimeConfig.kIgnore
        before = _policy()
        try:
            robot = pf.Robot(host, mode)
        except Exception as e:  # libfranka's exceptions share no base class in Python but FrankaException
            stop = _libfranka_reason(e)
            if type(e).__name__ == "RealtimeException":
                stop = RobotStop("no realtime kernel", f"{e}; on a simulator use --no-realtime")
            raise stop from None
        finally:  # libfranka raised this thread to SCHED_FIFO; the threads started from it are not the loop
            _set_policy(before)
        return cls(robot, preset, host=host, safety=safety, pylibfranka=pf)

    # -- the Plant interface ---------------------------------------------------------------------
    @property
    def dt(self) -> float:
        return self._dt

    @property
    def q(self) -> np.ndarray:
        return self._q.copy()

    @property
    def dq(self) -> np.ndarray:
        return self._dq.copy()

    @property
    def time(self) -> float:
        return self._samples * self._dt

    @property
    def clips(self) -> int:
        """Cycles since :meth:`reset` whose torque the shaper clipped or rate limited."""
        return int(self._shaper.limited)

    @property
    def warnings(self) -> dict[str, int]:
        return {}

    @property
    def u_sent(self) -> np.ndarray:
        """[N m] The torque written in each cycle since :meth:`reset`, shape (cycles, 7) (a view)."""
        return self._sent[: self._samples]

    @property
    def held(self) -> np.ndarray:
        """[N m] The torque last sent (the robot holds it until the next cycle), a copy."""
        return self._shaper.last.copy()

    @property
    def compute_s(self) -> np.ndarray:
        """[s] For each :meth:`apply` since :meth:`reset`: the time from the pending state's arrival to the call (a view)."""
        return self._compute[: self._n_compute]

    @property
    def counters(self) -> dict[str, float]:
        """cycles, clipped, rate_limited, success_rate (the robot's, last read), worst_gap_s (between states)."""
        c = dict(self._counters)
        c.update(cycles=self._samples, clipped=self._shaper.clipped, rate_limited=self._shaper.rate_limited)
        return c

    def read(self) -> tuple[np.ndarray, np.ndarray]:
        """(q, dq) read from the robot now, outside a motion (during one: the last state of the cycle)."""
        if self._ctrl is None:
            state = self._call(self._robot.read_once)
            self._q = np.array(state.q, dtype=float)
            self._dq = np.array(state.dq, dtype=float)
            self.robot_mode = state.robot_mode.name
        return self.q, self.dq

    def set_disturbance(self, d: np.ndarray | None, extra: np.ndarray | None = None) -> None:
        """Add the disturbance d of eq:ptcuel_eom to what is sent (u - d - extra), shaped like every command."""
        self._d = np.zeros(7) if d is None else np.asarray(d, dtype=float).reshape(7)
        self._extra = np.zeros(7) if extra is None else np.asarray(extra, dtype=float).reshape(7)

    def check(self) -> None:
        """Nothing to check between calls: every stop is raised by the call it happens in."""

    def request_stop(self, why: str = "stop button") -> None:
        """End the motion at the next cycle; the running :meth:`apply` or :meth:`reset` then raises ``RobotStop(why)``."""
        self._stop_why = why
        self._stop.set()

    def reset(self, q0: np.ndarray, dq0: np.ndarray) -> None:
        """Move the arm slowly (min-jerk) to ``q0`` and hold it there, at time 0 with a zero command.

        Raises:
            RobotStop: "too far" when the arm is farther than ``safety.approach_max_rad`` from ``q0`` on
                some joint (nothing moves), "approach" when it does not arrive in time, or any stop.
        """
        q0 = np.asarray(q0, dtype=float).reshape(7)
        if np.any(np.asarray(dq0, dtype=float) != 0):
            raise RobotStop("approach", "a robot run starts at rest: initial.dq must be zero")
        self.finish()
        self._stop.clear()
        self.stop_reason = None
        state = self._call(self._robot.read_once)
        q = np.array(state.q, dtype=float)
        far = np.abs(q0 - q)
        if np.max(far) > self.safety.approach_max_rad:
            i = int(np.argmax(far))
            raise RobotStop(
                "too far",
                f"joint {i + 1} is at {q[i]:.3f} rad, {far[i]:.3f} rad from the initial posture {q0[i]:.3f} rad "
                f"(at most {self.safety.approach_max_rad:g} rad: move the arm closer by hand, or raise --approach-max)",
            )
        inside = self.guard.check(q0, np.zeros(7))
        if inside is not None:
            raise RobotStop("approach", f"the initial posture is outside the guard box: {inside}")
        self._start_motion()
        self._active_guard = self._approach_guard
        try:
            self._approach(min_jerk(self._q, q0, self.safety.approach_speed), q0)
        finally:
            self._active_guard = self.guard
        # The law's run starts here: time 0, counts zeroed, the torque held by the approach kept as the shaper's start.
        self._samples = 0
        self._n_compute = 0
        held = self._shaper.last.copy()
        self._shaper.reset(held)
        self._zero_counters()

    def apply(self, u: np.ndarray, n_samples: int) -> tuple[np.ndarray, np.ndarray]:
        """Answer the pending state with ``u`` (shaped), read the next; ``n_samples`` times.

        Raises:
            RobotStop: a guard, the watchdog, a stall, a stop request or a libfranka error; the motion
                is finished first where the link still stands.
        """
        if self._ctrl is None:
            raise RobotStop(self.stop_reason or "not moving", "no motion is under way: reset() starts one")
        compute = time.perf_counter() - self._t_state
        if self._samples:
            j = self._n_compute
            if j >= len(self._compute):
                self._compute = np.concatenate([self._compute, np.zeros_like(self._compute)])
            self._compute[j] = compute
            self._n_compute = j + 1
        if compute > self.safety.overrun_s and self._samples:
            self._abort("watchdog", f"the law took {1e3 * compute:.1f} ms (at most {1e3 * self.safety.overrun_s:g} ms)")
        cmd = np.asarray(u, dtype=float) - self._d - self._extra
        qs = np.empty((n_samples, 7))
        dqs = np.empty((n_samples, 7))
        for i in range(n_samples):
            self._cycle(cmd)
            qs[i] = self._q
            dqs[i] = self._dq
        return qs, dqs

    # -- the cycle -------------------------------------------------------------------------------
    def _cycle(self, cmd: np.ndarray) -> None:
        """Send one shaped command for the pending state, then wait for and check the next state."""
        if self._stop.is_set():
            self._abort(self._stop_why or "stop button", "stopped on request")
        tau = self._shaper(cmd)
        self._write(tau, finished=False)
        k = self._samples
        if k >= len(self._sent):
            self._sent = np.concatenate([self._sent, np.zeros_like(self._sent)])
        self._sent[k] = tau
        self._samples = k + 1
        self._read()
        bad = self._active_guard.check(self._q, self._dq)
        if bad is not None:
            self._abort("guard", bad)

    def _read(self) -> None:
        t0 = time.perf_counter()
        try:
            state, _ = self._ctrl.readOnce()
        except Exception as e:
            self._lost(e)
        now = time.perf_counter()
        self._state = state
        self._q = np.array(state.q, dtype=float)
        self._dq = np.array(state.dq, dtype=float)
        gap = now - self._t_state
        c = self._counters
        if gap > c["worst_gap_s"] and self._t_state:
            c["worst_gap_s"] = gap
        c["success_rate"] = float(state.control_command_success_rate)
        self._t_state = now
        if now - t0 > self.safety.stall_s:
            self._abort(
                "stall", f"the robot's state came {1e3 * (now - t0):.0f} ms late (at most {1e3 * self.safety.stall_s:g} ms)"
            )

    def _write(self, tau: np.ndarray, *, finished: bool) -> None:
        cmd = self._pf.Torques(tau.tolist())
        if finished:
            cmd.motion_finished = True
        try:
            self._ctrl.writeOnce(cmd)
        except Exception as e:
            self._lost(e)

    def _lost(self, e: Exception):
        """A libfranka error mid-motion: the motion is over on the robot's side; raise it named."""
        self._ctrl = None
        self.moving = False
        self._restore_priority()
        stop = _libfranka_reason(e)
        self.stop_reason = stop.reason
        raise stop from None

    def _abort(self, reason: str, detail: str):
        """End the motion now (``motion_finished`` with the torque last sent) and raise ``RobotStop(reason)``.

        Where the robot had already ended it with an error of its own, that error is the reason (ours in the detail).
        """
        self.stop_reason = reason
        try:
            self.finish()
        except RobotStop as robot:
            self.stop_reason = robot.reason
            raise RobotStop(robot.reason, f"{robot.detail} (after {reason}: {detail})") from None
        raise RobotStop(reason, detail)

    def finish(self) -> None:
        """End the motion under way, if any: answer the pending state with ``motion_finished``.

        A libfranka error on the way (the robot had already stopped it) is raised named.
        """
        if self._ctrl is None:
            return
        try:
            self._write(self._shaper.last, finished=True)
        finally:
            self._ctrl = None
            self.moving = False
            self._restore_priority()

    def close(self) -> None:
        """Finish any motion and let go of the robot."""
        try:
            self.finish()
        except RobotStop:
            pass
        self._robot = None

    # -- helpers ---------------------------------------------------------------------------------
    def _raise_priority(self) -> None:
        """The calling thread (it drives the motion) at SCHED_FIFO's highest priority until the motion ends, where
        allowed (libfranka's ``kEnforce`` needs it; under ``kIgnore`` a refusal is said once and the loop goes on)."""
        tid = threading.get_native_id()
        before = _policy()
        self.realtime_loop = _set_policy(_realtime())
        self._priority_of = (tid, before) if self.realtime_loop else None
        if not self.realtime_loop and not self._priority_said:
            self._priority_said = True
            log.info("the robot's loop runs without a realtime priority (SCHED_FIFO refused: no CAP_SYS_NICE)")

    def _restore_priority(self) -> None:
        """The motion's thread gets its own policy back (from whichever thread ends the motion)."""
        if self._priority_of is not None:
            tid, before = self._priority_of
            self._priority_of = None
            _set_policy(before, 0 if tid == threading.get_native_id() else tid)

    def _zero_counters(self) -> None:
        self._counters = {"success_rate": float("nan"), "worst_gap_s": 0.0}

    def _call(self, fn, *args):
        try:
            return fn(*args)
        except Exception as e:
            raise _libfranka_reason(e) from None

    def _start_motion(self) -> None:
        try:
            self._ctrl = self._robot.start_torque_control()
        except Exception as e:
            raise _libfranka_reason(e) from None
        self.moving = True
        self.robot_mode = "Move"
        self._raise_priority()
        self._shaper.reset()
        self._samples = 0
        self._t_state = 0.0
        self._read()

    def _approach(self, move: MinJerk, q0: np.ndarray) -> None:
        """Follow ``move`` with the joint PD, then wait until the arm is at ``q0`` and at rest."""
        s = self.safety
        kp = np.asarray(s.approach_stiffness)
        kd = np.asarray(s.approach_damping)
        end = move.duration + s.approach_settle_s
        while True:
            t = self._samples * self._dt
            qd, dqd = move.at(t)
            if (
                t >= move.duration
                and np.max(np.abs(self._q - q0)) < s.approach_tol_rad
                and np.max(np.abs(self._dq)) < s.approach_tol_dq
            ):
                return
            if t > end:
                i = int(np.argmax(np.abs(self._q - q0)))
                self._abort(
                    "approach",
                    f"the arm did not reach the initial posture within {end:.1f} s: joint {i + 1} is "
                    f"{abs(self._q[i] - q0[i]):.4f} rad from it (at most {s.approach_tol_rad:g} rad)",
                )
            self._cycle(kp * (qd - self._q) + kd * (dqd - self._dq))


def _plant_config(preset: Preset):
    from server.engine.simulation import plant_config

    return plant_config(preset)
