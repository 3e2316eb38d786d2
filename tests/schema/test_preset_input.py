"""Hostile preset input (server/schema/preset.py): every case is a one-line PresetError, fast and small.

Each refusal is checked for: the exception type (PresetError, nothing else),
a message fragment naming what is wrong and the limit, one line, under 2 s,
under 32 MB of Python allocations, and a shipped preset loading afterwards
(no loader state left behind).
"""

import os
import time
import tracemalloc

import pytest
import yaml

from server import schema as P

SHIPPED = "iiwa14_paper"
TIME_LIMIT_S = 2.0
MEMORY_LIMIT_B = 32 * 1024 * 1024


def _valid_text() -> str:
    return P.shipped_dir().joinpath(f"{SHIPPED}.yaml").read_text(encoding="utf-8")


def _valid_data() -> dict:
    return yaml.safe_load(_valid_text())


def _refused(call, *fragments: str, one_line: bool = True) -> str:
    """Run ``call``; it must raise a one-line PresetError holding every fragment, quickly and in little memory.

    Timed on its own in CPU time (wall time would count other processes on a
    busy machine; tracemalloc slows Python down several times), then run again
    under tracemalloc for the peak of Python allocations.
    """
    t0 = time.process_time()
    with pytest.raises(P.PresetError) as info:
        call()
    elapsed = time.process_time() - t0
    msg = str(info.value)
    assert elapsed < TIME_LIMIT_S, f"{elapsed:.2f} s: {msg}"
    tracemalloc.start()
    try:
        with pytest.raises(P.PresetError):
            call()
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < MEMORY_LIMIT_B, f"{peak / 1e6:.1f} MB: {msg}"
    if one_line:
        assert "\n" not in msg, msg
        assert info.value.problems == [msg]
    for f in fragments:
        assert f in msg, f"{f!r} not in {msg!r}"
    assert P.load_preset(SHIPPED).name == SHIPPED  # nothing left broken
    return msg


def _with(old: str, new: str) -> str:
    text = _valid_text()
    assert text.count(old) == 1, old
    return text.replace(old, new)


# --------------------------------------------------------------------------
# The limits themselves


def test_limits_are_exported_and_cover_the_shipped_presets():
    for name in ("MAX_YAML_BYTES", "MAX_DEPTH", "MAX_NODES", "preset_from_upload", "preset_from_file"):
        assert name in P.__all__
    for entry in P.shipped_dir().iterdir():
        if entry.name.endswith(".yaml"):
            assert 20 * len(entry.read_bytes()) < P.MAX_YAML_BYTES, entry.name


def test_shipped_preset_loads_through_every_entry_point(tmp_path):
    ref = P.load_preset(SHIPPED)
    raw = P.shipped_dir().joinpath(f"{SHIPPED}.yaml").read_bytes()
    assert P.preset_from_upload(raw, source="up.yaml") == ref
    assert P.preset_from_upload(b"\xef\xbb\xbf" + raw) == ref  # a UTF-8 byte-order mark is fine
    assert P.preset_from_upload(memoryview(raw)) == ref
    f = tmp_path / "p.yaml"
    f.write_bytes(raw)
    assert P.preset_from_file(f) == ref
    assert P.preset_from_file(f, overrides=["trigger.alpha=0.01"]).trigger.alpha == 0.01
    assert P.preset_from_dict(_valid_data()) == ref


# --------------------------------------------------------------------------
# Size


def test_text_over_the_limit_is_refused_before_parsing():
    text = "a" * (P.MAX_YAML_BYTES + 1)
    _refused(lambda: P.preset_from_yaml(text, source="big.yaml"), "big.yaml", "too large", str(P.MAX_YAML_BYTES))


