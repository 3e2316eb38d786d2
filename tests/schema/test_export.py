"""A preset as a ROS 2 parameter file or a Python dict literal, and back (server.schema.export)."""

from __future__ import annotations

import copy
import typing

import pytest
import yaml

from server.schema import Preset, PresetError, iter_fields, list_presets, load_preset
from server.schema.export import (
    from_python,
    from_ros2,
    node_name_problem,
    python_data,
    ros2_data,
    ros2_text,
    to_python,
    to_ros2,
)
from server.schema.paths import leaf_values, sub_schema

SHIPPED = [name for name, _ in list_presets()]


def _non_null_leaves(preset: Preset) -> dict[str, object]:
    return {k: v for k, v in leaf_values(preset.resolved()).items() if v is not None}


@pytest.mark.parametrize("name", SHIPPED)
def test_ros2_round_trip_of_every_shipped_preset(name, tmp_path):
    preset = load_preset(name)
    text = ros2_text(preset, "petc_controller")
    assert from_ros2(yaml.safe_load(text)).resolved() == preset.resolved()
    path = tmp_path / "exported.yaml"
    path.write_text(text, encoding="utf-8")
    assert load_preset(str(path)).resolved() == preset.resolved()  # what petc simulate --preset FILE reads


@pytest.mark.parametrize("name", SHIPPED)
def test_python_round_trip_of_every_shipped_preset(name, tmp_path):
    preset = load_preset(name)
    text = to_python(preset)
    assert from_python(text).resolved() == preset.resolved()
    path = tmp_path / "exported.py"
    path.write_text(text, encoding="utf-8")
    assert load_preset(str(path)).resolved() == preset.resolved()


def test_round_trip_of_overridden_settings():
    # per-joint scalars and nulls the shipped presets do not have
    sets = ["plant.damping=5", "plant.armature=[0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7]", "limits.eta=null", "simulation.seed=7"]
    preset = load_preset("iiwa14_sine", sets)
    back = from_ros2(yaml.safe_load(ros2_text(preset)))
    assert back.resolved() == preset.resolved()
    assert back.plant.damping == (5.0,) * 7 and back.simulation.seed == 7
    assert from_python(to_python(preset)).resolved() == preset.resolved()


@pytest.mark.parametrize("name", SHIPPED)
def test_ros2_file_is_what_ros2_param_load_reads(name):
    """node -> ros__parameters -> flat dotted names to scalars or lists of scalars of one type (doubles)."""
    preset = load_preset(name)
    doc = yaml.safe_load(ros2_text(preset, "my_node"))
    assert list(doc) == ["my_node"] and list(doc["my_node"]) == ["ros__parameters"]
    params = doc["my_node"]["ros__parameters"]
    assert set(params) == set(_non_null_leaves(preset))
    for key, v in params.items():
        assert isinstance(key, str) and all(part.isidentifier() for part in key.split(".")), key
        if isinstance(v, list):
            assert v and all(type(x) is float for x in v), (key, v)  # never ints: ROS 2 parameters are typed
        else:
            assert isinstance(v, (str, bool, int, float)), (key, v)
    for key, v in params.items():  # older ros2param types a value by yaml.safe_load(str(value)): the same type back,
        if "e" in str(v) and not isinstance(v, str):  # except for a number Python prints with an exponent
            continue  # (1e-05: PyYAML reads a string; the module docstring says it, rcl's parser reads a double)
        again = yaml.safe_load(str(v))
        if isinstance(v, str):
            assert not isinstance(again, (bool, int, float, list)), (key, v)  # else it falls back to a string
        elif isinstance(v, list):
            assert again == v and all(type(x) is float for x in again), (key, v)
        else:
            assert again == v and type(again) is type(v), (key, v)
    for m in iter_fields():  # every gain of the law, the trigger and the limits is there
        if m.path.split(".")[0] in ("controller", "trigger", "limits"):
            assert m.path in params, m.path


def test_a_table_is_one_list_row_after_row():
    preset = load_preset("fr3_paper_h1")
    params = to_ros2(preset)["petc_controller"]["ros__parameters"]
    rows = preset.reference.waypoints
    assert params["reference.waypoints"] == [float(x) for row in rows for x in row]
    assert "plant.damping" not in params and "baseline" not in params  # nulls are left out


def test_parameters_nested_under_ros_parameters_read_alike():
    preset = load_preset("fr3_paper_h2")
    flat = to_ros2(preset, "n")["n"]["ros__parameters"]
    nested: dict = {}
    for key, v in flat.items():
        *head, last = key.split(".")
        node = nested
        for k in head:
            node = node.setdefault(k, {})
        node[last] = v
    assert from_ros2({"n": {"ros__parameters": nested}}).resolved() == preset.resolved()


@pytest.mark.parametrize("node", ["/**", "/arm/petc_controller"])
def test_a_wildcard_or_namespaced_node_reads_alike(node):
    preset = load_preset("iiwa14_hold")
    params = to_ros2(preset)["petc_controller"]["ros__parameters"]
    assert from_ros2({node: {"ros__parameters": params}}).resolved() == preset.resolved()


