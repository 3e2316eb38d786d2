"""Live telemetry of a run to a rerun viewer, and the run as a standalone ``.rrd``.

Every rerun call of the package lives in this module: rerun renames its API
often (``Scalar`` became ``Scalars``), so the rest of the code talks to
:class:`RerunStream`, :class:`TelemetryPump` and :func:`rrd_bytes` only.
Written against rerun-sdk 0.41. (Reading an ``.rrd`` back is the tests'
business: ``tests/live/conftest.py``.)

What is sent (timeline ``sim_time``, a duration in seconds; ``jX`` is the
joint's position in the arm, ``j1`` at the base, and the joint's own name is
the series label):

========================  =====================================================
entity                    what
========================  =====================================================
``errors/e_norm``         [rad] ||q - q_r||, base samples decimated to <= 1 kHz
``errors/de_norm``        [rad/s] ||dq - dq_r||, same rows
``joints/jX/q``           [rad] q_i (what the law saw), same rows
``joints/jX/q_ref``       [rad] the reference q_r,i, same rows
``joints/jX/q_lo|q_hi``   [rad] the preset's position limits, a line over the run
``torques/jX/u``          [N m] the applied (held) command, decimated rows
``torques/jX/u_c``        [N m] the law's output, every monitoring instant
``torques/jX/u_lo|u_hi``  [N m] the preset's torque limits, a line over the run
``trigger/gap``           [N m] ||u_c(lh) - u|| of eq:petc_mechanism, every instant
``trigger/threshold``     [N m] alpha ||u|| + beta(lh) of eq:petc_mechanism
``trigger/events``        [N m] one point per event, at its gap
``trigger/iet``           [s] one point per event: time since the previous event
========================  =====================================================

The run record (:mod:`server.engine.record`) is the only data source; the
simulation loop only appends to it, so the rows below ``n_samples`` and
``n_monitor`` can be read from another thread without a lock.

Telemetry never raises into the simulation: :meth:`RerunStream.push`,
:meth:`RerunStream.start_run` (for rerun failures) and the
:class:`TelemetryPump` catch and log (``logging``) what fails.

Typical use::

    stream = RerunStream(grpc_port=9876, web_port=9090)
    print("open", stream.viewer_url)
    pump = TelemetryPump(stream, dashboard.snapshot)   # snapshot(): run_id, record, ...
    pump.start()
    ...
    pump.stop()
    stream.close()
"""

from __future__ import annotations

import logging
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol
from urllib.parse import quote

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
import rerun_bindings  # flush_and_cleanup_orphaned_recordings: see _release_dropped_recordings

from controller.trigger import gap_and_threshold, held_input
from server.engine.record import RunRecord

if TYPE_CHECKING:
    from server.schema import Preset

__all__ = [
    "APPLICATION_ID",
    "TIMELINE",
    "RRD_MAGIC",
    "RerunStream",
    "TelemetryPump",
    "TelemetrySnapshot",
    "TriggerCarry",
    "TriggerRows",
    "decimation_stride",
    "decimated_indices",
    "trigger_rows",
    "entity_paths",
    "rrd_bytes",
    "stale_viewers",
    "reclaim_ports",
]

log = logging.getLogger(__name__)

APPLICATION_ID = "petc_dashboard"
"""The rerun application id of every run's recording: they share one viewer layout."""

TIMELINE = "sim_time"
"""The timeline: simulated time, a duration [s]."""

RRD_MAGIC = b"RRF2"
"""The first bytes of an .rrd file written by rerun 0.41."""

CONTINUOUS_RATE_HZ = 1000.0
"""[Hz] At most this rate is streamed for the base-rate (continuous) signals."""

SERVER_MEMORY_LIMIT = "512MB"
"""What the gRPC server buffers for late viewers; beyond it the oldest data is dropped."""

_FLUSH_TIMEOUT_S = 2.0

# Colours [RGB]: one per series kind, the same in every joint's view.
_BLUE = (31, 119, 180)
_ORANGE = (255, 127, 14)
_GREEN = (44, 160, 44)
_RED = (214, 39, 40)
_GREY = (127, 127, 127)
_PURPLE = (148, 103, 189)


# -- pure helpers: which rows go out, and the trigger test -------------------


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


