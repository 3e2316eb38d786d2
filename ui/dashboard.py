"""The browser dashboard: a viser page that drives a :class:`server.live.session.LiveSession`.

:class:`Dashboard` fills a viser server (built by the caller, e.g.
``ui.app``) with:

- the 3D scene (:mod:`ui._scene`): the arm, a ghost at the reference, joint
  rings coloured by their margin to the limits, the end-effector marker that
  flashes with the trigger events, trails;
- controls generated from the preset schema (:mod:`ui._controls`), in the
  control panel's folders Run, Controller, Trigger, Disturbance, Plant (the
  settings that apply on reset, marked ⟲) and Presets;
- live plots (:mod:`ui._plots`) and the metrics table, in the tabs "Plots"
  and "Metrics" of a panel docked on the left, beside the scene.

It reads the session through :meth:`LiveSession.snapshot` (the record's
rows below its counts are final), :meth:`LiveSession.metrics`,
``plant_model`` and the export methods; every change goes through a session
method (``patch``, ``load``, ``reset``, ...), so the browser, the REST API and
a YAML file see the same settings.

GUI and REST stay in sync both ways without feedback loops: a control's
``on_update`` patches the one field it shows; when ``snapshot.version``
changes, the refresh thread sets every control whose *configured* value
changed since it last showed it, under a guard that makes the resulting
``on_update`` calls no-ops. A refused value (``PresetError``) is shown in an
error box and a notification, and the control returns to the configured
value. Typed numbers are committed after :data:`NUMBER_DEBOUNCE_S` of no
further typing, so a half-typed "0." is never sent.

Threading: :meth:`Dashboard.start` runs the refresh in its own daemon thread
(scene at ``scene_hz``, plots at ``plot_hz``, metrics at ``metrics_hz``);
control callbacks run in viser's thread pool and serialise on one lock,
under which the refresh also reads the snapshot it syncs the controls from.
Only the refresh thread touches the scene and the plots.
"""

from __future__ import annotations

import collections
import logging
import math
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import viser

from server.live.session import LiveSession, Snapshot
from server.schema import BASELINES, Preset, PresetError, list_presets, load_preset, preset_from_upload

from ._controls import ChoiceControl, NumberControl, field_meta, read_path
from ._plots import LivePlots
from ._scene import ArmScene, model_fingerprint

__all__ = ["Dashboard", "NUMBER_DEBOUNCE_S", "SPEEDS"]

log = logging.getLogger(__name__)

NUMBER_DEBOUNCE_S = 0.8
"""[s] A typed number is committed when it has not changed for this long."""

SPEEDS: tuple[tuple[str, float], ...] = (
    ("0.1x", 0.1),
    ("0.25x", 0.25),
    ("0.5x", 0.5),
    ("1x", 1.0),
    ("2x", 2.0),
    ("5x", 5.0),
    ("max", math.inf),
)
"""Speed choices: label -> target real-time factor (``LiveSession.set_speed``)."""

_K_SCALE_SPAN = (0.1, 10.0, 0.01)
"""min, max, step of the K scale slider: a dimensionless multiplier, not a schema field (K itself is checked by the schema)."""
_PAYLOAD_PRESET = "fr3_paper_h1_payload"
"""The shipped preset whose ``plant.payload_kg`` is the paper's payload (the checkbox's "on")."""
_USER_PREFIX = "user: "
_STATUS_HZ = 5.0
CONTROLLERS: dict[str, str | None] = {
    "proposed (the paper's law)": None,
    **{mod.LABEL: kind for kind, mod in BASELINES.items()},
}
"""Controller dropdown label -> ``baseline.kind`` (None: the paper's law)."""
_THEORY_PERIOD_S = 2.0  # [s] between updates of the Theory tab (a pass over the record each)
_PANEL_WIDTH_PX = 440
_PULSE_LEVELS = 20
_REL_TOL = 1e-12
_LOG_FIRST, _LOG_EVERY = 5, 300
"""A failure that repeats every frame is logged its first 5 times, then every 300th time."""


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return a == b or abs(a - b) <= _REL_TOL * max(abs(a), abs(b))
    return a == b


def _fmt(x: float | None, unit: str = "", digits: int = 3) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    return f"{x:.{digits}g}{(' ' + unit) if unit else ''}"


def _ms(x: float | None) -> str:
    return "–" if x is None or not math.isfinite(x) else f"{1e3 * x:.3g}"


