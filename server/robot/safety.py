"""What stands between the law and a real arm: the torque shaper, the state guard and the approach move.

Pure numpy, no robot library: each piece is tested on its own
(``tests/robot/test_safety.py``) and used by :class:`server.robot.franka.FrankaPlant`.

- :class:`TorqueShaper` clips every command to the preset's torque limits and
  the arm's, then limits its change per 1 ms cycle below the FR3's torque rate
  (1000 N m/s, above which the robot stops with
  ``controller_torque_discontinuity``). A held torque that jumps at an event
  (``eq:petc_mechanism``) thus reaches the robot as a ramp of a few
  milliseconds; every sample changed by either rule is counted.
- :class:`StateGuard` ends a run when the measured state comes within a
  margin of the preset's box (``limits.q_lo``/``q_hi``, ``dq_lo``/``dq_hi``):
  its bounds sit inside the box, so the run ends before a limit is reached,
  naming the joint, the value and the bound.
- :func:`min_jerk` is the slow joint move from wherever the arm is to the
  preset's initial posture before the law starts; :func:`approach_gains` the
  joint PD that follows it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "FR3_TORQUE_LIMIT",
    "FR3_TORQUE_RATE",
    "SafetyConfig",
    "TorqueShaper",
    "StateGuard",
    "MinJerk",
    "min_jerk",
]

FR3_TORQUE_LIMIT = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)
"""[N m] The FR3's joint torque limits (Franka's published "Limits for Franka Research 3"; ``models/robot_facts.yaml``)."""
FR3_TORQUE_RATE = 1000.0
"""[N m/s] The FR3's limit on the commanded torque's rate of change."""


@dataclass(frozen=True)
class SafetyConfig:
    """The safety rules of a robot run; every field has the default an engineer beside a real arm expects.

    Attributes:
        approach_speed: [rad/s] Peak joint speed of the move to the initial posture.
        approach_max_rad: [rad] The arm may be at most this far (on any joint) from the
            initial posture; farther, the run is refused before anything moves.
        approach_tol_rad: [rad] The move has arrived when every joint is this close ...
        approach_tol_dq: [rad/s] ... and this slow.
        approach_settle_s: [s] Time allowed after the move's end to arrive.
        approach_stiffness: [N m/rad] The joint PD that follows the move (per joint).
        approach_damping: [N m s/rad] Its damping (per joint).
        rate_fraction: The shaper's rate limit as a fraction of :data:`FR3_TORQUE_RATE`.
        q_margin: [rad] The guard ends the run this close to the preset's joint limits (its bounds inside them).
        dq_margin: [rad/s] The guard ends the run this close to the preset's velocity limits.
        overrun_s: [s] A law computation longer than this ends the run (the watchdog): 5 ms, 5 lost
            cycles, well before the 20 in a row after which the FCI stops with
            ``communication_constraints_violation``.
        stall_s: [s] A wait for the robot's next state longer than this ends the run.
        connect_timeout_s: [s] How long a host may take to answer at all.
    """

    approach_speed: float = 0.25
    approach_max_rad: float = 1.0
    approach_tol_rad: float = 0.02
    approach_tol_dq: float = 0.02
    approach_settle_s: float = 3.0
    approach_stiffness: tuple[float, ...] = (600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 150.0)
    approach_damping: tuple[float, ...] = (50.0, 50.0, 50.0, 50.0, 30.0, 25.0, 15.0)
    rate_fraction: float = 0.8
    q_margin: float = 0.02
    dq_margin: float = 0.05
    overrun_s: float = 0.005
    stall_s: float = 0.1
    connect_timeout_s: float = 3.0

    def __post_init__(self) -> None:
        for name, (lo, hi) in SAFETY_RANGES.items():
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"{name} = {v!r} is outside [{lo:g}, {hi:g}]")
        for name in ("approach_stiffness", "approach_damping"):
            v = getattr(self, name)
            if len(v) != 7 or not all(math.isfinite(x) and x >= 0 for x in v):
                raise ValueError(f"{name} = {list(v)} must be 7 finite values >= 0")


SAFETY_RANGES: dict[str, tuple[float, float]] = {
    "approach_speed": (0.01, 0.5),
    "approach_max_rad": (0.0, 2.0),
    "approach_tol_rad": (1e-4, 0.1),
    "approach_tol_dq": (1e-4, 0.2),
    "approach_settle_s": (0.1, 30.0),
    "rate_fraction": (0.05, 0.95),
    "q_margin": (0.0, 0.2),
    "dq_margin": (0.0, 0.5),
    "overrun_s": (0.0005, 1.0),
    "stall_s": (0.002, 5.0),
    "connect_timeout_s": (0.1, 30.0),
}
"""The allowed range of each scalar of :class:`SafetyConfig` (the CLI's flags say it on bad input)."""


class TorqueShaper:
    """Clip to [lo, hi], then move at most ``max_step`` per cycle from the last torque sent.

    Args:
        lo, hi: [N m] Torque limits, shape (n,).
        max_step: [N m] Largest change per cycle (rate limit times the cycle).

    Attributes:
        last: [N m] The torque last returned (what the robot was sent).
        clipped: Cycles in which some joint was clipped to [lo, hi].
        rate_limited: Cycles in which some joint's change was limited.
        limited: Cycles changed by either rule (the plant's ``clips``).
    """

    def __init__(self, lo: Sequence[float], hi: Sequence[float], max_step: float) -> None:
        self.lo = np.asarray(lo, dtype=float).copy()
        self.hi = np.asarray(hi, dtype=float).copy()
        if self.lo.shape != self.hi.shape or np.any(self.lo > 0) or np.any(self.hi < 0):
            raise ValueError(f"torque limits must bracket 0: lo = {self.lo}, hi = {self.hi}")
        if not max_step > 0:
            raise ValueError(f"max_step = {max_step!r} must be > 0 N m")
        self.max_step = float(max_step)
        self.reset()

    def reset(self, last: np.ndarray | None = None) -> None:
        """Start over from ``last`` (the torque the robot holds now; zero by default), counts zeroed."""
        self.last = np.zeros_like(self.lo) if last is None else np.clip(np.asarray(last, dtype=float), self.lo, self.hi)
        self.clipped = 0
        self.rate_limited = 0
        self.limited = 0

    def __call__(self, u: np.ndarray) -> np.ndarray:
        """The torque to send for the command ``u`` (a new array; :attr:`last` becomes it)."""
        c = np.minimum(np.maximum(u, self.lo), self.hi)
        clip = bool(np.any(c != u))
        step = c - self.last
        s = np.minimum(np.maximum(step, -self.max_step), self.max_step)
        rate = bool(np.any(s != step))
        self.last = self.last + s
        self.clipped += clip
        self.rate_limited += rate
        self.limited += clip or rate
        return self.last


class StateGuard:
    """The box a run must keep: the preset's joint and velocity limits, each moved inward by a margin.

    :meth:`check` returns None inside, else a sentence naming the first joint
    out, its value and the bound (the run's stop reason).

    Raises:
        ValueError: a margin leaves no room on some joint (its bounds would cross).
    """

    def __init__(self, q_lo, q_hi, dq_lo, dq_hi, *, q_margin: float, dq_margin: float) -> None:
        self.q_lo = np.asarray(q_lo, dtype=float) + q_margin
        self.q_hi = np.asarray(q_hi, dtype=float) - q_margin
        self.dq_lo = np.asarray(dq_lo, dtype=float) + dq_margin
        self.dq_hi = np.asarray(dq_hi, dtype=float) - dq_margin
        for name, lo, hi, m in (("q", self.q_lo, self.q_hi, q_margin), ("dq", self.dq_lo, self.dq_hi, dq_margin)):
            bad = np.flatnonzero(lo >= hi)
            if bad.size:
                i = int(bad[0])
                raise ValueError(
                    f"the guard's margin {m:g} leaves no room on {name}[{i + 1}]: its limits are less than {2 * m:g} apart"
                )

    def check(self, q: np.ndarray, dq: np.ndarray) -> str | None:
        if np.all(q >= self.q_lo) and np.all(q <= self.q_hi) and np.all(dq >= self.dq_lo) and np.all(dq <= self.dq_hi):
            return None
        for name, x, lo, hi, unit in (("q", q, self.q_lo, self.q_hi, "rad"), ("dq", dq, self.dq_lo, self.dq_hi, "rad/s")):
            bad = np.flatnonzero((x < lo) | (x > hi))
            if bad.size:
                i = int(bad[0])
                return f"{name}[{i + 1}] = {x[i]:.4f} {unit} left the guard box [{lo[i]:.4f}, {hi[i]:.4f}] {unit}"
        return "the state is not finite"  # NaN compares false everywhere


@dataclass(frozen=True)
class MinJerk:
    """A minimum-jerk joint move from ``start`` to ``goal`` in ``duration`` seconds (zero velocity and acceleration at both ends)."""

    start: np.ndarray
    goal: np.ndarray
    duration: float

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(q [rad], dq [rad/s]) at time t (held at the goal after the end)."""
        s = min(max(t / self.duration, 0.0), 1.0)
        p = s**3 * (10 - 15 * s + 6 * s * s)
        dp = 30 * s * s * (1 - s) ** 2 / self.duration
        d = self.goal - self.start
        return self.start + p * d, dp * d


def min_jerk(start: np.ndarray, goal: np.ndarray, speed: float, *, shortest: float = 0.5) -> MinJerk:
    """The move whose fastest joint peaks at ``speed`` [rad/s] (a minimum-jerk profile peaks at 1.875 x the mean speed)."""
    start = np.asarray(start, dtype=float)
    goal = np.asarray(goal, dtype=float)
    dist = float(np.max(np.abs(goal - start))) if start.size else 0.0
    return MinJerk(start.copy(), goal.copy(), max(shortest, 1.875 * dist / speed))
