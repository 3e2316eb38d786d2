"""A preset's lineage: the shipped preset it descends from, the steps between, and the fields changed since.

Presets made in the dashboard descend from a shipped one: a study point
(``fr3_paper_h1_t226``, named ``<start>_t<N>`` by ``petc tune``), an export
(``fr3_paper_h1-tuned``), a user preset saved from any of these. The link to
the shipped preset is kept in the one place every preset file has, its
``description``, in one form::

    derived from fr3_paper_h1 (via study point #226), changed: controller.alpha, controller.omega

:func:`lineage_of` reads it back (or, for a preset that does not say it, its
name: a shipped name, ``<name>_t<N>``, ``<name>-tuned``), so a preset derived
from a derived one still names the shipped preset, never only its parent.
:func:`derived_description` writes it, listing every field that differs from
the shipped preset (:func:`changed_against`; ``name``, ``description`` and the
paper's figures aside).
"""

from __future__ import annotations

import functools
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from server.schema.loading import load_preset, preset_from_dict, shipped_dir
from server.schema.paths import leaf_values, split_path
from server.schema.preset import Preset

__all__ = [
    "Lineage",
    "lineage_of",
    "changed_against",
    "derived_description",
    "with_lineage",
    "is_shipped",
    "shipped_preset",
    "TUNED_SUFFIX",
]

TUNED_SUFFIX = "-tuned"
"""Added to a shipped (or loaded) preset's name when settings derived from it are exported."""

_NOT_SETTINGS = ("name", "description", "paper")
"""Top-level keys that are not settings of a run: never listed as changed."""
_TRIAL = re.compile(r"(.+)_t(\d+)")
_DERIVED = re.compile(r"derived from (\S+?)(?: \(via ([^)]*)\))?(?:,|$)")
_MAX_DEPTH = 8  # a name such as a_t1_t2_t3... is unwound this far at most


@functools.lru_cache(maxsize=64)
def is_shipped(name: str) -> bool:
    """Whether ``name`` is a shipped preset (``presets/<name>.yaml``)."""
    return bool(name) and "/" not in name and shipped_dir().joinpath(f"{name}.yaml").is_file()


@functools.lru_cache(maxsize=64)
def shipped_preset(name: str) -> Preset | None:
    """The shipped preset ``name`` (None if there is none, or it does not load): read once, they do not change."""
    if not is_shipped(name):
        return None
    try:
        return load_preset(name)
    except Exception:  # a shipped file that does not load: no lineage through it
        return None


@dataclass(frozen=True)
class Lineage:
    """Where a preset comes from.

    Attributes:
        shipped: The shipped preset it descends from.
        via: The steps from it, oldest first (``"study point #226"``, ``"user preset mine"``); empty: the
            shipped preset itself, perhaps edited.
    """

    shipped: str
    via: tuple[str, ...] = ()

    def then(self, *steps: str) -> Lineage:
        """This lineage with ``steps`` after it (a step equal to the last is not repeated)."""
        via = list(self.via)
        for s in steps:
            if s and (not via or via[-1] != s):
                via.append(s)
        return Lineage(self.shipped, tuple(via))

    @property
    def origin(self) -> str:
        """The nearest step, or the shipped preset: what a run's summary says it came from."""
        return self.via[-1] if self.via else self.shipped

    def text(self) -> str:
        """``fr3_paper_h1 (via study point #226)``, or the shipped name alone."""
        return self.shipped + (f" (via {', '.join(self.via)})" if self.via else "")


def _parse_description(description: str) -> tuple[str, tuple[str, ...]] | None:
    m = _DERIVED.search(description or "")
    if m is None:
        return None
    via = tuple(s.strip() for s in (m.group(2) or "").split(",") if s.strip())
    return m.group(1), via


