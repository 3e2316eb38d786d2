"""The live run behind the dashboard: one simulation thread, paced to the wall clock.

:class:`LiveSession` owns a :class:`server.engine.simulation.Simulation` and the
only thread that writes it. Everything else (viser callbacks, HTTP routes,
the rerun pump) talks to it through thread-safe methods that validate and
queue:

- :meth:`LiveSession.patch` takes a partial nested body such as
  ``{"trigger": {"alpha": 0.05}}``, validates the whole resulting preset with
  the one schema (``server.schema``) plus the checks that depend on the
  running state (omega above the current ||xi||), and queues it. Fields under
  :data:`LIVE_PATHS` apply at the next monitoring instant (the loop only stops
  between instants); every other field is stored as pending and applies on
  reset (T, robot, reference, initial offset, grid, noise).
- :meth:`~LiveSession.pause`, :meth:`~LiveSession.resume`,
  :meth:`~LiveSession.step` (one monitoring period), :meth:`~LiveSession.reset`,
  :meth:`~LiveSession.set_speed`, :meth:`~LiveSession.kick`.
- :meth:`LiveSession.snapshot` returns an immutable :class:`Snapshot`; the
  record's rows below ``n_samples`` / ``n_monitor`` are final (the loop only
  appends), so readers may use them without a lock.

What the loop must do travels to it as a queue of typed commands
(:class:`Reset`, :class:`Step`, :class:`Kick`, :class:`ApplyLive`). Each
retune is logged in the record's ``param_changes`` with the full resolved
preset, so ``GET /api/run.npz`` can be checked instant by instant against the
law with the parameters in force there (``server.engine.record_check``).

The session is a composition of parts, one module each (``docs/design.md``
draws them):

- :mod:`~server.live.session.settings`: configured, in force, pending until
  a reset, the locks, the last change;
- :mod:`~server.live.session.commands`: the typed commands and their queue;
- :mod:`~server.live.session.runner`: the loop thread, segments, pacing, and
  the run it drives (its plant behind :class:`server.engine.plant.Plant`);
- :mod:`~server.live.session.snapshot`: what readers see;
- :mod:`~server.live.session.archive`: the kept runs, the pin, the A/B table;
- :mod:`~server.live.session.reading`: metrics and the health verdict;
- :mod:`~server.live.session.arm`: a real arm under the session (no pacing, the approach, the stop, the twin);
- :mod:`~server.live.session.live`: :class:`LiveSession`, which composes them.
"""

from server.live.runs import NothingPinned as NothingPinned
from server.live.runs import RunNotKept as RunNotKept
from server.live.runs import RunSummary as RunSummary
from server.live.session.arm import ArmMode as ArmMode
from server.live.session.arm import ArmStatus as ArmStatus
from server.live.session.commands import KICK_MAX_S as KICK_MAX_S
from server.live.session.commands import SPEED_MAX as SPEED_MAX
from server.live.session.commands import SPEED_MIN as SPEED_MIN
from server.live.session.commands import STEP_PERIODS_MAX as STEP_PERIODS_MAX
from server.live.session.commands import AppliedChange as AppliedChange
from server.live.session.commands import ApplyLive as ApplyLive
from server.live.session.commands import Command as Command
from server.live.session.commands import Kick as Kick
from server.live.session.commands import Reset as Reset
from server.live.session.commands import Step as Step
from server.live.session.live import LiveSession as LiveSession
from server.live.session.runner import PlantFactory as PlantFactory
from server.live.session.settings import MAX_LIVE_SAMPLES as MAX_LIVE_SAMPLES
from server.live.session.settings import FieldLocked as FieldLocked
from server.live.session.settings import check_live_run as check_live_run
from server.live.session.settings import check_lock_paths as check_lock_paths
from server.live.session.snapshot import Snapshot as Snapshot
from server.schema import LIVE_PATHS as LIVE_PATHS
from server.schema import is_live_path as is_live_path

__all__ = [
    "LIVE_PATHS",
    "MAX_LIVE_SAMPLES",
    "check_live_run",
    "SPEED_MIN",
    "SPEED_MAX",
    "STEP_PERIODS_MAX",
    "KICK_MAX_S",
    "LiveSession",
    "PlantFactory",
    "ArmMode",
    "ArmStatus",
    "Snapshot",
    "AppliedChange",
    "Command",
    "Reset",
    "Step",
    "Kick",
    "ApplyLive",
    "is_live_path",
    "RunNotKept",
    "RunSummary",
    "NothingPinned",
    "FieldLocked",
    "check_lock_paths",
]
