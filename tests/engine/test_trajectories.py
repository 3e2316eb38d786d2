"""Joint references sampled for a run (``server.engine.trajectories``): dispatch, margins, the tricuspid IK.

Expected values are computed by hand from the formulas (docs/paper-map.md §10) or
checked against MuJoCo's own kinematics, not taken from the code under test.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest

from controller import reference as ref

MODELS = Path(__file__).resolve().parents[2] / "server" / "engine" / "models"

# The paper's open numbers (it gives none), as proposed for the presets:
# scenario A's tricuspid on iiwa14_authors and scenario B's FR3 min-jerk.
# The tests below check the margins the choice was made for.
IIWA_TRICUSPID = {
    "kind": "tricuspid",
    "center": [0.55, 0.0, 0.5],
    "radius": 0.05,
    "period": 10.0,
    "plane": "yz",
    "posture": [0.0, 0.7, 0.0, -1.2, 0.0, 1.2, 0.0],
}
FR3_W0 = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
FR3_W1 = [0.6, -0.385, -0.4, -1.756, 0.5, 1.171, 1.385]
FR3_MINJERK = {"kind": "minjerk", "waypoints": [FR3_W0, FR3_W1, FR3_W0], "durations": [6.0, 6.0]}
FR3_Q_HI = [2.094, 1.5708, 2.094, 0.0, 2.094, 3.14, 2.094]
FR3_Q_LO = [-2.094, -1.5708, -2.094, -2.86, -2.094, 0.5236, -2.094]


def test_sample_reference_dispatch_and_errors():
    refs = pytest.importorskip("server.engine.trajectories")
    t = np.arange(0, 100) * 1e-3
    q, dq = refs.sample_reference({"kind": "hold", "q": [0.0, 1.0]}, t)
    assert q.shape == dq.shape == (100, 2)
    q, dq = refs.sample_reference({"kind": "sine", "center": [0.0], "amplitude": [0.1], "frequency_hz": 1.0, "phase": 0.0}, t)
    np.testing.assert_allclose(q[:, 0], 0.1 * np.sin(2 * math.pi * t))
    with pytest.raises(refs.ReferenceSpecError, match="tricuspid"):
        refs.sample_reference({"kind": "circle"}, t)
    with pytest.raises(refs.ReferenceSpecError, match="durations"):
        refs.sample_reference({"kind": "minjerk", "waypoints": [[0.0]]}, t)
    with pytest.raises(refs.ReferenceSpecError, match="xml"):
        refs.sample_reference(IIWA_TRICUSPID, t)


def test_reference_report_margins():
    refs = pytest.importorskip("server.engine.trajectories")
    q = np.array([[0.0, 1.0], [0.5, -1.0]])
    dq = np.array([[0.1, 0.0], [-0.2, 0.3]])
    rep = refs.reference_report(q, dq, [-1.0, -2.0], [1.0, 2.0], -0.5, 0.5)
    np.testing.assert_allclose(rep["q_margin"], [0.5, 1.0])
    np.testing.assert_allclose(rep["dq_margin"], [0.3, 0.2])
    assert rep["q_margin_min"] == pytest.approx(0.5) and rep["inside"]
    assert not refs.reference_report(q, dq, -0.1, 0.1, -1, 1)["inside"]


def test_fr3_minjerk_scenario_numbers():
    """Scenario B: q_r(0) + 30 deg inside the limits by >= 0.15 rad, |dq_r| <= 0.25 rad/s,
    and the ideal prescribed-time transient q_r + 0.5236 p1(t) (T = 4 s) inside them too."""
    refs = pytest.importorskip("server.engine.trajectories")
    t = np.arange(12000) * 1e-3
    q, dq = refs.sample_reference(FR3_MINJERK, t)
    rep = refs.reference_report(q, dq, FR3_Q_LO, FR3_Q_HI, -0.6, 0.6)
    assert rep["inside"] and rep["q_margin_min"] > 0.3
    assert max(rep["dq_abs_max"]) <= 0.25
    q0 = q[0] + 0.5236
    assert np.min(np.minimum(q0 - FR3_Q_LO, np.subtract(FR3_Q_HI, q0))) >= 0.15
    tau = np.clip(t / 4.0, 0, 1)
    p1 = 1 - 10 * tau**3 + 15 * tau**4 - 6 * tau**5
    dp1 = (-30 * tau**2 + 60 * tau**3 - 30 * tau**4) / 4.0
    ideal = refs.reference_report(q + 0.5236 * p1[:, None], dq + 0.5236 * dp1[:, None], FR3_Q_LO, FR3_Q_HI, -0.6, 0.6)
    assert ideal["q_margin_min"] > 0.15 and max(ideal["dq_abs_max"]) < 0.45


def _xml(name: str) -> str:
    path = MODELS / f"{name}.xml"
    if not path.exists():
        pytest.skip(f"{path} not written yet")
    return path.read_text()


@pytest.mark.parametrize("name", ["iiwa14_authors", "iiwa14", "fr3"])
def test_ee_positions_match_mujoco(name):
    mujoco = pytest.importorskip("mujoco")
    pytest.importorskip("pinocchio")
    from server.engine.trajectories import ee_positions, load_pin_model

    xml = _xml(name)
    model, fid, offset = load_pin_model(xml)
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    Q = rng.uniform(-2.0, 2.0, (40, m.nq))
    P = ee_positions(model, fid, offset, Q)
    for k in range(len(Q)):
        d.qpos[:] = Q[k]
        mujoco.mj_kinematics(m, d)
        np.testing.assert_allclose(P[k], d.site("ee").xpos, atol=1e-12)


@pytest.fixture(scope="module")
def iiwa_tricuspid():
    pytest.importorskip("pinocchio")
    from server.engine.trajectories import tricuspid_ik

    xml = _xml("iiwa14_authors")
    s = IIWA_TRICUSPID
    t = np.arange(100_000) * 1e-4  # scenario A: 10 s at dt = 0.1 ms
    wall = time.perf_counter()
    res = tricuspid_ik(xml, s["center"], s["radius"], s["period"], s["plane"], s["posture"], t)
    return xml, t, res, time.perf_counter() - wall


def test_tricuspid_ik_on_path(iiwa_tricuspid):
    mujoco = pytest.importorskip("mujoco")
    xml, t, res, wall = iiwa_tricuspid
    assert res.q.shape == res.dq.shape == (100_000, 7)
    assert res.p_err_max < 1e-4
    # Independent check with MuJoCo's kinematics on a subsample.
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    s = IIWA_TRICUSPID
    e1, e2 = np.eye(3)[1], np.eye(3)[2]
    idx = np.arange(0, 100_000, 997)
    p_d = ref.deltoid(s["center"], e1, e2, s["radius"], s["period"], t[idx])[0]
    for k, i in enumerate(idx):
        d.qpos[:] = res.q[i]
        mujoco.mj_kinematics(m, d)
        assert np.linalg.norm(d.site("ee").xpos - p_d[k]) < 1e-4
    # q_r(0) already on the cusp, at rest.
    d.qpos[:] = res.q[0]
    mujoco.mj_kinematics(m, d)
    np.testing.assert_allclose(d.site("ee").xpos, np.add(s["center"], [0, 3 * s["radius"], 0]), atol=1e-9)
    assert np.max(np.abs(res.dq[0])) < 1e-4
    assert wall < 10.0  # ~0.7 s on the dev machine; generous for loaded CI


def test_tricuspid_dq_is_derivative_of_q(iiwa_tricuspid):
    _, t, res, _ = iiwa_tricuspid
    dt = t[1] - t[0]
    num = np.gradient(res.q, dt, axis=0)
    np.testing.assert_allclose(num[1:-1], res.dq[1:-1], atol=1e-7)
    # C1 at the knots: no jumps in dq_r between neighbouring samples.
    assert np.max(np.abs(np.diff(res.dq, axis=0))) < 1e-4


def test_tricuspid_scenario_margins(iiwa_tricuspid):
    """Scenario A: q_r well inside +-2pi/3 (>= 0.3 rad), dq_r inside +-pi/3 by >= 50 %."""
    from server.engine.trajectories import reference_report

    _, _, res, _ = iiwa_tricuspid
    rep = reference_report(res.q, res.dq, -2 * math.pi / 3, 2 * math.pi / 3, -math.pi / 3, math.pi / 3)
    assert rep["q_margin_min"] >= 0.3
    assert max(rep["dq_abs_max"]) <= 0.5 * math.pi / 3
