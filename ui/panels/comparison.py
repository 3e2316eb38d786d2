"""The comparison controller's own settings: a folder shown while one is configured (the ``baseline`` section).

Choosing a comparison controller in the Controller folder replaces the paper's
law after the next Reset (``server.schema.comparisons``). This folder then
offers that controller's own constants: one exact-entry box per numeric
constant, labelled and explained from the schema (:func:`server.schema.paths.iter_fields`
over the controller's section), and an **Apply** button that sends the
changed ones in one patch. The schema checks them (the controller's dataclass
says what is allowed); a refusal names the field, and the boxes keep what was
typed so nothing is lost. Per-joint and choice constants are listed by name:
they are set in a preset's YAML. Everything here applies on reset.
"""

from __future__ import annotations

import math
from typing import Any

import viser

from server.live.session import Snapshot
from server.schema import COMPARISONS, Preset, PresetError
from server.schema.comparisons import Chen2023Section, Wang2022Section
from server.schema.paths import FieldMeta, iter_fields, split_path

from .._controls import show_number
from .base import Panel, PanelContext

__all__ = ["ComparisonPanel", "SECTIONS", "editable_fields"]

SECTIONS = {"wang2022": Wang2022Section, "chen2023": Chen2023Section}
"""``baseline.kind`` -> its schema section."""


def editable_fields(kind: str, baseline: Any) -> tuple[list[FieldMeta], list[str]]:
    """(the real-valued scalar constants of ``kind``, shown as boxes; the names of the others, set in YAML).

    Args:
        kind: ``baseline.kind``.
        baseline: The configured ``baseline`` section (its values tell a number from a choice).
    """
    boxes, others = [], []
    for m in iter_fields(SECTIONS[kind]):
        if m.name == "kind":
            continue
        v = getattr(baseline, m.name)
        if isinstance(v, float):
            boxes.append(m)
        else:
            others.append(m.name)
    return boxes, others


def _label(m: FieldMeta) -> str:
    return f"{m.name} [{m.unit}]" if m.unit and m.unit != "-" else m.name


class ComparisonPanel(Panel):
    """The "Comparison controller ⟲" folder (hidden while the paper's law is configured).

    Attributes:
        folder: The folder.
        kind: The comparison controller the folder shows (None: none).
        boxes: ``baseline.<name>`` -> its text box.
        apply_btn: Sends the changed boxes.
    """

    name = "comparison"

    def __init__(self, ctx: PanelContext) -> None:
        super().__init__(ctx)
        self.kind: str | None = None
        self.boxes: dict[str, viser.GuiInputHandle[str]] = {}
        self._items: list[Any] = []  # the folder's elements for the shown kind
        self._shown: dict[str, str] = {}  # the configured value each box last showed
        self.apply_btn: viser.GuiButtonHandle | None = None

    def setup(self, gui: viser.GuiApi, snap: Snapshot) -> None:
        self._gui = gui
        self.folder = self._keep(gui.add_folder("Comparison controller ⟲", expand_by_default=True, visible=False))
        self.sync(snap)

    def teardown(self) -> None:
        self._clear()
        super().teardown()

    def _clear(self) -> None:
        for h in self._items:
            h.remove()
        self._items, self.boxes, self._shown, self.apply_btn = [], {}, {}, None
        self.kind = None

    def _build(self, conf: Preset) -> None:
        b = conf.baseline
        assert b is not None
        kind = b.kind
        mod = COMPARISONS[kind]
        boxes, others = editable_fields(kind, b)
        gui = self._gui
        with self.folder:
            self._items.append(
                gui.add_markdown(
                    f"**{mod.LABEL}** runs instead of the paper's law from the next **Reset**, on the same arm, "
                    "reference, limits and T. Its own constants (type, then **Apply**; they apply on reset):"
                )
            )
            for m in boxes:
                path = f"baseline.{m.name}"
                box = gui.add_text(_label(m), show_number(getattr(b, m.name)), hint=f"{m.doc} ({path})")
                self.boxes[path] = box
                self._items.append(box)
            self.apply_btn = gui.add_button("Apply", hint="Send the changed constants (checked by the schema)")
            self._items.append(self.apply_btn)
            if others:
                self._items.append(
                    gui.add_markdown(
                        '<span style="font-size: 0.8em; opacity: 0.75">Set in a preset\'s YAML (per joint or a choice): '
                        + ", ".join(others)
                        + "</span>"
                    )
                )
        self.apply_btn.on_click(lambda ev: self.apply(client=ev.client))
        self.kind = kind
        self._shown = {p: box.value for p, box in self.boxes.items()}

    def sync(self, snap: Snapshot) -> None:
        conf = snap.configured
        kind = conf.baseline.kind if conf.baseline is not None else None
        if kind != self.kind:
            self._clear()
            if kind is not None:
                self._build(conf)
            self.folder.visible = kind is not None
            return
        if kind is None:
            return
        for path, box in self.boxes.items():
            text = show_number(getattr(conf.baseline, split_path(path)[-1]))
            if text != self._shown.get(path):  # changed elsewhere (REST, a load): show it
                self._shown[path] = text
                box.value = text

    def apply(self, *, client: viser.ClientHandle | None = None) -> bool:
        """Patch the boxes whose text differs from the configured value; a refusal is shown. Returns whether it applied."""
        ctx = self.ctx
        with ctx.lock:
            conf = ctx.session.snapshot().configured
            if conf.baseline is None or conf.baseline.kind != self.kind:
                return False
            body: dict[str, Any] = {"kind": self.kind}
            for path, box in self.boxes.items():
                name = split_path(path)[-1]
                if box.value.strip() == show_number(getattr(conf.baseline, name)):
                    continue
                text = box.value.strip().replace(",", ".")
                try:
                    v: float = float(text)
                except ValueError:
                    v = math.nan
                if not math.isfinite(v):
                    ctx.refuse(ValueError(f"{path} = {box.value!r}: is not a number"), client)
                    return False
                body[name] = v
            if len(body) == 1:
                return False
            try:
                ctx.session.patch({"baseline": body})
            except PresetError as e:
                ctx.refuse(e, client)  # the boxes keep what was typed
                return False
            ctx.clear_error()
            return True
