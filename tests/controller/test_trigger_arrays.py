"""The array forms of the trigger test (eq:petc_mechanism): the held input and both sides at many instants."""

from __future__ import annotations

import numpy as np
import pytest

from controller.params import TriggerParams
from controller.trigger import gap_and_threshold, held_input, is_event, threshold


def test_the_held_input_is_the_last_transmitted_u_c_before_each_instant():
    u_c = np.array([[1.0, 0.0], [2.0, 0.0], [3.0, 0.0], [4.0, 0.0]])
    event = np.array([True, False, True, False])
    before = np.array([-1.0, -1.0])
    held = held_input(u_c, event, before)
    np.testing.assert_array_equal(held, [[-1, -1], [1, 0], [1, 0], [3, 0]])
    np.testing.assert_array_equal(held_input(u_c, np.zeros(4, bool), before), np.tile(before, (4, 1)))
    assert held_input(u_c[:0], event[:0], before).shape == (0, 2)


def test_split_blocks_hold_like_one_block():
    rng = np.random.default_rng(0)
    u_c, event = rng.normal(size=(50, 3)), rng.random(50) < 0.3
    whole = held_input(u_c, event, np.zeros(3))
    first = held_input(u_c[:20], event[:20], np.zeros(3))
    carry = u_c[:20][event[:20]][-1] if event[:20].any() else np.zeros(3)
    np.testing.assert_array_equal(np.concatenate([first, held_input(u_c[20:], event[20:], carry)]), whole)


def test_both_sides_match_the_one_instant_rule():
    trig = TriggerParams(mode="petc", alpha=0.1, beta0=0.5, h=1e-3)
    T = 1.0
    rng = np.random.default_rng(1)
    u_c, u = rng.normal(size=(40, 7)), rng.normal(size=(40, 7))
    t = np.linspace(0.0, 2.0, 40)  # across T: beta vanishes after it
    gap, thr = gap_and_threshold(u_c, u, t, alpha=trig.alpha, beta0=trig.beta0, T=T)
    for j in range(40):
        assert gap[j] == pytest.approx(np.linalg.norm(u_c[j] - u[j]), rel=1e-15)
        assert thr[j] == pytest.approx(threshold(trig, T, float(t[j]), u[j]), rel=1e-15)
        assert (gap[j] >= thr[j]) == is_event(trig, T, float(t[j]), u_c[j], u[j], first=False)
    assert np.all(thr[t >= T] == 0.1 * np.linalg.norm(u[t >= T], axis=1))


def test_parameters_per_instant_follow_a_retune():
    u_c, u, t = np.ones((4, 2)), np.zeros((4, 2)), np.zeros(4)
    _, thr = gap_and_threshold(u_c, u, t, alpha=np.full(4, 0.5), beta0=np.array([1.0, 1.0, 2.0, 2.0]), T=1.0)
    np.testing.assert_array_equal(thr, [1.0, 1.0, 2.0, 2.0])
    gap, thr = gap_and_threshold(u_c[:0], u[:0], t[:0], alpha=0.1, beta0=0.5, T=1.0)
    assert gap.shape == thr.shape == (0,)
