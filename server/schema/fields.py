"""Field types and field metadata of the preset schema.

A numeric field has two halves, both built from one :class:`controller.params.Range`:

- its **type**, ``Annotated[float, InRange(rng)]`` (or a tuple of those, or
  ``Annotated[..., JointsOrScalar(rng)]``): the constraints, which pydantic
  applies to each element of a list and to the non-null value of an
  optional field alike;
- its **metadata**, :func:`param` (a pydantic ``Field``): description, unit,
  range, allowed text, per-joint flag, whether a change applies live (at the
  next monitoring instant) or on reset, and the GUI folder it is shown in.

The metadata sits in the field's ``json_schema_extra``, so the JSON schema
(and the OpenAPI document), the sliders, the live/reset split, ``--set`` and
the error messages all read the same declaration
(:func:`server.schema.paths.field_meta`).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Annotated, Any

import numpy as np
from pydantic import AfterValidator, Field, GetCoreSchemaHandler, GetJsonSchemaHandler
from pydantic_core import CoreSchema, PydanticCustomError, core_schema

from controller.params import Range

__all__ = [
    "InRange",
    "JointsOrScalar",
    "param",
    "info",
    "Text",
    "TEXT_CHECK",
    "text_problem",
    "show_value",
    "NAME_START",
    "NAME_CHAR",
    "PRESET_NAME_PATTERN",
    "PRESET_NAME_RULE",
    "name_ok",
    "GUI_FOLDERS",
]

GUI_FOLDERS: tuple[str, ...] = ("Controller", "Trigger", "Disturbance", "Plant")
"""The dashboard's folders of controls, in display order; a field's ``gui`` names one of them."""


def constraints(rng: Range) -> dict[str, float]:
    """pydantic's ``gt``/``ge``/``lt``/``le`` of ``rng`` (infinite bounds left out)."""
    c: dict[str, float] = {}
    if math.isfinite(rng.lo):
        c["gt" if rng.lo_open else "ge"] = rng.lo
    if math.isfinite(rng.hi):
        c["lt" if rng.hi_open else "le"] = rng.hi
    return c


def json_bounds(rng: Range) -> dict[str, float]:
    """JSON-schema ``minimum``/``exclusiveMinimum``/... of ``rng``."""
    names = {"gt": "exclusiveMinimum", "ge": "minimum", "lt": "exclusiveMaximum", "le": "maximum"}
    return {names[k]: v for k, v in constraints(rng).items()}


@dataclass(frozen=True)
class InRange:
    """Type metadata: a finite float inside ``rng`` (``Annotated[float, InRange(rng)]``).

    Strict: a number only (an int is fine); not ``"0.05"``, not ``true``
    (pydantic's lax mode would read ``rho: yes`` as 1.0), so YAML, a REST body
    and a slider are held to the same rule.
    """

    rng: Range

    def __get_pydantic_core_schema__(self, source: Any, handler: GetCoreSchemaHandler) -> CoreSchema:
        return core_schema.float_schema(strict=True, allow_inf_nan=False, **constraints(self.rng))


@dataclass(frozen=True)
class JointsOrScalar:
    """Type metadata of a field that takes one number (all joints) or a list of n (or null if ``nullable``).

    Use as ``Annotated[float | tuple[float, ...] | None, JointsOrScalar(rng)]``.
    The check is done in one before-validator, so that one error names the
    element (``joint_value``, with the index and value in its context).
    """

    rng: Range
    nullable: bool = True

    def _one(self, x: Any, i: int | None) -> float:
        if isinstance(x, bool) or not isinstance(x, (int, float)):  # strict, as InRange
            raise PydanticCustomError("joint_value", "{what}", {"what": "must be a number", "index": i, "value": x})
        f = float(x)
        bad = self.rng.violation(f)
        if bad:
            raise PydanticCustomError("joint_value", "{what}", {"what": bad, "index": i, "value": x})
        return f

    def _validate(self, v: Any) -> float | tuple[float, ...] | None:
        if v is None:
            if self.nullable:
                return None
            raise PydanticCustomError(
                "joint_value", "{what}", {"what": "must be a number or a list of numbers", "index": None, "value": v}
            )
        if isinstance(v, (list, tuple)):
            if not v:
                raise PydanticCustomError(
                    "joint_value", "{what}", {"what": "must not be an empty list", "index": None, "value": v}
                )
            return tuple(self._one(x, i) for i, x in enumerate(v))
        return self._one(v, None)

    def __get_pydantic_core_schema__(self, source: Any, handler: GetCoreSchemaHandler) -> CoreSchema:
        # The union after the before-validator only gives the value its serialiser.
        return core_schema.no_info_before_validator_function(self._validate, handler(source))

    def __get_pydantic_json_schema__(self, schema: CoreSchema, handler: GetJsonSchemaHandler) -> dict[str, Any]:
        num = {"type": "number", **json_bounds(self.rng)}
        any_of: list[dict[str, Any]] = [num, {"type": "array", "items": num, "minItems": 1}]
        if self.nullable:
            any_of.append({"type": "null"})
        return {"anyOf": any_of}


