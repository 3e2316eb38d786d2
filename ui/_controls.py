"""GUI controls generated from the preset schema's metadata.

Every control reads its label, unit, hint, allowed range, choices and
live/reset class from the field's metadata in :mod:`server.schema`
(:func:`~server.schema.field_meta`; the controller and trigger ranges are
:class:`controller.params.Range` objects of :mod:`controller.params`), so a
slider, a YAML field and a REST body cannot disagree. Nothing here
hard-codes a range, a unit or a key path walk: ``FieldMeta``, ``field_meta``,
``field_choices``, ``read_path`` and ``nested_body`` are the schema's, and
importable from here too.

A numeric setting gets two widgets:

- a **slider** over a *display span* (the rule is :func:`slider_span`), for
  dragging around the current value;
- an exact-entry box (:class:`NumberBox`, a text box read by the server) for
  typing any value the schema allows (the slider's own box is clamped to the
  span). A browser's number box blanks itself on letters and sends nothing,
  and rounds to its decimals (h = 0.00025 became 0.0002 without a word); the
  text box sends what was typed, so the server can say what is wrong
  (:func:`parse_number`) and put the last valid value back. Both boxes show six
  significant digits (:func:`display_number`, :func:`shown_decimals`); the exact
  value stays behind a box left as shown.

When settings change elsewhere (a preset loaded, REST), every slider goes back
to the display span of its value (``NumberControl.show(..., fresh=True)``).

Threading: the widgets are created in the caller's thread; :meth:`NumberControl.show`
sets values from whichever thread holds the dashboard's commit lock.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import viser

from controller.params import Range
from server.schema import FieldMeta, Preset, field_choices, field_meta, nested_body, read_path

__all__ = [
    "FieldMeta",
    "field_meta",
    "field_choices",
    "read_path",
    "nested_body",
    "slider_span",
    "nice_up",
    "NumberControl",
    "NumberBox",
    "ChoiceControl",
    "parse_number",
    "show_number",
    "display_number",
    "shown_decimals",
    "SHOWN_DIGITS",
]

_SPAN_FACTOR = 10.0
"""The slider covers this many times the current magnitude."""
_SPAN_FLOOR = 1e-3
"""... but at least this fraction of the allowed width (so a value of 0 still gets a usable slider)."""
_SLIDER_STEPS = 1000
"""About this many steps across a slider."""
_NUMBER_PRECISION = 10
"""Decimals a number box accepts: the schema, not the widget, decides what is allowed."""
SHOWN_DIGITS = 6
"""Significant digits a number box shows (a study's alpha = 0.27712345678901 filled the box and ran under the
next one). The box keeps the exact value behind the text: left as shown, it is the exact value that stays."""


def display_number(x: float) -> str:
    """``x`` as a number box shows it: :data:`SHOWN_DIGITS` significant digits (``50000``, ``0.00025``, ``0.277123``)."""
    return f"{float(x):.{SHOWN_DIGITS}g}"


def shown_decimals(x: float, step: float) -> int:
    """Decimals the slider's own box shows for ``x``: its :data:`SHOWN_DIGITS` significant digits, and at least
    those of the slider's ``step`` (so every slider position reads as itself), at most ``_NUMBER_PRECISION``."""
    sig = SHOWN_DIGITS - 1 - math.floor(math.log10(abs(x))) if x != 0 and math.isfinite(x) else 0
    st = -math.floor(math.log10(step) + 1e-9) if step > 0 and math.isfinite(step) else 0
    return int(min(_NUMBER_PRECISION, max(0, sig, st)))


def show_number(x: float) -> str:
    """``x`` as typed in a box: the shortest text that reads back as the same float (``50000``, ``0.00025``)."""
    s = repr(float(x))
    return s[:-2] if s.endswith(".0") else s


def parse_number(text: str, meta: FieldMeta, key: str | None = None) -> float:
    """The number typed in an exact-entry box, or a ``ValueError`` naming the field and what is allowed.

    Accepts what Python's ``float`` reads (``0.00025``, ``2.5e-4``, `` 3 ``,
    a comma as the decimal mark); letters, an empty box, ``nan`` or ``inf``
    are refused with ``<key> = '<text>': is not a number; allowed: <range>``.
    """
    t = str(text).strip().replace(",", ".")
    try:
        v = float(t)
    except ValueError:
        v = math.nan
    if not math.isfinite(v):
        shown = str(text).strip()[:40]
        what = "is empty" if not shown else "is not a number"
        raise ValueError(f"{key or meta.path} = '{shown}': {what}; allowed: {meta.allowed}")
    return v


