"""Field metadata is the one source of parameter paths (issue 10, item 1).

Every leaf field of the schema declares its range, unit, description, whether
a change applies live or on reset, and the dashboard folder showing it. The
GUI's controls (:func:`gui_fields`), the live set (:data:`LIVE_PATHS`) and the
JSON schema are all derived from that declaration: these tests hold them to
it, show that adding a field is one edit, and that no other module walks a
dotted key path.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path
from typing import Annotated, Any

import pytest
from pydantic import ValidationError

from controller.params import Range, box_faults
from server import schema as S
from server.schema.errors import problem_lines
from server.schema.fields import InRange, param
from server.schema.store import NAME_PATTERN

ROOT = Path(__file__).resolve().parents[2]

# The hand list server/live/session.py had before the metadata: the derived set must equal it.
FORMER_LIVE_PATHS = (
    "controller.K",
    "controller.rho",
    "controller.omega",
    "controller.gamma1",
    "controller.gamma2",
    "trigger",
    "limits",
    "disturbance",
)

# The dashboard's folders as they were built by hand (ui/dashboard.py, _build_gui); the browser test reads their labels.
FORMER_GUI = {
    "Controller": [
        "controller.K",
        "controller.rho",
        "controller.omega",
        "controller.gamma1",
        "controller.gamma2",
        "controller.T",
    ],
    "Trigger": ["trigger.mode", "trigger.h", "trigger.alpha", "trigger.beta0"],
    "Disturbance": ["disturbance.d"],
    "Plant": [
        "plant.model",
        "plant.damping",  # added (issue 11): the lever with the largest effect on transmission
        "plant.payload_kg",
        "simulation.noise.q_std",
        "simulation.noise.dq_std",
        "simulation.duration",
    ],
}


def _json_property(schema: dict[str, Any], path: str) -> dict[str, Any]:
    """The JSON-schema entry of the field at dotted ``path`` (following ``$ref`` and nullable ``anyOf``)."""
    defs = schema.get("$defs", {})

    def deref(node: dict[str, Any]) -> dict[str, Any]:
        if "$ref" in node:
            return defs[node["$ref"].rsplit("/", 1)[-1]]
        refs = [a for a in node.get("anyOf", []) if "$ref" in a]
        return defs[refs[0]["$ref"].rsplit("/", 1)[-1]] if len(refs) == 1 else node

    node = schema
    keys = path.split(".")  # test-side walk of the JSON document, not of the schema models
    for k in keys[:-1]:
        node = deref(node["properties"][k])
    return node["properties"][keys[-1]]


def test_live_paths_are_derived_and_equal_the_former_hand_list():
    assert S.LIVE_PATHS == FORMER_LIVE_PATHS
    assert S.live_paths() == S.live_paths(S.Preset) == S.LIVE_PATHS
    live = {m.path for m in S.iter_fields() if m.live}
    assert live == {m.path for m in S.iter_fields() if S.is_live_path(m.path)}
    for p in ("controller.K", "trigger.mode", "limits.q_lo", "disturbance.d", "trigger"):
        assert S.is_live_path(p), p
    for p in ("controller.T", "controller", "plant.model", "simulation.dt", "reference", "initial.offset"):
        assert not S.is_live_path(p), p


def test_the_live_session_uses_the_same_live_set():
    from server.live import session

    assert tuple(session.LIVE_PATHS) == S.LIVE_PATHS
    for m in S.iter_fields():
        assert session.is_live_path(m.path) is m.live, m.path


def test_gui_folders_keep_the_dashboards_fields_and_order():
    for folder, paths in FORMER_GUI.items():
        assert [m.path for m in S.gui_fields(folder)] == paths, folder
    shown = {m.path for m in S.iter_fields() if m.gui}
    assert shown == {p for paths in FORMER_GUI.values() for p in paths}
    assert S.gui_fields("no such folder") == []


def test_every_fields_metadata_alone_decides_its_control_live_class_and_json_schema():
    from ui._controls import slider_span

    schema = S.Preset.model_json_schema()
    preset = S.load_preset("iiwa14_paper")
    fields = list(S.iter_fields())
    assert len({m.path for m in fields}) == len(fields) > 40
    for m in fields:
        assert m == S.field_meta(m.path), m.path
        assert m.name == m.path.rsplit(".", 1)[-1]
        # the GUI: in its folder's controls iff it names a folder
        in_folder = [g.path for g in S.gui_fields(m.gui)] if m.gui else []
        assert (m.path in in_folder) is (m.gui is not None), m.path
        if m.gui is not None:
            assert m.range is not None or m.choices, f"{m.path}: a control needs a range (slider) or choices (dropdown)"
        if m.gui is not None and m.range is not None:
            v = S.read_path(preset, m.path)
            v = float(v[0] if isinstance(v, tuple) else (v or 0.0))
            lo, hi, step = slider_span(m.range, v)
            assert m.range.contains(lo) and m.range.contains(hi) and step > 0, m.path
        # live or reset
        assert S.is_live_path(m.path) is m.live, m.path
        assert m.label().endswith("⟲") is (not m.live), m.path
        # the JSON schema entry says the same
        prop = _json_property(schema, m.path)
        assert prop.get("live", False) is m.live, m.path
        assert prop.get("gui") == m.gui, m.path
        assert prop.get("description"), m.path
        assert prop["description"] == (f"{m.doc} [{m.unit}]" if m.unit else m.doc), m.path
        if m.range is not None:
            r = m.range
            assert prop["unit"] == m.unit, m.path
            assert prop["range"] == {"lo": r.lo, "hi": r.hi, "lo_open": r.lo_open, "hi_open": r.hi_open}, m.path
            assert prop["allowed"] == m.allowed, m.path
        if m.choices:
            assert tuple(prop["enum"]) == m.choices, m.path


def test_controller_ranges_are_the_controllers():
    from controller.params import LawParams, TriggerParams, field_range

    for name in ("K", "rho", "omega", "gamma1", "gamma2", "T"):
        assert S.field_meta(f"controller.{name}").range == field_range(LawParams, name)
    for name in ("h", "alpha", "beta0"):
        assert S.field_meta(f"trigger.{name}").range == field_range(TriggerParams, name)


# --------------------------------------------------------------------------
# Adding a field is one edit


_R_KAPPA = Range(0.0, 10.0, lo_open=True, unit="1/s", doc="a new gain, for this test")


class _Controller(S.ControllerSection):
    kappa: Annotated[float, InRange(_R_KAPPA)] = param(_R_KAPPA, 1.0, live=True, gui="Controller")


class _Preset(S.Preset):
    controller: _Controller


def test_a_new_field_in_a_copy_of_the_schema_is_everywhere_with_no_other_edit():
    path = "controller.kappa"
    assert path in [m.path for m in S.iter_fields(_Preset)]
    assert path not in [m.path for m in S.iter_fields()]  # the real schema is untouched
    assert path in S.live_paths(_Preset) and S.is_live_path(path, _Preset)
    assert [m.path for m in S.gui_fields("Controller", _Preset)] == [*FORMER_GUI["Controller"], path]
    meta = S.field_meta(path, _Preset)
    assert (meta.range, meta.unit, meta.live, meta.gui) == (_R_KAPPA, "1/s", True, "Controller")
    assert meta.label() == "kappa [1/s]"
    prop = _json_property(_Preset.model_json_schema(), path)
    assert prop["unit"] == "1/s" and prop["exclusiveMinimum"] == 0.0 and prop["maximum"] == 10.0
    assert prop["description"] == "a new gain, for this test [1/s]" and prop["live"] is True and prop["gui"] == "Controller"

    # --set and validation know it too, with the range from its metadata
    data = S.load_preset("iiwa14_paper").model_dump(mode="json")
    ok = _Preset.model_validate(S.apply_overrides(data, ["controller.kappa=2.5"], _Preset))
    assert ok.controller.kappa == 2.5
    with pytest.raises(ValidationError) as e:
        _Preset.model_validate(S.apply_overrides(data, ["controller.kappa=20"], _Preset))
    assert problem_lines(e.value, _Preset) == ["controller.kappa = 20: must be <= 10; allowed: (0, 10] 1/s"]
    with pytest.raises(S.PresetError, match="valid keys here: .*T, kappa"):
        S.apply_overrides(data, ["controller.kapa=2"], _Preset)


def _schema_sources() -> list[Path]:
    return sorted((ROOT / "server").rglob("*.py")) + sorted((ROOT / "ui").rglob("*.py"))


def test_live_paths_is_not_a_hand_list_anywhere_in_the_schema_or_the_ui():
    # A literal run of two or more live paths (as the hand list was) must not appear in the schema or the UI.
    two = re.compile(r"[\"']controller\.gamma1[\"']\s*,\s*[\"']controller\.gamma2[\"']")
    offenders = []
    for f in _schema_sources():
        rel = f.relative_to(ROOT).as_posix()
        if two.search(f.read_text(encoding="utf-8")):
            offenders.append(rel)
    assert offenders == []


# --------------------------------------------------------------------------
# One dotted-path walk

# Splits on "." that are not a walk of a dotted key path, or not yet moved to server.schema.paths.
_ALLOWED_SPLITS = {
    "server/schema/paths.py": "the one walk (split_path)",
    "server/studies/reproduce/differences.py": "counts the decimals of a number written as text, not a key path",
    "server/schema/store.py": "splits file names (a .yaml suffix, a device name, a temporary file's parts), not key paths",
}


def _dot_splits(source: str) -> list[int]:
    """Lines of ``x.split(".")``, ``x.rsplit(".", ...)`` and ``x.partition(".")`` calls."""
    lines = []
    for node in ast.walk(ast.parse(source)):
        if (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Attribute)
            and node.func.attr in ("split", "rsplit", "partition", "rpartition")
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and node.args[0].value == "."
        ):
            lines.append(node.lineno)
    return lines


def test_one_dotted_path_walk():
    found = {}
    for f in _schema_sources():
        rel = f.relative_to(ROOT).as_posix()
        lines = _dot_splits(f.read_text(encoding="utf-8"))
        if lines and rel not in _ALLOWED_SPLITS:
            found[rel] = lines
    assert found == {}, f"split a dotted key path with server.schema.paths instead: {found}"
    assert _dot_splits("a.b.split('.')\nx.rsplit('.', 1)\ny.split(',')") == [1, 2]


def test_path_helpers():
    p = S.load_preset("iiwa14_paper")
    assert S.read_path(p, "simulation.noise.q_std") == p.simulation.noise.q_std
    assert S.read_path(p.model_dump(), "trigger.alpha") == p.trigger.alpha
    assert S.nested_body("simulation.noise.q_std", 0.1) == {"simulation": {"noise": {"q_std": 0.1}}}
    data: dict[str, Any] = {}
    S.set_path(data, "simulation.noise.q_std", 0.1)
    assert data == {"simulation": {"noise": {"q_std": 0.1}}}
    with pytest.raises(S.PathError, match="unknown key; valid keys here"):
        S.set_path(data, "simulation.nois.q_std", 0.1)
    with pytest.raises(KeyError):
        S.field_meta("controller.rhoo")
    assert S.field_choices("trigger.mode") == S.field_meta("trigger.mode").choices == ("petc", "cetc", "time")
    assert S.field_choices("trigger.alpha") == ()


def test_the_ui_controls_use_the_schemas_helpers():
    import ui._controls as C

    assert C.FieldMeta is S.FieldMeta and C.field_meta is S.field_meta and C.read_path is S.read_path
    assert C.nested_body is S.nested_body and C.field_choices is S.field_choices


# --------------------------------------------------------------------------
# One preset-name rule, one limit-box rule


def test_one_preset_name_rule():
    from server.schema.fields import NAME_CHAR, NAME_START, PRESET_NAME_PATTERN

    name_pattern = S.Preset.model_json_schema()["properties"]["name"]["pattern"]
    assert name_pattern == f"^{PRESET_NAME_PATTERN}$"
    assert PRESET_NAME_PATTERN.startswith(NAME_START + NAME_CHAR) and NAME_PATTERN.startswith(NAME_START + NAME_CHAR)


def test_one_limit_box_rule():
    empty, below, above = box_faults([0.0, 1.0, 2.0], [1.0, 1.0, 3.0], [0.5, 1.0, 3.5])
    assert empty.tolist() == [False, True, False]
    assert below.tolist() == [False, False, False] and above.tolist() == [False, False, True]
    assert box_faults([0.0], [1.0])[1].tolist() == [False]
    # the schema's check and the controller's refuse the same box
    data = S.load_preset("iiwa14_paper").model_dump(mode="json")
    data["limits"]["q_lo"][2] = data["limits"]["q_hi"][2]
    with pytest.raises(S.PresetError, match=r"limits\.q_lo\[2\] = .*: must be < limits\.q_hi\[2\]"):
        S.preset_from_dict(data)
    from controller.params import Limits, ParamError

    lim = S.load_preset("iiwa14_paper").limits
    with pytest.raises(ParamError, match=r"limits\.q_lo\[2\]"):
        Limits(**{**lim.model_dump(), "q_lo": data["limits"]["q_lo"]})


def test_problem_lines_come_from_pydantic_error_details():
    data = S.load_preset("iiwa14_paper").model_dump(mode="json")
    data["trigger"]["alpha"] = 1.5
    data["controller"]["rhoo"] = 1
    data["reference"]["kind"] = "nope"
    with pytest.raises(S.PresetError) as e:
        S.preset_from_dict(data)
    assert set(e.value.problems) == {
        "trigger.alpha = 1.5: must be < 1; allowed: (0, 1)",
        "controller.rhoo: unknown key; valid keys here: K, rho, omega, gamma1, gamma2, T; did you mean rho?",
        "reference.kind = 'nope': unknown kind; allowed: tricuspid, minjerk, hold, sine",
    }


def test_preset_error_one():
    e = S.PresetError.one("x: bad", source="y")
    assert (str(e), e.problems, e.source) == ("x: bad", ["x: bad"], "y")


def test_sections_and_the_controllers_dataclasses_have_the_same_fields():
    # Preset.to_params fills each dataclass from the section of the same field names: a gain added to both needs no other edit.
    import dataclasses

    from controller.params import LawParams, Limits, TriggerParams

    for cls, section in ((LawParams, S.ControllerSection), (TriggerParams, S.TriggerSection), (Limits, S.LimitsSection)):
        assert [f.name for f in dataclasses.fields(cls) if f.init] == list(section.model_fields), cls.__name__
    p = S.load_preset("iiwa14_paper").to_params()
    assert p.law.rho == S.load_preset("iiwa14_paper").controller.rho and p.law.K.shape == (7,)


def test_the_yaml_export_is_in_schema_field_order():
    import yaml

    p = S.load_preset("fr3_paper_h2_payload")
    d = yaml.safe_load(p.to_yaml())
    assert list(d) == list(S.Preset.model_fields)
    for section in ("plant", "controller", "trigger", "limits", "simulation"):
        assert list(d[section]) == list(type(getattr(p, section)).model_fields), section
    assert S.preset_from_yaml(p.to_yaml()) == p