def _when(live: bool, gui: str | None, gui_order: int | None) -> dict[str, Any]:
    extra: dict[str, Any] = {"live": live}
    if gui is not None:
        if gui not in GUI_FOLDERS:
            raise ValueError(f"gui = {gui!r}: not a dashboard folder; allowed: {', '.join(GUI_FOLDERS)}")
        extra["gui"] = gui
        if gui_order is not None:
            extra["gui_order"] = gui_order
    return extra


def param(
    rng: Range,
    default: Any = ...,
    *,
    doc: str | None = None,
    per_joint: bool | str = False,
    live: bool = False,
    gui: str | None = None,
    gui_order: int | None = None,
    allowed: str | None = None,
    tune: bool = False,
    **kw: Any,
) -> Any:
    """The metadata of a numeric field: description, unit, range and allowed text from ``rng``.

    Args:
        rng: The field's range (of each element for a per-joint field).
        default: The default (``...``: required).
        doc: The description instead of ``rng.doc``.
        per_joint: True for one value per joint, ``"rows"`` for a list of such lists.
        live: A change applies at the next monitoring instant (else on reset).
        gui: The dashboard folder that shows the field as a control (None: none).
        gui_order: Its place in that folder (default: declaration order).
        allowed: The allowed text instead of ``rng.describe()``.
        tune: ``petc tune`` searches the field by default (``server.studies.tune``).
        **kw: More ``Field`` arguments (``min_length``, ...).
    """
    text = doc if doc is not None else rng.doc
    extra: dict[str, Any] = {
        "unit": rng.unit,
        "range": {"lo": rng.lo, "hi": rng.hi, "lo_open": rng.lo_open, "hi_open": rng.hi_open},
        "allowed": allowed if allowed is not None else rng.describe(),
    }
    if per_joint:
        extra["per_joint"] = per_joint
    if tune:
        extra["tune"] = True
    extra.update(_when(live, gui, gui_order))
    return Field(default, description=f"{text} [{rng.unit}]" if rng.unit else text, json_schema_extra=extra, **kw)


def info(
    description: str,
    default: Any = ...,
    *,
    live: bool = False,
    gui: str | None = None,
    gui_order: int | None = None,
    json_schema_extra: dict[str, Any] | None = None,
    **kw: Any,
) -> Any:
    """The metadata of a non-numeric field (a choice, a flag, a name): description, live/reset, GUI folder."""
    extra = {**(json_schema_extra or {}), **_when(live, gui, gui_order)}
    return Field(default, description=description, json_schema_extra=extra, **kw)


# --------------------------------------------------------------------------
# Text


def text_problem(s: str) -> str | None:
    """Why ``s`` is not text that can be stored and sent (UTF-8), or None.

    JSON's ``"\\ud800"`` and YAML's ``"\\uD800"`` decode to a lone UTF-16
    surrogate, which no UTF-8 file or HTTP answer can carry.
    """
    try:
        s.encode("utf-8")
    except UnicodeEncodeError as e:
        return f"character {e.start} (U+{ord(s[e.start]):04X}) is a lone UTF-16 surrogate, not text"
    return None


def _text(v: str) -> str:
    bad = text_problem(v)
    if bad:
        raise PydanticCustomError("not_text", "{what}", {"what": bad})
    return v


TEXT_CHECK = AfterValidator(_text)
"""Refuses a string with a lone surrogate (:func:`text_problem`); put it after any ``pattern`` of the field."""

Text = Annotated[str, Field(strict=True), TEXT_CHECK]
"""A string that is text: strict (not a number or true/false), without lone surrogates."""


def show_value(v: Any, limit: int = 80) -> str:
    """A value as the user wrote it (YAML-like), shortened to ``limit`` characters, for a problem line.

    Always encodable text (strings are repr'd).
    """
    if v is None:
        s = "null"
    elif isinstance(v, bool):
        s = "true" if v else "false"
    elif isinstance(v, (float, np.floating)):
        v = float(v)
        s = repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else ("inf" if v > 0 else "-inf"))
    elif isinstance(v, (int, np.integer)):
        s = str(int(v))
    elif isinstance(v, str):
        s = repr(v)
    elif isinstance(v, (list, tuple)):
        s = "[" + ", ".join(show_value(x, limit) for x in v) + "]"
    elif isinstance(v, Mapping):
        s = "{" + ", ".join(f"{k}: {show_value(x, limit)}" for k, x in v.items()) + "}"
    else:
        s = repr(v)
    if len(s) <= limit:
        return s
    return s[: limit - 5] + " ...]" if s.startswith("[") else s[: limit - 3] + "..."


# --------------------------------------------------------------------------
# Preset names: the one rule, for the ``name`` field and for the user presets store

NAME_START = "[A-Za-z0-9]"
"""The first character of a preset name."""
NAME_CHAR = "[A-Za-z0-9_.-]"
"""Every further character of a preset name."""
PRESET_NAME_PATTERN = f"{NAME_START}{NAME_CHAR}*"
"""A preset's ``name`` (a user preset's file stem adds a length limit: ``server.schema.store.NAME_PATTERN``)."""
PRESET_NAME_RULE = "must be letters, digits, '_', '-' or '.', starting with a letter or digit"

_NAME_RE = re.compile(PRESET_NAME_PATTERN, re.ASCII)


def name_ok(name: str, pattern: re.Pattern[str] = _NAME_RE) -> bool:
    """Whether ``name`` follows the preset-name rule (``pattern``: a stricter form of it)."""
    return pattern.fullmatch(name) is not None