def test_size_counts_utf8_bytes_not_characters():
    # Under the limit in characters, over it in bytes (2 bytes each).
    text = "description: " + "é" * (P.MAX_YAML_BYTES // 2)
    assert len(text) <= P.MAX_YAML_BYTES
    _refused(lambda: P.preset_from_yaml(text), "bytes of UTF-8", str(P.MAX_YAML_BYTES))


def test_a_preset_of_exactly_the_limit_loads():
    text = _valid_text()
    pad = P.MAX_YAML_BYTES - len(text.encode("utf-8")) - 2
    padded = text + "#" + "x" * pad + "\n"
    assert len(padded.encode("utf-8")) == P.MAX_YAML_BYTES
    assert P.preset_from_yaml(padded) == P.load_preset(SHIPPED)
    _refused(lambda: P.preset_from_yaml(padded + " "), "too large")


def test_huge_text_is_refused_without_being_read():
    text = "x" * (64 * 1024 * 1024)  # 64 MB: the check must not copy or encode it
    t0 = time.process_time()
    with pytest.raises(P.PresetError, match="too large"):
        P.preset_from_yaml(text)
    assert time.process_time() - t0 < 0.5


def test_upload_over_the_limit():
    data = b"#" * (P.MAX_YAML_BYTES + 1)
    _refused(lambda: P.preset_from_upload(data, source="up.yaml"), "up.yaml", "too large", str(P.MAX_YAML_BYTES))


def test_file_over_the_limit_is_not_read(tmp_path):
    f = tmp_path / "huge.yaml"
    with open(f, "wb") as fh:  # sparse: 4 GB claimed, nothing written
        fh.truncate(4 * 1024**3)
    _refused(lambda: P.preset_from_file(f), "huge.yaml", "too large", "4294967296 bytes", str(P.MAX_YAML_BYTES))
    _refused(lambda: P.load_preset(str(f)), "too large")


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="POSIX FIFOs")
def test_fifo_is_refused_without_blocking(tmp_path):
    f = tmp_path / "pipe.yaml"
    os.mkfifo(f)
    _refused(lambda: P.preset_from_file(f), "not a regular file")


def test_missing_file(tmp_path):
    _refused(lambda: P.preset_from_file(tmp_path / "nope.yaml"), "nope.yaml", "no such preset file")