def entity_paths(n: int) -> list[str]:
    """Every entity path a run of an n-joint arm sends data to (without the leading slash)."""
    paths = ["errors/e_norm", "errors/de_norm"]
    for j in _joint_keys(n):
        paths += [f"joints/{j}/{s}" for s in ("q", "q_ref", "q_lo", "q_hi")]
    for j in _joint_keys(n):
        paths += [f"torques/{j}/{s}" for s in ("u", "u_c", "u_lo", "u_hi")]
    paths += ["trigger/gap", "trigger/threshold", "trigger/events", "trigger/iet"]
    return paths


# -- writing a run to a recording ---------------------------------------------


def _blueprint(n: int) -> rrb.Blueprint:
    """The viewer layout of an n-joint arm: one tab per group of signals, on the ``sim_time`` timeline.

    It depends on n only (joint names label the series, not the views), so
    runs of arms with the same n share it and a user's changes to it survive
    a reset.
    """
    keys = _joint_keys(n)
    return rrb.Blueprint(
        rrb.Tabs(
            rrb.TimeSeriesView(origin="/errors", name="errors"),
            rrb.Grid(
                *[rrb.TimeSeriesView(origin=f"/joints/{k}", name=f"{k} q [rad]") for k in keys],
                name="joints",
            ),
            rrb.Grid(
                *[rrb.TimeSeriesView(origin=f"/torques/{k}", name=f"{k} u [N m]") for k in keys],
                name="torques",
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(
                    origin="/trigger",
                    contents=["$origin/gap", "$origin/threshold", "$origin/events"],
                    name="trigger test [N m] (eq:petc_mechanism)",
                ),
                rrb.TimeSeriesView(origin="/trigger/iet", name="inter-event time [s]"),
                name="trigger",
            ),
            active_tab="errors",
        ),
        # The viewer opens on the simulation's timeline, following the newest row (its default, log_time,
        # holds nothing of ours: the view was empty until the user found the timeline menu).
        rrb.TimePanel(state="collapsed", timeline=TIMELINE, play_state="following"),
        collapse_panels=True,
    )


_layout_lock = threading.Lock()
_layout_streams: dict[int, rr.RecordingStream] = {}


def _layout(n: int) -> rerun_bindings.PyMemorySinkStorage:
    """The viewer layout of an n-joint arm, ready to send once (a rerun memory-sink storage).

    ``rec.send_blueprint(bp)`` and ``rec.connect_grpc(url, default_blueprint=bp)``
    each create a new blueprint recording that rerun 0.41 never frees (two
    native threads and its buffers, even after
    ``flush_and_cleanup_orphaned_recordings``). So each n gets one blueprint
    stream for the life of the process, and every send re-logs the layout
    into a fresh memory sink of it: the same content as the SDK's
    ``create_in_memory_blueprint``, without a stream per run. A storage is
    drained by the send that takes it: call this once per send.
    """
    with _layout_lock:
        stream = _layout_streams.get(n)
        if stream is None:
            stream = rr.RecordingStream._from_native(
                rerun_bindings.new_blueprint(
                    application_id=APPLICATION_ID, make_default=False, make_thread_default=False, default_enabled=True
                )
            )
            _layout_streams[n] = stream
        mem = stream.memory_recording()  # the sink first: everything logged below lands in it
        stream.set_time("blueprint", sequence=0)
        _blueprint(n).to_blueprint()._log_to_stream(stream)
        stream.flush()
        return mem.storage


def _send_layout(rec: rr.RecordingStream, n: int) -> None:
    """Make the n-joint layout the recording's active and default blueprint."""
    rerun_bindings.send_blueprint(_layout(n), True, True, recording=rec.to_native())


