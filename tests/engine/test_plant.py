"""The plant: limits and clip count, disturbance, overrides, payload, FR3 gravity compensation.

pinocchio is the independent oracle for mass and gravity (same MJCF text).
"""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from server.engine import robots
from server.engine.plant import INTEGRATORS, MujocoPlant, PlantConfig

DT = {"iiwa14": 1e-4, "iiwa14_authors": 1e-4, "fr3": 1e-3}


def make(model: str = "iiwa14", **kw) -> MujocoPlant:
    return MujocoPlant(PlantConfig(model=model, dt=kw.pop("dt", DT[model]), **kw))


def random_q(plant: MujocoPlant, k: int, seed: int = 0) -> np.ndarray:
    lo, hi = plant.q_range.T
    return np.random.default_rng(seed).uniform(lo, hi, size=(k, plant.n))


def bias_at_rest(plant: MujocoPlant, q) -> np.ndarray:
    """[N m] MuJoCo's qfrc_bias at dq = 0 (= G(q) of everything, payload included)."""
    d = mujoco.MjData(plant.model)
    d.qpos[:] = q
    mujoco.mj_forward(plant.model, d)
    return d.qfrc_bias.copy()


def pin_model(plant: MujocoPlant, tmp_path) -> pin.Model:
    path = tmp_path / f"{plant.config.model}.xml"
    path.write_text(plant.xml, encoding="utf-8")
    return pin.buildModelFromMJCF(str(path))


# --- configuration errors ------------------------------------------------------------


def test_unknown_model_lists_valid_names():
    with pytest.raises(ValueError, match=r"'ur5e'.*iiwa14, iiwa14_authors, fr3"):
        PlantConfig(model="ur5e", dt=1e-3)


@pytest.mark.parametrize(
    "field, value",
    [("damping", [0.1] * 6), ("armature", [0.0] * 8), ("disturbance", [1.0] * 3), ("disturbance", 1.0)],
)
def test_wrong_vector_length_names_field_and_length(field, value):
    with pytest.raises(ValueError, match=rf"{field}.*7"):
        PlantConfig(model="fr3", dt=1e-3, **{field: value})


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"dt": 0.0}, "dt"),
        ({"dt": float("nan")}, "dt"),
        ({"integrator": "rk45"}, "euler, implicitfast, implicit, rk4"),
        ({"payload_kg": -1.0}, "payload_kg"),
        ({"damping": -0.1}, "damping"),
    ],
)
def test_bad_scalars(kw, match):
    with pytest.raises(ValueError, match=match):
        PlantConfig(model="iiwa14", **{"dt": 1e-4, **kw})


def test_reset_checks_shapes():
    p = make()
    with pytest.raises(ValueError, match=r"q0 .*\(7,\)"):
        p.reset(np.zeros(6), np.zeros(7))
    with pytest.raises(ValueError, match=r"dq0 .*\(7,\)"):
        p.reset(np.zeros(7), np.zeros((7, 1)))


# --- interface ---------------------------------------------------------------------------


@pytest.mark.parametrize("model", robots.MODELS)
def test_interface_and_reset(model):
    p = make(model)
    facts = robots.robot_facts(model)
    assert p.n == 7 and p.joint_names == facts.joint_names
    assert p.model.opt.timestep == DT[model]
    assert p.gravity_compensation is (model == "fr3")
    np.testing.assert_array_equal(p.torque_hi, facts.torque_limit)
    np.testing.assert_array_equal(p.torque_lo, -np.asarray(facts.torque_limit))
    np.testing.assert_array_equal(p.q_range, [lk.joint_range for lk in facts.links])
    np.testing.assert_array_equal(p.q, facts.home_qpos)  # starts at home, at rest
    q0 = p.q_home + 0.05
    p.step(np.full(7, 3.0))
    p.reset(q0, np.full(7, 0.1))
    assert p.time == 0.0 and p.clips == 0
    np.testing.assert_array_equal(p.data.ctrl, 0.0)
    np.testing.assert_array_equal(p.q, q0)
    np.testing.assert_array_equal(p.dq, 0.1)
    p.q[0] = 99.0  # a copy: the plant is untouched
    assert p.data.qpos[0] == q0[0]
    for _ in range(5):
        p.step(np.zeros(7))
    assert p.time == pytest.approx(5 * DT[model], rel=1e-12)


@pytest.mark.parametrize("name", INTEGRATORS)
def test_integrators(name):
    p = make("iiwa14", integrator=name)
    assert p.model.opt.integrator == getattr(mujoco.mjtIntegrator, f"mjINT_{name.upper()}")
    for _ in range(10):
        p.step(np.zeros(7))
    assert np.all(np.isfinite(p.q)) and not np.array_equal(p.q, p.q_home)  # it falls


