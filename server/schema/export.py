"""A preset's settings as a ROS 2 parameter file or a Python dict literal, and back.

``petc export`` writes what a preset holds, as ``petc simulate`` would run it
(:meth:`Preset.resolved`: every default filled in, per-joint scalars as one
number per joint), so that a controller on the real arm reads the same gains:

- :func:`to_ros2` gives ``{node: {"ros__parameters": {...}}}``, the layout
  ``ros2 param load`` and ``--ros-args --params-file`` read. Parameter names
  are the preset's dotted key paths (``controller.omega``, ``trigger.alpha``,
  ``limits.q_lo``, ``simulation.noise.q_std``); a list is a list of doubles
  (floats, never ints: ROS 2 parameters are typed), a string, a bool or a
  whole number (``simulation.seed``) is written as it is.
- :func:`to_python` gives a nested dict literal, the preset's YAML layout,
  read back with ``ast.literal_eval``.

ROS 2 parameters cannot be null and cannot be nested lists, so two rules apply:

- **null is left out.** A null setting (``plant.damping: null``, the model's
  own; an absent paper figure; no ``baseline`` section) is not written; on
  reading, a missing parameter takes the field's default, which for every
  nullable field of the schema is null. :func:`to_ros2` refuses (ValueError)
  a null whose field default is not null, so the rule cannot silently break.
- **A table is flattened row by row.** ``reference.waypoints`` (rows of one
  position per joint, the fields marked ``per_joint="rows"``) is one list of
  doubles, row after row; on reading it is cut into rows of n, the joint
  count, which is the length of ``limits.q_lo``.

The file is plain YAML, a number as PyYAML writes it (``1.0e-05``), which
rcl's parser (``--params-file``, rclcpp, newer ``ros2 param load``) reads as a
double. A ``ros2 param load`` that re-reads ``str(value)`` with PyYAML (older
ros2param) takes a number Python prints with an exponent (below 1e-4, e.g.
wang2022's ``baseline.a``) for a string: no text of the file can avoid it.

Reading back (:func:`ros2_data`, :func:`python_data`) gives plain preset data,
validated by the normal :class:`Preset` validation (:func:`from_ros2`,
:func:`from_python`); :func:`server.schema.loading.load_preset` recognises a
ROS 2 parameter file (a YAML whose single top-level key maps to
``{ros__parameters: {...}}``) and a ``.py`` file, so ``petc simulate --preset
exported.yaml`` runs it. Parameters may also be nested under
``ros__parameters`` (ROS 2 joins the keys with dots): both forms read alike.
An unknown parameter name, a value of the wrong type, a table that does not
cut into rows: each is a :class:`PresetError` line naming the file and the
parameter. Nothing is evaluated: YAML through the project's hardened safe
loader, Python through ``ast.literal_eval``.
"""

from __future__ import annotations

import ast
import pprint
import re
from collections.abc import Mapping
from typing import Any

from pydantic import BaseModel
from pydantic.fields import FieldInfo

from server.schema.errors import PresetError
from server.schema.fields import show_value
from server.schema.paths import PathError, extra_of, join_path, set_path, split_path, sub_schema
from server.schema.preset import Preset
from server.schema.yaml_io import check_structure, dump_yaml

__all__ = [
    "DEFAULT_NODE",
    "ROS2_KEY",
    "node_name_problem",
    "is_ros2",
    "to_ros2",
    "ros2_text",
    "ros2_data",
    "from_ros2",
    "to_python",
    "python_data",
    "from_python",
    "FORMATS",
    "export_text",
]

DEFAULT_NODE = "petc_controller"
"""The node name of an exported parameter file when none is given (``petc export --node``)."""

ROS2_KEY = "ros__parameters"
"""The key under a node's name that holds its parameters in a ROS 2 parameter file."""

_NODE_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_NODE_NAME_MAX = 255  # RMW_NODE_NAME_MAX_NAME_LENGTH


def node_name_problem(node: str) -> str | None:
    """Why ``node`` is not a valid ROS 2 node name (None: it is).

    ROS 2 (``rmw_validate_node_name``): not empty, letters, digits and underscores
    only, not starting with a digit, at most 255 characters.
    """
    allowed = "letters, digits and underscores, not starting with a digit, at most 255 characters (e.g. petc_controller)"
    if not node:
        return f"a ROS 2 node name cannot be empty; allowed: {allowed}"
    if len(node) > _NODE_NAME_MAX:
        return f"{show_value(node, 40)} has {len(node)} characters; allowed: {allowed}"
    if not _NODE_NAME.fullmatch(node):
        what = "starts with a digit" if node[0].isdigit() else "has a character other than a letter, digit or underscore"
        return f"{show_value(node, 40)} is not a ROS 2 node name: it {what}; allowed: {allowed}"
    return None


# --------------------------------------------------------------------------
# The schema at a dotted path, through the tagged unions (reference, baseline) by the data's kind


