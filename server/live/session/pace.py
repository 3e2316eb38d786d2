"""A shared budget of simulated time: many live sessions on one machine slow alike when it cannot hold them all.

Each session's loop thread (:class:`~server.live.session.runner.Runner`)
asks its :class:`Share` for the speed to pace at (:meth:`Share.speed`) and
tells it what each segment cost (:meth:`Share.spent`: simulated seconds and
the thread's CPU seconds). :class:`SharedBudget` turns the costs into one
allocation of simulated time: a session asking speed ``s`` whose loop costs
``c`` CPU seconds per simulated second needs ``c * s`` cores; when the active
sessions together need more than the budget's ``cores``, every session runs
at one common speed ``L`` (or its own asked speed, if lower), the level
whose cores add up to the budget (:func:`speed_levels`, water-filling over
speeds). So seats slow alike, whatever their measured costs (which are
noisy), and a student at "max" gets no more than the others unless there is
time to spare. The page shows the ``rate`` (speed given over speed asked)
when it is below 1.

``cores`` is what the loops may use when the machine gives it; a machine
busy with other work gives less. Each share also measures the speed its
loop achieved: when most sessions fall short of the speed they were given
(:data:`_SHORT`), the budget's :attr:`SharedBudget.capacity` drops to the
cores the loops did get, so the pages' rate stays true and no seat falls
behind another; it grows back by :data:`_GROW` per allocation while they
keep up. It never drops below :data:`_FLOOR` of ``cores``: a seat slows, it never stops.

Why a budget and not each loop for itself: the compiled call releases the
GIL but the Python of each segment around it does not, so the seats of a
classroom share about one core of Python; left to compete, each
seat falls behind by a different amount, and one whose lag passes the
runner's catch-up limit gives up while others run on.

A single-user session has no share (``pace=None``): paced as before.
Time comes from an injected clock, so the allocator's arithmetic is tested
without a wall clock (``tests/live/test_pace.py``).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable

from server.engine.simulation import Simulation
from server.schema import Preset

__all__ = ["SharedBudget", "Share", "LOOP_CORES", "SPEED_CAP", "speed_levels", "calibrate"]

LOOP_CORES = 0.6
"""[cores] What the classroom's loops may use together, by default. A segment's Python (around the compiled
call, which releases the GIL) holds the GIL, so all loops share about one core of Python with the pages (``ui.classroom.PAGE_CORES``) and the API: 12
``iiwa14_paper`` sessions held real time side by side without pages (``docs/classroom.md``)."""
SPEED_CAP = 100.0
"""An unpaced session (speed inf) counts as asking this speed (``SPEED_MAX``) for the allocation."""
_WINDOW_S = 0.5  # [s] of the clock over which a share's cost is measured
_IDLE_S = 3.0  # [s] a share whose loop did not ask for its speed this long is idle (paused): it needs nothing
_RECOMPUTE_S = 0.5  # [s] the allocation is recomputed at most this often
_EMA = 0.5  # weight of the newest window's cost
_SHORT = 0.8  # a loop that achieved less than this share of its paced speed over a window fell short
_GROW = 1.25  # the capacity's growth per allocation while the loops keep up (back to cores in ~7 s from the floor)
_FLOOR = 0.1  # the capacity's least, as a share of ``cores``: a machine busy for a while (30 seats building their
# runs at once) never brings the seats to a stop, and they are back at full speed within seconds of it
_DROP = 0.75  # the capacity's fall per allocation at most (a window that read short by chance costs little)


_CAL_RUN_S = 0.3  # [s] simulated: the calibration's run (a short reference to build)
_CAL_SEGMENT_S = 0.04  # [s] simulated per segment of the burst: a seat's at 1x (SEAT_TICK_S)


def calibrate(preset: Preset, *, engine: str = "auto", segments: int = 4) -> float:
    """[CPU s per simulated s] What one session of ``preset`` costs, from a short timed burst.

    A run of :data:`_CAL_RUN_S` (its reference is quick to build) advanced
    ``segments`` segments as a seat's loop does at 1x, each timed with the
    thread's CPU clock; the cheapest counts (the machine's noise only adds).
    About a second for ``iiwa14_paper``, mostly MuJoCo's model and the
    compiled loop's first load, which the first seat then finds done.
    """
    sim = Simulation(preset, duration=max(_CAL_RUN_S, (segments + 1) * _CAL_SEGMENT_S), engine=engine)
    n = max(1, int(round(_CAL_SEGMENT_S / sim.dt)))
    best = math.inf
    for _ in range(segments):
        k0, c0 = sim.k, time.thread_time()
        sim.advance(n)
        if sim.k > k0:
            best = min(best, (time.thread_time() - c0) / ((sim.k - k0) * sim.dt))
    return best if math.isfinite(best) else 0.0


def speed_levels(asked: list[float], costs: list[float], cores: float) -> list[float]:
    """The speed each session gets: min(asked, L), with the level L such that the cores add up to ``cores``.

    Args:
        asked: Each session's asked speed (finite).
        costs: [CPU s per simulated s] Each session's cost (> 0).
        cores: What they may use together.

    Max-min fair in simulated time: no session gets more than another that
    asked more, and all the cores are used when the sessions ask more.
    """
    out = list(asked)
    left, weight = float(cores), float(sum(costs))
    for i in sorted(range(len(asked)), key=lambda i: asked[i]):
        if weight <= 0:
            break
        level = left / weight
        if asked[i] <= level:  # asks less than the level: gets what it asks
            left -= costs[i] * asked[i]
            weight -= costs[i]
            continue
        for j in range(len(asked)):  # this one and every one asking more: the level
            if asked[j] >= asked[i]:
                out[j] = min(out[j], level)
        break
    return out


class Share:
    """One session's part of a :class:`SharedBudget` (made by :meth:`SharedBudget.share`).

    Only its session's loop thread calls :meth:`spent`; :meth:`speed` and
    :attr:`rate` may be read from any thread.
    """

    def __init__(self, budget: SharedBudget, cost: float | None) -> None:
        self._budget = budget
        self.cost = cost
        """[CPU s per simulated s] The loop's measured cost (None: not measured yet)."""
        self.asked = 1.0
        """The speed the session asks (its own setting)."""
        self.rate = 1.0
        """The share of the asked speed it is given (1: as asked)."""
        self.last_asked = -math.inf
        self.paced = 1.0
        """The speed it was last given."""
        self.used = 0.0
        """[cores] What its loop used over the last window."""
        self.short: bool | None = None
        """Whether its loop fell short of the speed given over its last window (None: no window closed since
        the last allocation)."""
        self._win_start: float | None = None
        self._win_sim = 0.0
        self._win_cpu = 0.0

    @property
    def need(self) -> float:
        """[cores] What the session needs at its asked speed (0 when idle or not measured)."""
        if self.cost is None:
            return 0.0
        return self.cost * min(self.asked, SPEED_CAP)

    def speed(self, asked: float) -> float:
        """The speed to pace at for an ``asked`` speed (inf: as fast as the budget gives)."""
        self.asked = asked
        now = self._budget.clock()
        if not self._budget.active(self, now):  # starts or resumes: it needs its part now, not at the next allocation
            self._budget.changed()
            self.hold()
        self.last_asked = now
        rate = self._budget.rate_of(self)
        self.paced = min(asked, SPEED_CAP) * rate if (rate < 1.0 or math.isinf(asked)) else asked
        return self.paced

    def spent(self, sim_s: float, cpu_s: float) -> None:
        """A segment simulated ``sim_s`` seconds for ``cpu_s`` seconds of the loop thread's CPU."""
        now = self._budget.clock()
        if self._win_start is None:  # the window starts at the end of this segment
            self._win_start = now
            return
        self._win_sim += sim_s
        self._win_cpu += cpu_s
        wall = now - self._win_start
        if wall >= _WINDOW_S and self._win_sim > 0:
            new = self._win_cpu / self._win_sim
            self.cost = new if self.cost is None else (1 - _EMA) * self.cost + _EMA * new
            self.used = self._win_cpu / wall
            self.short = self._win_sim / wall < _SHORT * self.paced
            self._win_start, self._win_sim, self._win_cpu = now, 0.0, 0.0

    def hold(self) -> None:
        """The loop does not simulate for a while (paused, a new run being built): the achieved speed is
        measured afresh after it, since a pause is not falling short."""
        self._win_start, self._win_sim, self._win_cpu = None, 0.0, 0.0

    def leave(self) -> None:
        """The session has stopped: it needs nothing more."""
        self._budget.leave(self)