def test_xml_is_what_was_compiled():
    p = make("fr3", payload_kg=0.3333333333, damping=1.0 / 3.0)
    m = mujoco.MjModel.from_xml_string(p.xml)
    for attr in (
        "body_pos",
        "body_quat",
        "body_ipos",
        "body_iquat",
        "body_mass",
        "body_inertia",
        "body_gravcomp",
        "dof_damping",
        "dof_armature",
        "dof_frictionloss",
        "jnt_range",
        "jnt_actfrcrange",
        "actuator_ctrlrange",
        "actuator_ctrllimited",
    ):
        np.testing.assert_array_equal(getattr(m, attr), getattr(p.model, attr), err_msg=attr)


# --- torque limits and the clip count --------------------------------------------------------


def test_small_commands_are_not_clipped():
    p = make("iiwa14")
    u = 0.1 * p.torque_hi
    for _ in range(20):
        p.step(u)
        np.testing.assert_array_equal(p.data.qfrc_actuator, u)
    assert p.clips == 0


def test_command_beyond_limit_is_clamped_and_counted():
    p = make("iiwa14")
    u = np.zeros(7)
    u[6] = 1.5 * p.torque_hi[6]
    u[2] = 2.0 * p.torque_lo[2]
    for k in range(3):
        p.step(u)
        assert p.clips == k + 1
    expected = np.zeros(7)
    expected[6], expected[2] = p.torque_hi[6], p.torque_lo[2]
    np.testing.assert_array_equal(p.data.actuator_force, expected)
    np.testing.assert_array_equal(p.data.qfrc_actuator, expected)
    p.step(np.zeros(7))
    assert p.clips == 3
    p.reset(p.q_home, np.zeros(7))
    assert p.clips == 0


def test_fr3_clamps_the_total_torque():
    """With gravity compensation the limit applies to u + G_arm(q), not to u alone."""
    p = make("fr3")
    g = p.gravity(p.q_home)
    j = int(np.argmax(np.abs(g[:4])))
    assert abs(g[j]) > 5.0
    lo, hi = p.torque_lo[j], p.torque_hi[j]

    # u alone beyond the limit, u + g inside: not clipped, applied as is.
    u = np.zeros(7)
    u[j] = (hi if g[j] < 0 else lo) - 0.5 * g[j]
    assert not lo <= u[j] <= hi
    p.step(u)
    np.testing.assert_allclose(p.data.qfrc_gravcomp, g, rtol=0, atol=1e-12)  # start-of-step G
    np.testing.assert_allclose(p.data.qfrc_actuator, u + g, rtol=0, atol=1e-12)
    assert p.clips == 0

    # u inside the limit, u + g beyond it: clamped at the limit and counted.
    p.reset(p.q_home, np.zeros(7))
    u = np.zeros(7)
    u[j] = (hi if g[j] > 0 else lo) - 0.5 * g[j]
    assert lo <= u[j] <= hi
    p.step(u)
    tau = u + p.data.qfrc_gravcomp
    assert not lo <= tau[j] <= hi
    np.testing.assert_allclose(p.data.qfrc_actuator, np.clip(tau, p.torque_lo, p.torque_hi), rtol=0, atol=1e-12)
    assert p.clips == 1


# --- disturbance -----------------------------------------------------------------------------


@pytest.mark.parametrize("model", ["iiwa14", "iiwa14_authors"])
def test_disturbance_enters_as_minus_d(model):
    d = np.array([3.0, -2.0, 1.5, -1.0, 0.5, -0.25, 0.1])
    p = make(model, disturbance=d)
    p.model.opt.gravity[:] = 0.0
    q = p.q_home + np.array([0.1, -0.2, 0.3, 0.2, -0.1, 0.4, 0.2])
    p.reset(q, np.zeros(7))  # u = 0 at rest
    np.testing.assert_array_equal(p.data.qfrc_applied, -d)
    M = np.empty((7, 7))
    mujoco.mj_fullM(p.model, p.data, M)  # MuJoCo 4 signature
    np.testing.assert_allclose(p.data.qacc, np.linalg.solve(M, -d), rtol=1e-10, atol=1e-12)
    x = np.empty((1, 7))
    mujoco.mj_solveM(p.model, p.data, x, -d[None, :])
    np.testing.assert_allclose(p.data.qacc, x[0], rtol=1e-10, atol=1e-12)
    p.step(np.zeros(7))
    np.testing.assert_array_equal(p.data.qfrc_applied, -d)  # it stays applied


# --- overrides and payload --------------------------------------------------------------------


def test_damping_and_armature_overrides():
    p = make("fr3", damping=2.0, armature=[0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7])
    np.testing.assert_array_equal(p.model.dof_damping, 2.0)
    np.testing.assert_array_equal(p.model.dof_armature, [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7])
    np.testing.assert_array_equal(p.model.dof_frictionloss, robots.robot_facts("fr3").frictionloss)
    q = make("iiwa14_authors", damping=[0.0] * 7, armature=0.05)
    np.testing.assert_array_equal(q.model.dof_damping, 0.0)
    np.testing.assert_array_equal(q.model.dof_armature, 0.05)
    np.testing.assert_array_equal(make("iiwa14_authors").model.dof_damping, 0.5)