def _lineage(name: str, description: str, depth: int) -> Lineage | None:
    if is_shipped(name):
        return Lineage(name)
    if depth > _MAX_DEPTH:
        return None
    parsed = _parse_description(description)
    if parsed is not None:
        parent, via = parsed
        base = _lineage(parent, "", depth + 1)
        if base is not None:
            return base.then(*via, *_own_steps(name, depth))
    m = _TRIAL.fullmatch(name)
    if m is not None:
        base = _lineage(m.group(1), description, depth + 1)
        if base is not None:
            return base.then(f"study point #{int(m.group(2))}")
    if name.endswith(TUNED_SUFFIX):
        return _lineage(name[: -len(TUNED_SUFFIX)], description, depth + 1)
    return None


def _own_steps(name: str, depth: int = 0) -> tuple[str, ...]:
    """The steps a preset's own name adds to the lineage its description states: a study point
    (``<start>_t<N>``), a user preset; none for a shipped name or an export (``-tuned``)."""
    if is_shipped(name) or depth > _MAX_DEPTH:
        return ()
    m = _TRIAL.fullmatch(name)
    if m is not None:
        return (*_own_steps(m.group(1), depth + 1), f"study point #{int(m.group(2))}")
    if name.endswith(TUNED_SUFFIX):
        return _own_steps(name[: -len(TUNED_SUFFIX)], depth + 1)
    return (f"user preset {name}",)


def lineage_of(preset: Preset | None) -> Lineage | None:
    """The lineage of ``preset`` (None: it names no shipped preset it descends from, or there is no preset).

    A shipped name is its own lineage; otherwise its description's ``derived from <shipped> (via ...)``,
    its own name added as a step when it is a user preset; otherwise its name, ``<start>_t<N>`` (a study
    point of ``<start>``) or ``<name>-tuned``, unwound to a shipped name.
    """
    if preset is None:
        return None
    return _lineage(preset.name, preset.description, 0)


def changed_against(base: Preset | Mapping[str, Any], preset: Preset | Mapping[str, Any]) -> dict[str, list[Any]]:
    """Every settings path whose (resolved) value differs: ``{"dotted.path": [base value, preset value]}``, sorted.

    ``name``, ``description`` and ``paper`` are not settings of a run and are never listed; a per-joint
    list is one path; a field only one side has (another reference kind) is listed with None on the other.
    """
    a = base.resolved() if isinstance(base, Preset) else dict(base)
    b = preset.resolved() if isinstance(preset, Preset) else dict(preset)
    la, lb = leaf_values(a), leaf_values(b)
    out: dict[str, list[Any]] = {}
    for p in sorted(la.keys() | lb.keys()):
        if split_path(p)[0] in _NOT_SETTINGS:
            continue
        if la.get(p) != lb.get(p):
            out[p] = [la.get(p), lb.get(p)]
    return out


def derived_description(preset: Preset, parent: Preset | None = None) -> str | None:
    """The description of ``preset`` as derived: ``derived from <shipped> (via ...), changed: <every path>``.

    Args:
        preset: The settings to describe.
        parent: The preset they were loaded as (its lineage, and its own name as a step when it is a
            user preset); None: ``preset``'s own lineage.

    Returns:
        The description, or None when no shipped preset is known in the lineage (the description stays).
    """
    lin = lineage_of(parent if parent is not None else preset)
    if lin is None:
        return None
    base = shipped_preset(lin.shipped)
    if base is None:
        return None
    changed = list(changed_against(base, preset))
    what = f"changed: {', '.join(changed)}" if changed else "no setting changed"
    return f"derived from {lin.text()}, {what}"


def with_lineage(preset: Preset, parent: Preset | None = None) -> Preset:
    """``preset`` with :func:`derived_description` as its description (what a save writes); as it is when no
    shipped preset is known in its lineage, or the description says it already."""
    description = derived_description(preset, parent)
    if description is None or description == preset.description:
        return preset
    data = preset.model_dump(mode="json")
    data["description"] = description
    return preset_from_dict(data, source="save")
