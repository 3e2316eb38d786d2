"""One run written to one recording: the per-run writer and the run as a standalone ``.rrd``.

:class:`_RunWriter` sends a run's rows (:mod:`server.live.telemetry.rows`)
with their names and colours; the live stream
(:class:`server.live.telemetry.stream.RerunStream`) and :func:`rrd_bytes`
both use it, so the file and the stream hold the same entities and rows.
:func:`rrd_bytes` and :func:`session_rrd` build a whole run in memory
(``GET /api/run.rrd``, the "download .rrd" button). Each finished recording
is released at once (:func:`_release_dropped_recordings`).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import rerun as rr
import rerun_bindings  # flush_and_cleanup_orphaned_recordings: see _release_dropped_recordings

from server.engine.record import RunRecord
from server.live.telemetry.layout import _send_layout
from server.live.telemetry.rows import (
    APPLICATION_ID,
    DEG,
    TIMELINE,
    TriggerCarry,
    _joint_keys,
    decimated_indices,
    decimation_stride,
    trigger_rows,
)

if TYPE_CHECKING:
    from server.schema import Preset

log = logging.getLogger(__package__)  # the package's one logger, "server.live.telemetry"

RRD_MAGIC = b"RRF2"
"""The first bytes of an .rrd file written by rerun 0.41."""

# Colours [RGB]: one per series kind, the same in every joint's view.
_BLUE = (31, 119, 180)
_ORANGE = (255, 127, 14)
_GREEN = (44, 160, 44)
_RED = (214, 39, 40)
_GREY = (127, 127, 127)
_PURPLE = (148, 103, 189)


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
            ("errors/e_norm_deg", rr.SeriesLines(colors=[_BLUE], names=["||e|| [deg]"])),
            ("errors/de_norm_deg_s", rr.SeriesLines(colors=[_ORANGE], names=["||de|| [deg/s]"])),
        ]
        for k, nm in zip(self.keys, self.joint_names):
            out += [
                (f"joints/{k}/q_deg", rr.SeriesLines(colors=[_BLUE], names=[f"q {nm} [deg]"])),
                (f"joints/{k}/q_ref_deg", rr.SeriesLines(colors=[_GREEN], widths=[1.0], names=[f"q_ref {nm} [deg]"])),
                (f"torques/{k}/u", rr.SeriesLines(colors=[_BLUE], names=[f"u {nm} (held)"], interpolation_mode="StepAfter")),
                (f"torques/{k}/u_c", rr.SeriesLines(colors=[_ORANGE], widths=[1.0], names=[f"u_c {nm}"])),
            ]
            out += [
                (f"joints/{k}/{s}_deg", rr.SeriesLines(colors=[_RED], widths=[1.0], names=[f"{s} [deg]"]))
                for s in ("q_lo", "q_hi")
            ]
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
            self._send("errors/e_norm_deg", t, np.linalg.norm(q - q_ref, axis=1) * DEG)
            self._send("errors/de_norm_deg_s", t, np.linalg.norm(dq - dq_ref, axis=1) * DEG)
            # The limits in force (they may be retuned live): drawn at the ends of each
            # push and on both sides of each retune inside it, so the lines step there.
            mon = a["mon_idx"][: record.n_monitor]
            starts, _ = record.parameter_sets()
            k_change = mon[starts[(starts > 0) & (starts < mon.size)]]
            inside = k_change[(k_change > idx[0]) & (k_change <= idx[-1])]
            ends = np.unique(np.concatenate([idx[[0, -1]], inside - 1, inside]))
            rows = np.maximum(np.searchsorted(mon, ends, side="right") - 1, 0)
            for name, path, scale in (
                ("q_lo", "joints/{k}/q_lo_deg", DEG),
                ("q_hi", "joints/{k}/q_hi_deg", DEG),
                ("u_lo", "torques/{k}/u_lo", 1.0),
                ("u_hi", "torques/{k}/u_hi", 1.0),
            ):
                lim = record.in_force(rows, "limits", name) * scale
                for i, k in enumerate(self.keys):
                    self._send(path.format(k=k), t_all[ends], lim[:, i])
            for i, k in enumerate(self.keys):
                self._send(f"joints/{k}/q_deg", t, q[:, i] * DEG)
                self._send(f"joints/{k}/q_ref_deg", t, q_ref[:, i] * DEG)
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
        RuntimeError: rerun failed (unlike :meth:`~server.live.telemetry.stream.RerunStream.push`, this is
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