class Dashboard:
    """The viser page of a live PETC run.

    Args:
        server: The viser server to fill (the caller starts and stops it).
        session: The live run to show and drive.
        rerun_url: The rerun web viewer's URL (a link), or None.
        api_url: The REST API's base URL (a link to ``api_url/docs``), or None.
        rrd_bytes: Returns the current run as a rerun ``.rrd`` file, or None
            (the button is then disabled).
        store: The user presets (``server.schema.store.UserPresets``); None:
            the default folder.
        scene_hz: [Hz] Refresh rate of the scene (and the thread's frame rate).
        plot_hz: [Hz] Refresh rate of the plots (<= scene_hz).
        metrics_hz: [Hz] Refresh rate of the metrics panel.
        window_s: [s] Time window of the plots.
        max_points: Points per plotted series at most.
        idle_without_clients: Skip the scene and plots while no browser is connected.

    Attributes:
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
        store: Any = None,
        theory: Callable[[], dict[str, Any] | None] | None = None,
        scene_hz: float = 30.0,
        plot_hz: float = 30.0,
        metrics_hz: float = 2.0,
        window_s: float = 5.0,
        max_points: int = 300,
        idle_without_clients: bool = True,
    ) -> None:
        self.server = server
        self._session = session
        self._rerun_url = rerun_url
        self._api_url = api_url
        self._rrd_bytes = rrd_bytes
        self._theory = theory
        self._theory_last: dict[str, Any] | None = None
        self._next_theory = 0.0
        if store is None:
            from server.schema.store import UserPresets

            store = UserPresets()
        self._store = store
        self._scene_period = 1.0 / scene_hz
        self._plot_period = 1.0 / min(plot_hz, scene_hz)
        self._metrics_period = 1.0 / metrics_hz
        self._idle = idle_without_clients
        self._window_s = float(window_s)
        self._max_points = int(max_points)
        self._lock = threading.RLock()  # serialises commits and the GUI sync
        self._guard = threading.local()  # set while the dashboard itself writes GUI values
        self._shown: dict[str, Any] = {}  # the configured value each control last showed
        self._pending: dict[str, tuple[NumberControl, Any, float]] = {}  # typed, not yet committed
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._frame_s: collections.deque[float] = collections.deque(maxlen=600)  # wall time per frame
        self._frame_cpu_s: collections.deque[float] = collections.deque(maxlen=600)  # this thread's CPU time per frame
        self._failures: collections.Counter[str] = collections.Counter()  # per part of the frame, for rate-limited logs
        self.controls: dict[str, NumberControl | ChoiceControl] = {}
        self._shipped: list[str] | None = None
        self._preset_name_shown: str | None = None  # conf.name the preset dropdown last selected
        self._log_wanted = False  # the log-scale checkbox; the refresh thread applies it to the plots

        snap = session.snapshot()
        self._n = snap.configured.n
        try:
            self._payload_kg = float(load_preset(_PAYLOAD_PRESET).plant.payload_kg)
        except PresetError:
            self._payload_kg = 0.0
        # A three-quarter view of a 1.3 m arm standing at the origin, aimed a little to its
        # side so that the arm sits in the part of the canvas the control panel leaves free.
        server.initial_camera.position = (1.6, -1.0, 1.05)
        server.initial_camera.look_at = (0.25, 0.25, 0.5)
        server.gui.configure_theme(control_width="large")
        self._build_gui(snap)
        self._scene: ArmScene | None = ArmScene(server, session.plant_model)
        self._run_id = snap.run_id
        self._version = -1
        self._mon_seen = snap.n_monitor
        self._events_seen = snap.events
        self._flash = 0.0
        self._rate = 0.0
        self._next_plot = self._next_metrics = self._next_status = 0.0
        self._plot_key: tuple[int, int, bool] | None = None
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
        """The error box's text ("" when hidden)."""
        return self._error_md.content if self._error_md.visible else ""

    # -- building the GUI ------------------------------------------------------------

    def _build_gui(self, snap: Snapshot) -> None:
        gui = self.server.gui
        conf = snap.configured
        self._error_md = gui.add_markdown("", visible=False)

        with gui.add_folder("Run"):
            self._status_md = gui.add_markdown("")
            self._pending_md = gui.add_markdown("", visible=False)
            self._pause_btn = gui.add_button("Pause", hint="Pause or resume the simulation")
            self._step_btn = gui.add_button("Step", hint="One monitoring period h (pauses first)")
            self._reset_btn = gui.add_button(
                "Reset", hint="Start again from t = 0 with the configured settings (applies the ⟲ ones)"
            )
            labels = [s[0] for s in SPEEDS]
            self._speed = gui.add_dropdown(
                "speed",
                labels,
                initial_value=self._speed_label(snap.speed),
                hint="Target real-time factor; max: as fast as possible",
            )

        with gui.add_folder("Controller"):
            self._controller_dd = gui.add_dropdown(
                "controller ⟲",
                tuple(CONTROLLERS),
                initial_value=_controller_option(conf),
                hint="The paper's law, or a comparison controller re-implemented with a reconstructed structure "
                "(shared BASELINES.md), on the same arm, reference and limits; applies on reset. "
                "The gains below belong to the paper's law.",
            )
            self._k_base = np.array(conf.controller.K, dtype=float)
            lo, hi, st = _K_SCALE_SPAN
            self._k_scale = gui.add_slider(
                "K scale",
                min=lo,
                max=hi,
                step=st,
                initial_value=1.0,
                hint="Multiplies every K_i at once (1 = K as it was when it last changed otherwise: "
                "a preset, a joint's own slider or the REST API). " + field_meta("controller.K").hint(),
            )
            section = []
            with gui.add_folder("K per joint [1/s]", expand_by_default=False):
                meta = field_meta("controller.K")
                section += [NumberControl(gui, meta, conf.controller.K[i], index=i, name=f"K_{i + 1}") for i in range(self._n)]
            section += [
                NumberControl(gui, field_meta(f"controller.{k}"), getattr(conf.controller, k))
                for k in ("rho", "omega", "gamma1", "gamma2", "T")
            ]
            self._exact(gui, section)

        with gui.add_folder("Trigger"):
            self._add(ChoiceControl(gui, "trigger.mode", conf.trigger.mode))
            self._h = NumberControl(gui, field_meta("trigger.h"), conf.trigger.h, step=conf.simulation.dt)
            section = [self._h] + [
                NumberControl(gui, field_meta(f"trigger.{k}"), getattr(conf.trigger, k)) for k in ("alpha", "beta0")
            ]
            self._h_star_md = gui.add_markdown("", visible=False)
            self._exact(gui, section)

        with gui.add_folder("Disturbance"):
            meta = field_meta("disturbance.d")
            d = conf.disturbance.d or (0.0,) * self._n
            with gui.add_folder("d per joint [N m]", expand_by_default=False):
                section = [NumberControl(gui, meta, d[i], index=i, name=f"d_{i + 1}") for i in range(self._n)]
            self._kick_btn = gui.add_button("Kick", hint="A 50 ms torque impulse of a quarter of each joint's torque limit")
            self._exact(gui, section)

        with gui.add_folder("Plant ⟲", expand_by_default=False):
            self._add(ChoiceControl(gui, "plant.model", conf.plant.model, name="robot"))
            pm = field_meta("plant.payload_kg")
            self._payload = gui.add_checkbox(
                f"FR3 payload {self._payload_kg:g} {pm.unit} ⟲",
                conf.plant.payload_kg > 0,
                hint=f"The paper's payload ({_PAYLOAD_PRESET}); off: 0. {pm.hint()}",
                disabled=conf.plant.model != "fr3",
            )
            section = [
                NumberControl(gui, field_meta(p), float(read_path(conf, p)))
                for p in ("simulation.noise.q_std", "simulation.noise.dq_std", "simulation.duration")
            ]
            self._exact(gui, section)

        with gui.add_folder("Presets"):
            opts = self._preset_options()
            self._preset_dd = gui.add_dropdown("preset", opts, initial_value=self._preset_option(conf.name, opts) or opts[0])
            self._preset_name_shown = conf.name
            self._load_btn = gui.add_button("Load preset", hint="Replace all settings and reset")
            self._export_btn = gui.add_button("Export YAML", hint="Download the configured settings")
            self._import_btn = gui.add_upload_button(
                "Import YAML",
                mime_type=".yaml,.yml,application/x-yaml,text/yaml",
                hint="Load a preset file (checked first; a bad file changes nothing)",
            )
            self._save_name = gui.add_text("save as", "", hint="A name for your user preset (letters, digits, _ . -)")
            self._save_btn = gui.add_button("Save preset", hint="Save the configured settings as a user preset")
            self._npz_btn = gui.add_button("Download run .npz", hint="The run record (format of petc simulate --out)")
            self._rrd_btn = gui.add_button(
                "Download .rrd",
                disabled=self._rrd_bytes is None,
                hint="The run as a rerun recording" if self._rrd_bytes else "rerun telemetry is not running",
            )
            links = []
            if self._rerun_url:
                links.append(f"[Open the rerun viewer]({self._rerun_url})")
            if self._api_url:
                links.append(f"[REST API docs]({self._api_url.rstrip('/')}/docs)")
            gui.add_markdown(" · ".join(links) if links else "_rerun and the REST API are not running_")

        # Plots and metrics in their own panel, docked left, so they stay in view beside the scene.
        self._panel = gui.add_panel()
        with self._panel.add_tab("Plots"):
            self._log_cb = gui.add_checkbox("log scale", False, hint="Logarithmic y axes")
            self._plots = LivePlots(gui, window_s=self._window_s, max_points=self._max_points)
        with self._panel.add_tab("Metrics"):
            self._metrics_md = gui.add_markdown("_waiting for the first samples_")
        if self._theory is not None:
            with self._panel.add_tab("Theory"):
                self._theory_md = gui.add_markdown("_waiting for the first monitoring instants_")
        self._panel.dock_left()
        self._panel.set_width(_PANEL_WIDTH_PX)

        self._wire()

    def _add(self, ctrl: NumberControl | ChoiceControl) -> None:
        self.controls[ctrl.key] = ctrl

    def _exact(self, gui: viser.GuiApi, section: list[NumberControl]) -> None:
        """Register a section's sliders and put their exact-entry boxes in one collapsed folder."""
        with gui.add_folder("exact values", expand_by_default=False):
            for ctrl in section:
                ctrl.add_number(gui)
                self._add(ctrl)

    def _shipped_names(self) -> list[str]:
        if self._shipped is None:  # parsed once: the shipped folder does not change while we run
            self._shipped = [n for n, _ in list_presets()]
        return self._shipped

    def _preset_options(self) -> list[str]:
        names = list(self._shipped_names())
        try:
            names += [_USER_PREFIX + n for n in self._store.names()]
        except PresetError as e:  # an unreadable folder must not break the page
            log.warning("user presets: %s", e)
        return names

    @staticmethod
    def _preset_option(name: str, opts: Any) -> str | None:
        """The dropdown option of preset ``name`` (shipped, else user), or None."""
        for cand in (name, _USER_PREFIX + name):
            if cand in opts:
                return cand
        return None

    @staticmethod
    def _speed_label(speed: float) -> str:
        for label, v in SPEEDS:
            if v == speed:
                return label
        return "max" if math.isinf(speed) else f"{speed:g}x"

    # -- callbacks ----------------------------------------------------------------

    @contextmanager
    def _quiet(self) -> Iterator[None]:
        """GUI writes inside do not patch back (their on_update runs in this thread, synchronously)."""
        prev = getattr(self._guard, "on", False)
        self._guard.on = True
        try:
            yield
        finally:
            self._guard.on = prev

    def _quiet_now(self) -> bool:
        return getattr(self._guard, "on", False)

    def _wire(self) -> None:
        for ctrl in self.controls.values():
            if isinstance(ctrl, NumberControl):
                self._wire_number(ctrl)
            else:
                self._wire_choice(ctrl)

        @self._k_scale.on_update
        def _(ev: viser.GuiEvent) -> None:
            if not self._quiet_now():
                self._commit_k_scale(ev.client)

        @self._payload.on_update
        def _(ev: viser.GuiEvent) -> None:
            if not self._quiet_now():
                self._commit_payload(ev.client)

        @self._speed.on_update
        def _(ev: viser.GuiEvent) -> None:
            if self._quiet_now():
                return
            with self._lock:  # as _commit: the refresh's sync must not re-show the old speed meanwhile
                speed = _speed_value(self._speed.value)
                self._call(lambda: self._session.set_speed(speed), ev.client)

        @self._controller_dd.on_update
        def _(ev: viser.GuiEvent) -> None:
            if self._quiet_now():
                return
            kind = CONTROLLERS[self._controller_dd.value]
            body = {"baseline": None if kind is None else {"kind": kind}}
            with self._lock:
                try:
                    self._session.patch(body)
                except PresetError as e:
                    self._refuse(e, ev.client)
                    with self._quiet():
                        self._controller_dd.value = _controller_option(self._session.snapshot().configured)

        @self._pause_btn.on_click
        def _(ev: viser.GuiEvent) -> None:
            if self._session.snapshot().paused:
                self._session.resume()
            else:
                self._session.pause()

        self._step_btn.on_click(lambda ev: self._call(self._session.step, ev.client))
        self._reset_btn.on_click(lambda ev: self._session.reset())
        self._kick_btn.on_click(lambda ev: self._call(self._session.kick, ev.client))
        self._log_cb.on_update(lambda ev: self._set_log(self._log_cb.value))
        self._load_btn.on_click(lambda ev: self.load_preset(self._preset_dd.value, client=ev.client))
        self._export_btn.on_click(lambda ev: self.export_preset(client=ev.client))
        self._save_btn.on_click(lambda ev: self.save_preset(self._save_name.value, client=ev.client))
        self._npz_btn.on_click(lambda ev: self._download("run.npz", self._session.export_npz, ev.client))
        if self._rrd_bytes is not None:
            rrd = self._rrd_bytes
            self._rrd_btn.on_click(lambda ev: self._download("run.rrd", rrd, ev.client))

        @self._import_btn.on_upload
        def _(ev: viser.GuiEvent) -> None:
            f = self._import_btn.value
            self.import_preset(f.name, f.content, client=ev.client)

    def _wire_number(self, ctrl: NumberControl) -> None:
        @ctrl.slider.on_update
        def _(ev: viser.GuiEvent) -> None:
            if not self._quiet_now():
                # Read the slider at commit time, not the event's value: callbacks run in a
                # pool and may overtake each other; the latest value always wins.
                self._commit(ctrl, lambda: ctrl.slider.value, ev.client, respan=False)

        assert ctrl.number is not None

        @ctrl.number.on_update
        def _(ev: viser.GuiEvent) -> None:
            if not self._quiet_now():
                with self._lock:
                    self._pending[ctrl.key] = (ctrl, ev.client, time.monotonic())

    def _wire_choice(self, ctrl: ChoiceControl) -> None:
        @ctrl.dropdown.on_update
        def _(ev: viser.GuiEvent) -> None:
            if not self._quiet_now():
                self._commit(ctrl, lambda: ctrl.dropdown.value, ev.client)

    def flush_edits(self, *, older_than_s: float = 0.0) -> None:
        """Commit the typed numbers not yet committed (all, or those unchanged for ``older_than_s``).

        The refresh thread calls it with :data:`NUMBER_DEBOUNCE_S`; tests and
        :meth:`stop` call it with 0.
        """
        now = time.monotonic()
        with self._lock:
            due = [(k, v) for k, v in self._pending.items() if now - v[2] >= older_than_s]
            for key, (ctrl, client, _) in due:
                del self._pending[key]
                self._commit(ctrl, lambda c=ctrl: c.number.value, client, respan=True)  # type: ignore[union-attr]

    def _commit(
        self, ctrl: NumberControl | ChoiceControl, value_of: Callable[[], Any], client: Any, *, respan: bool = True
    ) -> bool:
        """Patch the one field ``ctrl`` shows; on a refusal show why and put the control back."""
        with self._lock:
            value = value_of()
            conf = self._session.snapshot().configured
            current = ctrl.read(conf)
            if _same(value, current):
                # Already configured (e.g. by REST while this number was being typed, so the
                # sync skipped it): the other widget may still show an older value.
                self._shown[ctrl.key] = current
                with self._quiet():
                    ctrl.show(current, respan=respan)
                return True
            try:
                self._session.patch(ctrl.body(value, conf))
            except ValueError as e:  # PresetError is a ValueError
                self._refuse(e, client)
                with self._quiet():
                    ctrl.show(current)
                return False
            self._shown[ctrl.key] = value
            with self._quiet():
                ctrl.show(value, respan=respan)
            self._clear_error()
            return True

    def _commit_k_scale(self, client: Any) -> None:
        with self._lock:
            s = float(self._k_scale.value)
            conf = self._session.snapshot().configured
            K = [float(s * b) for b in self._k_base]
            if np.allclose(K, conf.controller.K, rtol=_REL_TOL, atol=0):
                return
            try:
                self._session.patch({"controller": {"K": K}})
            except ValueError as e:
                self._refuse(e, client)
                with self._quiet():
                    self._k_scale.value = self._k_scale_of(np.array(conf.controller.K))
                return
            self._clear_error()
            # The per-joint controls follow at the next sync (version changed).

    def _k_scale_of(self, K: np.ndarray) -> float:
        """The scale showing ``K``: K / base if that is one number in the slider's span, else 1 (and K is the new base)."""
        r = K / self._k_base
        lo, hi, _ = _K_SCALE_SPAN
        if np.allclose(r, r[0], rtol=1e-9, atol=0) and lo <= r[0] <= hi:
            return float(r[0])
        self._k_base = K.copy()
        return 1.0

    def _commit_payload(self, client: Any) -> None:
        with self._lock:
            kg = self._payload_kg if self._payload.value else 0.0
            conf = self._session.snapshot().configured
            if _same(kg, float(conf.plant.payload_kg)):
                return
            try:
                self._session.patch({"plant": {"payload_kg": kg}})
            except ValueError as e:
                self._refuse(e, client)
                with self._quiet():
                    self._payload.value = conf.plant.payload_kg > 0
                return
            self._clear_error()

    def _call(self, fn: Callable[[], Any], client: Any) -> None:
        try:
            fn()
        except ValueError as e:
            self._refuse(e, client)

    def _set_log(self, on: bool) -> None:
        """Ask for log y axes; the refresh thread applies it (LivePlots is not thread-safe)."""
        self._log_wanted = bool(on)

    def _refuse(self, e: Exception, client: Any) -> None:
        """Show why a change was refused: the error box (until the next accepted change) and a notification."""
        lines = str(e).splitlines()
        # A multi-line PresetError is a header ("<source>: invalid preset (k problems):") and one line per problem.
        shown = lines[1:] if len(lines) > 1 else lines
        bullets = "\n".join(f"- `{p}`" for p in shown)
        self._error_md.content = f"**Refused** (nothing changed; the loop runs on):\n\n{bullets}"
        self._error_md.visible = True
        self._notify("Refused", "\n".join(shown), client, color="red")

    def _clear_error(self) -> None:
        if self._error_md.visible:
            self._error_md.visible = False

    def _notify(self, title: str, body: str, client: Any, *, color: str = "blue") -> None:
        clients = [client] if client is not None else list(self.server.get_clients().values())
        for c in clients:
            try:
                c.add_notification(title, body, auto_close_seconds=8.0, color=color)
            except Exception:  # a client that just left
                log.warning("notification to a client failed", exc_info=True)

    # -- presets ---------------------------------------------------------------------

    def load_preset(self, option: str, *, client: Any = None) -> bool:
        """Load a shipped preset (by name) or a user preset (``"user: name"``), then reset.

        ``option`` comes from the browser, and viser does not check that a
        client's dropdown value is one of the options: anything but a shipped
        name or a ``"user: "`` name (checked by the store) is refused, never
        read as a file path.
        """
        option = str(option)
        try:
            if option.startswith(_USER_PREFIX):
                preset = self._store.load(option[len(_USER_PREFIX) :])
            elif option in self._shipped_names():
                preset = load_preset(option)
            else:
                # Not echoed: the error box is shown to every browser.
                msg = "that preset is not in the list; choose a shipped preset or a 'user: ' one"
                raise PresetError(msg, source="preset", problems=[msg])
            self._session.load(preset)  # refuses a run too long to hold live
        except PresetError as e:
            self._refuse(e, client)
            return False
        self._clear_error()
        self._notify("Preset loaded", f"{preset.name}: {preset.description}", client)
        return True

    def import_preset(self, filename: str, content: bytes, *, client: Any = None) -> bool:
        """Validate an uploaded YAML file and load it; a bad file changes nothing and says why.

        Returns:
            Whether the preset was loaded.
        """
        try:
            preset = preset_from_upload(content, source=filename or "<upload>")
            self._session.load(preset)  # refuses a run too long to hold live
        except PresetError as e:
            self._refuse(e, client)
            return False
        self._clear_error()
        self._notify("Preset imported", f"{filename}: {preset.name}", client)
        return True

    def export_preset(self, *, client: Any = None) -> str:
        """Send the configured settings as ``<name>.yaml`` to the browser (``client``, or all); returns the YAML."""
        text = self._session.export_yaml()
        name = self._session.snapshot().configured.name
        self._send(f"{name}.yaml", text.encode("utf-8"), client)
        return text

    def save_preset(self, name: str, *, client: Any = None) -> bool:
        """Save the configured settings as user preset ``name``; a refusal is shown."""
        try:
            path = self._store.save(self._session.snapshot().configured, name.strip())
        except PresetError as e:
            self._refuse(e, client)
            return False
        self._clear_error()
        self._refresh_presets()
        self._preset_dd.value = _USER_PREFIX + name.strip()
        self._notify("Preset saved", str(path), client)
        return True

    def _download(self, filename: str, make: Callable[[], bytes], client: Any) -> None:
        try:
            data = make()
        except Exception as e:  # the file could not be made: say so, keep the page alive
            log.warning("%s: %s", filename, e)
            self._notify("Download failed", f"{filename}: {e}", client, color="red")
            return
        self._send(filename, data, client)

    def _send(self, filename: str, data: bytes, client: Any) -> None:
        if client is not None:
            client.send_file_download(filename, data, save_immediately=True)
        else:
            self.server.send_file_download(filename, data, save_immediately=True)

    # -- the refresh ------------------------------------------------------------------

    def _loop(self) -> None:
        while not self._stop.is_set():
            t0, c0 = time.perf_counter(), time.thread_time()
            try:
                self.update_once()
            except Exception:  # keep refreshing; say what broke, but not 30 times a second
                self._failed("dashboard refresh")
            dt = time.perf_counter() - t0
            self._frame_s.append(dt)
            self._frame_cpu_s.append(time.thread_time() - c0)
            self._stop.wait(max(0.0, self._scene_period - dt))

    def _failed(self, what: str) -> None:
        """Log the exception being handled, rate-limited per ``what`` (it may repeat every frame)."""
        self._failures[what] += 1
        k = self._failures[what]
        if k <= _LOG_FIRST or k % _LOG_EVERY == 0:
            log.exception("%s failed (%d so far)", what, k)

    def update_once(self, *, force: bool = False) -> None:
        """One refresh frame (the refresh thread calls it; tests may too).

        Syncs the controls with the configured settings when the version
        changed and commits typed numbers that stopped changing (first, so
        that a failure in the drawing cannot stop the controls), rebuilds
        the scene for another robot, and updates the scene, plots, status
        and metrics when they are due. ``force``: update everything now,
        even without a connected browser.
        """
        now = time.perf_counter()
        # The snapshot is taken under the commit lock: one taken before a commit would make
        # the sync re-show (and send the browser) the value that commit just replaced.
        with self._lock:
            snap = self._session.snapshot()
            if snap.version != self._version:
                self._sync(snap)
                self._version = snap.version
        if self._pending:
            self.flush_edits(older_than_s=NUMBER_DEBOUNCE_S)
        if snap.run_id != self._run_id:
            self._new_run(snap)
        self._pulse(snap)
        if not (force or not self._idle or self.server.get_clients()):
            return  # nobody is looking: keep the controls in sync, draw nothing
        if self._scene is not None:
            lim = snap.preset.limits
            try:
                self._scene.update(
                    snap.q, snap.qpos_ref, np.asarray(lim.q_lo), np.asarray(lim.q_hi), flash=self._flash, rate=self._rate
                )
            except Exception:
                self._failed("scene update")
        if force or now >= self._next_status:
            self._next_status = now + 1.0 / _STATUS_HZ
            self._update_status(snap)
        if force or now >= self._next_plot:
            self._next_plot = now + self._plot_period
            try:
                self._update_plots(snap)
            except Exception:
                self._failed("plot update")
        if force or now >= self._next_metrics:
            self._next_metrics = now + self._metrics_period
            try:
                self._update_metrics(snap)
            except Exception:
                self._failed("metrics update")
            self._refresh_presets()
        if self._theory is not None and (force or now >= self._next_theory):
            self._next_theory = now + _THEORY_PERIOD_S
            try:
                self._update_theory(snap)
            except Exception:
                self._failed("theory update")

    def _update_plots(self, snap: Snapshot) -> None:
        if self._plots.log_scale != self._log_wanted:
            self._plots.log_scale = self._log_wanted  # part of the key below: redrawn now
        key = (id(snap.record), snap.n_samples, self._plots.log_scale)
        if key != self._plot_key:
            self._plots.update(snap)
            self._plot_key = key

    def _new_run(self, snap: Snapshot) -> None:
        # Marked seen first: a scene that fails to build must not make every later frame retry and fail.
        self._run_id = snap.run_id
        self._mon_seen = self._events_seen = 0
        self._plot_key = None
        self._plots.reset()
        try:
            self._renew_scene()
        except Exception:
            self._failed("scene rebuild")

    def _renew_scene(self) -> None:
        model = self._session.plant_model
        if self._scene is not None and model_fingerprint(model) == self._scene.fingerprint:
            self._scene.clear_trails()
            return
        # Another robot (or the payload body on/off), or the last build failed: draw the new model.
        old, self._scene = self._scene, None  # no scene drawn until one is built
        if old is not None:
            old.remove()
        self._scene = ArmScene(self.server, model)

    def _pulse(self, snap: Snapshot) -> None:
        """Event flash (1 on a frame with a new event, halving after) and rate (events per instant).

        Both are rounded to 1/20 so that a steady event rate sends no new colour every frame.
        """
        m0, m1 = self._mon_seen, snap.n_monitor
        ev = snap.events - self._events_seen
        if m1 < m0 or ev < 0:  # cannot happen within one run; start counting again
            m0, ev = m1, 0
        if m1 > m0:
            rate = ev / (m1 - m0)
            flash = 1.0 if ev else self._flash * 0.5
        else:  # paused, or no instant in this frame: fade out
            rate, flash = self._rate * 0.5, self._flash * 0.5
        self._rate = round(rate * _PULSE_LEVELS) / _PULSE_LEVELS
        self._flash = round(flash * _PULSE_LEVELS) / _PULSE_LEVELS
        self._mon_seen, self._events_seen = m1, snap.events

    def _sync(self, snap: Snapshot) -> None:
        """Show the configured settings where they changed since last shown (REST, load, reset)."""
        conf = snap.configured
        with self._lock, self._quiet():
            if not _same(self._h._step, conf.simulation.dt):
                self._h.set_step(conf.simulation.dt)
            for key, ctrl in self.controls.items():
                if key in self._pending:  # the user is typing there
                    continue
                v = ctrl.read(conf)
                if key not in self._shown or not _same(v, self._shown[key]):
                    self._shown[key] = v
                    ctrl.show(v)
            K = np.array(conf.controller.K, dtype=float)
            if not np.allclose(K, self._k_scale.value * self._k_base, rtol=1e-9, atol=0):
                self._k_scale.value = self._k_scale_of(K)
            self._payload.value = conf.plant.payload_kg > 0
            self._payload.disabled = conf.plant.model != "fr3"
            label = self._speed_label(snap.speed)
            if label not in self._speed.options:
                self._speed.options = tuple(s[0] for s in SPEEDS) + (label,)
            self._speed.value = label
            paused = snap.paused or snap.done
            self._pause_btn.label = "Resume" if paused else "Pause"
            if snap.pending_reset:
                self._pending_md.content = (
                    "**Pending:** " + ", ".join(f"`{p}`" for p in snap.pending_reset) + " — press **Reset** to apply."
                )
            self._pending_md.visible = bool(snap.pending_reset)
            self._show_preset_name(conf)
            option = _controller_option(conf)
            if self._controller_dd.value != option:
                self._controller_dd.value = option

    def _show_preset_name(self, conf: Preset) -> None:
        """Select the configured preset in the dropdown when its name changed (a load, an import).

        Only then: at other version changes (a slider, pause, REST) the
        user's choice in the dropdown, not yet loaded, stays selected.
        """
        if conf.name == self._preset_name_shown:
            return
        self._preset_name_shown = conf.name
        option = self._preset_option(conf.name, self._preset_dd.options)
        if option is not None:
            self._preset_dd.value = option

    def _refresh_presets(self) -> None:
        """Pick up user presets saved elsewhere (the REST API, another browser)."""
        opts = tuple(self._preset_options())
        if opts != tuple(self._preset_dd.options):
            value = self._preset_dd.value
            self._preset_dd.options = opts
            if value in opts:
                self._preset_dd.value = value

    def _update_status(self, snap: Snapshot) -> None:
        duration = snap.preset.simulation.duration
        state = "done" if snap.done else ("paused" if snap.paused else "running")
        speed = "max" if math.isinf(snap.speed) else f"{snap.speed:g}x"
        rtf = f" (achieved {snap.rtf:.2f}x)" if state == "running" else ""
        omega = snap.preset.controller.omega
        md = (
            f"**t = {snap.t:.2f} s** of {duration:g} s · run {snap.run_id} · **{state}** at {speed}{rtf}  \n"
            f"**events: {snap.events}** · last at {_fmt(snap.last_event_t, 's', 5)} · "
            f"‖xi‖ = {snap.xi_norm:.3g} ({snap.xi_norm / omega:.2f} omega"
            + (f"; theory: < a = {a:.4g} omega" if (a := (self._theory_last or {}).get("a")) is not None else "")
            + ")"
        )
        if snap.message:
            md += f"  \n⚠ {snap.message}"
        if md != self._status_md.content:
            self._status_md.content = md
        pct = 100.0 * self._rate
        if self._scene is not None:
            self._scene.set_event_text(f"events {snap.events} · {pct:.0f} % of instants")

    def _update_theory(self, snap: Snapshot) -> None:
        """The Theory tab, the h* note under h and the bound a in the status line."""
        try:
            th = self._theory()
        except ValueError as e:  # TheoryNotApplicable: a comparison controller is running
            note = f"_{e}._"
            if note != self._theory_md.content:
                self._theory_md.content = note
            self._h_star_md.visible = False
            self._theory_last = None
            return
        if th is None or th.get("run_id", snap.run_id) != snap.run_id:
            return
        self._theory_last = th
        md = _theory_markdown(th)
        if md != self._theory_md.content:
            self._theory_md.content = md
        h_star, h = th.get("h_star_s"), snap.preset.trigger.h
        if h_star is None:
            note = "h*: the theory gives none here (a >= 1)"
        elif h > h_star:
            note = f"⚠ h = {_ms(h)} ms > h* = {_ms(h_star)} ms: Prop. thm:petc_upper_bound_h does not cover it"
        else:
            note = f"h = {_ms(h)} ms < h* = {_ms(h_star)} ms (eq:petc_MXIET)"
        if note != self._h_star_md.content:
            self._h_star_md.content = note
        self._h_star_md.visible = True

    def _update_metrics(self, snap: Snapshot) -> None:
        if snap.n_samples == 0:
            return
        m = self._session.metrics()
        lim = snap.preset.limits
        md = _metrics_markdown(m, snap, lim)
        if md != self._metrics_md.content:
            self._metrics_md.content = md


