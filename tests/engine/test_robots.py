"""The committed MJCF models against the published robot facts.

The expected values are read straight from the facts YAML here (not through
``server.engine.robots``), so a slip in the writer's parsing cannot hide itself.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import yaml

from server.engine import robots

FACT_FILES = [pytest.param(robots.FACTS_PATH, id="project")]
"""The project's facts file is the source of truth; nothing outside the repository is read."""

TORQUE_LIMIT = {
    "iiwa14": [320, 320, 176, 176, 110, 40, 40],
    "iiwa14_authors": [320, 320, 176, 176, 110, 40, 40],
    "fr3": [87, 87, 87, 87, 12, 12, 12],
}
"""[N m] The manufacturers' published torque limits, typed here independently of the facts file."""


def _unit(q) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    return q / np.linalg.norm(q)


def _expected(name: str, raw: dict) -> dict:
    """Per-link expectations from a raw facts dict."""
    kin = raw["fr3" if name == "fr3" else "iiwa14"]
    own = raw[name]
    links = []
    for i, lk in enumerate(kin["links"]):
        e = dict(lk)
        if name == "iiwa14_authors":
            ak = own["links"][i]
            assert ak["name"] == lk["name"]
            e.update(mass=ak["mass"], com=ak["com"], diaginertia=ak["diaginertia"], inertial_quat=[1, 0, 0, 0])
        links.append(e)
    n = len(links)
    site = own.get("attachment_site") or own["ee_frame"]
    return {
        "links": links,
        "base": kin["base_body"],
        "damping": own.get("joint_damping", [0] * n),
        "armature": own.get("joint_armature", [0] * n),
        "frictionloss": own.get("joint_frictionloss", [0] * n),
        "torque_limit": own["torque_limit"],
        "home": kin["home_qpos"],
        "site": site,
    }


@pytest.fixture(scope="module", params=robots.MODELS)
def compiled(request):
    name = request.param
    return name, mujoco.MjModel.from_xml_path(str(robots.model_path(name)))


@pytest.mark.parametrize("facts_path", FACT_FILES)
def test_model_equals_facts(compiled, facts_path):
    name, m = compiled
    with open(facts_path, encoding="utf-8") as f:
        raw = yaml.safe_load(f)
    e = _expected(name, raw)
    assert m.njnt == m.nq == m.nv == m.nu == len(e["links"]) == 7
    for i, lk in enumerate(e["links"]):
        b = m.body(lk["name"])
        j = m.joint(lk["joint"])
        assert m.body(int(b.parentid[0])).name == lk["parent"]
        np.testing.assert_allclose(b.pos, lk["parent_pos"], rtol=0, atol=1e-15)
        np.testing.assert_allclose(b.quat, _unit(lk["parent_quat"]), rtol=0, atol=1e-15)
        assert b.mass[0] == pytest.approx(lk["mass"], rel=1e-15)
        np.testing.assert_allclose(b.ipos, lk["com"], rtol=0, atol=1e-15)
        np.testing.assert_allclose(b.iquat, _unit(lk["inertial_quat"]), rtol=0, atol=1e-15)
        np.testing.assert_allclose(b.inertia, lk["diaginertia"], rtol=1e-15, atol=0)
        # Joint i is the only joint of link i, a limited hinge at the link origin.
        assert j.id == i and int(j.bodyid[0]) == b.id and j.type[0] == mujoco.mjtJoint.mjJNT_HINGE
        np.testing.assert_array_equal(j.pos, 0)
        np.testing.assert_allclose(j.axis, lk["joint_axis"], rtol=0, atol=1e-15)
        np.testing.assert_allclose(j.range, lk["joint_range"], rtol=0, atol=1e-15)
        assert j.limited[0] == 1
    np.testing.assert_allclose(m.dof_damping, e["damping"], rtol=0, atol=1e-15)
    np.testing.assert_allclose(m.dof_armature, e["armature"], rtol=0, atol=1e-15)
    np.testing.assert_allclose(m.dof_frictionloss, e["frictionloss"], rtol=0, atol=1e-15)
    np.testing.assert_allclose(m.actuator_ctrlrange[:, 1], e["torque_limit"], rtol=0, atol=0)
    np.testing.assert_allclose(m.key("home").qpos, e["home"], rtol=0, atol=1e-15)
    ee = m.site("ee")
    assert m.body(int(ee.bodyid[0])).name == e["site"]["link"]
    np.testing.assert_allclose(ee.pos, e["site"]["pos"], rtol=0, atol=1e-15)
    # Fixed base: no joint, welded to the world; its mass as given (FR3: none, a massless placeholder).
    base = m.body(e["base"]["name"])
    assert base.jntnum[0] == 0 and base.parentid[0] == 0 and base.weldid[0] == 0
    assert base.mass[0] == pytest.approx(e["base"].get("mass", 0.0), rel=1e-15)
    if "total_moving_mass" in raw[name]:
        assert m.body_mass[m.body_weldid != 0].sum() == pytest.approx(raw[name]["total_moving_mass"], rel=1e-12)