class _RunWriter:
    """Sends one run's rows to one recording; keeps what carries across pushes.

    Used by the live stream and by :func:`rrd_bytes`, so both send the same
    entities with the same rows.
    """

    def __init__(self, rec: rr.RecordingStream, preset: Preset, joint_names: Sequence[str]) -> None:
        lim = preset.limits
        n = len(joint_names)
        for name in ("q_lo", "q_hi", "u_lo", "u_hi"):
            if len(getattr(lim, name)) != n:
                raise ValueError(f"limits.{name} has {len(getattr(lim, name))} values but joint_names has {n}")
        self.rec = rec
        self.n = n
        self.joint_names = list(joint_names)
        self.keys = _joint_keys(n)
        self.dt = float(preset.simulation.dt)
        self.stride = decimation_stride(self.dt)
        self.carry = TriggerCarry.initial(n)

    def _styles(self) -> list[tuple[str, rr.AsComponents]]:
        """(entity path, its style): the names and colours of the series."""
        out: list[tuple[str, rr.AsComponents]] = [
            ("errors/e_norm", rr.SeriesLines(colors=[_BLUE], names=["||e|| [rad]"])),
            ("errors/de_norm", rr.SeriesLines(colors=[_ORANGE], names=["||de|| [rad/s]"])),
        ]
        for k, nm in zip(self.keys, self.joint_names):
            out += [
                (f"joints/{k}/q", rr.SeriesLines(colors=[_BLUE], names=[f"q {nm}"])),
                (f"joints/{k}/q_ref", rr.SeriesLines(colors=[_GREEN], widths=[1.0], names=[f"q_ref {nm}"])),
                (f"torques/{k}/u", rr.SeriesLines(colors=[_BLUE], names=[f"u {nm} (held)"], interpolation_mode="StepAfter")),
                (f"torques/{k}/u_c", rr.SeriesLines(colors=[_ORANGE], widths=[1.0], names=[f"u_c {nm}"])),
            ]
            out += [(f"joints/{k}/{s}", rr.SeriesLines(colors=[_RED], widths=[1.0], names=[s])) for s in ("q_lo", "q_hi")]
            out += [(f"torques/{k}/{s}", rr.SeriesLines(colors=[_RED], widths=[1.0], names=[s])) for s in ("u_lo", "u_hi")]
        return out + [
            ("trigger/gap", rr.SeriesLines(colors=[_BLUE], widths=[1.0], names=["||u_c - u||"])),
            (
                "trigger/threshold",
                rr.SeriesLines(colors=[_RED], widths=[1.0], names=["alpha ||u|| + beta(t)"], interpolation_mode="StepAfter"),
            ),
            ("trigger/events", rr.SeriesPoints(colors=[_PURPLE], markers=["Circle"], marker_sizes=[3.0], names=["event"])),
            (
                "trigger/iet",
                rr.SeriesPoints(colors=[_GREY], markers=["Circle"], marker_sizes=[2.0], names=["inter-event time [s]"]),
            ),
        ]

    def send_styles(self, *, static: bool = True) -> None:
        """Names and colours of the series, once per recording.

        Static in a file. The live stream sends them as data at t = 0 of the
        run instead (``static=False``; a series reads its style latest-at,
        so it holds for the whole run): rerun's gRPC server never drops
        static data, and one static set per run (about 40 chunks, 0.2 MB in
        the viewer server) grew it without bound, past its memory limit.
        """
        if not static:
            self.rec.set_time(TIMELINE, duration=0.0)
        for path, style in self._styles():
            self.rec.log(path, style, static=static)
        if not static:
            self.rec.reset_time()

    def _send(self, path: str, t: np.ndarray, values: np.ndarray) -> None:
        if t.size == 0:
            return
        self.rec.send_columns(
            path,
            indexes=[rr.TimeColumn(TIMELINE, duration=t)],
            columns=rr.Scalars.columns(scalars=np.ascontiguousarray(values, dtype=float)),
        )

    def write(self, record: RunRecord, k0: int, k1: int, m0: int, m1: int) -> None:
        """Send base rows [k0, k1) decimated and monitoring rows [m0, m1), one call per entity."""
        a = record.arrays
        k0, k1 = max(0, int(k0)), min(int(k1), record.n_samples)
        m0, m1 = max(0, int(m0)), min(int(m1), record.n_monitor)
        t_all = a["t"]

        idx = decimated_indices(k0, k1, self.stride)
        if idx.size:
            t = t_all[idx]
            q, dq, u = a["q"][idx], a["dq"][idx], a["u"][idx]
            q_ref, dq_ref = a["q_ref"][idx], a["dq_ref"][idx]
            self._send("errors/e_norm", t, np.linalg.norm(q - q_ref, axis=1))
            self._send("errors/de_norm", t, np.linalg.norm(dq - dq_ref, axis=1))
            # The limits in force (they may be retuned live): drawn at the ends of each
            # push and on both sides of each retune inside it, so the lines step there.
            mon = a["mon_idx"][: record.n_monitor]
            starts, _ = record.parameter_sets()
            k_change = mon[starts[(starts > 0) & (starts < mon.size)]]
            inside = k_change[(k_change > idx[0]) & (k_change <= idx[-1])]
            ends = np.unique(np.concatenate([idx[[0, -1]], inside - 1, inside]))
            rows = np.maximum(np.searchsorted(mon, ends, side="right") - 1, 0)
            for name, group in (("q_lo", "joints"), ("q_hi", "joints"), ("u_lo", "torques"), ("u_hi", "torques")):
                lim = record.in_force(rows, "limits", name)
                for i, k in enumerate(self.keys):
                    self._send(f"{group}/{k}/{name}", t_all[ends], lim[:, i])
            for i, k in enumerate(self.keys):
                self._send(f"joints/{k}/q", t, q[:, i])
                self._send(f"joints/{k}/q_ref", t, q_ref[:, i])
                self._send(f"torques/{k}/u", t, u[:, i])

        if m1 > m0:
            t_mon = t_all[a["mon_idx"][m0:m1]]
            u_c = a["u_c"][m0:m1]
            # The trigger's parameters in force at each instant (the start's, then each retune's).
            rows = np.arange(m0, m1)
            alpha, beta0 = record.in_force(rows, "trigger", "alpha"), record.in_force(rows, "trigger", "beta0")
            T = float(record.params["controller"]["T"])  # applies on reset only
            tr = trigger_rows(t_mon, u_c, a["event"][m0:m1], self.carry, alpha=alpha, beta0=beta0, T=T)
            for i, k in enumerate(self.keys):
                self._send(f"torques/{k}/u_c", t_mon, u_c[:, i])
            self._send("trigger/gap", tr.t, tr.gap)
            self._send("trigger/threshold", tr.t, tr.threshold)
            self._send("trigger/events", tr.event_t, tr.event_gap)
            self._send("trigger/iet", tr.iet_t, tr.iet)
            self.carry = tr.carry


