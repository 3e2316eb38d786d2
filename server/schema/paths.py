"""Dotted key paths of the preset schema, and the metadata of the field at each.

This is the one place that walks a dotted path (``"trigger.alpha"``,
``"simulation.noise.q_std"``) through the schema or through a preset: the
dashboard's controls, the live session's live/reset split, ``--set`` and the
error messages all go through it.

- :func:`field_meta` / :func:`iter_fields`: what a field declares
  (:class:`FieldMeta`: range, unit, description, live or reset, GUI folder);
- :func:`live_paths` / :func:`is_live_path`: the live/reset split, derived
  from the fields' ``live`` metadata (``server.schema.LIVE_PATHS``);
- :func:`gui_fields`: the controls of one dashboard folder, in display order;
- :func:`read_path`, :func:`set_path`, :func:`nested_body`: values at a path.

Every function takes the root ``model`` (default :class:`server.schema.Preset`),
so a subclass of the schema gets all of this with no other edit.
"""

from __future__ import annotations

import difflib
import functools
import typing
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Annotated, Any, Literal

from pydantic import BaseModel
from pydantic.fields import FieldInfo

from controller.params import Range
from server.schema.fields import show_value

__all__ = [
    "FieldMeta",
    "PathError",
    "split_path",
    "join_path",
    "leaf_values",
    "sub_schema",
    "locate",
    "field_info",
    "field_meta",
    "field_choices",
    "iter_fields",
    "live_paths",
    "is_live_path",
    "gui_fields",
    "read_path",
    "set_path",
    "nested_body",
]

Model = type[BaseModel]


def _root(model: Model | None) -> Model:
    if model is not None:
        return model
    from server.schema.preset import Preset  # the default root; preset.py builds on this module

    return Preset


def split_path(path: str) -> list[str]:
    """``"simulation.noise.q_std"`` -> ``["simulation", "noise", "q_std"]``."""
    return path.split(".")


def join_path(prefix: str, key: str) -> str:
    """``prefix.key`` (``key`` alone at the top)."""
    return f"{prefix}.{key}" if prefix else key


def leaf_values(d: Any, prefix: str = "") -> dict[str, Any]:
    """Dotted path -> value of every leaf of a nested dict (a resolved preset); a list is one leaf."""
    if isinstance(d, dict):
        out: dict[str, Any] = {}
        for k, v in d.items():
            out.update(leaf_values(v, join_path(prefix, str(k))))
        return out
    return {prefix: d}


def extra_of(fi: FieldInfo | None) -> dict[str, Any]:
    """A field's ``json_schema_extra`` (its metadata), ``{}`` if none."""
    return fi.json_schema_extra if fi is not None and isinstance(fi.json_schema_extra, dict) else {}