@pytest.mark.parametrize("model", robots.MODELS)
def test_payload_adds_its_mass_at_the_flange(model):
    bare, loaded = make(model), make(model, payload_kg=1.7)
    assert mujoco.mj_getTotalmass(loaded.model) - mujoco.mj_getTotalmass(bare.model) == pytest.approx(1.7, abs=1e-12)
    b = loaded.model.body("payload")
    assert loaded.model.body(int(b.parentid[0])).name == robots.robot_facts(model).ee_link
    np.testing.assert_array_equal(b.pos, loaded.model.site("ee").pos)
    np.testing.assert_allclose(b.inertia, 0.4 * 1.7 * 0.04**2, rtol=1e-15)
    assert loaded.model.body_gravcomp[b.id] == 0
    # gravity() is the bare arm's G; MuJoCo's bias includes the payload.
    for q in random_q(loaded, 3):
        np.testing.assert_allclose(loaded.gravity(q), bias_at_rest(bare, q), rtol=0, atol=1e-12)
        assert np.abs(bias_at_rest(loaded, q) - loaded.gravity(q)).max() > 0.1


@pytest.mark.parametrize("model", ["iiwa14_authors", "fr3"])
@pytest.mark.parametrize("payload_kg", [0.0, 1.5])
def test_pinocchio_agrees_on_mass_and_gravity(model, payload_kg, tmp_path):
    p = make(model, payload_kg=payload_kg)
    pm = pin_model(p, tmp_path)
    pd = pm.createData()
    assert pm.nq == p.n and tuple(pm.names)[1:] == p.joint_names
    # pinocchio folds the fixed base into the universe and counts only what moves.
    moving = p.model.body_mass[p.model.body_weldid != 0].sum()
    assert pin.computeTotalMass(pm) == pytest.approx(moving, abs=1e-12)
    assert pin.computeTotalMass(pm) + pm.inertias[0].mass == pytest.approx(mujoco.mj_getTotalmass(p.model), abs=1e-12)
    np.testing.assert_allclose(pm.damping, p.model.dof_damping, rtol=0, atol=0)
    np.testing.assert_allclose(pm.armature, p.model.dof_armature, rtol=0, atol=0)
    np.testing.assert_allclose(pm.lowerPositionLimit, p.q_range[:, 0], rtol=0, atol=0)
    np.testing.assert_allclose(pm.upperPositionLimit, p.q_range[:, 1], rtol=0, atol=0)
    for q in random_q(p, 4, seed=7):
        np.testing.assert_allclose(pin.computeGeneralizedGravity(pm, pd, q), bias_at_rest(p, q), rtol=0, atol=1e-9)


# --- FR3 gravity compensation -------------------------------------------------------------------


def test_fr3_without_payload_stays_still():
    p = make("fr3")
    assert p.gravity_compensation
    np.testing.assert_array_equal(p.model.body_gravcomp[p.model.body_weldid != 0], 1.0)
    np.testing.assert_array_equal(p.model.jnt_actgravcomp, 1)
    np.testing.assert_array_equal(p.model.jnt_actfrclimited, 1)
    np.testing.assert_array_equal(p.model.jnt_actfrcrange, np.stack([p.torque_lo, p.torque_hi], axis=1))
    np.testing.assert_allclose(p.data.qacc, 0.0, atol=1e-9)
    np.testing.assert_allclose(p.data.qfrc_gravcomp, p.gravity(p.q_home), rtol=0, atol=1e-12)
    for _ in range(500):  # 0.5 s
        p.step(np.zeros(7))
    np.testing.assert_allclose(p.q, p.q_home, rtol=0, atol=1e-9)
    np.testing.assert_allclose(p.dq, 0.0, atol=1e-9)
    np.testing.assert_allclose(p.data.qacc, 0.0, atol=1e-9)
    assert p.clips == 0


def test_fr3_with_payload_sags():
    p = make("fr3", payload_kg=1.0)
    z0 = p.data.site("ee").xpos[2]
    for _ in range(200):  # 0.2 s
        p.step(np.zeros(7))
    assert np.abs(p.q - p.q_home).max() > 0.01
    assert p.data.site("ee").xpos[2] < z0 - 0.005  # it goes down
    # The payload's weight is not compensated: gravcomp stays the bare arm's G (at the start-of-step q).
    g = p.gravity(p.q)
    p.step(np.zeros(7))
    np.testing.assert_allclose(p.data.qfrc_gravcomp, g, rtol=0, atol=1e-12)


def test_iiwa_has_no_gravity_compensation_by_default_but_can():
    assert make("iiwa14").data.qfrc_gravcomp.any() == False  # noqa: E712
    p = make("iiwa14", gravity_compensation=True)
    for _ in range(100):
        p.step(np.zeros(7))
    np.testing.assert_allclose(p.q, p.q_home, rtol=0, atol=1e-9)
