"""server.studies.model_constants: pinocchio vs MuJoCo on one MJCF, and the sampled constants of prope2-prope3."""

from __future__ import annotations

import math
import time

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from server.engine import robots
from server.engine.plant import MujocoPlant, plant_mjcf
from server.engine.simulation import plant_config
from server.schema import load_preset
from server.studies.model_constants import (
    ModelConstants,
    constants_from_xml,
    dynamics,
    estimate_constants,
    pin_model,
    reference_bounds,
    sample_box,
)

TOL = 1e-9  # absolute [kg m^2], [N m]; the engines agree to ~1e-13

# --------------------------------------------------------------------------
# One model, two engines
# --------------------------------------------------------------------------

# (case id, preset, overrides, payload in the model, gravity compensation expected)
CASES = [
    ("iiwa14_authors", "iiwa14_paper", [], True, False),
    ("iiwa14", "iiwa14_paper", ["plant.model=iiwa14"], True, False),
    ("fr3", "fr3_paper_h1", [], True, True),
    ("fr3_payload", "fr3_paper_h1_payload", [], True, True),
    ("fr3_payload_arm_only", "fr3_paper_h1_payload", [], False, True),
]


def _mj_state(mj, data, q, dq):
    data.qpos[:] = q
    data.qvel[:] = dq
    mujoco.mj_forward(mj, data)
    M = np.zeros((mj.nv, mj.nv))
    mujoco.mj_fullM(mj, data, M)
    return M


@pytest.mark.parametrize("case, preset_name, overrides, payload, gravcomp", CASES, ids=[c[0] for c in CASES])
def test_pinocchio_agrees_with_mujoco(case, preset_name, overrides, payload, gravcomp):
    preset = load_preset(preset_name, overrides)
    config = plant_config(preset)
    if payload:
        plant = MujocoPlant(config)
        xml, mj = plant.xml, plant.model  # the very model MuJoCo runs
    else:
        xml = plant_mjcf(config, payload=False)
        mj = mujoco.MjSpec.from_string(xml).compile()
    assert (config.payload_kg > 0 and payload) == ("payload" in [mj.body(i).name for i in range(mj.nbody)])
    model = pin_model(xml)
    data = pin.Data(model)
    assert model.nv == mj.nv == 7
    np.testing.assert_array_equal(model.armature, mj.dof_armature)
    np.testing.assert_array_equal(model.damping, mj.dof_damping)
    np.testing.assert_array_equal(model.gravity.linear, mj.opt.gravity)
    assert bool(np.any(mj.body_gravcomp > 0)) == gravcomp

    lim = preset.limits
    rng = np.random.default_rng(7)
    Q = sample_box(lim.q_lo, lim.q_hi, 50, rng)
    dQ = sample_box(lim.dq_lo, lim.dq_hi, 50, rng)
    md = mujoco.MjData(mj)
    for q, dq in zip(Q, dQ):
        M, C, G = dynamics(model, data, q, dq)
        # G: qfrc_bias at dq = 0; gravcomp (qfrc_gravcomp) does not enter qfrc_bias.
        _mj_state(mj, md, q, np.zeros(7))
        G_mj = md.qfrc_bias.copy()
        if gravcomp:
            assert np.linalg.norm(md.qfrc_gravcomp) > 1.0  # active, but elsewhere
        M_mj = _mj_state(mj, md, q, dq)
        Cdq_mj = md.qfrc_bias - G_mj
        np.testing.assert_allclose(M, M_mj, rtol=0, atol=TOL)
        np.testing.assert_array_equal(M, M.T)
        np.testing.assert_allclose(G, G_mj, rtol=0, atol=TOL)
        np.testing.assert_allclose(C @ dq, Cdq_mj, rtol=0, atol=TOL)
        # Damping is a passive force, not part of the bias: F = D dq.
        np.testing.assert_allclose(md.qfrc_damper, -mj.dof_damping * dq, rtol=0, atol=1e-12)


def test_fr3_gravcomp_is_the_arm_gravity_without_payload():
    """The FR3's compensation (qfrc_gravcomp) is G_arm(q): the payload body has gravcomp 0."""
    preset = load_preset("fr3_paper_h1_payload")
    config = plant_config(preset)
    plant = MujocoPlant(config)
    arm = pin_model(plant_mjcf(config, payload=False))
    full = pin_model(plant.xml)
    md = mujoco.MjData(plant.model)
    rng = np.random.default_rng(3)
    lim = preset.limits
    for q in sample_box(lim.q_lo, lim.q_hi, 10, rng):
        _mj_state(plant.model, md, q, np.zeros(7))
        _, _, G_arm = dynamics(arm, None, q, np.zeros(7))
        _, _, G = dynamics(full, None, q, np.zeros(7))
        np.testing.assert_allclose(md.qfrc_gravcomp, G_arm, rtol=0, atol=TOL)
        assert np.linalg.norm(G - G_arm) > 1e-3  # the payload's weight is not compensated


