"""The five-term stand-up reward of thesis 3.3: ranges, the crossing penalty, shape checks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from envs.standup.reward import RewardConfig, reward_terms, reward_variables

CFG = RewardConfig()


def test_terms_stay_in_the_thesis_ranges():
    rng = np.random.default_rng(0)
    for xi in rng.normal(0.0, 1.0, (500, 5)) * np.array([3000.0, 0.3, 2.0, 2.0, 2.0]):
        r = reward_terms(
            np.abs(xi) * np.array([1, 0, 0, 0, 1]) + xi * np.array([0, 1, 1, 1, 0]), CFG
        )
        assert -1.0 <= r[0] <= 0.0 and -1.0 <= r[4] <= 0.0
        assert np.all(r[1:4] >= -1.0) and np.all(r[1:4] <= 1.0)


def test_smooth_motions_cost_little_and_impacts_nearly_the_full_penalty():
    smooth = reward_terms(np.array([300.0, 0.0, 0.0, 0.0, 0.0]), CFG)
    hard = reward_terms(np.array([4000.0, 0.0, 0.0, 0.0, 3.0]), CFG)
    assert smooth[0] > -0.1 and hard[0] < -0.95 and hard[4] < -0.95


def test_rising_and_righting_are_rewarded():
    xi = reward_variables(0.0, (0.1, 0.2), (1.2, 0.4), (0.3, 0.1), (0.0, 0.4), CFG)
    r = reward_terms(xi, CFG)
    assert r[1] > 0.8 and r[2] > 0.8 and r[3] > 0.3
    assert xi[4] == pytest.approx(0.1)


def test_crossing_to_the_other_side_is_penalised_beyond_a_deadband():
    deg = math.pi / 180
    same = reward_variables(0.0, (0, 0), (60 * deg, 10 * deg), (0, 0), (0, 0), CFG)[2]
    crossed = reward_variables(0.0, (0, 0), (60 * deg, -10 * deg), (0, 0), (0, 0), CFG)[2]
    assert same == pytest.approx(50 * deg) and crossed == pytest.approx(50 * deg - 2 * CFG.c_pitch)
    jitter = reward_variables(0.0, (0, 0), (0, 0), (1e-5, -1e-5), (0, 0), CFG)[3]
    assert jitter == pytest.approx(0.0, abs=1e-9)


def test_shape_is_checked():
    with pytest.raises(ValueError, match=r"expected shape \(5,\)"):
        reward_terms(np.zeros(4), CFG)
