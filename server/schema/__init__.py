"""The preset schema: the one place that knows every parameter path.

A preset is validated data (pydantic). This package holds, one concept per module:

- :mod:`~server.schema.fields`: the ``Annotated`` field types and the field metadata
  (range, unit, description, live or reset, GUI folder);
- :mod:`~server.schema.sections`: the section models, each with its own checks;
- :mod:`~server.schema.checks`: the checks that span sections;
- :mod:`~server.schema.preset`: the :class:`Preset` model and :data:`LIVE_PATHS`;
- :mod:`~server.schema.comparisons`: the comparison controllers' sections;
- :mod:`~server.schema.errors`: :class:`PresetError` and pydantic's errors as one-line problems;
- :mod:`~server.schema.yaml_io`: safe YAML reading and writing, size and depth limits;
- :mod:`~server.schema.loading`: shipped presets, files, uploads, plain data;
- :mod:`~server.schema.overrides`: ``--set key.path=value``;
- :mod:`~server.schema.paths`: the dotted-path helpers and :class:`FieldMeta`;
- :mod:`~server.schema.store`: the user presets store.

Everything above it (the engine, the studies, the live backend, the UI and the
CLI) reads parameter paths, ranges, units and the live/reset split from here.
"""

from server.schema.comparisons import COMPARISONS, BaselineSection, baseline_params, label_of
from server.schema.errors import PresetError, describe_error
from server.schema.fields import GUI_FOLDERS, TEXT_CHECK, Text, show_value, text_problem
from server.schema.loading import (
    list_presets,
    load_preset,
    preset_from_dict,
    preset_from_file,
    preset_from_upload,
    preset_from_yaml,
    shipped_dir,
)
from server.schema.overrides import apply_overrides
from server.schema.paths import (
    FieldMeta,
    PathError,
    field_choices,
    field_meta,
    gui_fields,
    is_live_path,
    iter_fields,
    live_paths,
    nested_body,
    read_path,
    set_path,
)
from server.schema.preset import LIVE_PATHS, Preset
from server.schema.sections import (
    MODEL_DOF,
    ControllerSection,
    DisturbanceSection,
    HoldReference,
    InitialSection,
    LimitsSection,
    MinJerkReference,
    NoiseSection,
    PaperFigures,
    PlantSection,
    Reference,
    SimulationSection,
    SineReference,
    TricuspidReference,
    TriggerSection,
)
from server.schema.yaml_io import MAX_DEPTH, MAX_NODES, MAX_YAML_BYTES, check_structure

__all__ = [
    "MODEL_DOF",
    "PresetError",
    "Preset",
    "PlantSection",
    "ControllerSection",
    "TriggerSection",
    "LimitsSection",
    "DisturbanceSection",
    "TricuspidReference",
    "MinJerkReference",
    "HoldReference",
    "SineReference",
    "Reference",
    "InitialSection",
    "NoiseSection",
    "SimulationSection",
    "PaperFigures",
    "shipped_dir",
    "list_presets",
    "load_preset",
    "preset_from_dict",
    "preset_from_yaml",
    "preset_from_upload",
    "preset_from_file",
    "apply_overrides",
    "MAX_YAML_BYTES",
    "MAX_DEPTH",
    "check_structure",
    "MAX_NODES",
    "Text",
    "TEXT_CHECK",
    "text_problem",
    "describe_error",
    "show_value",
    # the comparison controllers
    "COMPARISONS",
    "BaselineSection",
    "baseline_params",
    "label_of",
    # field metadata and dotted paths
    "FieldMeta",
    "PathError",
    "field_meta",
    "field_choices",
    "iter_fields",
    "live_paths",
    "LIVE_PATHS",
    "is_live_path",
    "gui_fields",
    "GUI_FOLDERS",
    "read_path",
    "set_path",
    "nested_body",
]
