"""The setting controls: the folders Controller, Trigger, Disturbance and Plant, generated from the schema.

Which fields a folder shows, and in which order, comes from the schema
(:func:`server.schema.gui_fields`, from each field's ``gui`` metadata); each field's label, unit, hint and range come from
its metadata (:mod:`ui._controls`). A per-joint field gets one slider per
joint in a collapsed sub-folder, a choice field a dropdown, any other
number a slider; every number also gets an exact-entry box in the folder's
collapsed "exact values". A folder whose fields all apply on reset is
marked ⟲ and starts collapsed. A few widgets are not one field each and
stay special cases, keyed by path: the "model's own" checkbox of
``plant.damping`` (null keeps the robot model's damping, which the sliders
then show), the controller dropdown (the
``baseline`` section), the K scale (all of ``controller.K`` at once), the
payload checkbox (``plant.payload_kg``), the slider step of ``trigger.h``
(the base period dt) with the note on h* below it, and the Kick button
(after ``disturbance.d``).

GUI and session stay in sync both ways without feedback loops: a control's
``on_update`` patches the one field it shows; :meth:`ControlsPanel.sync`
sets every control whose *configured* value changed since it last showed
it, under the quiet guard that makes the resulting ``on_update`` calls
no-ops. A refused value (``PresetError``) is shown on the error line and in
a notification, and the control returns to the configured value. Typed
numbers are committed after :data:`NUMBER_DEBOUNCE_S` of no further
typing, so a half-typed "0." is never sent; so is a value typed into a
slider's own box (one off the slider's grid: a drag stays on it). Text in
an exact box that is not a number is refused with what is allowed, and the
box shows the last valid value again. While a comparison controller is
configured, the paper's gains are disabled (they would do nothing).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import viser

from server.live.session import Snapshot
from server.schema import COMPARISONS, GUI_FOLDERS, Preset, PresetError, gui_fields, load_preset

from .._controls import ChoiceControl, FieldMeta, NumberControl, nested_body, read_path
from ._format import ms
from .base import Panel, PanelContext, same

__all__ = ["ControlsPanel", "CONTROLLERS", "NUMBER_DEBOUNCE_S", "FOLDERS", "controller_option", "h_star_info"]

NUMBER_DEBOUNCE_S = 0.8
"""[s] A typed number is committed when it has not changed for this long."""

FOLDERS = GUI_FOLDERS
"""The folders of controls, in display order (the schema's :data:`~server.schema.GUI_FOLDERS`)."""
"""The folders of setting controls, in page order."""

CONTROLLERS: dict[str, str | None] = {
    "proposed (the paper's law)": None,
    **{mod.LABEL: kind for kind, mod in COMPARISONS.items()},
}
"""Controller dropdown label -> ``baseline.kind`` (None: the paper's law)."""

_K_SCALE_SPAN = (0.1, 10.0, 0.01)
"""min, max, step of the K scale slider: a dimensionless multiplier, not a schema field (K itself is checked by the schema)."""
_PAYLOAD_PRESET = "fr3_paper_h1_payload"
"""The shipped preset whose ``plant.payload_kg`` is the paper's payload (the checkbox's "on")."""
_NAMES = {"plant.model": "robot"}
"""Labels other than the field's name."""


def _model_damping(conf: Preset) -> tuple[float, ...]:
    """[N m s/rad] The robot model's own joint damping (what ``plant.damping: null`` keeps)."""
    from server.engine.robots import robot_facts

    return robot_facts(conf.plant.model).damping


_NULL_VALUES: dict[str, tuple[str, Callable[[Preset], Sequence[float]]]] = {
    "plant.damping": ("the model's own", _model_damping),
}
"""Nullable per-joint fields whose null is not zeros: the checkbox's words for null, and the values null stands for."""


_H_STAR_WHAT = (
    "h* is a sufficient bound from the stability proof (paper label thm:petc_upper_bound_h, eq:petc_MXIET; "
    "docs/paper-map.md), very conservative: a larger h is not covered by the proof, yet runs well in the paper's own cases"
)


SLIDER_BOX_CSS = "<style>.mantine-Slider-root ~ .mantine-NumberInput-root { width: 4.5rem !important; }</style>"
"""The box beside each slider 4.5 rem wide, not viser's 3 rem: six significant digits (``0.277123``, eight
characters) fit in it at 1440 px, where 3 rem cut ``4.12346`` to ``4.1234``. A ``<style>`` in an HTML element
(innerHTML applies it); a later viser whose markup differs leaves it unmatched, the box as viser draws it."""


def h_star_info(h_star: float | None, h: float) -> str:
    """The note under h: the monitoring period beside the theory's h*, worded and styled as information, not a warning.

    h* is sufficient, not necessary: the paper's healthy defaults sit above
    it, so being above it says nothing is wrong; the run's own figures do.
    """
    if h_star is None:
        body = "h*: the theory gives none here (a >= 1): the proof's sufficient bound on h does not apply"
    elif h > h_star:
        body = f"h = {ms(h)} ms > h* = {ms(h_star)} ms. {_H_STAR_WHAT}; watch the run's own figures instead"
    else:
        body = f"h = {ms(h)} ms < h* = {ms(h_star)} ms: inside the proof's sufficient bound. {_H_STAR_WHAT}"
    return f'<span style="font-size: 0.8em; opacity: 0.75">ℹ️ {body}.</span>'


def controller_option(conf: Preset) -> str:
    """The controller dropdown's option for the configured settings."""
    kind = conf.baseline.kind if conf.baseline is not None else None
    return next(label for label, k in CONTROLLERS.items() if k == kind)


def _on_slider_grid(slider: viser.GuiSliderHandle[float]) -> bool:
    """Whether the slider's value is one of its positions (min + k step, inside [min, max]): a drag, not typing."""
    v, lo, hi, st = float(slider.value), float(slider.min), float(slider.max), float(slider.step)
    if not lo - 1e-9 * abs(st) <= v <= hi + 1e-9 * abs(st):
        return False
    k = (v - lo) / st
    return abs(k - round(k)) < 1e-6


def _joint_values(value: Any, n: int) -> list[float]:
    """A per-joint field's value as n numbers (None: zeros; one number: the same for every joint)."""
    if value is None:
        return [0.0] * n
    if isinstance(value, (tuple, list)):
        return [float(x) for x in value]
    return [float(value)] * n


class ControlsPanel(Panel):
    """The Controller, Trigger, Disturbance and Plant folders.

    Attributes:
        controls: Setting controls by key (``"trigger.alpha"``, ``"controller.K[2]"``,
            ``"trigger.mode"``, ``"plant.model"``, ...).
        controller_dd: The controller dropdown.
        k_scale: The K scale slider (with ``controller.K``).
        payload: The payload checkbox (``plant.payload_kg``).
        null_boxes: By path, the checkbox of a nullable per-joint field whose null is not zeros
            (``plant.damping``: ticked, the model's own).
        kick_btn: The Kick button (after ``disturbance.d``).
        h_star_md: The note on h and the theory's h* under the trigger's sliders (with ``trigger.h``).

    A special widget whose field is not listed is not built (None).
    """

    name = "controls"

    def __init__(self, ctx: PanelContext) -> None:
        super().__init__(ctx)
        self.controls: dict[str, NumberControl | ChoiceControl] = {}
        self._shown: dict[str, Any] = {}  # the configured value each control last showed
        # typed, not yet committed: (control, client, when, in the exact box (else the slider's box))
        self._pending: dict[str, tuple[NumberControl, viser.ClientHandle | None, float, bool]] = {}
        self._h: NumberControl | None = None
        self._k_base = np.zeros(0)
        self.controller_dd: viser.GuiDropdownHandle[str] | None = None
        self.k_scale: viser.GuiSliderHandle[float] | None = None
        self.payload: viser.GuiCheckboxHandle | None = None
        self.kick_btn: viser.GuiButtonHandle | None = None
        self.h_star_md: viser.GuiMarkdownHandle | None = None
        self.null_boxes: dict[str, viser.GuiCheckboxHandle] = {}
        self._law_gains_on = True  # the paper's gains enabled (no comparison controller configured)
        self._locks_shown: frozenset[str] = frozenset()  # the instructor's locks the controls show
        try:
            self._payload_kg = float(load_preset(_PAYLOAD_PRESET).plant.payload_kg)
        except PresetError:
            self._payload_kg = 0.0

    # -- building ------------------------------------------------------------------

    def setup(self, gui: viser.GuiApi, snap: Snapshot) -> None:
        conf = snap.configured
        self._keep(gui.add_html(SLIDER_BOX_CSS, order=1e9))
        for folder in FOLDERS:
            fields = gui_fields(folder)
            reset_only = not any(m.live for m in fields)
            with self._keep(gui.add_folder(f"{folder} ⟲" if reset_only else folder, expand_by_default=not reset_only)):
                if folder == "Controller":
                    self._add_controller_choice(gui, conf)
                section: list[NumberControl] = []
                for meta in fields:
                    section += self._add_field(gui, meta, conf)
                if any(m.path == "trigger.h" for m in fields):
                    self.h_star_md = gui.add_markdown("", visible=False)
                with gui.add_folder("exact values", expand_by_default=False):
                    for ctrl in section:
                        ctrl.add_number(gui)
                        self._register(ctrl)

    def _add_field(self, gui: viser.GuiApi, meta: FieldMeta, conf: Preset) -> list[NumberControl]:
        """The widgets of one field; returns its number controls (their exact boxes come later)."""
        path = meta.path
        if path == "plant.payload_kg":
            self._add_payload(gui, meta, conf)
            return []
        if meta.range is None:  # a choice
            self._register(ChoiceControl(gui, path, str(read_path(conf, path)), name=_NAMES.get(path)))
            return []
        if not meta.per_joint:
            step = conf.simulation.dt if path == "trigger.h" else None  # every slider position a whole multiple of dt
            ctrl = NumberControl(gui, meta, float(read_path(conf, path)), step=step, name=_NAMES.get(path))
            if path == "trigger.h":
                self._h = ctrl
            return [ctrl]
        if path == "controller.K":
            self._add_k_scale(gui, meta, conf)
        null_value = None
        if path in _NULL_VALUES:
            words, null_value = _NULL_VALUES[path]
            self._add_null_checkbox(gui, meta, conf, words, null_value)
        value = read_path(conf, path)
        values = [float(x) for x in null_value(conf)] if value is None and null_value else _joint_values(value, conf.n)
        unit = f" [{meta.unit}]" if meta.unit else ""
        with gui.add_folder(f"{meta.name} per joint{unit}", expand_by_default=False):
            ctrls = [
                NumberControl(gui, meta, values[i], index=i, name=f"{meta.name}_{i + 1}", null_value=null_value)
                for i in range(conf.n)
            ]
        if path == "disturbance.d":
            self._add_kick(gui)
        return ctrls

    def _register(self, ctrl: NumberControl | ChoiceControl) -> None:
        self.controls[ctrl.key] = ctrl
        ctx = self.ctx
        if isinstance(ctrl, ChoiceControl):

            @ctrl.dropdown.on_update
            def _(ev: viser.GuiEvent) -> None:
                if not ctx.is_quiet():
                    self._commit(ctrl, lambda: ctrl.dropdown.value, ev.client)

            return

        @ctrl.slider.on_update
        def _(ev: viser.GuiEvent) -> None:
            if ctx.is_quiet():
                return
            with ctx.lock:
                if not _on_slider_grid(ctrl.slider):
                    # Typed into the slider's own box (a drag stays on the grid): every keystroke
                    # arrives ("0", "0.", ...), so wait for the typing to stop, as for the exact box.
                    self._pending[ctrl.key] = (ctrl, ev.client, time.monotonic(), False)
                    return
                self._pending.pop(ctrl.key, None)  # the latest value wins
                # Read the slider at commit time, not the event's value: callbacks run in a
                # pool and may overtake each other; the latest value always wins.
                self._commit(ctrl, lambda: ctrl.slider.value, ev.client, respan=False)

        assert ctrl.number is not None

        @ctrl.number.on_update
        def _(ev: viser.GuiEvent) -> None:
            if not ctx.is_quiet():
                with ctx.lock:
                    self._pending[ctrl.key] = (ctrl, ev.client, time.monotonic(), True)

    def _add_controller_choice(self, gui: viser.GuiApi, conf: Preset) -> None:
        ctx = self.ctx
        self.controller_dd = dd = gui.add_dropdown(
            "controller ⟲",
            tuple(CONTROLLERS),
            initial_value=controller_option(conf),
            hint="The paper's law, or a comparison controller of the paper's Results re-implemented with a structure "
            "reconstructed without its original text, on the same arm, reference and limits; applies on reset. "
            "The gains below belong to the paper's law.",
        )

        @dd.on_update
        def _(ev: viser.GuiEvent) -> None:
            if ctx.is_quiet():
                return
            kind = CONTROLLERS[dd.value]
            with ctx.lock:
                try:
                    ctx.session.patch({"baseline": None if kind is None else {"kind": kind}})
                except PresetError as e:
                    ctx.refuse(e, ev.client)
                    with ctx.quiet():
                        dd.value = controller_option(ctx.session.snapshot().configured)

    def _add_k_scale(self, gui: viser.GuiApi, meta: FieldMeta, conf: Preset) -> None:
        self._k_base = np.array(read_path(conf, meta.path), dtype=float)
        lo, hi, st = _K_SCALE_SPAN
        self.k_scale = slider = gui.add_slider(
            "K scale",
            min=lo,
            max=hi,
            step=st,
            initial_value=1.0,
            hint="Multiplies every K_i at once (1 = K as it was when it last changed otherwise: "
            "a preset, a joint's own slider or the REST API). " + meta.hint(),
        )

        @slider.on_update
        def _(ev: viser.GuiEvent) -> None:
            if not self.ctx.is_quiet():
                self._commit_k_scale(slider, ev.client)

    def _add_payload(self, gui: viser.GuiApi, meta: FieldMeta, conf: Preset) -> None:
        self.payload = checkbox = gui.add_checkbox(
            f"FR3 payload {self._payload_kg:g} {meta.unit} ⟲",
            conf.plant.payload_kg > 0,
            hint=f"The paper's payload ({_PAYLOAD_PRESET}); off: 0. {meta.hint()}",
            disabled=conf.plant.model != "fr3",
        )

        @checkbox.on_update
        def _(ev: viser.GuiEvent) -> None:
            if not self.ctx.is_quiet():
                self._commit_payload(checkbox, ev.client)

    def _add_null_checkbox(
        self, gui: viser.GuiApi, meta: FieldMeta, conf: Preset, words: str, null_value: Callable[[Preset], Sequence[float]]
    ) -> None:
        """A checkbox "<name>: <what null means>" (ticked: the field is null); unticking writes those values out."""
        path = meta.path
        box = gui.add_checkbox(
            f"{meta.name}: {words}{' ⟲' if not meta.live else ''}",
            read_path(conf, path) is None,
            hint=f"Ticked: {path} is null ({words}; the sliders below show those values). Unticked, or a slider moved: "
            f"the per-joint values replace them. {meta.hint()}",
        )
        self.null_boxes[path] = box

        @box.on_update
        def _(ev: viser.GuiEvent) -> None:
            if self.ctx.is_quiet():
                return
            ctx = self.ctx
            with ctx.lock:
                conf = ctx.session.snapshot().configured
                is_null = read_path(conf, path) is None
                if bool(box.value) == is_null:
                    return
                value = None if box.value else [float(x) for x in null_value(conf)]
                try:
                    ctx.session.patch(nested_body(path, value))
                except ValueError as e:
                    ctx.refuse(e, ev.client)
                    with ctx.quiet():
                        box.value = is_null
                    return
                ctx.clear_error()

    def _add_kick(self, gui: viser.GuiApi) -> None:
        ctx = self.ctx
        self.kick_btn = button = gui.add_button("Kick", hint="A 50 ms torque impulse of a quarter of each joint's torque limit")
        button.on_click(lambda ev: ctx.call(ctx.session.kick, ev.client))

    # -- session -> GUI ----------------------------------------------------------------

    def sync(self, snap: Snapshot) -> None:
        """Show the configured settings where they changed since last shown (REST, load, reset)."""
        conf = snap.configured
        if self._h is not None and not same(self._h._step, conf.simulation.dt):
            self._h.set_step(conf.simulation.dt)
        values = {key: ctrl.read(conf) for key, ctrl in self.controls.items() if key not in self._pending}  # not typing
        changed = [key for key, v in values.items() if key not in self._shown or not same(v, self._shown[key])]
        # Settings changed elsewhere (a preset loaded, REST, another browser): the changed controls show their
        # values, and every slider goes back to the schema's display span of its value (a span widened by a
        # value typed earlier does not outlive a load, even where the loaded value is the same).
        for key, v in values.items():
            ctrl = self.controls[key]
            if key in changed:
                self._shown[key] = v
                ctrl.show(v, fresh=True)
            elif changed and isinstance(ctrl, NumberControl) and ctrl.span != ctrl.display_span():
                ctrl.show(v, fresh=True)
        if self.k_scale is not None:
            K = np.array(conf.controller.K, dtype=float)
            if not np.allclose(K, self.k_scale.value * self._k_base, rtol=1e-9, atol=0):
                self.k_scale.value = self._k_scale_of(K)
        for path, box in self.null_boxes.items():
            box.value = read_path(conf, path) is None
        if self.payload is not None:
            self.payload.value = conf.plant.payload_kg > 0
            self.payload.disabled = conf.plant.model != "fr3"
        option = controller_option(conf)
        if self.controller_dd is not None and self.controller_dd.value != option:
            self.controller_dd.value = option
        self._show_law_gains(conf.baseline is None)
        self._show_locks(self.ctx.session.locks)

    def _show_law_gains(self, paper: bool) -> None:
        """Disable the paper's gains while a comparison controller is configured (they would do nothing)."""
        if paper == self._law_gains_on:
            return
        self._law_gains_on = paper
        self._show_enabled()

    def _show_locks(self, locks: frozenset[str]) -> None:
        """Disable the controls of the fields an instructor locked (a classroom), marked 🔒 in their hint."""
        if locks == self._locks_shown:
            return
        self._locks_shown = locks
        self._show_enabled()

    def _show_enabled(self) -> None:
        paper, locks = self._law_gains_on, self._locks_shown
        law_why = " (disabled: a comparison controller is configured; these are the paper's law's gains)"
        for key, ctrl in self.controls.items():
            path = key.partition("[")[0]
            locked = any(path == p or path.startswith(p + ".") for p in locks)
            law_off = key.startswith("controller.") and isinstance(ctrl, NumberControl) and not paper
            why = (" 🔒 locked by the instructor" if locked else "") + (law_why if law_off else "")
            off = locked or law_off
            if isinstance(ctrl, NumberControl):
                ctrl.slider.disabled = off
                if ctrl.number is not None:
                    ctrl.number.text.disabled = off
                ctrl.slider.hint = ctrl.meta.hint() + why
            else:
                ctrl.dropdown.disabled = off
                ctrl.dropdown.hint = ctrl.meta.hint() + why
        k_locked = any("controller.K" == p or "controller.K".startswith(p + ".") for p in locks)
        if self.k_scale is not None:
            self.k_scale.disabled = not paper or k_locked
        if self.controller_dd is not None:
            self.controller_dd.disabled = any(p == "baseline" or p.startswith("baseline.") for p in locks)

    def frame(self, snap: Snapshot) -> None:
        if self._pending:
            self.flush_edits(older_than_s=NUMBER_DEBOUNCE_S)

    def update(self, snap: Snapshot) -> None:
        """The note on h against the theory's h* (hidden without theory figures)."""
        md, th = self.h_star_md, self.ctx.theory
        if md is None:
            return
        if th is None:
            if md.visible:
                md.visible = False
            return
        note = h_star_info(th.get("h_star_s"), snap.preset.trigger.h)
        if note != md.content:
            md.content = note
        if not md.visible:
            md.visible = True

    # -- GUI -> session ----------------------------------------------------------------

    def flush_edits(self, *, older_than_s: float = 0.0) -> None:
        """Commit the typed numbers not yet committed (all, or those unchanged for ``older_than_s``)."""
        now = time.monotonic()
        with self.ctx.lock:
            due = [(k, v) for k, v in self._pending.items() if now - v[2] >= older_than_s]
            for key, (ctrl, client, _, in_box) in due:
                del self._pending[key]
                if not in_box:
                    self._commit(ctrl, lambda c=ctrl: c.slider.value, client, respan=True)
                    continue
                box = ctrl.number
                assert box is not None
                try:
                    box.value  # noqa: B018  (parses the typed text)
                except ValueError as e:  # letters, an empty box: say what is allowed, keep the last valid value
                    self.ctx.refuse(e, client)
                    current = ctrl.read(self.ctx.session.snapshot().configured)
                    with self.ctx.quiet():
                        ctrl.show(current)
                    continue
                self._commit(ctrl, lambda b=box: b.value, client, respan=True)

    def _commit(
        self,
        ctrl: NumberControl | ChoiceControl,
        value_of: Callable[[], Any],
        client: viser.ClientHandle | None,
        *,
        respan: bool = True,
    ) -> bool:
        """Patch the one field ``ctrl`` shows; on a refusal show why and put the control back."""
        ctx = self.ctx
        with ctx.lock:
            value = value_of()
            conf = ctx.session.snapshot().configured
            current = ctrl.read(conf)
            if same(value, current):
                # Already configured (e.g. by REST while this number was being typed, so the
                # sync skipped it): the other widget may still show an older value.
                self._shown[ctrl.key] = current
                with ctx.quiet():
                    ctrl.show(current, respan=respan)
                return True
            try:
                ctx.session.patch(ctrl.body(value, conf))
            except ValueError as e:  # PresetError is a ValueError
                ctx.refuse(e, client)
                with ctx.quiet():
                    ctrl.show(current)
                return False
            self._shown[ctrl.key] = value
            with ctx.quiet():
                ctrl.show(value, respan=respan)
            ctx.clear_error()
            return True

    def _commit_k_scale(self, slider: viser.GuiSliderHandle[float], client: viser.ClientHandle | None) -> None:
        ctx = self.ctx
        with ctx.lock:
            s = float(slider.value)
            conf = ctx.session.snapshot().configured
            K = [float(s * b) for b in self._k_base]
            if np.allclose(K, conf.controller.K, rtol=1e-12, atol=0):
                return
            try:
                ctx.session.patch(nested_body("controller.K", K))
            except ValueError as e:
                ctx.refuse(e, client)
                with ctx.quiet():
                    slider.value = self._k_scale_of(np.array(conf.controller.K))
                return
            ctx.clear_error()
            # The per-joint controls follow at the next sync (version changed).

    def _k_scale_of(self, K: np.ndarray) -> float:
        """The scale showing ``K``: K / base if that is one number in the slider's span, else 1 (and K is the new base)."""
        r = K / self._k_base
        lo, hi, _ = _K_SCALE_SPAN
        if np.allclose(r, r[0], rtol=1e-9, atol=0) and lo <= r[0] <= hi:
            return float(r[0])
        self._k_base = K.copy()
        return 1.0

    def _commit_payload(self, checkbox: viser.GuiCheckboxHandle, client: viser.ClientHandle | None) -> None:
        ctx = self.ctx
        with ctx.lock:
            kg = self._payload_kg if checkbox.value else 0.0
            conf = ctx.session.snapshot().configured
            if same(kg, float(conf.plant.payload_kg)):
                return
            try:
                ctx.session.patch(nested_body("plant.payload_kg", kg))
            except ValueError as e:
                ctx.refuse(e, client)
                with ctx.quiet():
                    checkbox.value = conf.plant.payload_kg > 0
                return
            ctx.clear_error()
