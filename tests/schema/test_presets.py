"""Presets as validated data (server/schema/, presets/*.yaml). Fast: no MuJoCo.

The paper's numbers below are typed from the paper's case descriptions and its
Tables (tab:petc_iiwa14_comparison_steady_State_metrics,
Tab:petc_comparison_petc_metrics, tab:petc_monitoring_period,
tab:petc_trackingError), not read from the preset files.
"""

import copy
import dataclasses
import json
import math

import numpy as np
import pytest
import yaml

from controller.params import TRIGGER_MODES, LawParams, PetcParams, TriggerParams, field_range
from server import schema as P

SHIPPED = [
    "fr3_paper_h1",
    "fr3_paper_h1_payload",
    "fr3_paper_h2",
    "fr3_paper_h2_payload",
    "iiwa14_chen2023",
    "iiwa14_hold",
    "iiwa14_paper",
    "iiwa14_sine",
    "iiwa14_wang2022",
]
PAPER = ["iiwa14_paper", "fr3_paper_h1", "fr3_paper_h2", "fr3_paper_h1_payload", "fr3_paper_h2_payload"]


def _yaml_files() -> list[str]:
    return sorted(e.name for e in P.shipped_dir().iterdir() if e.name.endswith(".yaml"))


def _data(name: str = "iiwa14_paper") -> dict:
    return yaml.safe_load(P.shipped_dir().joinpath(f"{name}.yaml").read_text(encoding="utf-8"))


def _fails(data: dict, overrides=()) -> str:
    with pytest.raises(P.PresetError) as info:
        P.preset_from_dict(P.apply_overrides(data, overrides))
    msg = str(info.value)
    assert "errors.pydantic.dev" not in msg and "validation error" not in msg.lower(), msg
    return msg


# --------------------------------------------------------------------------
# Every shipped preset


def test_shipped_set():
    assert _yaml_files() == [f"{n}.yaml" for n in SHIPPED]
    listed = P.list_presets()
    assert [n for n, _ in listed] == SHIPPED
    assert all(d and "\n" not in d for _, d in listed)
    teaching = {n for n, d in listed if d.lower().startswith("teaching preset")}
    assert teaching == {"iiwa14_hold", "iiwa14_sine"}


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_preset_loads_and_round_trips(name, tmp_path):
    p = P.load_preset(name)
    assert p.name == name  # equals the file stem
    assert p.n == P.MODEL_DOF[p.plant.model] == 7

    params = p.to_params()
    assert isinstance(params, PetcParams)
    assert params.n == 7
    assert params.dt == p.simulation.dt

    text = p.to_yaml()
    assert P.preset_from_yaml(text) == p
    f = tmp_path / f"{name}.yaml"
    f.write_text(text, encoding="utf-8")
    assert P.load_preset(str(f)) == p

    r = p.resolved()
    assert json.loads(json.dumps(r)) == r
    assert P.preset_from_dict(r).resolved() == r
    assert isinstance(r["plant"]["gravity_compensation"], bool)
    assert len(r["initial"]["offset"]) == len(r["initial"]["dq"]) == len(r["disturbance"]["d"]) == 7
    assert r["limits"]["eta"] == pytest.approx(params.limits.eta)


@pytest.mark.parametrize("name", PAPER)
def test_paper_presets_say_what_is_ours(name):
    text = P.shipped_dir().joinpath(f"{name}.yaml").read_text(encoding="utf-8")
    assert "not in the paper: our choice" in text


# --------------------------------------------------------------------------
# The paper's numbers (the iiwa14 and FR3 cases)


