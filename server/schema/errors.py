"""PresetError, and pydantic's errors turned into one-line problems.

Every problem is one line, ``<key.path> = <value>: <what>; allowed: <range>``::

    trigger.alpha = 1.5: must be < 1; allowed: (0, 1)
    controller.rhoo: unknown key; valid keys here: K, rho, omega, gamma1, gamma2, T

The line is read off pydantic's own error details: the location ``loc``
(turned into the dotted path by :func:`server.schema.paths.locate`), the
error ``type`` and its ``ctx`` (the bound that was crossed), the ``input``
(the value shown); the allowed text is the field's metadata. Checks that
span fields build their lines themselves and raise :class:`Problems`.
"""

from __future__ import annotations

import difflib
from collections.abc import Mapping, Sequence
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError
from pydantic.fields import FieldInfo

from controller.params import format_number
from server.schema.fields import show_value
from server.schema.paths import allowed_text, extra_of, locate, sub_schema

__all__ = ["PresetError", "Problems", "describe_error", "problem_lines", "show_value"]


_E = TypeVar("_E", bound="PresetError")


class PresetError(ValueError):
    """A preset that cannot be loaded, with a message a user can act on.

    Attributes:
        source: The file or name the preset came from (``"<dict>"`` for data).
        problems: One line per problem, ``<key.path> = <value>: <what>; allowed: <range>``.
    """

    def __init__(self, message: str, *, source: str | None = None, problems: Sequence[str] = ()) -> None:
        super().__init__(message)
        self.source = source
        self.problems = list(problems)

    @classmethod
    def one(cls: type[_E], line: str, *, source: str | None = None) -> _E:
        """The error of one problem: ``line`` is both the message and the only problem."""
        return cls(line, source=source, problems=[line])

    @classmethod
    def of_problems(cls, source: str, problems: Sequence[str]) -> PresetError:
        """``<source>: invalid preset (k problems):`` and one line per problem."""
        k = len(problems)
        head = f"{source}: invalid preset ({k} problem{'s' if k != 1 else ''}):"
        return cls("\n".join([head, *problems]), source=source, problems=problems)


class Problems(ValueError):
    """Cross-field problems, already formatted, raised from a model validator."""

    def __init__(self, lines: list[str]) -> None:
        super().__init__("\n".join(lines))
        self.lines = lines


_WHAT = {
    "greater_than": "must be > {gt}",
    "greater_than_equal": "must be >= {ge}",
    "less_than": "must be < {lt}",
    "less_than_equal": "must be <= {le}",
    "finite_number": "must be finite",
    "float_parsing": "must be a number",
    "float_type": "must be a number",
    "int_parsing": "must be a whole number",
    "int_type": "must be a whole number",
    "int_from_float": "must be a whole number",
    "bool_parsing": "must be true or false",
    "bool_type": "must be true or false",
    "string_type": "must be a string",
    "string_pattern_mismatch": "has a character that is not allowed here",
    "string_unicode": "is not text (a lone UTF-16 surrogate)",
    "tuple_type": "must be a list",
    "list_type": "must be a list",
    "model_type": "must be a mapping of keys (key: value)",
    "model_attributes_type": "must be a mapping of keys (key: value)",
    "dict_type": "must be a mapping of keys (key: value)",
}


def describe_error(e: Mapping[str, Any]) -> str:
    """What a pydantic error (one item of ``ValidationError.errors()``) says, as a problem line says it.

    E.g. ``must be < 1``, ``must be a number, not a string (no quotes)``.
    """
    typ, ctx, value = e["type"], e.get("ctx") or {}, e.get("input")
    if typ == "literal_error":
        return "is not one of the allowed values"
    if typ in ("float_type", "int_type") and isinstance(value, (bool, str)):  # strict numbers
        return _WHAT[typ] + (", not true/false" if isinstance(value, bool) else ", not a string (no quotes)")
    if typ in ("too_short", "too_long"):
        return _length_problem(typ, ctx, None)
    if typ == "missing":
        return "missing"
    if typ in _WHAT:
        return _WHAT[typ].format(**{k: (format_number(v) if isinstance(v, float) else v) for k, v in ctx.items()})
    what = str(e["msg"]).removeprefix("Value error, ")
    return what[:1].lower() + what[1:]


def _length_problem(typ: str, ctx: dict[str, Any], fi: FieldInfo | None) -> str:
    lo = hi = None
    for m in fi.metadata if fi is not None else ():
        lo = getattr(m, "min_length", lo)
        hi = getattr(m, "max_length", hi)
    if lo is not None and lo == hi:
        return f"must have exactly {lo} entr{'y' if lo == 1 else 'ies'}"
    k = ctx.get("min_length") if typ == "too_short" else ctx.get("max_length")
    word = "at least" if typ == "too_short" else "at most"
    return f"must have {word} {k} entr{'y' if k == 1 else 'ies'}"


def _kinds(fi: FieldInfo | None) -> str:
    sub = sub_schema(fi.annotation) if fi is not None else None
    return ", ".join(sub) if isinstance(sub, dict) else ""


def problem_lines(err: ValidationError, model: type[BaseModel] | None = None) -> list[str]:
    """One line per error of a validation of ``model`` (default: the Preset)."""
    lines: list[str] = []
    for e in err.errors():
        typ, loc, ctx, value = e["type"], e["loc"], e.get("ctx") or {}, e.get("input")
        if typ == "value_error" and isinstance(ctx.get("error"), Problems):
            lines.extend(ctx["error"].lines)
            continue
        w = locate(loc, model)
        if typ == "missing":
            allowed = allowed_text(w.field)
            lines.append(f"{w.path}: missing" + (f"; allowed: {allowed}" if allowed else ""))
            continue
        if typ == "extra_forbidden":
            valid = list(w.parent.model_fields) if w.parent is not None else []
            key = str(loc[-1])
            hint = difflib.get_close_matches(key, valid, n=1)
            lines.append(
                f"{w.path}: unknown key; valid keys here: {', '.join(valid)}" + (f"; did you mean {hint[0]}?" if hint else "")
            )
            continue
        if typ in ("union_tag_invalid", "union_tag_not_found"):
            kinds = _kinds(w.field)
            if typ == "union_tag_not_found":
                lines.append(f"{w.path}.kind: missing; allowed: {kinds}")
            else:
                lines.append(f"{w.path}.kind = {show_value(ctx.get('tag'))}: unknown kind; allowed: {kinds}")
            continue
        path, shown = w.path, value
        if typ == "joint_value":
            if ctx.get("index") is not None:
                path = f"{path}[{ctx['index']}]"
            shown = ctx.get("value")
            what = str(ctx.get("what"))
        elif typ in ("too_short", "too_long"):
            lines.append(f"{path} = {show_value(shown)}: {_length_problem(typ, ctx, w.field)}")
            continue
        else:
            what = describe_error(e)
        allowed = allowed_text(w.field)
        if allowed and extra_of(w.field).get("per_joint") is True and typ != "joint_value" and not isinstance(loc[-1], int):
            allowed = f"a list, one number per joint, each in {allowed}"
        lines.append(f"{path} = {show_value(shown)}: {what}" + (f"; allowed: {allowed}" if allowed else ""))
    return lines
