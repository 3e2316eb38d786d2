"""What the live session asks of its simulation loop: typed commands in one queue, and their bounds.

The session's methods validate a request and append one command; the
runner (:mod:`server.live.session.runner`) drains the queue at the
monitoring instant it next simulates from (a reset at once) and applies the
commands in the order they came. Pause, resume and the speed are settings
the loop reads, not commands.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from server.schema import Preset

__all__ = [
    "SPEED_MIN",
    "SPEED_MAX",
    "STEP_PERIODS_MAX",
    "KICK_MAX_S",
    "Reset",
    "Step",
    "Kick",
    "ApplyLive",
    "Command",
    "AppliedChange",
    "CommandQueue",
    "check_speed",
]

SPEED_MIN = 0.1
SPEED_MAX = 100.0
STEP_PERIODS_MAX = 10_000
"""Most monitoring periods one :meth:`LiveSession.step` advances."""
_KICK_FRACTION = 0.25  # default kick: this share of each joint's torque limit
KICK_MAX_S = 1.0
"""[s] Longest kick (:meth:`LiveSession.kick`)."""


def check_speed(speed: float) -> None:
    """Raise ``ValueError`` unless ``speed`` is a target real-time factor in [SPEED_MIN, SPEED_MAX] or inf."""
    if isinstance(speed, bool) or not isinstance(speed, (int, float)) or math.isnan(speed):
        raise ValueError(f"speed = {speed!r} must be a number in [{SPEED_MIN}, {SPEED_MAX}] or inf")
    if not (math.isinf(speed) and speed > 0) and not SPEED_MIN <= speed <= SPEED_MAX:
        raise ValueError(f"speed = {speed!r} must be in [{SPEED_MIN}, {SPEED_MAX}] (real-time factor) or inf")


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

    @classmethod
    def checked(cls, torque: Sequence[float] | None, duration_s: float, lo: np.ndarray, hi: np.ndarray) -> Kick:
        """The kick asked for, checked against the arm's torque limits ``lo``, ``hi`` [N m]; None: a quarter of
        each joint's limit, alternating in sign from joint to joint.

        Raises:
            ValueError: naming the bad torque or duration and what is allowed.
        """
        n = len(hi)
        if torque is None:
            tau = _KICK_FRACTION * np.asarray(hi, dtype=float) * np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
        else:
            tau = np.asarray(torque, dtype=float)
            if tau.shape != (n,) or not np.all(np.isfinite(tau)):
                raise ValueError(f"kick torque must be {n} finite numbers [N m], got {list(np.ravel(tau))}")
            lim = np.maximum(np.abs(lo), np.abs(hi))
            if np.any(np.abs(tau) > lim):
                raise ValueError(f"kick torque must stay within the torque limits ±{lim.tolist()} N m")
        if not (isinstance(duration_s, (int, float)) and 0 < duration_s <= KICK_MAX_S):
            raise ValueError(f"kick duration_s = {duration_s!r} must be in (0, {KICK_MAX_S:g}] s")
        return cls(tuple(float(x) for x in tau), float(duration_s))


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


class CommandQueue:
    """The commands waiting for the loop, oldest first.

    Not thread-safe by itself: every call is made with the session's state lock held.
    """

    def __init__(self) -> None:
        self._q: deque[Command] = deque()

    def __iter__(self) -> Iterator[Command]:
        return iter(self._q)

    def __len__(self) -> int:
        return len(self._q)

    def append(self, cmd: Command) -> None:
        self._q.append(cmd)

    def put_back(self, cmd: Command) -> None:
        """Queue ``cmd`` before every other (one the loop took but could not apply yet)."""
        self._q.appendleft(cmd)

    def take_all(self) -> list[Command]:
        """Empty the queue; returns what it held, oldest first."""
        batch, self._q = list(self._q), deque()
        return batch

    def queue_reset(self) -> None:
        """Queue a :class:`Reset` (one right after another would build the same run again: not queued)."""
        if not (self._q and isinstance(self._q[-1], Reset)):
            self._q.append(Reset())

    def drop(self, kind: type) -> None:
        """Take the queued commands of ``kind`` out of the queue."""
        if any(isinstance(c, kind) for c in self._q):
            self._q = deque(c for c in self._q if not isinstance(c, kind))

    def has(self, kind: type) -> bool:
        """Whether a command of ``kind`` waits."""
        return any(isinstance(c, kind) for c in self._q)

    @property
    def pending_live(self) -> Preset | None:
        """The settings the queued :class:`ApplyLive` puts in force (None if none): the base of the next live change."""
        return next((c.preset for c in reversed(self._q) if isinstance(c, ApplyLive)), None)

    def steps(self) -> int:
        """Monitoring periods the queued :class:`Step` s ask for."""
        return sum(c.periods for c in self._q if isinstance(c, Step))