class NumberBox:
    """The exact-entry box of a numeric setting: a text box whose text the server parses.

    It looks like viser's number handle where the dashboard uses one
    (``value`` as a float, ``min``, ``max``, ``step``, ``on_update``), but
    the browser sends the raw text: letters are not blanked away silently and
    no decimal is cut off, the server answers (:func:`parse_number`, then the
    schema's own check).

    Attributes:
        text: The viser text box.
        min, max: The schema's bounds (None when open-ended), told in the hint.
        step: The slider's step (the box itself takes any number).
    """

    def __init__(
        self,
        gui: viser.GuiApi,
        meta: FieldMeta,
        value: float,
        *,
        key: str,
        label: str,
        step: float,
        hint: str,
    ) -> None:
        self.meta = meta
        self.key = key
        rng = meta.range
        assert rng is not None
        self.min: float | None = rng.lo if math.isfinite(rng.lo) else None
        self.max: float | None = rng.hi if math.isfinite(rng.hi) else None
        self.step = step
        self.precision = _NUMBER_PRECISION
        self._value = float(value)
        self.text = gui.add_text(label, display_number(value), hint=hint)

    @property
    def label(self) -> str:
        return self.text.label

    @property
    def hint(self) -> str | None:
        return self.text.hint

    @property
    def typed(self) -> str:
        """The text in the box, as the browser last sent it."""
        return self.text.value

    @property
    def value(self) -> float:
        """The number in the box; ``ValueError`` (with what is allowed) when the text is not one."""
        t = self.text.value
        if t == display_number(self._value):  # as shown: the exact value behind it
            return self._value
        return parse_number(t, self.meta, self.key)

    @value.setter
    def value(self, v: float) -> None:
        """Show ``v`` (as a typed number: a change runs the ``on_update`` callbacks); :func:`display_number`'s digits."""
        self._value = float(v)
        self.text.value = display_number(v)

    def on_update(self, fn: Any) -> Any:
        """Register ``fn(event)`` for every change of the text (a keystroke in a browser)."""
        return self.text.on_update(fn)

    def remove(self) -> None:
        self.text.remove()


def nice_up(x: float) -> float:
    """The smallest of 1, 2, 5 x 10^k that is >= x (x > 0)."""
    k = math.floor(math.log10(x))
    for m in (1.0, 2.0, 5.0, 10.0):
        v = m * 10.0**k
        if v >= x * (1 - 1e-12):
            return v
    return 10.0 ** (k + 1)  # pragma: no cover


def _nice_down(x: float) -> float:
    k = math.floor(math.log10(x))
    for m in (5.0, 2.0, 1.0):
        v = m * 10.0**k
        if v <= x * (1 + 1e-12):
            return v
    return 10.0**k  # pragma: no cover


def slider_span(rng: Range, value: float, *, step: float | None = None) -> tuple[float, float, float]:
    """(min, max, step) of a slider for ``value`` in ``rng``.

    The rule: the slider reaches ten times the current magnitude, rounded up
    to 1, 2 or 5 x 10^k, but at least 1/1000 of the allowed width and never
    beyond the allowed range; a range reaching below 0 is spanned
    symmetrically. Its step is about 1/1000 of the span (1, 2 or 5 x 10^k)
    unless given (``trigger.h``: the base period dt, so every slider
    position is a whole multiple of dt). An open bound is kept out of the
    span by one step, so no slider position is outside the range. The number
    box beside the slider takes any value of the range; when such a value
    leaves the span (or is below 1/100 of it) the span is recomputed.

    Examples: alpha = 0.0029 in (0, 1) -> (5e-5, 0.05, 5e-5); K = 1600 in
    (0, 1e5] -> (20, 20000, 20); d = 0.1 in [-1000, 1000] -> (-20, 20, 0.02).
    """
    lo, hi = rng.lo, rng.hi
    width = hi - lo if math.isfinite(hi - lo) else 1e3 * max(abs(value), 1.0)
    top = min(hi, nice_up(_SPAN_FACTOR * max(abs(value), _SPAN_FLOOR * width)))
    bottom = max(lo, -top) if lo < 0 else lo
    if step is None:
        step = _nice_down((top - bottom) / _SLIDER_STEPS)
        bottom = math.ceil(bottom / step - 1e-9) * step if bottom > lo or rng.lo_open else bottom
    else:
        bottom = math.ceil(bottom / step - 1e-9) * step
        top = max(bottom + step, math.floor(top / step + 1e-9) * step)
    if rng.lo_open and bottom <= lo:
        bottom = lo + step
    if rng.hi_open and top >= hi:
        top = hi - step
    return float(bottom), float(top), float(step)