class SharedBudget:
    """The cores the loops of many sessions share, allocated max-min fairly (see the module docstring).

    Args:
        cores: [cores] What the loops may use together (> 0).
        cost: [CPU s per simulated s] A new share's cost until it is measured (a calibration; None: 0).
        clock: Seconds, monotonic (tests pass a fake one).
    """

    def __init__(
        self, cores: float = LOOP_CORES, *, cost: float | None = None, clock: Callable[[], float] = time.monotonic
    ) -> None:
        if not (isinstance(cores, (int, float)) and cores > 0 and math.isfinite(cores)):
            raise ValueError(f"cores = {cores!r} must be a number > 0")
        self.cores = float(cores)
        self.capacity = self.cores
        """[cores] What the loops are given now: ``cores``, or less while the machine gives them less."""
        self.cost = cost
        self.clock = clock
        self._lock = threading.Lock()
        self._shares: list[Share] = []
        self._computed = -math.inf

    def share(self) -> Share:
        """A new session's share."""
        s = Share(self, self.cost)
        with self._lock:
            self._shares.append(s)
            self._computed = -math.inf
        return s

    def leave(self, share: Share) -> None:
        with self._lock:
            if share in self._shares:
                self._shares.remove(share)
            self._computed = -math.inf

    def changed(self) -> None:
        """Allocate afresh at the next question (a share started, resumed or left)."""
        self._computed = -math.inf

    @property
    def shares(self) -> int:
        """Sessions holding a share."""
        return len(self._shares)

    def active(self, share: Share, now: float) -> bool:
        """Whether ``share``'s loop asked for its speed within :data:`_IDLE_S` (a paused one does not ask)."""
        return now - share.last_asked <= _IDLE_S

    def rate_of(self, share: Share) -> float:
        """The rate ``share`` is given now (the allocation recomputed at most every :data:`_RECOMPUTE_S`)."""
        now = self.clock()
        with self._lock:
            if now - self._computed >= _RECOMPUTE_S:
                self._allocate(now)
        return share.rate

    def _allocate(self, now: float) -> None:
        """Give every share its rate (lock held)."""
        self._computed = now
        live = [s for s in self._shares if self.active(s, now) and s.cost]
        measured = [s for s in live if s.short is not None]  # a window closed since the last allocation
        if measured and 2 * sum(bool(s.short) for s in measured) > len(measured):  # most fell short: what they got
            got = 1.05 * sum(s.used for s in live)
            self.capacity = min(self.cores, max(_DROP * self.capacity, got, _FLOOR * self.cores))
        elif measured:
            self.capacity = min(self.cores, self.capacity * _GROW)
        for s in measured:
            s.short = None  # each window counts once
        asked = [min(s.asked, SPEED_CAP) for s in live]
        given = speed_levels(asked, [s.cost or 0.0 for s in live], self.capacity)
        for s, a, got in zip(live, asked, given):
            s.rate = 1.0 if got >= a * (1 - 1e-9) else got / a
        for s in self._shares:
            if s not in live:  # idle, or its cost not known yet
                s.rate = 1.0

    def holds(self, speed: float = 1.0) -> int | None:
        """Sessions at ``speed`` the budget holds at once, at its calibrated cost (None: not calibrated)."""
        if not self.cost:
            return None
        return int(self.cores / (self.cost * min(speed, SPEED_CAP)))

    def rates(self) -> list[float]:
        """Every share's rate, as of the last allocation (for tests and the start message)."""
        with self._lock:
            return [s.rate for s in self._shares]
