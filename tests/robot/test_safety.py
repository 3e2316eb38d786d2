"""The robot's safety rules on their own (no robot): the torque shaper, the state guard, the approach move."""

from __future__ import annotations

import numpy as np
import pytest

from server.robot.safety import FR3_TORQUE_RATE, SafetyConfig, StateGuard, TorqueShaper, min_jerk


def test_the_shaper_never_leaves_the_limits_nor_moves_faster_than_its_step():
    lo, hi = -np.array([6.0, 6, 12]), np.array([6.0, 6, 12])
    sh = TorqueShaper(lo, hi, max_step=0.8)
    rng = np.random.default_rng(3)
    out = [sh(rng.normal(0, 30, 3)) for _ in range(500)]
    out = np.array(out)
    assert np.all(out >= lo) and np.all(out <= hi)
    steps = np.abs(np.diff(np.vstack([np.zeros(3), out]), axis=0))
    assert steps.max() <= 0.8 + 1e-12
    assert sh.clipped > 0 and sh.rate_limited > 0
    assert sh.limited <= sh.clipped + sh.rate_limited and sh.limited >= max(sh.clipped, sh.rate_limited)


def test_a_held_jump_reaches_the_robot_as_a_ramp_and_is_counted_once_per_cycle():
    sh = TorqueShaper(-np.full(2, 6.0), np.full(2, 6.0), max_step=1.0)
    sent = [sh(np.array([4.0, -2.5])).copy() for _ in range(6)]
    assert sent[0].tolist() == [1.0, -1.0]
    assert sent[3].tolist() == [4.0, -2.5]  # arrived after 4 cycles
    assert sent[5].tolist() == [4.0, -2.5]
    assert sh.rate_limited == 3 and sh.clipped == 0


def test_a_small_command_passes_unchanged():
    sh = TorqueShaper(-np.full(7, 6.0), np.full(7, 6.0), max_step=0.8)
    u = np.linspace(-0.5, 0.5, 7)
    assert np.array_equal(sh(u), u)
    assert sh.limited == 0


def test_the_shaper_starts_from_what_the_robot_holds():
    sh = TorqueShaper(-np.ones(1) * 6, np.ones(1) * 6, max_step=0.5)
    sh.reset(np.array([3.0]))
    assert sh(np.array([0.0]))[0] == pytest.approx(2.5)


def test_the_default_rate_is_inside_the_fr3s():
    s = SafetyConfig()
    assert s.rate_fraction * FR3_TORQUE_RATE < FR3_TORQUE_RATE


def test_the_guard_sits_inside_the_box_and_names_the_joint_the_value_and_the_bound():
    g = StateGuard([-1, -1], [1, 1], [-0.5, -0.5], [0.5, 0.5], q_margin=0.1, dq_margin=0.05)
    assert g.check(np.array([0.85, 0.0]), np.array([0.0, -0.44])) is None
    msg = g.check(np.array([0.0, -0.95]), np.zeros(2))  # inside the limits, within the margin of one
    assert msg.startswith("q[2] = -0.9500 rad") and "[-0.9000, 0.9000]" in msg
    msg = g.check(np.zeros(2), np.array([0.0, 0.46]))
    assert msg.startswith("dq[2] = 0.4600 rad/s") and "0.4500" in msg
    assert g.check(np.array([np.nan, 0.0]), np.zeros(2)) is not None


def test_a_margin_that_leaves_no_room_is_refused():
    with pytest.raises(ValueError, match=r"margin 0.3 leaves no room on dq\[1\]"):
        StateGuard([-1], [1], [-0.2], [0.2], q_margin=0.1, dq_margin=0.3)


def test_the_approach_is_a_min_jerk_move_at_the_speed_asked():
    start, goal = np.array([0.0, 0.0, -1.57]), np.array([0.5, -0.2, -2.0])
    mv = min_jerk(start, goal, speed=0.25)
    q, dq = mv.at(0.0)
    assert np.allclose(q, start) and np.allclose(dq, 0)
    q, dq = mv.at(mv.duration)
    assert np.allclose(q, goal) and np.allclose(dq, 0, atol=1e-12)
    ts = np.linspace(0, mv.duration, 2001)
    speeds = np.array([np.max(np.abs(mv.at(t)[1])) for t in ts])
    assert speeds.max() == pytest.approx(0.25, rel=1e-3)
    qs = np.array([mv.at(t)[0] for t in ts])
    # monotone on each joint: no overshoot
    assert np.all(np.diff(qs[:, 0]) >= -1e-15) and np.all(np.diff(qs[:, 1]) <= 1e-15)


@pytest.mark.parametrize(
    ("field", "value"), [("approach_speed", 0.0), ("approach_speed", 2.0), ("overrun_s", 0.0), ("rate_fraction", 1.2)]
)
def test_a_safety_value_out_of_range_is_refused_naming_it_and_the_range(field, value):
    with pytest.raises(ValueError, match=rf"{field} = .* is outside \["):
        SafetyConfig(**{field: value})
