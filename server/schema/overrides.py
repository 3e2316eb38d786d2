"""``--set key.path=value`` overrides of plain preset data.

The key path is checked against the schema as it is walked
(:func:`server.schema.paths.set_path`): an unknown key names the valid keys
at that level. The value is not checked here; the validation of the whole
preset that follows names its range (from the field's metadata) on a bad
value, e.g. ``trigger.alpha = 1.5: must be < 1; allowed: (0, 1)``.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from typing import Any

import yaml
from pydantic import BaseModel

from server.schema.errors import PresetError
from server.schema.paths import PathError, set_path
from server.schema.yaml_io import parse_value

__all__ = ["apply_overrides", "apply_for"]


def apply_for(data: Mapping[str, Any], overrides: Sequence[str], source: str) -> dict[str, Any]:
    """:func:`apply_overrides`, its problems reported as ``source``'s."""
    try:
        return apply_overrides(data, overrides)
    except PresetError as e:
        if e.source is None:
            raise PresetError.of_problems(source, e.problems or [str(e)]) from None
        raise


def apply_overrides(
    data: Mapping[str, Any], overrides: Sequence[str] | str, model: type[BaseModel] | None = None
) -> dict[str, Any]:
    """A copy of ``data`` with ``"key.path=value"`` overrides applied in order (``data`` is not changed).

    The value is parsed with ``yaml.safe_load`` (``5``, ``[1, 2]``, ``true``,
    ``null``, ``{kind: hold, q: [...]}``, ``1e-4``). Every key on the path must exist
    in the schema; missing intermediate sections are created. Inside
    ``reference`` the valid keys are those of its current ``kind``; to switch
    kinds, set the whole section: ``reference={kind: hold, q: [...]}``.
    The result is not validated: :func:`preset_from_dict` does that.

    Raises:
        PresetError: a malformed override, or a key path unknown to the schema
            (naming it and the valid keys at that level).
    """
    if isinstance(overrides, str):
        overrides = [overrides]
    out: dict[str, Any] = copy.deepcopy(dict(data))
    for ov in overrides:
        key, sep, raw = str(ov).partition("=")
        key = key.strip()
        if not sep or not key:
            msg = f"override {ov!r}: expected key.path=value, e.g. trigger.alpha=0.01"
            raise PresetError.one(msg)
        try:
            value = parse_value(raw)
        except yaml.YAMLError as e:
            msg = f"override {ov!r}: the value is not valid YAML ({getattr(e, 'problem', None) or e})"
            raise PresetError.one(msg) from None
        try:
            set_path(out, key, value, model)
        except PathError as e:
            raise PresetError.one(f"override {ov!r}: {e}") from None
    return out
