"""Which rows of a run go out, where to, and the trigger test rebuilt from them: pure data, no rerun.

- the names every recording shares: :data:`APPLICATION_ID` and the timeline
  :data:`TIMELINE` (simulated time [s]);
- the entity paths of an n-joint run (:func:`entity_paths`), its joints
  keyed ``j1`` (base) to ``jn``; angles go out in degrees, as the page draws
  them, and their paths say so (``q_deg``, ``e_norm_deg``, ``de_norm_deg_s``:
  :data:`DEG`); torques in N m and times in s, as recorded;
- the decimation of the base-rate signals to <= :data:`CONTINUOUS_RATE_HZ`
  [Hz], aligned on the absolute sample index (:func:`decimation_stride`,
  :func:`decimated_indices`);
- the trigger test of eq:petc_mechanism at the monitoring instants, with
  what carries from one push to the next (:func:`trigger_rows`,
  :class:`TriggerRows`, :class:`TriggerCarry`).

The recording writer (:mod:`server.live.telemetry.recording`) sends these rows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controller.trigger import gap_and_threshold, held_input

APPLICATION_ID = "petc_dashboard"
"""The rerun application id of every run's recording: they share one viewer layout."""

TIMELINE = "sim_time"
"""The timeline: simulated time, a duration [s]."""

DEG = 180.0 / np.pi
"""Degrees per radian: the record keeps angles in rad (SI), rerun shows them in degrees, as the page does."""

CONTINUOUS_RATE_HZ = 1000.0
"""[Hz] At most this rate is streamed for the base-rate (continuous) signals."""


def decimation_stride(dt: float, rate_hz: float = CONTINUOUS_RATE_HZ) -> int:
    """Keep every stride-th base sample so continuous signals go out at <= ``rate_hz``.

    Args:
        dt: [s] Base sample period.
        rate_hz: [Hz] Highest rate to stream.

    Returns:
        ``max(1, round(1 / (rate_hz dt)))``; 10 for dt = 0.1 ms at 1 kHz.
    """
    if not dt > 0:
        raise ValueError(f"dt = {dt!r}: must be > 0 [s]")
    return max(1, int(round(1.0 / (rate_hz * dt))))


