"""Live telemetry of a run to a rerun viewer, and the run as a standalone ``.rrd``.

Every rerun call of the project lives in this package: rerun renames its API
often (``Scalar`` became ``Scalars``), so the rest of the code talks to
:class:`RerunStream`, :class:`TelemetryPump` and :func:`rrd_bytes` only,
imported from here. Written against rerun-sdk 0.41. (Reading an ``.rrd``
back is the tests' business: ``tests/live/conftest.py``.)

==============  ===============================================================
module          holds
==============  ===============================================================
``rows``        which rows go out and where (entity paths, timeline,
                decimation) and the trigger test rebuilt from them; no rerun
``layout``      the viewer layout (blueprint) of an n-joint run, sent once
``recording``   one run written to one recording (``_RunWriter``); the run
                as ``.rrd`` bytes (:func:`rrd_bytes`, :func:`session_rrd`)
``viewer``      the rerun viewer server as a child process: lookup, private
                environment, watchdog, stale viewers (:func:`reclaim_ports`)
``stream``      :class:`RerunStream`: the live stream, one recording per run
``pump``        :class:`TelemetryPump`: the thread that feeds the stream
==============  ===============================================================

What is sent (timeline ``sim_time``, a duration in seconds; ``jX`` is the
joint's position in the arm, ``j1`` at the base, and the joint's own name is
the series label). Angles are in degrees, as the page's charts draw them, and
their paths end in their unit (``_deg``, ``_deg_s``); the record and the REST
API keep rad (SI). Torques are in N m and times in s, in both:

================================  =============================================
entity                            what
================================  =============================================
``errors/e_norm_deg``             [deg] ||q - q_r||, base samples decimated to <= 1 kHz
``errors/de_norm_deg_s``          [deg/s] ||dq - dq_r||, same rows
``joints/jX/q_deg``               [deg] q_i (what the law saw), same rows
``joints/jX/q_ref_deg``           [deg] the reference q_r,i, same rows
``joints/jX/q_lo_deg|q_hi_deg``   [deg] the preset's position limits, a line over the run
``torques/jX/u``                  [N m] the applied (held) command, decimated rows
``torques/jX/u_c``                [N m] the law's output, every monitoring instant
``torques/jX/u_lo|u_hi``          [N m] the preset's torque limits, a line over the run
``trigger/gap``                   [N m] ||u_c(lh) - u|| of eq:petc_mechanism, every instant
``trigger/threshold``             [N m] alpha ||u|| + beta(lh) of eq:petc_mechanism
``trigger/events``                [N m] one point per event, at its gap
``trigger/iet``                   [s] one point per event: time since the previous event
================================  =============================================

The run record (:mod:`server.engine.record`) is the only data source; the
simulation loop only appends to it, so the rows below ``n_samples`` and
``n_monitor`` can be read from another thread without a lock.

Telemetry never raises into the simulation: :meth:`RerunStream.push`,
:meth:`RerunStream.start_run` (for rerun failures) and the
:class:`TelemetryPump` catch and log what fails (``logging``, logger
``server.live.telemetry``).

Typical use::

    stream = RerunStream(grpc_port=9876, web_port=9090)
    print("open", stream.viewer_url)
    pump = TelemetryPump(stream, dashboard.snapshot)   # snapshot(): run_id, record, ...
    pump.start()
    ...
    pump.stop()
    stream.close()
"""

from server.live.telemetry.pump import TelemetryPump, TelemetrySnapshot
from server.live.telemetry.recording import RRD_MAGIC, rrd_bytes, session_rrd
from server.live.telemetry.rows import (
    APPLICATION_ID,
    CONTINUOUS_RATE_HZ,
    TIMELINE,
    TriggerCarry,
    TriggerRows,
    decimated_indices,
    decimation_stride,
    entity_paths,
    trigger_rows,
)
from server.live.telemetry.stream import RerunStream
from server.live.telemetry.viewer import SERVER_MEMORY_LIMIT, reclaim_ports, stale_viewers

__all__ = [
    "APPLICATION_ID",
    "TIMELINE",
    "RRD_MAGIC",
    "CONTINUOUS_RATE_HZ",
    "SERVER_MEMORY_LIMIT",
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
    "session_rrd",
    "stale_viewers",
    "reclaim_ports",
]