def test_pin_model_takes_gravity_from_mujoco():
    """pinocchio's MJCF parser ignores <option gravity>; pin_model sets it from MuJoCo."""
    xml = plant_mjcf(plant_config(load_preset("iiwa14_paper")))
    xml_g = xml.replace("<option ", '<option gravity="0.5 -1 -3.7" ', 1)
    mj = mujoco.MjSpec.from_string(xml_g).compile()
    model = pin_model(xml_g)
    np.testing.assert_array_equal(model.gravity.linear, [0.5, -1, -3.7])
    md = mujoco.MjData(mj)
    q = np.linspace(-1, 1, 7)
    _mj_state(mj, md, q, np.zeros(7))
    np.testing.assert_allclose(dynamics(model, None, q, np.zeros(7))[2], md.qfrc_bias, rtol=0, atol=TOL)


def test_pin_model_is_cached():
    xml = plant_mjcf(plant_config(load_preset("iiwa14_paper")))
    assert pin_model(xml) is pin_model(xml)


# --------------------------------------------------------------------------
# A two-link planar arm with M(q), G(q) in closed form
# --------------------------------------------------------------------------

# Link i: mass m_i at r_i along the link, inertia I_i about the joint axis (y), length l_1.
M1, M2, L1, R1, R2, I1, I2 = 2.0, 1.5, 0.6, 0.3, 0.25, 0.04, 0.02
GRAV = 9.81
Q_LO, Q_HI = np.array([-1.0, -2.5]), np.array([1.5, 2.0])  # q = 0 inside: G's max is there
DQ_LO, DQ_HI = np.array([-1.0, -2.0]), np.array([1.5, 2.0])
A = M1 * R1**2 + I1 + M2 * (L1**2 + R2**2) + I2
B = M2 * L1 * R2
C_ = M2 * R2**2 + I2