def _theory_markdown(th: dict[str, Any]) -> str:
    """The Theory tab: each bound of the paper beside what the run measured."""
    m = th["measured"]

    def g(x: Any) -> str:
        return "–" if x is None else f"{x:.4g}"

    rows = [
        ("‖[e; ė]‖ after T < ε̄ (thm:petc_stab)", g(th["eps_bar"]), g(m.get("max_error_after_T"))),
        ("‖ξ‖/ω < a (Remark rm2)", g(th["a"]), g(m["max_xi_over_omega"])),
        ("‖ξ̇‖ ≤ l₁ [rad/s²]", g(th["l_1"]), g(m["max_dxi"])),
        ("MIET > ν [ms] (eq:petc_MIET)", _ms(th["nu_s"]), _ms(m["iet_min_s"])),
        ("h < h* [ms] (eq:petc_MXIET)", _ms(th["h_star_s"]), _ms(th["h_s"])),
    ]
    lines = ["| bound | theory | this run |", "|---|---|---|"] + [f"| {a} | {b} | {c} |" for a, b, c in rows]
    lines += [
        "",
        f"Model constants (Properties prope2–prope3): m_lo {g(th['m_lo'])}, m_hi {g(th['m_hi'])} kg m², "
        f"c̄ {g(th['c_bar'])}, ḡ {g(th['g_bar_seen'])} N m — sampled over {th['samples']} states of the "
        "constraint box: an estimate, not a guaranteed bound.",
        f"r = {g(m['r'])} and a₀ = {g(m['max_xi_over_omega'])} are the values this run implies (the proofs leave them open). "
        "The proofs' bounds are expected to be very conservative.",
    ]
    return "\n".join(lines)


