"""The browser dashboard: a viser page that drives a :class:`server.live.session.LiveSession`.

:class:`Dashboard` fills a viser server (built by the caller, e.g.
``ui.app``) with panels (:mod:`ui.panels`), in page order:

- :class:`~ui.panels.run.RunPanel`: the error line, then the Run folder
  (status, pause / step / reset, speed);
- :class:`~ui.panels.controls.ControlsPanel`: the setting controls
  generated from the preset schema, in the folders Controller, Trigger,
  Disturbance and Plant (the settings that apply on reset, marked ⟲);
- :class:`~ui.panels.comparison.ComparisonPanel`: while a comparison controller
  is configured, its own constants (the ``baseline`` section);
- :class:`~ui.panels.presets.PresetsPanel`: the Presets folder (load,
  import, export, save, downloads, links);
- in a side panel docked on the left, beside the scene, the tabs "Plots"
  (:class:`~ui.panels.plots.PlotsPanel`), "Metrics"
  (:class:`~ui.panels.metrics.MetricsPanel`) and, with a theory source,
  "Theory" (:class:`~ui.panels.theory.TheoryPanel`), then "Runs"
  (:class:`~ui.panels.runs.RunsPanel`: the finished runs, Pin as A, the A/B table)
  and "Concepts" (:class:`~ui.panels.concepts.ConceptsPanel`: the law and the
  trigger rule written out with the live values, the time-base generator and
  beta(t), the scene's legend), and with a tuner "Tune"
  (:class:`~ui.panels.tune.TunePanel`: a background study, its front, a point
  loaded as a new run with the replaced one pinned as A);
- :class:`~ui.panels.scene.ScenePanel`: the 3D scene (the arm, a ghost at
  the reference, joint rings coloured by their margin to the limits, the
  end-effector marker that flashes with the trigger events, trails).

The panels read the session through :meth:`LiveSession.snapshot` (the
record's rows below its counts are final), :meth:`LiveSession.metrics`,
``plant_model`` and the export methods; every change goes through a session
method (``patch``, ``load``, ``reset``, ...), so the browser, the REST API and
a YAML file see the same settings.

Threading: :meth:`Dashboard.start` runs the refresh in its own daemon
thread at ``scene_hz``: each frame syncs the panels with the configured
settings when their version changed, runs every panel's cheap per-frame
work, then updates each panel that is due (the plots at ``plot_hz``, the
metrics and the user presets at ``metrics_hz``, the status at ``status_hz``, the
theory every 2 s); :meth:`Dashboard.refresh_frame` is one such frame, which
the classroom's shared refresh thread calls for every student's dashboard
instead. Each frame's drawing goes out in one ``atomic`` window. Control
callbacks run in viser's thread pool and serialise on one lock, under which
the refresh also reads the snapshot it syncs the controls from. Only the
refresh thread touches the scene and the plots.
"""

from __future__ import annotations

import collections
import logging
import math
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import viser

from server.live.session import LiveSession
from server.schema.store import UserPresets
from server.studies.tune import TuneJob

from .panels.base import Panel, PanelContext
from .panels.comparison import ComparisonPanel
from .panels.concepts import CONCEPTS_PERIOD_S, ConceptsPanel
from .panels.controls import CONTROLLERS, NUMBER_DEBOUNCE_S, ControlsPanel
from .panels.metrics import MetricsPanel
from .panels.plots import PlotsPanel
from .panels.presets import PresetsPanel
from .panels.run import SPEEDS, RunPanel
from .panels.runs import RunsPanel
from .panels.scene import ScenePanel
from .panels.theory import TheoryPanel
from .panels.tune import TunePanel

__all__ = ["Dashboard", "Panels", "CONTROLLERS", "NUMBER_DEBOUNCE_S", "SPEEDS", "PAGE_TITLE"]

log = logging.getLogger(__name__)


_PANEL_WIDTH_PX = 440

PAGE_TITLE = "PETC dashboard"
"""The browser tab's title (viser's page says "Viser")."""

# viser 1.1 has no setting for the document's title, and a <script> in add_html does not run (innerHTML);
# an image that fails to load does run its onerror handler, once, when the element is added.
_TITLE_HTML = f'<img alt="" style="display:none" src="data:image/gif;base64," onerror="document.title=\'{PAGE_TITLE}\'">'


@dataclass(frozen=True)
class Panels:
    """The panels of one page, by name (``theory`` is None without a theory source)."""

    run: RunPanel
    controls: ControlsPanel
    presets: PresetsPanel
    plots: PlotsPanel
    metrics: MetricsPanel
    theory: TheoryPanel | None
    scene: ScenePanel
    runs: RunsPanel | None = None
    comparison: ComparisonPanel | None = None

    def __iter__(self) -> Iterator[Panel]:
        """The panels in page order."""
        order = (self.run, self.controls, self.comparison, self.presets, self.plots, self.metrics, self.theory, self.runs)
        for p in (*order, self.scene):
            if p is not None:
                yield p