def _two_link_xml(*, inertial2: bool = True) -> str:
    body2_inertial = f'<inertial pos="{R2} 0 0" mass="{M2}" diaginertia="{I2} {I2} {I2}"/>' if inertial2 else ""
    return f"""<mujoco model="two_link">
  <compiler angle="radian" {'inertiafromgeom="false"' if inertial2 else ""}/>
  <option gravity="0 0 -{GRAV}"/>
  <worldbody>
    <body name="link1">
      <inertial pos="{R1} 0 0" mass="{M1}" diaginertia="{I1} {I1} {I1}"/>
      <joint name="j1" type="hinge" axis="0 1 0" damping="0.3"/>
      <body name="link2" pos="{L1} 0 0">
        {body2_inertial}
        <joint name="j2" type="hinge" axis="0 1 0" damping="0.7" frictionloss="0.4"/>
        <geom type="sphere" size="0.05" pos="{R2} 0 0" mass="{M2}"/>
        <site name="ee" pos="0.5 0 0"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


def _M_closed(q2: np.ndarray) -> np.ndarray:
    x = np.cos(q2)
    return np.stack([np.stack([A + 2 * B * x, C_ + B * x], -1), np.stack([C_ + B * x, np.full_like(x, C_)], -1)], -2)


def _G_closed(q: np.ndarray) -> np.ndarray:
    # The link points along x; a rotation q about +y lowers it: z = -r sin q, G = dV/dq.
    u, v = q[..., 0], q[..., 0] + q[..., 1]
    return -GRAV * np.stack([(M1 * R1 + M2 * L1) * np.cos(u) + M2 * R2 * np.cos(v), M2 * R2 * np.cos(v)], -1)


def _eig_extremes_closed() -> tuple[float, float]:
    """min lambda_min, max lambda_max of M(q2) over q2 in [Q_LO[1], Q_HI[1]], analytically.

    With x = cos q2 the eigenvalues solve lambda^2 - t lambda + det = 0,
    t = a + c + 2 b x, det = a c - c^2 - b^2 x^2. Implicitly,
    d lambda / dx = 2 b (lambda + b x) / (2 lambda - t), so an interior
    extremum has lambda = -b x, i.e. 2 b^2 x^2 + (a + c) b x + c (a - c) = 0.
    The extremes are at the ends of the x interval or at those roots.
    """
    lo, hi = Q_LO[1], Q_HI[1]
    x_hi = 1.0 if lo <= 0.0 <= hi else max(math.cos(lo), math.cos(hi))
    x_lo = -1.0 if (lo <= -math.pi or hi >= math.pi) else min(math.cos(lo), math.cos(hi))
    roots = np.roots([2 * B**2, (A + C_) * B, C_ * (A - C_)])
    xs = [x_lo, x_hi] + [r.real for r in roots if abs(r.imag) < 1e-15 and x_lo <= r.real <= x_hi]

    def eig(x):
        t, det = A + C_ + 2 * B * x, A * C_ - C_**2 - B**2 * x**2
        s = math.sqrt(t * t / 4 - det)
        return t / 2 - s, t / 2 + s

    return min(eig(x)[0] for x in xs), max(eig(x)[1] for x in xs)


def test_two_link_matches_closed_form():
    model = pin_model(_two_link_xml())
    rng = np.random.default_rng(1)
    for q, dq in zip(sample_box(Q_LO, Q_HI, 20, rng), sample_box(DQ_LO, DQ_HI, 20, rng)):
        M, C, G = dynamics(model, None, q, dq)
        np.testing.assert_allclose(M, _M_closed(q[1]), rtol=0, atol=1e-12)
        np.testing.assert_allclose(G, _G_closed(q), rtol=0, atol=1e-12)
        # The classical Christoffel C: h = -b sin q2.
        h = -B * math.sin(q[1])
        np.testing.assert_allclose(C @ dq, [h * (2 * dq[0] * dq[1] + dq[1] ** 2), -h * dq[0] ** 2], rtol=0, atol=1e-12)


def test_two_link_eigenvalue_bounds_converge_from_inside():
    m_lo_true, m_hi_true = _eig_extremes_closed()
    # Brute force agrees with the closed form.
    eig = np.linalg.eigvalsh(_M_closed(np.linspace(Q_LO[1], Q_HI[1], 200_001)))
    assert eig[:, 0].min() == pytest.approx(m_lo_true, rel=1e-9)
    assert eig[:, 1].max() == pytest.approx(m_hi_true, rel=1e-9)
    xml = _two_link_xml()
    errors = []
    for n in (10, 100, 1000, 10_000):
        k = constants_from_xml(xml, Q_LO, Q_HI, DQ_LO, DQ_HI, samples=n, seed=0)
        # A sample never beats the true extremes.
        assert k.m_lo >= m_lo_true * (1 - 1e-12)
        assert k.m_hi <= m_hi_true * (1 + 1e-12)
        assert k.l_bar == 1 / k.m_lo and k.l_lo == 1 / k.m_hi
        errors.append(max(k.m_lo / m_lo_true - 1, 1 - k.m_hi / m_hi_true))
    assert errors[-1] < 1e-5
    assert errors[-1] <= errors[0]


def test_two_link_g_bar_and_damping():
    # q = 0 is in the box, where cos q1 = cos(q1 + q2) = 1 maximizes both terms.
    g_true = GRAV * math.hypot(M1 * R1 + M2 * L1 + M2 * R2, M2 * R2)
    xml = _two_link_xml()
    for n in (100, 1000, 10_000):
        k = constants_from_xml(xml, Q_LO, Q_HI, DQ_LO, DQ_HI, samples=n, seed=0)
        assert k.g_bar <= g_true * (1 + 1e-12)  # a sample never beats the true max
    assert k.g_bar == pytest.approx(g_true, rel=5e-3)
    assert k.f_bar == 0.7  # max joint damping [N m s]
    assert k.f_coulomb == pytest.approx(0.4)  # ||frictionloss||
    assert k.g_bar_compensated is None
    assert k.c_bar > 0


def test_pin_model_refuses_a_model_the_engines_read_differently():
    """A moving body without <inertial> gets a placeholder in load_pin_model; MuJoCo infers it from geoms."""
    with pytest.raises(ValueError, match="differently"):
        pin_model(_two_link_xml(inertial2=False))


# --------------------------------------------------------------------------
# The presets
# --------------------------------------------------------------------------


def test_seed_reproducible():
    preset = load_preset("fr3_paper_h1")
    a = estimate_constants(preset, samples=500, seed=4)
    b = estimate_constants(preset, samples=500, seed=4)
    c = estimate_constants(preset, samples=500, seed=5)
    strip = lambda k: {f: v for f, v in k.__dict__.items() if f != "seconds"}  # noqa: E731
    assert strip(a) == strip(b)
    assert a.m_hi != c.m_hi and a.q_m_hi != c.q_m_hi
    assert (a.samples, a.seed) == (500, 4)


def test_iiwa_paper_10000_samples(capsys):
    preset = load_preset("iiwa14_paper")
    t0 = time.perf_counter()
    k = estimate_constants(preset)  # 10 000 samples
    seconds = time.perf_counter() - t0
    with capsys.disabled():
        print(
            f"\n[model_bounds] iiwa14_paper, {k.samples} samples: {seconds:.3f} s; "
            f"m_lo={k.m_lo:.4g} m_hi={k.m_hi:.4g} c_bar={k.c_bar:.4g} g_bar={k.g_bar:.4g} f_bar={k.f_bar:g}"
        )
    assert isinstance(k, ModelConstants)
    assert k.samples == 10_000 and k.seed == 0 and k.model == "iiwa14_authors"
    assert k.model_path == str(robots.model_path("iiwa14_authors"))
    assert 0 < k.m_lo < k.m_hi and k.l_lo == 1 / k.m_hi and k.l_bar == 1 / k.m_lo
    assert k.f_bar == 0.5 and k.f_coulomb == 0.0 and k.g_bar_compensated is None
    lim = preset.limits
    for q in (k.q_m_lo, k.q_m_hi, k.q_c_bar, k.q_g_bar):
        assert np.all(np.array(lim.q_lo) <= q) and np.all(np.array(q) <= lim.q_hi)
    # The recorded extremes are what the model gives there.
    model = pin_model(plant_mjcf(plant_config(preset)))
    _, C, _ = dynamics(model, None, np.array(k.q_c_bar), np.array(k.dq_c_bar))
    assert np.linalg.norm(C, 2) / np.linalg.norm(k.dq_c_bar) == pytest.approx(k.c_bar, rel=1e-12)
    G = dynamics(model, None, np.array(k.q_g_bar), np.zeros(7))[2]
    assert np.linalg.norm(G) == pytest.approx(k.g_bar, rel=1e-12)
    M = dynamics(model, None, np.array(k.q_m_lo), np.zeros(7))[0]
    assert np.linalg.eigvalsh(M)[0] == pytest.approx(k.m_lo, rel=1e-12)
    M = dynamics(model, None, np.array(k.q_m_hi), np.zeros(7))[0]
    assert np.linalg.eigvalsh(M)[-1] == pytest.approx(k.m_hi, rel=1e-12)


def test_fr3_payload_model_path_and_compensated_gravity():
    preset = load_preset("fr3_paper_h1_payload")
    config = plant_config(preset)
    k = estimate_constants(preset, samples=1000)
    assert k.model == "fr3" and k.model_path != str(robots.model_path("fr3"))
    with open(k.model_path, encoding="utf-8") as f:
        assert f.read() == MujocoPlant(config).xml
    assert k.f_bar == pytest.approx(0.21)
    assert k.f_coulomb == pytest.approx(np.linalg.norm(MujocoPlant(config).model.dof_frictionloss))
    # Only the 1 kg payload's weight is left: at most ~ 9.81 N times the reach.
    assert 0 < k.g_bar_compensated < k.g_bar
    k0 = estimate_constants(load_preset("fr3_paper_h1"), samples=1000)
    assert k0.model_path == str(robots.model_path("fr3"))
    assert k0.g_bar_compensated == 0.0
    assert k0.m_hi < k.m_hi and k0.g_bar < k.g_bar


def test_samples_validated():
    with pytest.raises(ValueError):
        estimate_constants(load_preset("iiwa14_paper"), samples=0)


# --------------------------------------------------------------------------
# Reference bounds
# --------------------------------------------------------------------------


def test_reference_bounds_of_a_sine():
    dt, w = 1e-3, 2.0
    t = np.arange(0, 10, dt)
    amp = np.array([0.3, 0.4])
    q = np.stack([amp[0] * np.sin(w * t), amp[1] * np.cos(w * t)], 1)
    dq = np.stack([amp[0] * w * np.cos(w * t), -amp[1] * w * np.sin(w * t)], 1)
    r = reference_bounds(q, dq, dt)
    assert r.q_r_max == pytest.approx(0.4, rel=1e-6)
    assert r.dq_r_max == pytest.approx(0.4 * w, rel=1e-6)
    assert r.ddq_r_max == pytest.approx(0.4 * w**2, rel=1e-5)  # central differences, O(dt^2)
    with pytest.raises(ValueError):
        reference_bounds(q, dq, 0.0)
    with pytest.raises(ValueError):
        reference_bounds(q[:, :1], dq, dt)