def sub_schema(annotation: Any) -> Model | dict[str, Model] | None:
    """The section model under a field's annotation, the kind -> model map of a tagged union, or None (a value)."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    args = [a for a in typing.get_args(annotation) if a is not type(None)]
    if typing.get_origin(annotation) is Annotated:
        return sub_schema(args[0])
    if len(args) == 1 and typing.get_origin(args[0]) is Annotated:  # Optional[Annotated[...]] (the baseline's union)
        return sub_schema(args[0])
    models = [a for a in args if isinstance(a, type) and issubclass(a, BaseModel)]
    if len(models) == 1 and len(args) == 1:
        return models[0]
    if models and all("kind" in m.model_fields for m in models):
        return {typing.get_args(m.model_fields["kind"].annotation)[0]: m for m in models}
    return None


# --------------------------------------------------------------------------
# The walk


@dataclass
class Where:
    """Where a pydantic error location ends: its dotted path, the field and the section holding it."""

    path: str
    field: FieldInfo | None
    parent: Model | None


def locate(loc: Sequence[Any], model: Model | None = None) -> Where:
    """Dotted path of a pydantic error location (``("trigger", "alpha")``, ``("limits", "q_lo", 3)``).

    List indices become ``[i]``; the tag pydantic puts in the location of a
    tagged union's member (``reference.hold.q``) is skipped, since the user
    did not write it.
    """
    cur: Any = _root(model)
    parent: Model | None = cur
    fi: FieldInfo | None = None
    path = ""
    for item in loc:
        if isinstance(item, int):
            path += f"[{item}]"
            continue
        if isinstance(cur, dict):
            if item in cur:  # the discriminator's tag, not a key the user wrote
                cur = parent = cur[item]
                continue
            cur = None
        path = join_path(path, str(item))
        if isinstance(cur, type) and issubclass(cur, BaseModel):
            parent = cur
            fi = cur.model_fields.get(item)
            cur = sub_schema(fi.annotation) if fi is not None else None
        else:
            fi, parent, cur = None, None, None
    return Where(path or "<top level>", fi, parent)


def field_info(path: str, model: Model | None = None) -> FieldInfo:
    """The pydantic ``FieldInfo`` of the field at dotted ``path``.

    Raises:
        KeyError: ``path`` is not a field of the schema.
    """
    w = locate(split_path(path), model)
    if w.field is None or w.path != path:
        raise KeyError(f"{path}: not a field of the preset schema")
    return w.field


class PathError(ValueError):
    """A dotted key path that the schema (or the data along it) does not have; the message says what is wrong."""


def set_path(data: dict[str, Any], path: str, value: Any, model: Model | None = None) -> None:
    """Set ``data[...]`` at dotted ``path`` to ``value``, in place; every key must exist in the schema.

    Missing intermediate sections are created. Inside a tagged union
    (``reference``) the valid keys are those of the data's current ``kind``.

    Raises:
        PathError: unknown key (naming the valid keys), a value where a section is expected,
            or a section whose ``kind`` is unknown.
    """
    keys = split_path(path)
    cls = _root(model)
    node = data
    for depth, k in enumerate(keys):
        here = ".".join(keys[: depth + 1])
        fields = cls.model_fields
        if k not in fields:
            hint = difflib.get_close_matches(k, list(fields), n=1)
            raise PathError(
                f"{here}: unknown key; valid keys here: {', '.join(fields)}" + (f"; did you mean {hint[0]}?" if hint else "")
            )
        if depth == len(keys) - 1:
            node[k] = value
            return
        sub = sub_schema(fields[k].annotation)
        if sub is None:
            raise PathError(f"{here} is a value, not a section; write {here}=<value>")
        child = node.get(k)
        if child is None:
            child = node[k] = {}
        if not isinstance(child, dict):
            raise PathError(f"{here} is {show_value(child)} in this preset, not a mapping; set it whole: {here}={{...}}")
        if isinstance(sub, dict):
            kind = child.get("kind")
            if kind not in sub:
                raise PathError(
                    f"{here}.kind = {show_value(kind)} is not a known kind ({', '.join(sub)}); "
                    f"set the whole section, e.g. {here}={{kind: {next(iter(sub))}, ...}}"
                )
            cls = sub[kind]
        else:
            cls = sub
        node = child


def read_path(obj: Any, path: str) -> Any:
    """The value at dotted ``path`` of a preset (attribute access) or of its plain dict (no copy)."""
    x: Any = obj
    for key in split_path(path):
        x = x[key] if isinstance(x, Mapping) else getattr(x, key)
    return x


def nested_body(path: str, value: Any) -> dict[str, Any]:
    """``"trigger.alpha", 0.05`` -> ``{"trigger": {"alpha": 0.05}}`` (a patch body)."""
    body: Any = value
    for key in reversed(split_path(path)):
        body = {key: body}
    return body


# --------------------------------------------------------------------------
# Field metadata


@dataclass(frozen=True)
class FieldMeta:
    """What the schema says about one preset field.

    Attributes:
        path: Dotted key path, e.g. ``"trigger.alpha"``.
        name: The last key, e.g. ``"alpha"``.
        doc: The schema's description, without the trailing unit.
        unit: Unit ("" for dimensionless).
        range: Allowed interval (of each element, for per-joint fields);
            None for non-numeric fields.
        allowed: The schema's text of what is allowed, e.g. ``"(0, 1)"``.
        per_joint: Whether the field takes one value per joint.
        live: Whether a change applies at the next monitoring instant
            (:data:`server.schema.LIVE_PATHS`); else on reset.
        choices: The allowed values of a choice (``Literal``) field, else ``()``.
        gui: The dashboard folder showing the field as a control, or None.
        gui_order: Its place in that folder (fields without one: declaration order).
        tune: ``petc tune`` searches it by default (``server.studies.tune.DEFAULT_FIELDS``).
    """

    path: str
    name: str
    doc: str
    unit: str
    range: Range | None
    allowed: str
    per_joint: bool
    live: bool
    choices: tuple[str, ...] = ()
    gui: str | None = None
    gui_order: int = 0
    tune: bool = False

    def label(self, name: str | None = None) -> str:
        """``name [unit]``, e.g. ``"h [s]"``; reset-only fields get a trailing ``⟲``."""
        text = name or self.name
        if self.unit:
            text = f"{text} [{self.unit}]"
        return text if self.live else f"{text} ⟲"

    def hint(self) -> str:
        """The schema's description, what is allowed and when a change applies."""
        when = "Applies at the next monitoring instant." if self.live else "Applies on reset (⟲): press Reset."
        allowed = f" Allowed: {self.allowed}." if self.allowed else ""
        if "applies on reset" in self.doc:
            when = "Press Reset to apply (⟲)."
        return f"{self.doc[:1].upper()}{self.doc[1:]} ({self.path}).{allowed} {when}"