def test_too_many_values_is_refused_while_parsing():
    # 128 KiB of "0," is 65 000 values: parsing it all would take ~1 s; the count stops it early.
    body = "0," * (P.MAX_YAML_BYTES // 2 - 10)
    text = f"K: [{body}0]"
    msg = _refused(lambda: P.preset_from_yaml(text), "MAX_NODES", str(P.MAX_NODES))
    assert msg.startswith("<yaml>:1:")


# --------------------------------------------------------------------------
# Depth


@pytest.mark.parametrize(
    "text",
    [
        "[" * 10_000 + "]" * 10_000,
        "{a: " * 10_000 + "1" + "}" * 10_000,
        "".join("  " * i + f"k{i}:\n" for i in range(200)) + "  " * 200 + "x: 1\n",
        "".join("  " * i + "-\n" for i in range(200)) + "  " * 200 + "1\n",
        "controller:\n  K: " + "[" * 10_000 + "1" + "]" * 10_000 + "\n",
    ],
    ids=["flow-lists-10000", "flow-maps-10000", "block-maps-200", "block-lists-200", "inside-a-field"],
)
def test_deep_yaml_is_refused(text):
    _refused(lambda: P.preset_from_yaml(text), "nested deeper than MAX_DEPTH", str(P.MAX_DEPTH))


def test_depth_limit_is_exact():
    # MAX_DEPTH levels parse (and then fail validation for another reason); one more is refused.
    at = "[" * P.MAX_DEPTH + "]" * P.MAX_DEPTH
    msg = _refused(lambda: P.preset_from_yaml(at), "must be a mapping")
    assert "nested" not in msg
    over = "[" * (P.MAX_DEPTH + 1) + "]" * (P.MAX_DEPTH + 1)
    _refused(lambda: P.preset_from_yaml(over), f"<yaml>:1:{P.MAX_DEPTH + 1}:", "nested deeper")


def _deep(levels: int, leaf=1, kind=dict):
    node = leaf
    for _ in range(levels):
        node = {"x": node} if kind is dict else [node]
    return node


@pytest.mark.parametrize("kind", [dict, list])
def test_deep_dict_body_is_refused(kind):
    data = _valid_data()
    data["plant"]["damping"] = _deep(10_000, kind=kind)
    _refused(lambda: P.preset_from_dict(data, source="<body>"), "<body>", "plant.damping", "MAX_DEPTH", str(P.MAX_DEPTH))
    _refused(lambda: P.preset_from_dict(_deep(10_000, kind=kind)), "nested deeper")


def test_self_referencing_body_is_refused():
    data = _valid_data()
    data["plant"]["loop"] = data["plant"]
    _refused(lambda: P.preset_from_dict(data), "nested deeper")


def test_huge_body_is_refused_without_walking_it():
    data = _valid_data()
    data["controller"]["K"] = [1.0] * 2_000_000
    _refused(lambda: P.preset_from_dict(data), "controller.K", "MAX_NODES", str(P.MAX_NODES))


def test_body_with_non_string_key():
    data = _valid_data()
    data["controller"][7] = 1.0
    _refused(lambda: P.preset_from_dict(data), "controller", "key 7 is not a string")


def test_body_with_a_huge_key():
    data = _valid_data()
    data["plant"]["k" * 1_000_000] = 1
    msg = _refused(lambda: P.preset_from_dict(data), "plant", "a key of 1000000 characters")
    assert len(msg) < 300


def test_body_with_a_huge_string():
    data = _valid_data()
    data["description"] = "x" * (P.MAX_YAML_BYTES + 1)
    _refused(lambda: P.preset_from_dict(data), "description", "string of")


def test_deep_override_value_is_refused():
    deep = "[" * 10_000 + "]" * 10_000
    _refused(lambda: P.apply_overrides(_valid_data(), [f"plant.damping={deep}"]), "plant.damping", "nested deeper")
    # load_preset reports override problems under its usual "invalid preset (1 problem):" head.
    _refused(lambda: P.load_preset(SHIPPED, [f"plant.damping={deep}"]), "nested deeper", one_line=False)


# --------------------------------------------------------------------------
# Anchors and aliases


BILLION_LAUGHS = "\n".join(
    [
        'a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]',
        *(f"{chr(98 + i)}: &{chr(98 + i)} [{','.join(['*' + chr(97 + i)] * 9)}]" for i in range(8)),
        "name: *i",
    ]
)


@pytest.mark.parametrize(
    "text, where",
    [
        (BILLION_LAUGHS, "<yaml>:1:4:"),
        # The bomb's expansion without its first anchor line (an undefined alias).
        ("\n".join(BILLION_LAUGHS.splitlines()[1:]), "<yaml>:1:4:"),
        ("base: &b {model: fr3}\nplant:\n  <<: *b\n", "<yaml>:1:7:"),
        ("plant: *p\n", "<yaml>:1:8:"),
    ],
    ids=["billion-laughs", "aliases-only", "merge-key", "undefined-alias"],
)
def test_anchors_and_aliases_are_refused(text, where):
    _refused(lambda: P.preset_from_yaml(text), where, "anchors or aliases")


def test_alias_in_an_override_is_refused():
    _refused(lambda: P.apply_overrides(_valid_data(), ["plant.damping=&a [1, *a]"]), "not valid YAML", "anchors or aliases")


def test_no_shipped_preset_uses_anchors_tags_or_aliases():
    for entry in P.shipped_dir().iterdir():
        if not entry.name.endswith(".yaml"):
            continue
        for event in yaml.parse(entry.read_text(encoding="utf-8"), Loader=yaml.SafeLoader):
            assert not isinstance(event, yaml.AliasEvent), entry.name
            assert getattr(event, "anchor", None) is None, entry.name
            assert getattr(event, "tag", None) in (None, "!"), entry.name


# --------------------------------------------------------------------------
# Tags


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("name: !!python/object/apply:os.system ['echo pwned']\n", "tag !!python/object/apply:os.system refused"),
        ("name: !!python/name:os.system\n", "tag !!python/name:os.system refused"),
        ("plant: !!python/object:types.SimpleNamespace {model: fr3}\n", "tag !!python/object:types.SimpleNamespace"),
        ("name: !!binary aGVsbG8=\n", "tag !!binary refused"),
        ("plant: !!set {a, b}\n", "tag !!set refused"),
        ("name: !!timestamp 2024-01-01\n", "tag !!timestamp refused"),
        ("name: !local x\n", "tag !local refused"),
        ("name: !<tag:example.com,2024:x> y\n", "tag tag:example.com,2024:x refused"),
    ],
)
def test_non_core_tags_are_refused_with_line_and_column(text, fragment):
    _refused(lambda: P.preset_from_yaml(text), "<yaml>:1:", fragment, "allowed explicit tags: !!bool")