def test_iiwa14_paper_numbers():
    p = P.load_preset("iiwa14_paper")
    assert p.plant.model == "iiwa14_authors"
    assert p.gravity_compensation is False
    c, t, lim = p.controller, p.trigger, p.limits
    assert c.K == (1600, 8000, 2200, 4000, 800, 1200, 128)
    assert (c.rho, c.omega, c.gamma1, c.gamma2, c.T) == (12.5, 25.0, 1.0, 0.4, 4.0)
    assert (t.mode, t.h, t.alpha, t.beta0) == ("petc", 0.0002, 0.0029, 0.0241)
    assert p.simulation.dt == 0.0001
    assert lim.q_hi == (2 * math.pi / 3,) * 7 and lim.q_lo == (-2 * math.pi / 3,) * 7
    assert lim.dq_hi == (math.pi / 3,) * 7 and lim.dq_lo == (-math.pi / 3,) * 7
    assert lim.u_hi == (100,) * 7 and lim.u_lo == (-100,) * 7
    assert p.disturbance.d == (0.02, 0.1, 0.1, 0.1, 0.02, 0.02, 0.002)
    assert p.reference.kind == "tricuspid"
    fig = p.paper
    assert (fig.transmission_pct, fig.iet_mean_s, fig.iet_min_s, fig.iet_max_s) == (6.20, 0.0016, 0.0002, 0.0098)
    assert fig.rmse_q_deg == (0.004, 0.026, 0.007, 0.029, 0.002, 0.002, 0.000)
    assert fig.rmse_dq_deg_s == (0.4, 0.4, 0.2, 0.4, 0.1, 0.8, 0.1)


# name: (h, payload, transmission %, mean IET, min IET, max IET, RMSE q [deg], RMSE dq [deg/s])
FR3 = {
    "fr3_paper_h1": (0.001, 0.0, 80.83, 0.0012, 0.001, 0.048,
                     (0.088, 0.062, 0.099, 0.080, 0.098, 0.105, 0.100),
                     (4.307, 2.171, 2.232, 2.876, 3.793, 1.643, 0.994)),
    "fr3_paper_h2": (0.002, 0.0, 46.18, 0.0022, 0.002, 0.06,
                     (0.095, 0.066, 0.103, 0.084, 0.098, 0.106, 0.097),
                     (4.844, 2.543, 2.577, 3.193, 4.137, 1.853, 1.251)),
    "fr3_paper_h1_payload": (0.001, 1.0, 75.88, 0.0013, 0.001, 0.064,
                             (0.088, 0.114, 0.106, 0.112, 0.130, 0.087, 0.099),
                             (4.468, 2.220, 2.546, 3.129, 4.052, 1.661, 1.269)),
    "fr3_paper_h2_payload": (0.002, 1.0, 45.74, 0.0022, 0.002, 0.11,
                             (0.094, 0.150, 0.109, 0.115, 0.120, 0.084, 0.097),
                             (4.854, 2.808, 2.887, 3.360, 4.534, 1.883, 2.111)),
}  # fmt: skip


@pytest.mark.parametrize("name", sorted(FR3))
def test_fr3_paper_numbers(name):
    h, payload, tr, mean, mn, mx, rmse_q, rmse_dq = FR3[name]
    p = P.load_preset(name)
    assert p.plant.model == "fr3"
    assert p.gravity_compensation is True
    assert p.plant.payload_kg == payload
    c, t, lim = p.controller, p.trigger, p.limits
    assert c.K == (340, 324, 128, 224, 196, 64, 64)
    assert (c.rho, c.omega, c.gamma1, c.gamma2, c.T) == (4.5, 5.0, 1.0, 0.4, 4.0)
    assert (t.mode, t.h, t.alpha, t.beta0) == ("petc", h, 0.03, 0.0241)
    assert p.simulation.dt == 0.001
    assert lim.q_hi == (2.094, 1.5708, 2.094, 0.0, 2.094, 3.14, 2.094)
    assert lim.q_lo == (-2.094, -1.5708, -2.094, -2.86, -2.094, 0.5236, -2.094)
    assert lim.dq_hi == (0.6,) * 7 and lim.dq_lo == (-0.6,) * 7
    assert lim.u_hi == (6,) * 7 and lim.u_lo == (-6,) * 7
    assert p.reference.kind == "minjerk"
    assert p.initial.offset == pytest.approx(math.radians(30))
    assert p.resolved()["initial"]["dq"] == [0.0] * 7
    fig = p.paper
    assert (fig.transmission_pct, fig.iet_mean_s, fig.iet_min_s, fig.iet_max_s) == (tr, mean, mn, mx)
    assert fig.rmse_q_deg == rmse_q
    assert fig.rmse_dq_deg_s == rmse_dq


