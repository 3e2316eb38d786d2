"""Reference trajectories of ``controller.reference``: min-jerk, sine, hold, deltoid.

The joint references a run samples (``server.engine.trajectories``, the tricuspid IK)
are tested in tests/engine/test_trajectories.py.

Expected values are computed by hand from the formulas (docs/paper-map.md §10), not
from the code under test.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller import reference as ref

# --------------------------------------------------------------------------
# minimum jerk
# --------------------------------------------------------------------------

# s(tau) = 35 tau^4 - 84 tau^5 + 70 tau^6 - 20 tau^7 and its derivatives,
# differentiated by hand (highest power first, for np.polyval).
S = [-20, 70, -84, 35, 0, 0, 0, 0]
S1 = [-140, 420, -420, 140, 0, 0, 0]
S2 = [-840, 2100, -1680, 420, 0, 0]
S3 = [-4200, 8400, -5040, 840, 0]


def test_hand_polynomials_have_rest_to_rest_ends():
    # The hand-derived coefficients themselves: the sums are the values at 1.
    assert sum(S) == 1 and sum(S1) == 0 and sum(S2) == 0 and sum(S3) == 0
    assert S[-1] == S1[-1] == S2[-1] == S3[-1] == 0


@pytest.mark.parametrize(
    "tau, s, ds, dds, ddds",
    [
        (0.0, 0.0, 0.0, 0.0, 0.0),
        (1.0, 1.0, 0.0, 0.0, 0.0),
        # symmetric midpoint: 35/16 - 84/32 + 70/64 - 20/128 = 1/2; peak speed
        # 140/8 - 420/16 + 420/32 - 140/64 = 2.1875; inflection: s'' = 0.
        (0.5, 0.5, 2.1875, 0.0, 840 / 2 - 5040 / 4 + 8400 / 8 - 4200 / 16),
    ],
)
def test_minjerk_profile_values(tau, s, ds, dds, ddds):
    got = ref.minjerk_profile(np.array([tau]))
    np.testing.assert_allclose([g[0] for g in got], [s, ds, dds, ddds], atol=1e-12)


def test_minjerk_profile_matches_hand_polynomial():
    tau = np.linspace(0, 1, 101)
    got = ref.minjerk_profile(tau)
    for g, c in zip(got, (S, S1, S2, S3)):
        np.testing.assert_allclose(g, np.polyval(c, tau), atol=1e-9)


def test_minjerk_single_segment_boundaries():
    q0, qf, T = np.array([0.2, -0.5]), np.array([1.0, 0.5]), 3.0
    q, dq, ddq = ref.minjerk([q0, qf], [T], np.array([0.0, T]))
    np.testing.assert_allclose(q, [q0, qf], atol=1e-15)
    np.testing.assert_allclose(dq, 0.0, atol=1e-15)
    np.testing.assert_allclose(ddq, 0.0, atol=1e-15)
    # Jerk at the ends, by finite differences of ddq just inside the segment.
    eps = 1e-6
    _, _, a = ref.minjerk([q0, qf], [T], np.array([eps, T - eps]))
    assert np.all(np.abs(a / eps) < 1e-3)


def test_minjerk_reproduces_authors_log():
    """paper-map §10.2: q_0 = 0 -> q_f over T_f = 10 s, first samples."""
    qf = np.array([1.3919, 0.5751, -2.5289, -1.5896, 2.8579, -0.0134, -2.9174])
    t = np.array([0.01, 0.02, 0.1])
    # s(tau) by hand at tau = 0.001, 0.002, 0.01:
    #   35e-12 - 84e-15 + 70e-18 - 20e-21             = 3.491606998e-11
    #   35*1.6e-11 - 84*3.2e-14 + 70*6.4e-17 - 20*1.28e-19 = 5.5731647744e-10
    #   35e-8 - 84e-10 + 70e-12 - 20e-14              = 3.416698e-07
    s = np.array([3.491606998e-11, 5.5731647744e-10, 3.416698e-07])
    q, _, _ = ref.minjerk([np.zeros(7), qf], [10.0], t)
    np.testing.assert_allclose(q, s[:, None] * qf, rtol=1e-9, atol=0)


def test_minjerk_waypoints_continuity_and_holds():
    W = np.array([[0.0, 1.0, -1.0], [0.5, 0.0, 0.2], [0.1, 0.3, 0.3], [-0.4, 0.0, 1.0]])
    D = np.array([1.0, 2.0, 1.5])
    edges = np.concatenate(([0.0], np.cumsum(D)))
    q, dq, ddq = ref.minjerk(W, D, edges)
    np.testing.assert_allclose(q, W, atol=1e-15)
    np.testing.assert_allclose(dq, 0.0, atol=1e-15)
    np.testing.assert_allclose(ddq, 0.0, atol=1e-15)
    d = 1e-7
    qm, dqm, _ = ref.minjerk(W, D, edges[1:-1] - d)
    qp, dqp, _ = ref.minjerk(W, D, edges[1:-1] + d)
    np.testing.assert_allclose(qm, qp, atol=1e-12)
    np.testing.assert_allclose(dqm, dqp, atol=1e-10)
    # Holds before 0 and after the end.
    qh, dqh, _ = ref.minjerk(W, D, np.array([-1.0, -1e-9, edges[-1] + 1e-9, 100.0]))
    np.testing.assert_allclose(qh, [W[0], W[0], W[-1], W[-1]], atol=1e-15)
    np.testing.assert_allclose(dqh, 0.0, atol=1e-15)


def test_minjerk_derivatives_are_numerical_derivatives():
    W = np.array([[0.0, 1.0], [0.5, -0.3], [0.2, 0.8]])
    D = np.array([1.2, 0.8])
    dt = 1e-4
    t = np.arange(-2000, 22000) * dt + 3e-5  # across both edges and the holds
    q, dq, ddq = ref.minjerk(W, D, t)
    np.testing.assert_allclose(np.gradient(q, dt, axis=0)[1:-1], dq[1:-1], atol=1e-6)
    np.testing.assert_allclose(np.gradient(dq, dt, axis=0)[1:-1], ddq[1:-1], atol=1e-4)


def test_minjerk_rejects_bad_shapes():
    with pytest.raises(ref.TrajectoryError, match="durations"):
        ref.minjerk(np.zeros((3, 2)), [1.0], np.zeros(4))
    with pytest.raises(ref.TrajectoryError, match="durations"):
        ref.minjerk(np.zeros((2, 2)), [0.0], np.zeros(4))
    with pytest.raises(ref.TrajectoryError, match="t must"):
        ref.minjerk(np.zeros((2, 2)), [1.0], np.zeros((4, 1)))


def test_sine_and_hold():
    t = np.arange(0, 20000) * 1e-4
    c, a = np.array([0.1, -0.2]), np.array([0.3, 0.05])
    q, dq, ddq = ref.sine(c, a, [0.5, 2.0], [0.0, 1.0], t)
    np.testing.assert_allclose(q[0], c + a * np.sin([0.0, 1.0]))
    np.testing.assert_allclose(q[:, 0], 0.1 + 0.3 * np.sin(math.pi * t))
    np.testing.assert_allclose(np.gradient(q, 1e-4, axis=0)[1:-1], dq[1:-1], atol=1e-6)
    np.testing.assert_allclose(np.gradient(dq, 1e-4, axis=0)[1:-1], ddq[1:-1], atol=1e-4)
    qh, dqh, ddqh = ref.hold([1.0, 2.0, 3.0], t[:5])
    assert qh.shape == (5, 3)
    np.testing.assert_array_equal(qh, [[1.0, 2.0, 3.0]] * 5)
    assert not dqh.any() and not ddqh.any()


# --------------------------------------------------------------------------
# deltoid
# --------------------------------------------------------------------------

C, E1, E2, R, PERIOD = np.array([0.5, 0.1, 0.4]), np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0]), 0.05, 12.0


def test_deltoid_speed_cusps_and_shape():
    w = 2 * math.pi / PERIOD
    t = np.linspace(0, PERIOD, 6001)
    th = w * t
    p, dp, ddp = ref.deltoid(C, E1, E2, R, PERIOD, t)
    np.testing.assert_allclose(np.linalg.norm(dp, axis=1), 4 * R * w * np.abs(np.sin(1.5 * th)), atol=1e-12)
    # Starts at a cusp, c + 3 r e1, at rest; cusps (radius 3 r) at 0, 2pi/3, 4pi/3;
    # inner-side midpoints (radius r) at pi/3, pi, 5pi/3.
    tc = np.array([0.0, 1 / 3, 2 / 3, 1 / 6, 1 / 2, 5 / 6]) * PERIOD
    pc, dpc, ddpc = ref.deltoid(C, E1, E2, R, PERIOD, tc)
    np.testing.assert_allclose(pc[0], C + 3 * R * E1, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(pc - C, axis=1), [3 * R] * 3 + [R] * 3, atol=1e-12)
    np.testing.assert_allclose(dpc[:3], 0.0, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(ddpc[:3], axis=1), 6 * R * w * w, rtol=1e-12)
    # In the plane of e1, e2, and on the algebraic deltoid
    # (x^2 + y^2)^2 + 18 a^2 (x^2 + y^2) - 8 a x (x^2 - 3 y^2) = 27 a^4.
    d = p - C
    np.testing.assert_allclose(d @ np.cross(E1, E2), 0.0, atol=1e-15)
    x, y = d @ E1, d @ E2
    rr = x * x + y * y
    np.testing.assert_allclose(rr**2 + 18 * R**2 * rr - 8 * R * x * (x * x - 3 * y * y), 27 * R**4, atol=1e-15)


def test_deltoid_derivatives_are_numerical_derivatives():
    dt = 1e-4
    t = np.arange(0, 130000) * dt
    p, dp, ddp = ref.deltoid(C, E1, E2, R, PERIOD, t)
    np.testing.assert_allclose(np.gradient(p, dt, axis=0)[1:-1], dp[1:-1], atol=1e-10)
    np.testing.assert_allclose(np.gradient(dp, dt, axis=0)[1:-1], ddp[1:-1], atol=1e-10)


def test_deltoid_rejects_bad_plane():
    with pytest.raises(ref.TrajectoryError, match="orthonormal"):
        ref.deltoid(C, E1, E1, R, PERIOD, np.zeros(3))
    with pytest.raises(ref.TrajectoryError, match="radius"):
        ref.deltoid(C, E1, E2, -1.0, PERIOD, np.zeros(3))