def _choices(fi: FieldInfo) -> tuple[str, ...]:
    ann = fi.annotation
    if typing.get_origin(ann) is Literal:
        return tuple(str(a) for a in typing.get_args(ann))
    return ()


def allowed_text(fi: FieldInfo | None) -> str:
    """What a field allows, as a problem line says it: its range, its choices, ``true, false``, or ""."""
    if fi is None:
        return ""
    extra = extra_of(fi)
    if "allowed" in extra:
        return str(extra["allowed"])
    ann = fi.annotation
    args = typing.get_args(ann)
    if typing.get_origin(ann) is Literal:
        return ", ".join(str(a) for a in args)
    if ann is bool or (set(args) == {bool, type(None)}):
        return "true, false" + (", null" if type(None) in args else "")
    return ""


def _meta(path: str, fi: FieldInfo) -> FieldMeta:
    extra = extra_of(fi)
    unit = str(extra.get("unit", ""))
    doc = fi.description or ""
    if unit and doc.endswith(f" [{unit}]"):
        doc = doc[: -len(f" [{unit}]")]
    rng = None
    if isinstance(extra.get("range"), dict):
        r = extra["range"]
        rng = Range(float(r["lo"]), float(r["hi"]), bool(r["lo_open"]), bool(r["hi_open"]), unit=unit, doc=doc)
    return FieldMeta(
        path=path,
        name=split_path(path)[-1],
        doc=doc,
        unit=unit,
        range=rng,
        allowed=allowed_text(fi),
        per_joint=bool(extra.get("per_joint", False)),
        live=bool(extra.get("live", False)),
        choices=_choices(fi),
        gui=extra.get("gui"),
        gui_order=int(extra.get("gui_order", 0)),
        tune=bool(extra.get("tune", False)),
    )


def field_meta(path: str, model: Model | None = None) -> FieldMeta:
    """The schema's metadata of the field at dotted ``path``.

    Raises:
        KeyError: ``path`` is not a field of the schema.
    """
    return _meta(path, field_info(path, model))


def field_choices(path: str, model: Model | None = None) -> tuple[str, ...]:
    """The allowed values of a ``Literal`` field (e.g. ``trigger.mode``), else ``()``."""
    return _choices(field_info(path, model))


def _leaves(cls: Model, prefix: str) -> Iterator[FieldMeta]:
    for name, fi in cls.model_fields.items():
        path = join_path(prefix, name)
        sub = sub_schema(fi.annotation)
        if isinstance(sub, type):
            yield from _leaves(sub, path)
        else:  # a value, or a tagged union (set whole)
            yield _meta(path, fi)


def iter_fields(model: Model | None = None) -> Iterator[FieldMeta]:
    """Every leaf field of the schema, in declaration order (a tagged union such as ``reference`` is one leaf)."""
    return _leaves(_root(model), "")


@functools.cache
def _live_paths(cls: Model) -> tuple[str, ...]:
    out: list[str] = []

    def visit(c: Model, prefix: str) -> None:
        for name, fi in c.model_fields.items():
            path = join_path(prefix, name)
            sub = sub_schema(fi.annotation)
            if isinstance(sub, type):
                leaves = list(_leaves(sub, path))
                if leaves and all(m.live for m in leaves):
                    out.append(path)  # the whole section is live
                else:
                    visit(sub, path)
            elif extra_of(fi).get("live"):
                out.append(path)

    visit(cls, "")
    return tuple(out)


def live_paths(model: Model | None = None) -> tuple[str, ...]:
    """The dotted paths whose changes apply at the next monitoring instant; all others apply on reset.

    Derived from the fields' ``live`` metadata: a section whose every field is
    live is named whole (``"trigger"``), else its live fields one by one
    (``"controller.rho"``).
    """
    return _live_paths(_root(model))


def is_live_path(path: str, model: Model | None = None) -> bool:
    """Whether a change at ``path`` (a field, or anything under a live section) applies live."""
    return any(path == p or path.startswith(p + ".") for p in live_paths(model))


def gui_fields(folder: str, model: Model | None = None) -> list[FieldMeta]:
    """The fields shown as controls in the dashboard folder ``folder``, in display order."""
    found = [(m.gui_order, i, m) for i, m in enumerate(iter_fields(model)) if m.gui == folder]
    return [m for _, _, m in sorted(found, key=lambda t: (t[0], t[1]))]
