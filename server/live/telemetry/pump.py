"""The pump: a daemon thread that sends what the simulation appended since last time.

:class:`TelemetryPump` reads the current run through ``get_snapshot()``
(a :class:`TelemetrySnapshot`) and hands new rows to a
:class:`server.live.telemetry.stream.RerunStream`.
"""

from __future__ import annotations

import logging
import threading
import uuid
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Protocol

from server.engine.record import RunRecord
from server.live.telemetry.stream import RerunStream

if TYPE_CHECKING:
    from server.schema import Preset

log = logging.getLogger(__package__)  # the package's one logger, "server.live.telemetry"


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