def _release_dropped_recordings() -> None:
    """Free the native side of every recording that no Python object holds any more.

    In rerun 0.41 a dropped ``RecordingStream`` keeps its two native threads
    (``RecordingStream``, ``ChunkBatcher``) and its buffers until
    ``flush_and_cleanup_orphaned_recordings`` runs, which the SDK itself calls
    only from ``rr.init`` (never used here: no global recording). A server
    that starts one recording per run, and one per ``.rrd`` download, would
    otherwise keep two threads and about 3 MB per run for its whole life.
    Call it after the last reference to a finished recording is gone.
    """
    try:
        rerun_bindings.flush_and_cleanup_orphaned_recordings()
    except Exception:
        log.exception("telemetry: releasing finished recordings failed")


def _new_recording(run_id: str, preset: Preset) -> rr.RecordingStream:
    # An explicit stream, never the global one: several runs and tests must not interfere.
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=run_id, make_default=False, make_thread_default=False)
    name = getattr(preset, "name", None)
    rec.send_recording_name(f"{name} ({run_id})" if name else run_id)
    return rec


def session_rrd(session: Any) -> bytes:
    """The current run of a ``LiveSession`` as ``.rrd`` bytes (from its snapshot; built in memory, nothing streamed)."""
    s = session.snapshot()
    return rrd_bytes(s.record, s.preset, list(s.joint_names), f"run-{s.run_id}")


def rrd_bytes(record: RunRecord, preset: Preset, joint_names: Sequence[str], run_id: str) -> bytes:
    """The whole filled record as a standalone ``.rrd`` file, built in memory.

    Same entities, rows and blueprint as the live stream (a fresh recording
    with a memory sink; the live stream is not touched). This is what a
    "download .rrd" button and ``GET /api/run.rrd`` return.

    Args:
        record: The run record; rows below ``n_samples`` / ``n_monitor`` are written.
        preset: The validated preset of the run (limits, trigger, T, dt).
        joint_names: Joint names, base to flange (n of them).
        run_id: The recording id in the file.

    Returns:
        The ``.rrd`` bytes (they start with :data:`RRD_MAGIC`).

    Raises:
        ValueError: joint_names does not match the preset's limits.
        RuntimeError: rerun failed (unlike :meth:`RerunStream.push`, this is
            not called by the simulation, so the caller gets the error).
    """
    rec = _new_recording(run_id, preset)
    try:
        return _whole_run(rec, record, preset, joint_names)
    except ValueError:
        raise
    except Exception as exc:
        raise RuntimeError(f"rerun could not build the .rrd of run {run_id!r}: {exc}") from exc
    finally:
        rec.disconnect()
        del rec
        _release_dropped_recordings()


