"""The live stream: runs sent to a rerun web viewer as they are simulated, one recording per run.

:class:`RerunStream` starts the viewer server (:mod:`server.live.telemetry.viewer`),
gives each run a fresh recording connected to it as a client, sends the
layout (:mod:`server.live.telemetry.layout`) and the rows
(:class:`server.live.telemetry.recording._RunWriter`). It never raises into
the simulation for a rerun failure: it logs it.
"""

from __future__ import annotations

import logging
import subprocess
import threading
from collections.abc import Sequence
from typing import TYPE_CHECKING
from urllib.parse import quote

import rerun as rr
import rerun_bindings  # connect_grpc: see _layout

from server.engine.record import RunRecord
from server.live.telemetry.layout import _layout, _send_layout
from server.live.telemetry.recording import _new_recording, _release_dropped_recordings, _RunWriter
from server.live.telemetry.viewer import browser_host, start_viewer, stop_viewer

if TYPE_CHECKING:
    from server.schema import Preset

log = logging.getLogger(__package__)  # the package's one logger, "server.live.telemetry"

_FLUSH_TIMEOUT_S = 2.0
"""[s] How long ending a run waits for its recording to flush (to the viewer server, or the memory sink)."""


class RerunStream:
    """Streams runs to a rerun web viewer: a gRPC server, the web viewer, one recording per run.

    The gRPC server (which buffers up to :data:`~server.live.telemetry.viewer.SERVER_MEMORY_LIMIT` for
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
    :class:`~server.live.telemetry.pump.TelemetryPump` calls :meth:`start_run` and :meth:`push` from its own.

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
        self._proc = start_viewer(self.host, self.grpc_port, self.web_port)
        reach = self._browser_host()
        self.grpc_url = f"rerun+http://{reach}:{self.grpc_port}/proxy"
        # The viewer connects to the data source named in ?url=.
        self.viewer_url = f"http://{reach}:{self.web_port}/?url={quote(self.grpc_url, safe=':/')}"

    def _stop_proc(self) -> str:
        """End the child viewer server (if any); returns what it wrote on stderr."""
        proc, self._proc = self._proc, None
        return "" if proc is None else stop_viewer(proc)

    def _browser_host(self) -> str:
        return browser_host(self.host)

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
        index (:func:`~server.live.telemetry.rows.decimated_indices`), so successive pushes keep the same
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