def test_python_tag_is_not_executed(tmp_path):
    victim = tmp_path / "victim"
    victim.write_text("still here")
    text = f"name: !!python/object/apply:os.remove [{str(victim)!r}]\n"
    _refused(lambda: P.preset_from_yaml(text), "refused")
    _refused(lambda: P.preset_from_upload(text.encode()), "refused")
    assert victim.read_text() == "still here"


def test_core_tags_are_still_allowed():
    text = _with("  rho: 12.5 ", "  rho: !!float 12.5 ").replace("name: iiwa14_paper", "name: !!str iiwa14_paper")
    assert P.preset_from_yaml(text) == P.load_preset(SHIPPED)


# --------------------------------------------------------------------------
# Wrong types and malformed text


@pytest.mark.parametrize(
    "old, new, fragments",
    [
        ("  rho: 12.5 ", "  rho: twelve ", ["controller.rho = 'twelve'", "must be a number"]),
        ("  rho: 12.5 ", "  rho: true ", ["controller.rho = true", "not true/false"]),
        ("  rho: 12.5 ", "  rho: .nan ", ["controller.rho = nan", "finite"]),
        ("  rho: 12.5 ", "  rho: -.inf ", ["controller.rho = -inf", "finite"]),
        ("  rho: 12.5 ", '  rho: "nan" ', ["controller.rho = 'nan'", "not a string"]),  # strict numbers (issue 9)
        ("  rho: 12.5 ", '  rho: "12.5" ', ["controller.rho = '12.5'", "not a string"]),
        ("  rho: 12.5 ", "  rho: 1e999 ", ["controller.rho = inf", "finite"]),
        ("  rho: 12.5 ", "  rho: [12.5] ", ["controller.rho", "must be a number"]),
        ("  rho: 12.5 ", "  rho: {a: 1} ", ["controller.rho", "must be a number"]),
        ("  rho: 12.5 ", "  rho: null ", ["controller.rho = null"]),
        ("  mode: petc", "  mode: 7", ["trigger.mode = 7", "allowed: petc, cetc, time"]),
        ("name: iiwa14_paper", "name: [iiwa14_paper]", ["name", "must be a string"]),
        ("name: iiwa14_paper", "name: 2024-01-01", ["name", "must be a string"]),
        ("  K: [1600, 8000, 2200, 4000, 800, 1200, 128]", "  K: {a: 1}", ["controller.K", "must be a list"]),
        (
            "  K: [1600, 8000, 2200, 4000, 800, 1200, 128]",
            "  K: [1600, true, 2200, 4000, 800, 1200, 128]",
            ["controller.K[1] = true"],
        ),
    ],
)
def test_wrong_types(old, new, fragments):
    text = _with(old, new)
    with pytest.raises(P.PresetError) as info:
        P.preset_from_yaml(text)
    msg = str(info.value)
    for f in fragments:
        assert f in msg, f"{f!r} not in {msg!r}"
    assert P.load_preset(SHIPPED).name == SHIPPED


def test_section_given_as_a_list():
    text = _valid_text().replace("controller:\n", "controller: [1, 2]\nignored:\n", 1)
    with pytest.raises(P.PresetError, match=r"controller = \[1, 2\]: must be a mapping"):
        P.preset_from_yaml(text)