def _field(path: str, kinds: Mapping[str, Any]) -> FieldInfo | None:
    """The field at dotted ``path``; a tagged union's member is the one of ``kinds[<its path>]``."""
    cls: type[BaseModel] | None = Preset
    fi: FieldInfo | None = None
    keys = split_path(path)
    for depth, key in enumerate(keys):
        if cls is None or key not in cls.model_fields:
            return None
        fi = cls.model_fields[key]
        sub = sub_schema(fi.annotation)
        if isinstance(sub, dict):
            sub = sub.get(kinds.get(".".join(keys[: depth + 1])))
        cls = sub if isinstance(sub, type) else None
    return fi


def _is_rows(fi: FieldInfo | None) -> bool:
    return extra_of(fi).get("per_joint") == "rows"


# --------------------------------------------------------------------------
# Out


def _flat(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Dotted name -> value of every leaf of nested data (a list is one leaf; a null section is one null leaf)."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        path = join_path(prefix, str(k))
        if isinstance(v, Mapping):
            out.update(_flat(v, path))
        else:
            out[path] = v
    return out


def _kinds(flat: Mapping[str, Any]) -> dict[str, Any]:
    """Section path -> its ``kind`` (``{"reference": "minjerk"}``), from flat names."""
    return {name[: -len(".kind")]: v for name, v in flat.items() if name.endswith(".kind")}


def _ros2_value(name: str, v: Any, fi: FieldInfo | None) -> Any:
    if isinstance(v, (list, tuple)):
        if any(isinstance(x, (list, tuple)) for x in v):
            if not _is_rows(fi):
                raise ValueError(f"{name}: a nested list that is not a table of rows per joint cannot be a ROS 2 parameter")
            return [float(x) for row in v for x in row]
        return [float(x) for x in v]
    return v


def to_ros2(preset: Preset, node: str = DEFAULT_NODE) -> dict[str, Any]:
    """``{node: {"ros__parameters": {dotted name: value}}}`` of every setting of ``preset`` (the rules above).

    Raises:
        ValueError: ``node`` is not a valid ROS 2 node name (:func:`node_name_problem`).
    """
    bad = node_name_problem(node)
    if bad:
        raise ValueError(f"node {bad}")
    flat = _flat(preset.resolved())
    kinds = _kinds(flat)
    params: dict[str, Any] = {}
    for name, v in flat.items():
        fi = _field(name, kinds)
        if v is None:
            if fi is None or fi.is_required() or fi.default is not None:
                raise ValueError(f"{name} is null and its default is not: a ROS 2 file cannot say it (it has no null)")
            continue
        params[name] = _ros2_value(name, v, fi)
    return {node: {ROS2_KEY: params}}


def ros2_text(preset: Preset, node: str = DEFAULT_NODE) -> str:
    """The ROS 2 parameter file of :func:`to_ros2`, with a header saying how to load it."""
    body = dump_yaml(to_ros2(preset, node))
    head = (
        f"# preset {preset.name} as the ROS 2 parameters of node {node}, written by petc export.\n"
        f"# Load: ros2 param load /{node} FILE, or ros2 run <pkg> <exe> --ros-args --params-file FILE\n"
        "# Back: petc simulate --preset FILE. Null settings are left out (they take their default, null);\n"
        "# reference.waypoints is one list, row after row of one value per joint.\n"
    )
    return head + body


def is_ros2(data: Any) -> bool:
    """Whether parsed YAML is laid out as a ROS 2 parameter file (node -> ``ros__parameters``).

    A preset's sections never hold ``ros__parameters``; a file of several nodes is
    one too (:func:`ros2_data` then says a preset is one node's).
    """
    return isinstance(data, Mapping) and any(isinstance(v, Mapping) and ROS2_KEY in v for v in data.values())


def _params_of(data: Mapping[str, Any], source: str) -> tuple[str, dict[str, Any]]:
    """(node, flat dotted name -> value) of a ROS 2 parameter file's one node."""
    if not isinstance(data, Mapping) or len(data) != 1:
        k = len(data) if isinstance(data, Mapping) else 0
        msg = f"{source}: a ROS 2 parameter file of a preset holds one node's parameters, got {k} top-level keys"
        raise PresetError.one(msg, source=source)
    ((node, inner),) = data.items()
    if not isinstance(inner, Mapping) or set(inner) != {ROS2_KEY}:
        keys = ", ".join(map(str, inner)) if isinstance(inner, Mapping) else show_value(inner)
        msg = f"{source}: node {node}: expected only {ROS2_KEY} under the node's name, got {keys}"
        raise PresetError.one(msg, source=source)
    params = inner[ROS2_KEY]
    if not isinstance(params, Mapping):
        msg = f"{source}: {node}.{ROS2_KEY} = {show_value(params)}: must be a mapping of parameter names to values"
        raise PresetError.one(msg, source=source)
    return str(node), _flat(params)


def _rows(name: str, v: Any, n: Any) -> Any:
    """A flat list cut into rows of ``len(n)`` (the joint count); ValueError with the problem line if it cannot be."""
    if not isinstance(v, list) or any(isinstance(x, (list, tuple)) for x in v):
        return v  # already rows (hand-written), or not a list: the validation names it
    if not isinstance(n, list) or not n:
        raise ValueError(f"{name}: to cut it into rows of one value per joint, limits.q_lo (the joint count) must be given")
    k = len(n)
    if not v or len(v) % k:
        raise ValueError(
            f"{name} = {show_value(v)}: {len(v)} values do not make rows of {k} (the joint count, the length of "
            f"limits.q_lo); allowed: one list, row after row of {k} values"
        )
    return [v[i : i + k] for i in range(0, len(v), k)]


def ros2_data(data: Any, source: str = "<ros2>") -> dict[str, Any]:
    """The plain preset data (nested, unvalidated) of a parsed ROS 2 parameter file.

    Raises:
        PresetError: not one node's ``ros__parameters``, an unknown parameter name
            (naming the valid keys at its level), a table that does not cut into rows.
    """
    check_structure(data, source)
    _, flat = _params_of(data, source)
    kinds = _kinds(flat)
    out: dict[str, Any] = {}
    problems: list[str] = []
    # A section's kind first: the keys valid inside a tagged union are those of its kind.
    for name in sorted(flat, key=lambda s: not s.endswith(".kind")):
        try:
            v = flat[name]
            if _is_rows(_field(name, kinds)):
                v = _rows(name, v, flat.get("limits.q_lo"))
            if name.endswith(".kind") and "." in name:
                section = name[: -len(".kind")]
                set_path(out, section, {"kind": v})
            else:
                set_path(out, name, v)
        except PathError as e:
            problems.append(f"parameter {e}")
        except ValueError as e:
            problems.append(str(e))
    if problems:
        raise PresetError.of_problems(source, problems)
    return out


def from_ros2(data: Any, source: str = "<ros2>") -> Preset:
    """The :class:`Preset` of a parsed ROS 2 parameter file (:func:`ros2_data`, then the normal validation).

    Raises:
        PresetError: as :func:`ros2_data`, or any invalid field (its dotted name is the parameter's).
    """
    from server.schema.loading import preset_from_dict

    return preset_from_dict(ros2_data(data, source), source=source)


# --------------------------------------------------------------------------
# Python


def to_python(preset: Preset) -> str:
    """A Python dict literal of every setting of ``preset`` (nested as its YAML), with a header comment."""
    head = (
        f"# preset {preset.name} as a Python dict literal, written by petc export.\n"
        "# Read it with ast.literal_eval(text); back: petc simulate --preset FILE.py\n"
    )
    return head + pprint.pformat(preset.resolved(), sort_dicts=False, width=100) + "\n"


def python_data(text: str, source: str = "<python>") -> Any:
    """The plain data of a Python literal (``ast.literal_eval``: no code runs).

    Raises:
        PresetError: not a literal (a call, a name, an operator), malformed, nested too deep.
    """
    allowed = "a Python literal: a dict of strings, numbers, lists, True/False/None"
    try:
        data = ast.literal_eval(text)
    except SyntaxError as e:
        where = f"{source}:{e.lineno}:{e.offset}" if e.lineno else source
        msg = f"{where}: not valid Python: {e.msg}; allowed: {allowed}"
        raise PresetError.one(msg, source=source) from None
    except (ValueError, TypeError) as e:
        msg = f"{source}: not {allowed}: {str(e).splitlines()[0][:120]}"
        raise PresetError.one(msg, source=source) from None
    except (RecursionError, MemoryError):
        msg = f"{source}: nested too deeply to read; allowed: {allowed}"
        raise PresetError.one(msg, source=source) from None
    check_structure(data, source)
    return data


def from_python(text: str, source: str = "<python>") -> Preset:
    """The :class:`Preset` of a Python dict literal (:func:`python_data`, then the normal validation).

    Raises:
        PresetError: as :func:`python_data`, or any invalid field.
    """
    from server.schema.loading import preset_from_dict

    return preset_from_dict(python_data(text, source), source=source)


FORMATS = ("ros2", "python", "yaml")
"""The formats of ``petc export --format`` and of the page's Export buttons."""


def export_text(preset: Preset, fmt: str, node: str | None = None) -> tuple[str, str]:
    """(text, file name) of ``preset`` in format ``fmt`` (one of :data:`FORMATS`; ``node``: the ROS 2 node, default
    :data:`DEFAULT_NODE`): ``<name>.ros2.yaml``, ``<name>.py`` or ``<name>.yaml``."""
    if fmt == "ros2":
        return ros2_text(preset, node or DEFAULT_NODE), f"{preset.name}.ros2.yaml"
    if fmt == "python":
        return to_python(preset), f"{preset.name}.py"
    if fmt == "yaml":
        return preset.to_yaml(), f"{preset.name}.yaml"
    raise ValueError(f"format {fmt!r} is not one of {', '.join(FORMATS)}")