# --------------------------------------------------------------------------
# Overrides


def test_overrides_scalar_list_nested():
    p = P.load_preset(
        "iiwa14_paper",
        [
            "trigger.alpha=0.01",
            "controller.K=[1,2,3,4,5,6,7]",
            "plant.damping=5",
            "simulation.noise.dq_std=0.02",
            "simulation.dt=5e-5",
        ],
    )
    assert p.trigger.alpha == 0.01
    assert p.controller.K == (1, 2, 3, 4, 5, 6, 7)
    assert p.plant.damping == 5.0
    assert p.resolved()["plant"]["damping"] == [5.0] * 7
    assert p.simulation.noise.dq_std == 0.02 and p.simulation.noise.q_std == 0.0
    assert p.simulation.dt == 5e-5


def test_override_creates_missing_section_and_is_pure():
    data = _data()
    del data["simulation"]["noise"]
    before = copy.deepcopy(data)
    out = P.apply_overrides(data, ["simulation.noise.q_std=0.001"])
    assert data == before
    assert out["simulation"]["noise"] == {"q_std": 0.001}
    assert P.preset_from_dict(out).simulation.noise.q_std == 0.001


def test_override_replaces_reference_section():
    p = P.load_preset("iiwa14_paper", ["reference={kind: hold, q: [0, 0.5, 0, -1.2, 0, 0.8, 0]}"])
    assert isinstance(p.reference, P.HoldReference)


@pytest.mark.parametrize(
    "override, expected",
    [
        ("controller.rhoo=1", ["controller.rhoo: unknown key", "valid keys here: K, rho, omega, gamma1, gamma2, T"]),
        ("simulation.noise.sigma=1", ["simulation.noise.sigma: unknown key", "q_std, dq_std"]),
        ("triger.h=0.001", ["triger: unknown key", "trigger"]),
        ("trigger.alpha.x=1", ["trigger.alpha is a value, not a section"]),
        ("trigger.alpha", ["expected key.path=value"]),
    ],
)
def test_override_unknown_key_path(override, expected):
    with pytest.raises(P.PresetError) as info:
        P.load_preset("iiwa14_paper", [override])
    for s in expected:
        assert s in str(info.value)


# --------------------------------------------------------------------------
# Errors that name the field and what is allowed


def _allowed(cls, name):
    return field_range(cls, name).describe()