@pytest.mark.parametrize(
    "text, fragments",
    [
        ("5\n", ["a preset must be a mapping", "got 5"]),
        ("- a\n- b\n", ["a preset must be a mapping", "got ['a', 'b']"]),
        ("just a string\n", ["a preset must be a mapping"]),
        ("", ["is empty"]),
        ("# only a comment\n", ["is empty"]),
        ("1: x\n", ["<yaml>:1:1:", "the key 1 reads as a number, not a name"]),
        ("yes: x\n", ["the key yes reads as true/false"]),
        ("~: x\n", ["the key ~ reads as null"]),
        ("? [1, 2]\n: x\n", ["<yaml>:1:3:", "a list or mapping used as a key"]),
        ("name: a\nname: b\n", ["<yaml>:2:1:", "found the key 'name' twice"]),
        ("name: 2001-13-45\n", ["<yaml>:1:7:", "cannot read the value '2001-13-45'", "month must be in 1..12"]),
        ("seed: " + "9" * 5000 + "\n", ["<yaml>:1:7:", "a number written with 5000 characters", "at most 100"]),
        ("seed: 1" + ":0" * 30_000 + "\n", ["a number written with 60001 characters"]),
        ("a: 1\n---\nb: 2\n", ["<yaml>:2:1:", "expected a single document"]),
        ("name: 'unterminated\n", ["malformed YAML", "found unexpected end of stream"]),
        ("plant:\n\tmodel: fr3\n", ["<yaml>:2:1:", "malformed YAML"]),
        ("name: a\x00b\n", ["<yaml>:1:8:", "U+0000 is not allowed"]),
        ("name: \ud800\n", ["<yaml>:1:7:", "U+D800"]),
        (bytes(range(256)).decode("latin-1"), ["<yaml>:1:1:", "not YAML text", "binary file"]),
    ],
    ids=lambda v: repr(v)[:30] if isinstance(v, str) else None,
)
def test_malformed_or_wrongly_typed_yaml(text, fragments):
    _refused(lambda: P.preset_from_yaml(text), *fragments)


def test_bytes_are_refused_by_preset_from_yaml():
    raw = _valid_text().encode("utf-8")
    _refused(lambda: P.preset_from_yaml(raw), "got bytes", "preset_from_upload")
    _refused(lambda: P.preset_from_yaml(None), "expected YAML text (str), got NoneType")


