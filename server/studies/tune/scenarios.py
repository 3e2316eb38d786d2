"""Robust tuning's scenarios, and a preset with a scenario and a trial's settings laid over it.

A :class:`Scenario` is one plant condition a trial is also run under, read
from a scenario file (``petc tune --scenario heavy.yaml`` with
``plant.payload_kg: 2.0``, :func:`load_scenario`): a study with scenarios
runs each trial once per scenario and keeps the worst. The helpers here lay
a scenario, then a trial's settings, over a preset's data: in the workers on
plain data (:func:`server.studies.tune.pools.evaluate`), for the outputs on
a preset (:func:`server.studies.tune.outputs.trial_preset`).
"""

from __future__ import annotations

import copy
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from server.schema import PresetError
from server.schema.paths import PathError, leaf_values, set_path
from server.studies.tune.errors import TuneError

if TYPE_CHECKING:
    from server.schema import Preset
    from server.studies.tune.space import Dim


@dataclass(frozen=True)
class Scenario:
    """One plant condition a trial is run under: field path -> value, applied over the preset."""

    name: str
    values: tuple[tuple[str, Any], ...]


def load_scenario(path: str | os.PathLike[str], preset: Preset, space: Sequence[Dim]) -> Scenario:
    """A scenario file: a mapping of field path (or nested sections) -> value, e.g. ``plant.payload_kg: 1.0``.

    Raises:
        TuneError: unreadable, an unknown field, a bad value (checked on the preset), or a searched field.
    """
    from server.schema.yaml_io import parse_yaml

    p = Path(path)
    try:
        data = parse_yaml(p.read_text(encoding="utf-8"), str(path))
    except OSError as e:
        raise TuneError(f"--scenario {path}: cannot read it: {e.strerror or e}") from None
    except (PresetError, UnicodeDecodeError) as e:
        raise TuneError(f"--scenario {e}") from None
    return scenario_of(p.stem, data, preset, space, source=f"--scenario {path}")


def scenario_of(name: str, data: Any, preset: Preset, space: Sequence[Dim], *, source: str = "scenario") -> Scenario:
    """A scenario from a mapping of field path (or nested sections) -> value, checked on ``preset``.

    Raises:
        TuneError: not a mapping, an unknown field, a bad value, or a searched field; ``source`` begins the message.
    """
    if not isinstance(data, Mapping) or not data:
        raise TuneError(f"{source}: expected a mapping of field -> value, e.g. plant.payload_kg: 1.0")
    values = tuple(leaf_values(data).items())
    searched = {d.path for d in space}
    for k, _ in values:
        if k in searched:
            raise TuneError(f"{source}: {k} is searched by the study; a scenario sets what it does not search")
    sc = Scenario(name, values)
    try:
        _preset_with(preset, sc, {})
    except PresetError as e:
        raise TuneError(f"{source}: {e}") from None
    return sc


NOISE_FIELDS = ("simulation.noise.q_std", "simulation.noise.dq_std")
"""The measurement noise's standard deviations (q [rad], dq [rad/s]): a study has noise when one is above 0."""


def has_noise(preset: Preset, scenarios: Sequence[Scenario]) -> bool:
    """Whether a study's runs measure with noise: the preset's own, or a scenario's (any of them)."""
    from server.schema.paths import read_path

    if any(float(read_path(preset, f)) > 0 for f in NOISE_FIELDS):
        return True
    return any(k in NOISE_FIELDS and float(v) > 0 for sc in scenarios for k, v in sc.values)


def _data_with(base: Mapping[str, Any], scenario: Scenario | None, settings: Mapping[str, Any]) -> dict[str, Any]:
    data = copy.deepcopy(dict(base))
    for k, v in scenario.values if scenario is not None else ():
        try:
            set_path(data, k, v)
        except PathError as e:
            raise PresetError.one(f"{k}: {e}") from None
    for k, v in settings.items():
        set_path(data, k, v)
    return data


def _preset_with(preset: Preset, scenario: Scenario | None, settings: Mapping[str, Any]) -> Preset:
    from server.schema.loading import preset_from_dict

    data = _data_with(preset.model_dump(mode="json"), scenario, settings)
    return preset_from_dict(data, source=scenario.name if scenario else preset.name)