@pytest.mark.parametrize(
    "override, expected",
    [
        ("trigger.alpha=1.5", ["trigger.alpha = 1.5: must be < 1", f"allowed: {_allowed(TriggerParams, 'alpha')}"]),
        ("trigger.beta0=0", ["trigger.beta0 = 0: must be > 0", f"allowed: {_allowed(TriggerParams, 'beta0')}"]),
        ("trigger.h=0.00015", ["trigger.h = 0.00015", "simulation.dt = 0.0001", "allowed: 0.0001, 0.0002, 0.0003"]),
        ("controller.rho=-1", ["controller.rho = -1: must be > 0", f"allowed: {_allowed(LawParams, 'rho')}"]),
        (
            "controller.K=[1600, 8000, 2200, 4000, 800, 1200]",
            ["controller.K = ", "has 6 entries, expected 7", _allowed(LawParams, "K")],
        ),
        ("controller.K=[1, 2, 3, -4, 5, 6, 7]", ["controller.K[3] = -4: must be > 0", _allowed(LawParams, "K")]),
        ("simulation.dt=0.5", ["simulation.dt = 0.5: must be <= 0.01", _allowed(PetcParams, "dt")]),
        ("trigger.mode=sometimes", ["trigger.mode = 'sometimes'", "petc, cetc, time"]),
        ("plant.model=ur5", ["plant.model = 'ur5'", "iiwa14, iiwa14_authors, fr3"]),
        ("controller.gamma2=true", ["controller.gamma2 = true: must be a number"]),
        ("limits.q_lo=[3, 0, 0, 0, 0, 0, 0]", ["limits.q_lo[0] = 3", "limits.q_hi[0]"]),
        ("reference.radius=0", ["reference.radius = 0: must be > 0", "(0, 0.3] m"]),
        ("reference.kind=spiral", ["reference.kind = 'spiral'", "tricuspid, minjerk, hold, sine"]),
        ("plant.damping=[1, 2, -3, 4, 5, 6, 7]", ["plant.damping[2] = -3: must be >= 0", "[0, 1000] N m s/rad"]),
        ("initial.offset=4", ["initial.offset = 4", "[-3.14159, 3.14159] rad"]),
    ],
)
def test_bad_value_names_field_and_range(override, expected):
    msg = _fails(_data(), [override])
    for s in expected:
        assert s in msg, (s, msg)


def test_reference_must_stay_inside_limits():
    data = _data("fr3_paper_h1")
    data["reference"]["waypoints"][1][3] = 0.2  # q_hi[3] = 0 on the FR3
    msg = _fails(data)
    assert "reference.waypoints[1][3] = 0.2: outside the joint limits" in msg
    assert "[-2.86, 0] rad" in msg

    msg = _fails(_data("fr3_paper_h1"), ["reference.durations=[6]"])
    assert "reference.durations" in msg and "for 3 waypoints" in msg

    msg = _fails(_data("iiwa14_hold"), ["reference.q=[0, 0.6, 0, -1.3, 0, 0.9, 2.5]"])
    assert "reference.q[6] = 2.5: outside the joint limits" in msg

    msg = _fails(_data("iiwa14_sine"), ["reference.amplitude=[0.05, 0.05, 0.05, 0.9, 0.05, 0.05, 0.05]"])
    assert "reference.amplitude[3] = 0.9" in msg and "leaves the joint limits" in msg


def test_unknown_top_level_key():
    data = _data()
    data["controler"] = {}
    msg = _fails(data)
    assert "controler: unknown key; valid keys here: name, description, plant, controller" in msg
    assert "did you mean controller?" in msg


def test_unknown_nested_key_and_missing_key(tmp_path):
    text = P.shipped_dir().joinpath("iiwa14_paper.yaml").read_text(encoding="utf-8")
    text = text.replace("  rho: 12.5", "  rhoo: 12.5")
    f = tmp_path / "typo.yaml"
    f.write_text(text, encoding="utf-8")
    with pytest.raises(P.PresetError) as info:
        P.load_preset(str(f))
    msg = str(info.value)
    assert str(f) in msg
    assert "controller.rhoo: unknown key; valid keys here: K, rho, omega, gamma1, gamma2, T" in msg
    assert "controller.rho: missing" in msg
    assert info.value.problems and all("\n" not in line for line in info.value.problems)


def test_malformed_yaml_names_file_line_column(tmp_path):
    f = tmp_path / "broken.yaml"
    f.write_text("name: broken\nplant:\n  model: [fr3\n  damping: 1\n", encoding="utf-8")
    with pytest.raises(P.PresetError) as info:
        P.load_preset(str(f))
    msg = str(info.value)
    assert "broken.yaml" in msg and "line 4" in msg and "column" in msg


def test_duplicate_yaml_key_is_an_error(tmp_path):
    f = tmp_path / "dup.yaml"
    f.write_text("name: a\nname: b\n", encoding="utf-8")
    with pytest.raises(P.PresetError, match="found the key 'name' twice"):
        P.load_preset(str(f))


