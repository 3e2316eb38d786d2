"""The viewer layout (rerun blueprint) of an n-joint run, and sending it to a recording.

One tab per group of signals (errors, joints, torques, trigger) on the
``sim_time`` timeline. The layout depends on n only, so runs of arms with
the same n share it and a user's changes to it survive a reset. Each n gets
one blueprint stream for the life of the process (see :func:`_layout`: a
blueprint per send would leak in rerun 0.41).
"""

from __future__ import annotations

import threading

import rerun as rr
import rerun.blueprint as rrb
import rerun_bindings  # new_blueprint and send_blueprint: see _layout

from server.live.telemetry.rows import APPLICATION_ID, TIMELINE, _joint_keys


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
                *[rrb.TimeSeriesView(origin=f"/joints/{k}", name=f"{k} q [deg]") for k in keys],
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
