"""The preset schema: the one place that knows every parameter path.

A preset is validated data (pydantic). This package holds its field types,
its sections, the cross-field checks, safe YAML reading, ``--set``
overrides, the dotted-path helpers and the user presets store. Everything
above it (the engine, the studies, the live backend, the UI and the CLI)
reads parameter paths, ranges, units and the live/reset split from here.
"""

from server.schema.comparisons import BASELINES, BaselineSection, baseline_params, label_of
from server.schema.preset import *  # noqa: F401,F403
from server.schema.preset import __all__ as _preset_all

__all__ = [*_preset_all, "BASELINES", "BaselineSection", "baseline_params", "label_of"]