def _whole_run(rec: rr.RecordingStream, record: RunRecord, preset: Preset, joint_names: Sequence[str]) -> bytes:
    mem = rec.memory_recording()
    writer = _RunWriter(rec, preset, joint_names)
    _send_layout(rec, len(joint_names))
    writer.send_styles()
    writer.write(record, 0, record.n_samples, 0, record.n_monitor)
    return mem.drain_as_bytes()


# -- the live stream -----------------------------------------------------------

# The web viewer server of rerun 0.41 cannot be stopped: remember which ports
# this process serves it on, so a new RerunStream on the same port reuses it.
_SERVER_START_TIMEOUT_S = 30.0


def _rerun_cli() -> str:
    """The ``rerun`` executable shipped in the rerun-sdk wheel (package ``rerun_cli``)."""
    import importlib.util

    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin:
        exe = os.path.join(os.path.dirname(spec.origin), "rerun.exe" if sys.platform.startswith("win") else "rerun")
        if os.path.exists(exe):
            return exe
    found = shutil.which("rerun")
    if found:
        return found
    raise RuntimeError("the rerun viewer (package rerun_cli of rerun-sdk) is not installed")


def _private_rerun_env(exe: str) -> dict[str, str]:
    """Environment for the child viewer: its own rerun config, analytics disabled."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    root = os.path.join(base, "petc-dashboard", "rerun")
    env = dict(os.environ, XDG_CONFIG_HOME=os.path.join(root, "config"), XDG_DATA_HOME=os.path.join(root, "data"))
    if not os.path.exists(os.path.join(env["XDG_CONFIG_HOME"], "rerun", "analytics.json")):
        os.makedirs(env["XDG_CONFIG_HOME"], exist_ok=True)
        subprocess.run(
            [exe, "analytics", "disable"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=30, check=False
        )
    return env


_WATCHDOG = os.path.join(os.path.dirname(os.path.abspath(__file__)), "_rerun_watchdog.py")
"""Runs the viewer server so that it ends with this process, even on SIGKILL (see that file)."""

_PARENT_ENV = "PETC_RERUN_PARENT"
"""Set in the viewer server's environment: ``"<pid>:<start time>"`` of the dashboard that started it."""


