"""What readers see of the live run: an immutable :class:`Snapshot` after each of the loop's segments.

The runner (the only writer of the run) publishes one after every segment
and every change of the loop's state; the page, the REST routes and the
rerun pump read the latest without a lock. The record's rows below
``n_samples`` / ``n_monitor`` are final (the loop only appends), so readers
may use them as they are.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from server.engine.record import RunRecord
from server.engine.simulation import Simulation
from server.schema import Preset
from server.schema.lineage import changed_against

if TYPE_CHECKING:
    from server.live.session.arm import ArmStatus

__all__ = ["Snapshot", "MONITOR_KEYS", "EventCount", "take_snapshot", "unrun_changes"]

MONITOR_KEYS = frozenset(("mon_idx", "u_c", "chi", "event", "xi", "psi_lo", "psi_hi"))
"""The record's arrays with one row per monitoring instant (the others: one per base sample)."""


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
        starting: A reset waits for its new run to be built (off the loop thread); meanwhile
            this is the run it replaces, still going (or holding at its end).
        rate: The share of ``speed`` a classroom's shared budget gives this session (1: all of it;
            below 1: more seats than the machine holds at real time, ``server.live.session.pace``).
        arm: The real arm the run drives (``server.live.session.arm.ArmStatus``: moving, stopped and why, its
            counts); None: a simulated plant.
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
    starting: bool = False
    rate: float = 1.0
    arm: ArmStatus | None = None

    @property
    def qpos_ref(self) -> np.ndarray:
        """The reference posture (for the ghost arm); same as ``q_ref``."""
        return self.q_ref

    def view(self) -> dict[str, np.ndarray]:
        """The filled part of every record array (no copy)."""
        a = self.record.arrays
        out = {}
        for k, v in a.items():
            out[k] = v[: self.n_monitor] if k in MONITOR_KEYS else v[: self.n_samples]
        return out


class EventCount:
    """The events of a run and the time of the last, counted from the monitoring rows added since the last call.

    The snapshot is taken after every segment; counting only the new rows
    keeps its cost independent of the run's length.
    """

    def __init__(self) -> None:
        self._seen = 0  # monitoring rows counted
        self.events = 0
        self.last_event_t = math.nan

    def restart(self) -> None:
        """A new run: count from its first row."""
        self._seen = 0

    def update(self, record: RunRecord) -> tuple[int, float]:
        """Count the rows of ``record`` added since the last call; returns (events, time of the last [s])."""
        a, nm = record.arrays, record.n_monitor
        m0 = self._seen if self._seen <= nm else 0
        if m0 == 0:
            self.events, self.last_event_t = 0, math.nan
        if nm > m0:
            idx = np.flatnonzero(a["event"][m0:nm])
            self.events += int(idx.size)
            if idx.size:
                self.last_event_t = float(a["t"][a["mon_idx"][m0 + idx[-1]]])
        self._seen = nm
        return self.events, self.last_event_t


def take_snapshot(
    sim: Simulation,
    events: EventCount,
    *,
    run_id: int,
    version: int,
    preset: Preset,
    configured: Preset,
    pending_reset: tuple[str, ...],
    paused: bool,
    speed: float,
    rtf: float,
    message: str,
    loop_runs: bool,
    starting: bool = False,
    rate: float = 1.0,
    arm: ArmStatus | None = None,
) -> Snapshot:
    """The :class:`Snapshot` of the run ``sim`` now (its latest sample and counts), with the loop's state given."""
    rec = sim.record
    nm = rec.n_monitor
    k = min(sim.k, sim.n_samples - 1)
    n_events, last_t = events.update(rec)
    return Snapshot(
        run_id=run_id,
        version=version,
        t=sim.k * sim.dt,
        q=sim.plant.q,
        dq=sim.plant.dq,
        q_ref=sim.q_ref[k].copy(),
        dq_ref=sim.dq_ref[k].copy(),
        record=rec,
        n_samples=rec.n_samples,
        n_monitor=nm,
        events=n_events,
        last_event_t=last_t,
        xi_norm=float(np.linalg.norm(rec.arrays["xi"][nm - 1])) if nm else 0.0,
        preset=preset,
        configured=configured,
        pending_reset=pending_reset,
        paused=paused,
        speed=speed,
        rtf=rtf,
        done=sim.done,
        joint_names=tuple(sim.plant.joint_names),
        message=message,
        loop_runs=loop_runs,
        starting=starting,
        rate=rate,
        arm=arm,
    )


def unrun_changes(snap: Snapshot) -> tuple[dict[str, list[Any]], dict[str, list[Any]]]:
    """How the configured settings (what Save and Export write) differ from the run ``snap`` shows.

    Returns:
        ``(not_run, before_retune)``: ``{"path": [the run's value, the configured value]}`` of the fields
        the run does not have in force (edits not yet run); and of the fields it ran with other values
        before a live change while it ran (its start against the configured settings), the first aside.
    """
    conf = snap.configured
    not_run = changed_against(snap.preset, conf)
    before: dict[str, list[Any]] = {}
    if snap.record.param_changes:
        before = {p: v for p, v in changed_against(snap.record.params, conf).items() if p not in not_run}
    return not_run, before