def decimated_indices(k0: int, k1: int, stride: int) -> np.ndarray:
    """Absolute base-sample indices k in [k0, k1) with k % stride == 0.

    Aligned on the absolute index, not on k0, so pushing [0, a) then [a, b)
    keeps exactly the rows that pushing [0, b) keeps, whatever a is.

    Args:
        k0: First base sample of the range.
        k1: One past the last.
        stride: From :func:`decimation_stride`.
    """
    if stride < 1:
        raise ValueError(f"stride = {stride!r}: must be >= 1")
    if k1 <= k0:
        return np.zeros(0, dtype=np.int64)
    first = -(-k0 // stride) * stride  # the first multiple of stride >= k0
    return np.arange(first, k1, stride, dtype=np.int64)


@dataclass
class TriggerCarry:
    """What the trigger test carries from one push to the next.

    Attributes:
        u_held: [N m] (n,) The input applied before the next monitoring
            instant: the last transmitted u_c (zeros before the first event,
            as in the loop).
        t_last_event: [s] Time of the last event so far; None before the first.
    """

    u_held: np.ndarray
    t_last_event: float | None = None

    @classmethod
    def initial(cls, n: int) -> TriggerCarry:
        """The state before the first monitoring instant of an n-joint run."""
        return cls(u_held=np.zeros(n), t_last_event=None)


@dataclass(frozen=True)
class TriggerRows:
    """The trigger test at a block of monitoring instants (eq:petc_mechanism).

    Attributes:
        t: [s] (M,) The monitoring instants.
        gap: [N m] (M,) ||u_c(lh) - u||, u the input held until lh.
        threshold: [N m] (M,) alpha ||u|| + beta(lh).
        event_t: [s] (E,) Times of the events among them.
        event_gap: [N m] (E,) The gap at those events.
        iet_t: [s] (I,) Times of the events that have a predecessor.
        iet: [s] (I,) Time since the previous event (across pushes).
        carry: The state for the next block.
    """

    t: np.ndarray
    gap: np.ndarray
    threshold: np.ndarray
    event_t: np.ndarray
    event_gap: np.ndarray
    iet_t: np.ndarray
    iet: np.ndarray
    carry: TriggerCarry


def trigger_rows(
    t: np.ndarray,
    u_c: np.ndarray,
    event: np.ndarray,
    carry: TriggerCarry,
    *,
    alpha: float,
    beta0: float,
    T: float,
) -> TriggerRows:
    """Recompute the trigger test of eq:petc_mechanism from recorded rows.

    At a monitoring instant lh the loop transmits u_c(lh) iff
    ||u_c(lh) - u|| >= alpha ||u|| + beta(lh), with u the last transmitted
    input and beta(t) = beta0 (T - t) for t < T, 0 after
    (:func:`controller.trigger.held_input` and
    :func:`controller.trigger.gap_and_threshold` compute both sides). The
    record keeps u_c and the event flags; this carries u and the last event
    time across blocks, so that splitting the rows into pushes does not
    change the result, and adds the events and inter-event times.

    Args:
        t: [s] (M,) Monitoring instants, increasing.
        u_c: [N m] (M, n) The law's output there.
        event: (M,) bool, whether u_c was transmitted.
        carry: The state after the previous block (:meth:`TriggerCarry.initial` first).
        alpha: Relative threshold of the trigger, in (0, 1); one value, or one per row (retunes).
        beta0: [N m/s] Slope of the decaying absolute threshold; one value, or one per row.
        T: [s] Prescribed time, where beta vanishes.

    Returns:
        The gap, threshold, events and inter-event times; ``carry`` for the next block.
    """
    t = np.asarray(t, dtype=float)
    u_c = np.asarray(u_c, dtype=float)
    event = np.asarray(event, dtype=bool)
    m = t.shape[0]
    if u_c.shape[0] != m or event.shape != (m,):
        raise ValueError(f"t {t.shape}, u_c {u_c.shape} and event {event.shape} must have the same number of rows")
    ev = np.flatnonzero(event)
    # The input held at row j is u_c at the last event strictly before j, or the carried one.
    u_held = held_input(u_c, event, carry.u_held)
    gap, threshold = gap_and_threshold(u_c, u_held, t, alpha=alpha, beta0=beta0, T=T)

    event_t = t[ev]
    if ev.size:
        first_prev = np.nan if carry.t_last_event is None else carry.t_last_event
        prev = np.concatenate(([first_prev], event_t[:-1]))
        has_prev = ~np.isnan(prev)
        iet_t, iet = event_t[has_prev], (event_t - prev)[has_prev]
    else:
        iet_t, iet = np.zeros(0), np.zeros(0)

    new_carry = TriggerCarry(
        u_held=u_c[ev[-1]].copy() if ev.size else carry.u_held.copy(),
        t_last_event=float(event_t[-1]) if ev.size else carry.t_last_event,
    )
    return TriggerRows(t, gap, threshold, event_t, gap[ev], iet_t, iet, new_carry)


def _joint_keys(n: int) -> list[str]:
    return [f"j{i + 1}" for i in range(n)]


ANGLE_SERIES = ("q_deg", "q_ref_deg", "q_lo_deg", "q_hi_deg")
"""A joint's angle series under ``joints/jX/``, in degrees: q, the reference q_r, the position limits."""


def entity_paths(n: int) -> list[str]:
    """Every entity path a run of an n-joint arm sends data to (without the leading slash)."""
    paths = ["errors/e_norm_deg", "errors/de_norm_deg_s"]
    for j in _joint_keys(n):
        paths += [f"joints/{j}/{s}" for s in ANGLE_SERIES]
    for j in _joint_keys(n):
        paths += [f"torques/{j}/{s}" for s in ("u", "u_c", "u_lo", "u_hi")]
    paths += ["trigger/gap", "trigger/threshold", "trigger/events", "trigger/iet"]
    return paths