class NumberControl:
    """A slider and an exact-entry number box for one numeric setting (or one joint of a per-joint one).

    Args:
        gui: Where to add the widgets (the current folder).
        meta: The schema's metadata of the field.
        value: The current configured value.
        index: The joint, for a per-joint field.
        step: Slider step (``trigger.h``: dt); default: from :func:`slider_span`.
        name: Label text instead of the field's name (e.g. ``"K_3"``).
        null_value: For a nullable per-joint field whose null means something
            other than zeros (``plant.damping``: the model's own), the values
            that null stands for in a preset; a change starts from them.

    Attributes:
        key: ``path`` or ``path[index]``.
        slider: The slider (display span).
        number: The number box (the schema's bounds), once :meth:`add_number` placed it.
    """

    def __init__(
        self,
        gui: viser.GuiApi,
        meta: FieldMeta,
        value: float,
        *,
        index: int | None = None,
        step: float | None = None,
        name: str | None = None,
        null_value: Callable[[Preset], Sequence[float]] | None = None,
    ) -> None:
        assert meta.range is not None, meta.path
        self.meta = meta
        self._null_value = null_value
        self.index = index
        self.key = meta.path if index is None else f"{meta.path}[{index}]"
        self._step = step
        rng = meta.range
        label = meta.label(name)
        lo, hi, st = slider_span(rng, value, step=step)
        hint = meta.hint()
        self.slider = gui.add_slider(label, min=lo, max=hi, step=st, initial_value=min(max(float(value), lo), hi), hint=hint)
        # The slider's own box shows and takes this many decimals: the value's six significant digits (ten
        # decimals filled the box and ran under the next widget), never fewer than its step's (0.00025 in a
        # box of 4 decimals became 0.0002, silently).
        self.slider.precision = shown_decimals(float(value), st)
        self._name = name
        self._shown_value = float(value)
        self.number: NumberBox | None = None

    def add_number(self, gui: viser.GuiApi) -> NumberBox:
        """Add the exact-entry box (any value of the schema's range) to ``gui``'s current folder."""
        self.number = NumberBox(
            gui,
            self.meta,
            self._shown_value,
            key=self.key,
            label=self.meta.label(self._name),
            step=self.slider.step,
            hint=f"Type any value in {self.meta.allowed} (e.g. 0.00025 or 2.5e-4); it is sent when you stop typing, "
            "and a text that is not such a number is refused with the last valid value kept. " + self.meta.hint(),
        )
        return self.number

    def read(self, preset: Preset) -> float:
        """The configured value in ``preset`` (a per-joint field that is null: zeros, or what null stands for)."""
        v = read_path(preset, self.meta.path)
        if self.index is None:
            return float(v)
        return self._vector(v, preset)[self.index]

    def _vector(self, v: Any, preset: Preset) -> list[float]:
        n = preset.n
        if v is None:
            return [float(x) for x in self._null_value(preset)] if self._null_value is not None else [0.0] * n
        return [float(x) for x in v] if isinstance(v, (tuple, list)) else [float(v)] * n

    def body(self, value: float, preset: Preset) -> dict[str, Any]:
        """The patch body setting this control to ``value``, other joints as in ``preset``."""
        if self.index is None:
            return nested_body(self.meta.path, float(value))
        vec = self._vector(read_path(preset, self.meta.path), preset)
        vec[self.index] = float(value)
        return nested_body(self.meta.path, vec)

    def show(self, value: float, *, respan: bool = True, fresh: bool = False) -> None:
        """Show ``value`` on both widgets; re-span the slider if it left the span (or is far below it).

        ``fresh``: re-span to the schema's display span of ``value`` (:func:`slider_span`) whatever the
        span was (a loaded preset: the spans a session widened do not outlive it).

        The caller holds the dashboard's guard, so the resulting ``on_update``
        callbacks do not patch back.
        """
        value = float(value)
        s = self.slider
        if fresh or (respan and (value < s.min or value > s.max or (value > 0 and value < s.max / 100))):
            self._respan(value)
        else:
            s.value = min(max(value, s.min), s.max)
        s.precision = shown_decimals(value, s.step)
        self._shown_value = value
        if self.number is not None:
            self.number.value = value

    @property
    def span(self) -> tuple[float, float, float]:
        """The slider's (min, max, step) now."""
        return float(self.slider.min), float(self.slider.max), float(self.slider.step)

    def display_span(self) -> tuple[float, float, float]:
        """The schema's display span (:func:`slider_span`) of the value shown."""
        return slider_span(self.meta.range, self._shown_value, step=self._step)  # type: ignore[arg-type]

    def set_step(self, step: float) -> None:
        """A new fixed slider step (``trigger.h`` after a change of dt); re-spans around the shown value."""
        self._step = float(step)
        self._respan(self._shown_value)

    def _respan(self, value: float) -> None:
        s = self.slider
        lo, hi, st = slider_span(self.meta.range, value, step=self._step)  # type: ignore[arg-type]
        # Widen first, then move the value, then narrow: the value never leaves [min, max].
        s.min, s.max = min(lo, s.min), max(hi, s.max)
        s.step = st
        s.value = min(max(value, lo), hi)
        s.min, s.max = lo, hi
        if self.number is not None:
            self.number.step = st


class ChoiceControl:
    """A dropdown for a ``Literal`` field of the schema (``trigger.mode``, ``plant.model``).

    Attributes:
        key: The dotted path.
        dropdown: The widget.
    """

    def __init__(self, gui: viser.GuiApi, path: str, value: str, *, name: str | None = None) -> None:
        self.meta = field_meta(path)
        self.key = path
        options = self.meta.choices or field_choices(path)
        self.dropdown = gui.add_dropdown(self.meta.label(name), options, initial_value=value, hint=self.meta.hint())

    def read(self, preset: Preset) -> str:
        return str(read_path(preset, self.key))

    def body(self, value: str, preset: Preset) -> dict[str, Any]:
        return nested_body(self.key, value)

    def show(self, value: str, *, respan: bool = True, fresh: bool = False) -> None:
        self.dropdown.value = value