class Dashboard:
    """The viser page of a live PETC run.

    Args:
        server: The viser server to fill (the caller starts and stops it).
        session: The live run to show and drive.
        rerun_url: The rerun web viewer's URL (a link), or None.
        api_url: The REST API's base URL (a link to ``api_url/docs``), or None.
        rrd_bytes: Returns the current run as a rerun ``.rrd`` file, or None
            (the button is then disabled).
        store: The user presets; None: the default folder.
        theory: Returns the theory's figures of the current run
            (``server.studies.bounds.LiveTheory``); None: no Theory tab.
        tune: The background study (``server.studies.tune.TuneJob``, shared with
            ``/api/tune``); None: no Tune tab.
        scene_hz: [Hz] Refresh rate of the scene (and the thread's frame rate).
        plot_hz: [Hz] Refresh rate of the plots (<= scene_hz).
        metrics_hz: [Hz] Refresh rate of the metrics panel.
        status_hz: [Hz] Refresh rate of the status line and the verdict (the Run folder's and the label
            above the arm; one verdict read serves both).
        window_s: [s] Time window of the plots.
        max_points: Points per plotted series at most.
        idle_without_clients: Skip the drawing while no browser is connected.

    Attributes:
        panels: The page's panels.
        concepts: The Concepts tab (refreshed and torn down with the panels,
            after them; not in :attr:`panels`, whose list the page's tests pin).
        tune: The Tune tab, or None (as :attr:`concepts`).
        controls: Setting controls by key (``"trigger.alpha"``, ``"controller.K[2]"``,
            ``"trigger.mode"``, ``"plant.model"``, ...).
    """

    def __init__(
        self,
        server: viser.ViserServer,
        session: LiveSession,
        *,
        rerun_url: str | None = None,
        api_url: str | None = None,
        rrd_bytes: Callable[[], bytes] | None = None,
        store: UserPresets | None = None,
        theory: Callable[[], dict[str, Any] | None] | None = None,
        tune: TuneJob | None = None,
        scene_hz: float = 30.0,
        plot_hz: float = 30.0,
        metrics_hz: float = 2.0,
        status_hz: float = 5.0,
        window_s: float = 5.0,
        max_points: int = 300,
        idle_without_clients: bool = True,
    ) -> None:
        self.server = server
        self._session = session
        self._ctx = ctx = PanelContext(server, session, log=log)
        ctx.status_hz = status_hz
        self._scene_period = 1.0 / scene_hz
        self._idle = idle_without_clients
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._frame_s: collections.deque[float] = collections.deque(maxlen=600)  # wall time per frame
        self._frame_cpu_s: collections.deque[float] = collections.deque(maxlen=600)  # this thread's CPU time per frame
        self.frames = 0  # refresh frames run

        snap = session.snapshot()
        gui = server.gui
        gui.configure_theme(control_width="large")
        self._title = gui.add_html(_TITLE_HTML, order=1e9)  # the browser tab's title, in every page that connects
        run, controls, comparison = RunPanel(ctx), ControlsPanel(ctx), ComparisonPanel(ctx)
        presets = PresetsPanel(
            ctx,
            store=store if store is not None else UserPresets(),
            rrd_bytes=rrd_bytes,
            rerun_url=rerun_url,
            api_url=api_url,
            period_s=1.0 / metrics_hz,
        )
        for p in (run, controls, comparison, presets):
            p.setup(gui, snap)
        # Plots and metrics in their own panel, docked left, so they stay in view beside the scene.
        self._side = gui.add_panel()
        plots = PlotsPanel(ctx, self._side, window_s=window_s, max_points=max_points, period_s=1.0 / min(plot_hz, scene_hz))
        metrics = MetricsPanel(ctx, self._side, period_s=1.0 / metrics_hz)
        theory_panel = TheoryPanel(ctx, self._side, theory) if theory is not None else None
        runs = RunsPanel(ctx, self._side, period_s=1.0 / metrics_hz)
        # The live values at most as often as the status line (the classroom's 2 Hz: 30 pages in one thread).
        self.concepts = ConceptsPanel(ctx, self._side, period_s=max(CONCEPTS_PERIOD_S, 1.0 / status_hz))
        self.tune = TunePanel(ctx, self._side, tune) if tune is not None else None
        for p in (plots, metrics, theory_panel, runs, self.concepts, self.tune):
            if p is not None:
                p.setup(gui, snap)
        self._side.dock_left()
        self._side.set_width(_PANEL_WIDTH_PX)
        scene = ScenePanel(ctx)
        scene.setup(gui, snap)
        self.panels = Panels(run, controls, presets, plots, metrics, theory_panel, scene, runs, comparison)
        self.controls = controls.controls
        self._version = -1
        self._due: dict[Panel, float] = {}  # perf_counter() of each panel's next update
        self.update_once(force=True)

    # -- lifecycle --------------------------------------------------------------

    def start(self) -> None:
        """Start the refresh thread (idempotent); it runs in its own daemon thread."""
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._loop, name="petc-dashboard", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the refresh thread and wait for it (the viser server is the caller's to stop)."""
        self._stop.set()
        t = self._thread
        if t is not None:
            t.join(timeout)
        self._thread = None
        self.flush_edits()

    def teardown(self) -> None:
        """Stop, then remove every panel from the page (the viser server goes on)."""
        self.stop()
        for p in reversed(self._all_panels()):
            p.teardown()
        self._side.remove()
        self._title.remove()

    def frame_stats(self) -> dict[str, float]:
        """Cost of the last (up to 600) refresh frames [ms]: wall time (mean, p95, max) and CPU time of the refresh thread (mean)."""
        a = np.array(self._frame_s) * 1e3
        c = np.array(self._frame_cpu_s) * 1e3
        if a.size == 0:
            return {"frames": 0, "mean_ms": math.nan, "p95_ms": math.nan, "max_ms": math.nan, "cpu_mean_ms": math.nan}
        return {
            "frames": int(a.size),
            "mean_ms": float(a.mean()),
            "p95_ms": float(np.percentile(a, 95)),
            "max_ms": float(a.max()),
            "cpu_mean_ms": float(c.mean()),
        }

    @property
    def error_text(self) -> str:
        """The error line's text ("" when hidden)."""
        return self._ctx.error_text

    # -- what the page does (the browser's buttons call the same) --------------------

    def flush_edits(self, *, older_than_s: float = 0.0) -> None:
        """Commit the typed numbers not yet committed (all, or those unchanged for ``older_than_s``).

        The refresh thread commits those unchanged for :data:`NUMBER_DEBOUNCE_S`;
        tests and :meth:`stop` call it with 0.
        """
        self.panels.controls.flush_edits(older_than_s=older_than_s)

    def load_preset(self, option: str, *, client: viser.ClientHandle | None = None) -> bool:
        """Load a shipped preset (by name) or a user preset (``"user: name"``), then reset; see :class:`PresetsPanel`."""
        return self.panels.presets.load_preset(option, client=client)

    def import_preset(self, filename: str, content: bytes, *, client: viser.ClientHandle | None = None) -> bool:
        """Validate an uploaded YAML file and load it; a bad file changes nothing and says why. Returns whether it loaded."""
        return self.panels.presets.import_preset(filename, content, client=client)

    def export_preset(self, *, client: viser.ClientHandle | None = None) -> str:
        """Send the configured settings as ``<name>.yaml`` to the browser (``client``, or all); returns the YAML."""
        return self.panels.presets.export_preset(client=client)

    def save_preset(self, name: str, *, client: viser.ClientHandle | None = None) -> bool:
        """Save the configured settings as user preset ``name``; a refusal is shown."""
        return self.panels.presets.save_preset(name, client=client)

    # -- the refresh ------------------------------------------------------------------

    def _loop(self) -> None:
        while not self._stop.is_set():
            dt = self.refresh_frame()
            self._stop.wait(max(0.0, self._scene_period - dt))

    @property
    def frame_period_s(self) -> float:
        """[s] Wall time between refresh frames (1 / ``scene_hz``)."""
        return self._scene_period

    def refresh_frame(self) -> float:
        """One refresh frame, timed (:meth:`frame_stats`) and never raising; returns its wall time [s].

        The refresh thread calls it every :attr:`frame_period_s`; a caller that
        drives many dashboards from one thread (the classroom) calls it
        instead of :meth:`start`.
        """
        t0, c0 = time.perf_counter(), time.thread_time()
        try:
            self.update_once()
        except Exception:  # keep refreshing; say what broke, but not 30 times a second
            self._ctx.failed("dashboard refresh")
        dt = time.perf_counter() - t0
        self._frame_s.append(dt)
        self._frame_cpu_s.append(time.thread_time() - c0)
        self.frames += 1
        return dt

    def _all_panels(self) -> list[Panel]:
        """The panels in page order, then the Concepts and Tune tabs."""
        return [*self.panels, self.concepts, *((self.tune,) if self.tune is not None else ())]

    def update_once(self, *, force: bool = False) -> None:
        """One refresh frame (the refresh thread calls it; tests may too).

        Syncs the panels with the configured settings when the version
        changed and runs their per-frame work (typed numbers that stopped
        changing are committed, a new run is picked up) first, so that a
        failure in the drawing cannot stop the controls; then updates each
        panel that is due. ``force``: update every panel now, even without a
        connected browser.
        """
        now = time.perf_counter()
        ctx = self._ctx
        # The snapshot is taken under the commit lock: one taken before a commit would make
        # the sync re-show (and send the browser) the value that commit just replaced.
        panels = self._all_panels()
        with ctx.lock:
            snap = self._session.snapshot()
            if snap.version != self._version:
                with ctx.quiet():
                    for p in panels:
                        p.sync(snap)
                self._version = snap.version
        for p in panels:
            p.frame(snap)
        if not (force or not self._idle or self.server.get_clients()):
            return  # nobody is looking: keep the controls in sync, draw nothing
        with self.server.atomic():  # the frame's messages in one window (one wake-up of viser's event loop)
            for p in panels:
                if force or now >= self._due.get(p, 0.0):
                    self._due[p] = now + p.period_s
                    try:
                        p.update(snap)
                    except Exception:
                        ctx.failed(f"{p.name} update")