def _process_key(pid: int) -> str:
    """``"pid:start"`` with the process's start time (clock ticks after boot), so a reused pid does not match."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            fields = f.read().rsplit(b")", 1)[1].split()
        return f"{pid}:{int(fields[19])}"
    except (OSError, IndexError, ValueError):
        return f"{pid}:?"


def stale_viewers(ports: Sequence[int]) -> list[int]:
    """PIDs of rerun viewer servers on any of ``ports`` left behind by a dashboard that is gone.

    A viewer server of ours carries :data:`_PARENT_ENV` in its environment;
    it is stale when the process named there no longer exists (or its pid now
    belongs to another process). A viewer of a dashboard that still runs, or
    any process that is not ours, is never listed. Linux only (/proc); [] elsewhere.
    """
    if not os.path.isdir("/proc"):
        return []
    wanted = {str(int(p)) for p in ports}
    out = []
    for entry in os.scandir("/proc"):
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            with open(f"/proc/{entry.name}/cmdline", "rb") as f:
                argv = f.read().decode("utf-8", "replace").split("\0")
            if "--serve-web" not in argv:
                continue
            held = {argv[i + 1] for i, a in enumerate(argv[:-1]) if a in ("--port", "--web-viewer-port")}
            if not held & wanted:
                continue
            with open(f"/proc/{entry.name}/environ", "rb") as f:
                env = dict(kv.split("=", 1) for kv in f.read().decode("utf-8", "replace").split("\0") if "=" in kv)
        except OSError:  # gone meanwhile, or not ours to read
            continue
        key = env.get(_PARENT_ENV)
        if key is None:
            continue
        parent = key.partition(":")[0]
        if parent.isdigit() and _process_key(int(parent)) != key:
            out.append(int(entry.name))
    return sorted(out)


def reclaim_ports(host: str, ports: Sequence[int], timeout_s: float = 5.0) -> list[int]:
    """End the stale viewer servers (:func:`stale_viewers`) holding ``ports``; wait until the ports are free.

    Returns:
        The PIDs ended ([] if none was found).
    """
    pids = stale_viewers(ports)
    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        log.warning(
            "telemetry: ended the rerun viewer server (pid %d) left on port %s by a dashboard that is gone",
            pid,
            "/".join(map(str, ports)),
        )
    deadline = time.monotonic() + timeout_s
    probe = "127.0.0.1" if host in ("0.0.0.0", "::", "") else host
    while pids and any(_listening(probe, p) for p in ports) and time.monotonic() < deadline:
        time.sleep(0.05)
    return pids


def _listening(host: str, port: int) -> bool:
    try:
        with socket.create_connection((host, port), timeout=0.2):
            return True
    except OSError:
        return False


class RerunStream:
    """Streams runs to a rerun web viewer: a gRPC server, the web viewer, one recording per run.

    The gRPC server (which buffers up to :data:`SERVER_MEMORY_LIMIT` for
    viewers that connect late) and the web viewer are hosted by rerun's own
    command-line viewer, shipped in the ``rerun-sdk`` wheel, run as a child
    process (``rerun --serve-web --bind host``): in rerun 0.41 the in-process
    ``rr.serve_web_viewer`` always binds 0.0.0.0 and cannot be stopped, and
    the dashboard listens on ``host`` only. Each run gets a fresh recording
    that connects to it as a client, so starting a new run does not restart
    the server and the viewer lists every run. The child runs with a private
    rerun configuration in which usage analytics are disabled (no network
    beyond the machine). :meth:`close` ends it and frees both ports.

    Thread safety: the methods may be called from any thread (one lock);
    :class:`TelemetryPump` calls :meth:`start_run` and :meth:`push` from its own.

    Args:
        host: IP the gRPC server binds.
        grpc_port: Port of the gRPC server.
        web_port: Port of the web viewer (HTTP).
        serve: False: no servers (ports unused); pushed runs go to a
            memory sink (:meth:`drain_rrd`), for tests.

    Raises:
        RuntimeError: a server could not start (e.g. the port is taken).
    """

    def __init__(self, *, host: str = "127.0.0.1", grpc_port: int, web_port: int, serve: bool = True) -> None:
        if serve and not (0 < int(grpc_port) < 65536 and 0 < int(web_port) < 65536):
            raise ValueError(f"grpc_port = {grpc_port!r}, web_port = {web_port!r}: each must be in [1, 65535] when serving")
        self.host = host
        self.grpc_port = int(grpc_port)
        self.web_port = int(web_port)
        self.serve = bool(serve)
        self._lock = threading.RLock()
        self._closed = False
        self._proc: subprocess.Popen[bytes] | None = None
        self._rec: rr.RecordingStream | None = None
        self._mem: rr.MemoryRecording | None = None  # when serve is False
        self._writer: _RunWriter | None = None
        self._run_id: str | None = None
        self._last_n: int | None = None  # joints of the previous run: a new n needs a new active layout
        self.grpc_url: str | None = None
        """``rerun+http://host:grpc_port/proxy`` (None when not serving)."""
        self.viewer_url: str | None = None
        """The URL a user opens: the web viewer, with ``?url=`` of the gRPC server."""
        if self.serve:
            self._start_servers()

    def _start_servers(self) -> None:
        exe = _rerun_cli()
        env = _private_rerun_env(exe)
        env[_PARENT_ENV] = _process_key(os.getpid())
        cmd = [
            sys.executable,
            "-I",
            "-S",
            _WATCHDOG,
            exe,
            "--serve-web",
            "--bind",
            self.host,
            "--port",
            str(self.grpc_port),
            "--web-viewer-port",
            str(self.web_port),
            "--server-memory-limit",
            SERVER_MEMORY_LIMIT,
            "--hide-welcome-screen",
        ]
        try:
            self._proc = subprocess.Popen(
                cmd, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
            )
        except OSError as exc:
            raise RuntimeError(f"rerun viewer server did not start ({exe}): {exc}") from exc
        deadline = time.monotonic() + _SERVER_START_TIMEOUT_S
        browser_host = self._browser_host()
        while not (_listening(browser_host, self.grpc_port) and _listening(browser_host, self.web_port)):
            if self._proc.poll() is not None or time.monotonic() > deadline:
                err = self._stop_proc()
                raise RuntimeError(
                    f"rerun viewer server on {self.host}:{self.grpc_port} (gRPC) and :{self.web_port} (web) "
                    f"did not start: {err.strip()[-500:] or 'timed out'}"
                )
            time.sleep(0.05)
        self.grpc_url = f"rerun+http://{browser_host}:{self.grpc_port}/proxy"
        # The viewer connects to the data source named in ?url=.
        self.viewer_url = f"http://{browser_host}:{self.web_port}/?url={quote(self.grpc_url, safe=':/')}"

    def _stop_proc(self) -> str:
        """End the child viewer server (if any); returns what it wrote on stderr."""
        proc, self._proc = self._proc, None
        if proc is None:
            return ""
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(5.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5.0)
        try:
            return (proc.stderr.read() or b"").decode("utf-8", "replace") if proc.stderr else ""
        except (OSError, ValueError):
            return ""

    def _browser_host(self) -> str:
        return "127.0.0.1" if self.host in ("0.0.0.0", "::", "") else self.host

    @property
    def run_id(self) -> str | None:
        """The recording id of the current run (None before :meth:`start_run`)."""
        return self._run_id

    def start_run(self, run_id: str, preset: Preset, joint_names: Sequence[str]) -> bool:
        """Start a new recording for a run (recording id ``run_id``) and send its layout.

        The previous run's recording is flushed and disconnected; what it sent
        stays in the gRPC server's buffer (the viewer lists every run).

        The trigger threshold is drawn with the preset's alpha, beta0 and T
        (eq:petc_mechanism): a retune during the run
        (:meth:`server.engine.simulation.Simulation.set_params`) is not reflected in
        ``trigger/threshold`` until the next run; the events and gaps are
        the loop's own.

        Args:
            run_id: The rerun recording id; unique per run.
            preset: The validated preset (limits, trigger, controller.T, simulation.dt).
            joint_names: Joint names, base to flange.

        Returns:
            True if the recording started; False (logged) if rerun failed.

        Raises:
            ValueError: joint_names does not match the preset's limits.
        """
        with self._lock:
            if self._closed:
                log.warning("telemetry: start_run(%r) after close() ignored", run_id)
                return False
            self._end_run()
            try:
                rec = _new_recording(run_id, preset)
                writer = _RunWriter(rec, preset, joint_names)
            except ValueError:
                raise
            except Exception:
                log.exception("telemetry: could not create the recording of run %r", run_id)
                return False
            try:
                n = len(joint_names)
                if self.serve:
                    # The default layout becomes active only if the viewer has none
                    # for the application yet, so a user's changes survive a reset;
                    # a different number of joints needs the new layout now. It goes
                    # with the first run only: the gRPC server keeps it for viewers
                    # that connect later (it never drops a blueprint), and one per run
                    # would grow the server by 0.1 MB a run for good.
                    # (rec.connect_grpc(url, default_blueprint=...) would leak: see _layout.)
                    first = self._last_n is None
                    rerun_bindings.connect_grpc(
                        url=self.grpc_url, default_blueprint=_layout(n) if first else None, recording=rec.to_native()
                    )
                    if not first and self._last_n != n:
                        _send_layout(rec, n)
                else:
                    self._mem = rec.memory_recording()
                    _send_layout(rec, n)
                writer.send_styles(static=False)
            except Exception:
                log.exception("telemetry: could not start run %r", run_id)
                rec.disconnect()
                self._mem = None
                return False
            self._rec, self._writer, self._run_id, self._last_n = rec, writer, run_id, n
            return True

    def push(self, record: RunRecord, k0: int, k1: int, m0: int, m1: int) -> bool:
        """Send new rows of the current run: base rows [k0, k1) decimated, monitoring rows [m0, m1).

        Base-rate signals are decimated to <= 1 kHz on the absolute sample
        index (:func:`decimated_indices`), so successive pushes keep the same
        rows as one push; every monitoring row is sent (u_c, gap, threshold,
        events, inter-event times). One ``send_columns`` per entity.

        Args:
            record: The run record; ranges are clipped to its filled rows.
            k0, k1: Base-sample rows [k0, k1).
            m0, m1: Monitoring rows [m0, m1).

        Returns:
            True if sent; False (logged, never raised) otherwise.
        """
        with self._lock:
            if self._writer is None:
                log.warning("telemetry: push before start_run ignored")
                return False
            try:
                self._writer.write(record, k0, k1, m0, m1)
                return True
            except Exception:
                log.exception("telemetry: push of rows [%d, %d) / [%d, %d) failed", k0, k1, m0, m1)
                return False

    def drain_rrd(self) -> bytes:
        """With ``serve=False``: the current run's data sent since the last drain, as .rrd bytes.

        Returns b"" when serving (the data went to the gRPC server) or before a run.
        """
        with self._lock:
            if self._mem is None:
                return b""
            return self._mem.drain_as_bytes()

    def _end_run(self) -> None:
        rec, self._rec, self._writer, self._run_id = self._rec, None, None, None
        mem, self._mem = self._mem, None
        if mem is not None:
            try:
                mem.drain_as_bytes()  # nobody drained it: drop it quietly, not with rerun's warning
            except Exception:
                log.exception("telemetry: dropping the memory sink failed")
            del mem
        if rec is not None:
            try:
                rec.flush(timeout_sec=_FLUSH_TIMEOUT_S)
            except Exception:
                log.exception("telemetry: flushing the previous run failed")
            try:
                rec.disconnect()
            except Exception:
                log.exception("telemetry: disconnecting the previous run failed")
            del rec
            _release_dropped_recordings()

    def _shutdown_server(self) -> None:
        try:
            self._stop_proc()
        except Exception:
            log.exception("telemetry: stopping the rerun viewer server failed")

    def close(self) -> None:
        """Flush the current run and stop the viewer server, freeing both ports. Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._end_run()
            self._shutdown_server()

    def __enter__(self) -> RerunStream:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# -- the pump thread -------------------------------------------------------------


class TelemetrySnapshot(Protocol):
    """What ``get_snapshot()`` returns: the current run, read-only.

    Attributes:
        run_id: Increments at each reset (a new run).
        record: The run record being filled.
        n_samples: Base rows filled (rows below never change).
        n_monitor: Monitoring rows filled.
        preset: The run's validated preset.
        joint_names: Joint names, base to flange.
    """

    run_id: int
    record: RunRecord
    n_samples: int
    n_monitor: int
    preset: Preset
    joint_names: Sequence[str]


class TelemetryPump(threading.Thread):
    """Daemon thread: every ``period_s`` sends what the simulation appended since last time.

    It only reads (the snapshot and the record's filled rows), so it cannot
    slow the loop beyond sharing the GIL: rerun's encoding and network I/O
    run in rerun's own threads. Happens in a thread; nothing raises out of it
    (failures are logged).

    Args:
        stream: Where to send.
        get_snapshot: Returns a :class:`TelemetrySnapshot`, or None when there is no run.
        period_s: [s] Time between pushes.
    """

    def __init__(
        self,
        stream: RerunStream,
        get_snapshot: Callable[[], TelemetrySnapshot | None],
        *,
        period_s: float = 0.1,
    ) -> None:
        super().__init__(name="telemetry-pump", daemon=True)
        if not period_s > 0:
            raise ValueError(f"period_s = {period_s!r}: must be > 0 [s]")
        self.stream = stream
        self.get_snapshot = get_snapshot
        self.period_s = float(period_s)
        self._stop_event = threading.Event()
        self._run_key: int | None = None
        self._run_ok = False  # whether the current run's recording started
        self._k = 0
        self._m = 0
        self._failures = 0

    def run(self) -> None:
        while not self._stop_event.is_set():
            self.tick()
            self._stop_event.wait(self.period_s)
        self.tick()  # the rows appended since the last tick

    def tick(self) -> None:
        """One round: start a recording on a new run_id, else push the new rows. Never raises."""
        try:
            snap = self.get_snapshot()
            if snap is None:
                return
            if snap.run_id != self._run_key:
                rid = f"run-{snap.run_id}-{uuid.uuid4().hex[:8]}"
                # Mark the run seen even if rerun fails, or we retry every tick.
                self._run_key, self._k, self._m = snap.run_id, 0, 0
                self._run_ok = False
                self._run_ok = bool(self.stream.start_run(rid, snap.preset, list(snap.joint_names)))
            if not self._run_ok:  # this run's recording failed to start: wait for the next run
                return
            k1, m1 = int(snap.n_samples), int(snap.n_monitor)
            if k1 > self._k or m1 > self._m:
                # Advance even if the push failed: telemetry drops rows rather than piling them up.
                self.stream.push(snap.record, self._k, k1, self._m, m1)
                self._k, self._m = max(self._k, k1), max(self._m, m1)
        except Exception:
            self._failures += 1
            if self._failures == 1 or self._failures % 100 == 0:
                log.exception("telemetry pump: tick failed (%d failures so far)", self._failures)

    def stop(self, timeout: float | None = 5.0) -> None:
        """Ask the thread to end after a last push, and join it."""
        self._stop_event.set()
        if self.is_alive():
            self.join(timeout)