def test_unknown_preset_name_lists_shipped():
    with pytest.raises(P.PresetError) as info:
        P.load_preset("iiwa_paper")
    msg = str(info.value)
    assert "unknown preset 'iiwa_paper'" in msg
    for name in SHIPPED:
        assert name in msg
    assert "did you mean iiwa14_paper?" in msg


def test_missing_file():
    with pytest.raises(P.PresetError, match="no such preset file"):
        P.load_preset("/nonexistent/preset.yaml")


# --------------------------------------------------------------------------
# The schema's ranges are controller.params' ranges


SECTION_KEY = {P.ControllerSection: "controller", P.TriggerSection: "trigger", P.SimulationSection: "simulation"}


def _schema_props(section: type) -> dict:
    return section.model_json_schema()["properties"]


def _check_range(prop: dict, rng) -> None:
    lo_key = "exclusiveMinimum" if rng.lo_open else "minimum"
    hi_key = "exclusiveMaximum" if rng.hi_open else "maximum"
    assert prop[lo_key] == rng.lo
    assert prop[hi_key] == rng.hi
    assert not {"exclusiveMinimum", "minimum"} - {lo_key} & prop.keys()
    assert not {"exclusiveMaximum", "maximum"} - {hi_key} & prop.keys()


@pytest.mark.parametrize(
    "cls, section, names",
    [
        (LawParams, P.ControllerSection, None),
        (TriggerParams, P.TriggerSection, None),
        (PetcParams, P.SimulationSection, ["dt"]),
    ],
)
def test_schema_ranges_equal_params_ranges(cls, section, names):
    props = _schema_props(section)
    fields = [f for f in dataclasses.fields(cls) if "range" in f.metadata and (names is None or f.name in names)]
    assert fields
    for f in fields:
        rng = f.metadata["range"]
        prop = props[f.name]
        _check_range(prop["items"] if prop.get("type") == "array" else prop, rng)
        assert prop["unit"] == rng.unit
        assert prop["range"] == {"lo": rng.lo, "hi": rng.hi, "lo_open": rng.lo_open, "hi_open": rng.hi_open}
        assert rng.doc in prop["description"]

        # and what pydantic enforces at the bounds
        base = P.load_preset("iiwa14_paper")
        data = getattr(base, SECTION_KEY[section]).model_dump()
        vector = prop.get("type") == "array"

        def ok(x: float) -> bool:
            d = dict(data, **{f.name: [x] * 7 if vector else x})
            try:
                section.model_validate(d)
                return True
            except Exception:
                return False

        assert ok(rng.lo) is (not rng.lo_open), f.name
        assert ok(rng.hi) is (not rng.hi_open), f.name
        assert not ok(np.nextafter(rng.lo, -np.inf)), f.name
        assert not ok(np.nextafter(rng.hi, np.inf)), f.name


def test_trigger_modes_from_params():
    enum = P.TriggerSection.model_json_schema()["properties"]["mode"]["enum"]
    assert tuple(enum) == TRIGGER_MODES


def test_json_schema_has_units_everywhere():
    schema = P.Preset.model_json_schema()
    for name, sub in schema["$defs"].items():
        for key, prop in sub.get("properties", {}).items():
            numeric = prop.get("type") in ("number", "integer") or (prop.get("items") or {}).get("type") == "number"
            numeric = numeric or any(a.get("type") == "number" for a in prop.get("anyOf", []))
            if numeric:
                assert "unit" in prop and "range" in prop and prop.get("description"), f"{name}.{key}"


def test_every_baseline_label_says_re_implemented_structure_reconstructed():
    from server.schema import COMPARISONS, label_of

    for kind, mod in COMPARISONS.items():
        assert "re-implemented, structure reconstructed" in mod.LABEL, kind
        assert label_of(P.load_preset(f"iiwa14_{kind}")) == mod.LABEL
    assert "re-implemented" not in label_of(P.load_preset("iiwa14_paper"))