def test_every_nullable_field_defaults_to_null():
    """What lets a null be left out of a ROS 2 file: reading it back gives the default, null."""

    def walk(cls, prefix):
        for name, fi in cls.model_fields.items():
            sub = sub_schema(fi.annotation)
            members = sub.values() if isinstance(sub, dict) else [sub] if isinstance(sub, type) else []
            for m in members:
                yield from walk(m, f"{prefix}{name}.")
            if "None" in str(fi.annotation) or type(None) in typing.get_args(fi.annotation):
                yield f"{prefix}{name}", fi

    nullable = list(walk(Preset, ""))
    assert {"plant.damping", "paper", "baseline", "limits.eta"} <= {p for p, _ in nullable}
    for path, fi in nullable:
        assert not fi.is_required() and fi.default is None, path


def _ros2(**changes):
    params = dict(to_ros2(load_preset("fr3_paper_h1"))["petc_controller"]["ros__parameters"])
    for k, v in changes.items():
        k = k.replace("__", ".")
        if v is None:
            params.pop(k)
        else:
            params[k] = v
    return {"petc_controller": {"ros__parameters": params}}


def test_unknown_parameter_names_the_file_and_the_parameter():
    with pytest.raises(PresetError) as e:
        from_ros2(_ros2(controller__omegaa=5.0, trigger__gain=1.0), source="gains.yaml")
    msg = str(e.value)
    assert msg.startswith("gains.yaml: invalid preset (2 problems)")
    assert "parameter controller.omegaa: unknown key" in msg and "did you mean omega?" in msg
    assert "parameter trigger.gain: unknown key" in msg


def test_wrong_type_names_the_parameter():
    with pytest.raises(PresetError) as e:
        from_ros2(_ros2(controller__omega="fast"), source="gains.yaml")
    assert str(e.value).startswith("gains.yaml: invalid preset")
    assert "controller.omega = 'fast': must be a number" in str(e.value)
    with pytest.raises(PresetError, match=r"controller\.K"):
        from_ros2(_ros2(controller__K=[1.0, 2.0]), source="gains.yaml")


def test_a_table_that_does_not_cut_into_rows():
    with pytest.raises(PresetError, match=r"reference\.waypoints = .*20 values do not make rows of 7"):
        from_ros2(_ros2(reference__waypoints=[0.0] * 20), source="gains.yaml")
    with pytest.raises(PresetError, match=r"limits\.q_lo \(the joint count\) must be given"):
        from_ros2(_ros2(limits__q_lo=None), source="gains.yaml")


@pytest.mark.parametrize(
    ("doc", "fragment"),
    [
        ({"a": {"ros__parameters": {}}, "b": {"ros__parameters": {}}}, "one node's parameters, got 2 top-level keys"),
        ({"a": {"ros__parameters": {}, "other": 1}}, "expected only ros__parameters"),
        ({"a": {"ros__parameters": [1, 2]}}, "must be a mapping of parameter names"),
    ],
)
def test_not_one_nodes_parameters(doc, fragment):
    with pytest.raises(PresetError, match=fragment):
        ros2_data(doc, "x.yaml")


def test_a_file_of_two_nodes_is_refused_by_the_loader(tmp_path):
    params = to_ros2(load_preset("iiwa14_hold"))["petc_controller"]["ros__parameters"]
    path = tmp_path / "two.yaml"
    path.write_text(
        yaml.safe_dump({"a": {"ros__parameters": params}, "b": {"ros__parameters": copy.deepcopy(params)}}), encoding="utf-8"
    )
    with pytest.raises(PresetError, match=r"two\.yaml: a ROS 2 parameter file of a preset holds one node's parameters"):
        load_preset(str(path))


def test_a_ros2_file_with_overrides(tmp_path):
    path = tmp_path / "gains.yaml"
    path.write_text(ros2_text(load_preset("fr3_paper_h1")), encoding="utf-8")
    assert load_preset(str(path), ["trigger.alpha=0.05"]).trigger.alpha == 0.05
    assert load_preset(str(path)).trigger.alpha == 0.03


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("{'name': __import__('os').getcwd()}", "not a Python literal"),
        ("{'name': 'x',", "not valid Python"),
        ("[1, 2]", "must be a mapping of sections"),
        ("[" * 300 + "]" * 300, "not valid Python"),
    ],
)
def test_python_bad_input(text, fragment, tmp_path):
    path = tmp_path / "gains.py"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(PresetError, match=fragment) as e:
        load_preset(str(path))
    assert str(path) in str(e.value)


def test_python_literal_is_not_executed(tmp_path):
    marker = tmp_path / "ran"
    with pytest.raises(PresetError):
        python_data(f"{{'name': open({str(marker)!r}, 'w').close()}}", "x.py")
    assert not marker.exists()


@pytest.mark.parametrize(
    ("node", "fragment"),
    [
        ("", "cannot be empty"),
        ("9lives", "starts with a digit"),
        ("petc-controller", "other than a letter, digit or underscore"),
        ("ns/node", "other than a letter, digit or underscore"),
        ("a" * 256, "has 256 characters"),
    ],
)
def test_bad_node_names(node, fragment):
    assert fragment in node_name_problem(node)
    with pytest.raises(ValueError, match=fragment):
        to_ros2(load_preset("fr3_paper_h1"), node)


@pytest.mark.parametrize("node", ["petc_controller", "_private", "Arm2", "a" * 255])
def test_good_node_names(node):
    assert node_name_problem(node) is None
    assert list(to_ros2(load_preset("fr3_paper_h1"), node)) == [node]