def _controller_option(conf: Preset) -> str:
    """The controller dropdown's option for the configured settings."""
    kind = conf.baseline.kind if conf.baseline is not None else None
    return next(label for label, k in CONTROLLERS.items() if k == kind)


def _speed_value(label: str) -> float:
    """The real-time factor of a speed label ("0.5x", "max", or "3x" added for a speed set over REST)."""
    return dict(SPEEDS).get(label) or float(label.rstrip("x"))


def _margin(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[float, int]:
    """Smallest distance of ``x`` to its box (negative: outside), and the joint (0-based)."""
    m = np.minimum(x - lo, hi - x)
    i = int(np.argmin(m))
    return float(m[i]), i


def _metrics_markdown(m: dict[str, Any], snap: Snapshot, lim: Any) -> str:
    """The metrics panel: session.metrics() and the latest state."""
    rmse = [x for x in m.get("rmse_q_deg", []) if math.isfinite(x)]
    if rmse:
        j = int(np.argmax(m["rmse_q_deg"]))
        rmse_s = f"{max(rmse):.3g} deg (j{j + 1})"
    else:
        rmse_s = f"– (from t = T = {snap.preset.controller.T:g} s)"
    rmse_dq = [x for x in m.get("rmse_dq_deg_s", []) if math.isfinite(x)]
    rmse_dq_s = f"{max(rmse_dq):.3g} deg/s" if rmse_dq else "–"
    mq, jq = _margin(snap.q, np.asarray(lim.q_lo), np.asarray(lim.q_hi))
    mdq, jdq = _margin(snap.dq, np.asarray(lim.dq_lo), np.asarray(lim.dq_hi))
    u_last = snap.record.arrays["u"][snap.n_samples - 1]
    mu, ju = _margin(u_last, np.asarray(lim.u_lo), np.asarray(lim.u_hi))
    v = m.get("violations", {})
    omega = snap.preset.controller.omega
    rows = [
        ("events", f"{m.get('events', 0)} · {_fmt(m.get('transmission_pct'), '%', 4)} of samples"),
        (
            "inter-event time min / mean / max",
            f"{_ms(m.get('iet_min_s'))} / {_ms(m.get('iet_mean_s'))} / {_ms(m.get('iet_max_s'))} ms",
        ),
        ("steady-state RMSE q (max joint)", rmse_s),
        ("steady-state RMSE dq (max)", rmse_dq_s),
        ("‖xi‖ / omega now · max", f"{snap.xi_norm / omega:.3f} · {_fmt(m.get('max_xi_over_omega'))}"),
        ("barrier breaches", str(m.get("barrier_breaches", 0))),
        ("margin to q limits (now)", f"{mq:.3g} rad (j{jq + 1})"),
        ("margin to dq limits (now)", f"{mdq:.3g} rad/s (j{jdq + 1})"),
        ("margin to u limits (now)", f"{mu:.3g} N m (j{ju + 1})"),
        ("violations q / dq / u [samples]", f"{v.get('q', 0)} / {v.get('dq', 0)} / {v.get('u', 0)}"),
    ]
    paper = snap.preset.paper
    if paper is not None and paper.transmission_pct is not None:
        rows.append(("paper: transmission · mean IET", f"{paper.transmission_pct:g} % · {_ms(paper.iet_mean_s)} ms"))
    body = "\n".join(f"| {k} | {val} |" for k, val in rows)
    md = f"| metric | value |\n|---|---|\n{body}\n\n_run {snap.run_id}, {m.get('sim_s', snap.t):.2f} s simulated_"
    note = _evaluated_with_note(m.get("evaluated_with"))
    return md + (f"\n\n*{note}*" if note else "")


def _evaluated_with_note(value: Any) -> str:
    """The metrics' ``evaluated_with`` (which parameters the violations and breaches were judged with), as text.

    The session may or may not say (a text, or a mapping of names to values); "" when it does not.
    """
    if value is None or (isinstance(value, (str, dict)) and not value):
        return ""
    if isinstance(value, dict):
        text = ", ".join(f"{k} = {v}" for k, v in value.items())
    else:
        text = str(value)
    text = " ".join(text.replace("*", "×").replace("`", "'").split())  # one line, no markup of its own
    return f"Violations and barrier breaches evaluated with: {text}"