def test_actuators_and_options(compiled):
    name, m = compiled
    lim = np.array(TORQUE_LIMIT[name], dtype=float)
    names = tuple(m.joint(i).name for i in range(m.njnt))
    assert names == tuple(f"{'fr3_' if name == 'fr3' else ''}joint{i}" for i in range(1, 8))
    assert tuple(m.actuator(i).name for i in range(m.nu)) == names
    np.testing.assert_array_equal(m.actuator_trntype, mujoco.mjtTrn.mjTRN_JOINT)
    np.testing.assert_array_equal(m.actuator_trnid[:, 0], np.arange(7))
    np.testing.assert_array_equal(m.actuator_gear[:, 0], 1.0)
    np.testing.assert_array_equal(m.actuator_gainprm[:, 0], 1.0)  # motor: force = gear * ctrl
    np.testing.assert_array_equal(m.actuator_biasprm, 0.0)
    np.testing.assert_array_equal(m.actuator_ctrllimited, 1)
    np.testing.assert_array_equal(m.actuator_ctrlrange, np.stack([-lim, lim], axis=1))
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert m.opt.timestep == (1e-3 if name == "fr3" else 1e-4)
    # Visual geometry only: no contacts, no gravity compensation by default.
    np.testing.assert_array_equal(m.geom_contype, 0)
    np.testing.assert_array_equal(m.geom_conaffinity, 0)
    np.testing.assert_array_equal(m.body_gravcomp, 0)
    assert m.ngeom > 7


def test_geoms_carry_no_mass():
    """The same file compiled with inertia from geoms would weigh more: the flag matters and is set."""
    xml = robots.mjcf("fr3")
    assert '<compiler angle="radian" inertiafromgeom="false" autolimits="true"/>' in xml
    m = mujoco.MjModel.from_xml_string(xml)
    heavy = mujoco.MjModel.from_xml_string(xml.replace('inertiafromgeom="false"', 'inertiafromgeom="true"'))
    assert heavy.body_mass.sum() > m.body_mass.sum() + 1.0


@pytest.mark.parametrize("name", robots.MODELS)
def test_committed_xml_equals_generator(name):
    assert robots.model_path(name).read_text(encoding="utf-8") == robots.mjcf(name), (
        f"server/engine/models/{name}.xml is stale: run `python -m server.engine.robots`"
    )


def test_writer_reads_the_project_facts():
    """The generator reads exactly the committed facts file, parsed as plain YAML."""
    with open(robots.FACTS_PATH, encoding="utf-8") as f:
        raw = yaml.safe_load(f)
    assert robots.load_facts() == raw
    assert set(robots.MODELS) <= set(raw)


def test_authors_set_shares_iiwa_kinematics():
    a = mujoco.MjModel.from_xml_path(str(robots.model_path("iiwa14_authors")))
    b = mujoco.MjModel.from_xml_path(str(robots.model_path("iiwa14")))
    for attr in ("body_pos", "body_quat", "body_ipos", "jnt_axis", "jnt_range"):
        np.testing.assert_array_equal(getattr(a, attr), getattr(b, attr))
    np.testing.assert_array_equal(a.body_iquat[2:], [[1, 0, 0, 0]] * 7)


def test_write_models_regenerates(tmp_path):
    paths = robots.write_models(tmp_path)
    assert [p.name for p in paths] == [f"{n}.xml" for n in robots.MODELS]
    for p in paths:
        assert p.read_text(encoding="utf-8") == robots.model_path(p.stem).read_text(encoding="utf-8")


def test_unknown_model_lists_valid_names():
    with pytest.raises(ValueError, match="iiwa14, iiwa14_authors, fr3"):
        robots.mjcf("ur5e")