@pytest.mark.parametrize(
    "data, fragments",
    [
        (b"name: caf\xe9\n", ["up.yaml:1:10:", "not UTF-8 text", "byte 0xe9 at offset 9"]),
        (b"a: 1\n\xff\xfe\n", ["up.yaml:2:1:", "byte 0xff"]),
        ("name: x\n".encode("utf-16"), ["UTF-16", "save the preset as UTF-8"]),
        ("name: x\n".encode("utf-16-be"), ["UTF-16"]),
        ("name: x\n".encode("utf-32-le"), ["UTF-32"]),
        (bytes(range(256)) * 64, ["up.yaml"]),
        (b"\x00\x00\x00\x00", ["up.yaml"]),
        (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR", ["up.yaml"]),
        (b"name: !!python/name:os.system\n", ["up.yaml:1:7:", "tag !!python/name:os.system refused"]),
        ("ok", ["expected the uploaded file's bytes, got str"]),
    ],
    ids=["latin1", "ff-fe-later", "utf16", "utf16be", "utf32le", "all-bytes", "zeros", "png", "python-tag", "str"],
)
def test_upload_bytes(data, fragments):
    _refused(lambda: P.preset_from_upload(data, source="up.yaml"), *fragments)


def test_non_utf8_file_is_a_preset_error(tmp_path):
    # Before: load_preset(path) let UnicodeDecodeError through.
    f = tmp_path / "latin1.yaml"
    f.write_bytes(_valid_text().encode("utf-8").replace(b"Paper case A", b"Caf\xe9 case A"))
    _refused(lambda: P.load_preset(str(f)), "latin1.yaml:", "not UTF-8 text", "byte 0xe9")


def test_wrong_types_in_a_dict_body():
    for top in (5, "x", None, [1, 2], 1.5, True):
        _refused(lambda: P.preset_from_dict(top, source="<body>"), "<body>", "a preset must be a mapping")  # noqa: B023
    data = _valid_data()
    data["trigger"]["alpha"] = float("nan")
    with pytest.raises(P.PresetError, match=r"trigger\.alpha = nan: must be finite"):
        P.preset_from_dict(data)


# Strict numbers, booleans and text (issue 9, finding 8): YAML, a PATCH body and a
# slider are one schema, and none of them turns a string into a number.


@pytest.mark.parametrize(
    "patch, fragment",
    [
        ({"trigger": {"alpha": "0.05"}}, "trigger.alpha = '0.05': must be a number, not a string"),
        ({"trigger": {"alpha": True}}, "trigger.alpha = true: must be a number, not true/false"),
        ({"controller": {"K": [1600, "8000", 2200, 4000, 800, 1200, 128]}}, "controller.K[1] = '8000'"),
        ({"initial": {"offset": "0.1"}}, "initial.offset = '0.1': must be a number"),
        ({"plant": {"damping": ["1"] * 7}}, "plant.damping[0] = '1': must be a number"),
        ({"plant": {"gravity_compensation": "yes"}}, "plant.gravity_compensation = 'yes': must be true or false"),
        ({"plant": {"gravity_compensation": 1}}, "plant.gravity_compensation = 1: must be true or false"),
        ({"simulation": {"seed": 3.0}}, "simulation.seed = 3.0: must be a whole number"),
        ({"simulation": {"seed": "3"}}, "simulation.seed = '3': must be a whole number, not a string"),
        ({"description": 5}, "description = 5: must be a string"),
        ({"description": "\ud800"}, "lone UTF-16 surrogate"),
        ({"paper": {"source": "Table \udfff"}}, "lone UTF-16 surrogate"),
        ({"baseline": {"kind": "wang2022", "c1": "2.0"}}, "baseline.c1 = '2.0'"),
        ({"baseline": {"kind": "wang2022", "c1": float("inf")}}, "must be finite"),
        ({"baseline": {"kind": "wang2022", "trigger": 1}}, "must be a string"),
    ],
)
def test_numbers_booleans_and_text_are_strict(patch, fragment):
    data = P.load_preset(SHIPPED).model_dump(mode="json")
    for section, value in patch.items():
        if isinstance(value, dict) and isinstance(data.get(section), dict) and "kind" not in value:
            data[section] = {**data[section], **value}
        else:
            data[section] = value
    msg = _refused(lambda: P.preset_from_dict(data), one_line=False)
    assert fragment in msg, msg
    msg.encode("utf-8")  # the message itself can be sent


def test_quoted_numbers_in_yaml_are_refused_and_plain_ones_still_load():
    text = _with("  rho: 12.5 ", '  rho: "12.5" ')
    _refused(lambda: P.preset_from_yaml(text), "controller.rho = '12.5'", "not a string", one_line=False)
    assert P.preset_from_yaml(_with("  rho: 12.5 ", "  rho: 12 ")).controller.rho == 12.0  # an int is a number


def test_an_unknown_baseline_kind_names_the_comparison_controllers():
    data = P.load_preset("iiwa14_hold").model_dump(mode="json")
    data["baseline"] = {"kind": "pid"}
    with pytest.raises(P.PresetError) as e:
        P.preset_from_dict(data)
    assert e.value.problems == ["baseline.kind = 'pid': unknown kind; allowed: wang2022, chen2023"]


def test_set_reaches_into_the_baseline_section():
    p = P.load_preset("iiwa14_wang2022", ["baseline.c1=2.5"])
    assert p.baseline is not None and p.baseline.c1 == 2.5
    with pytest.raises(P.PresetError, match=r"baseline\.k1: unknown key; valid keys here: kind, t0"):
        P.load_preset("iiwa14_wang2022", ["baseline.k1=1"])
