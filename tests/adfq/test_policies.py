"""Action rules: Thompson sampling frequencies, epsilon-greedy statistics, schedule, seeding."""

from __future__ import annotations

import math

import numpy as np
import pytest

from adfq.actions import (
    LinearSchedule,
    Policy,
    apex_epsilon,
    egreedy_actions,
    greedy_actions,
    rho_bounds,
    thompson_actions,
)

N = 40_000


def test_thompson_picks_higher_mean_with_gaussian_frequency():
    # Two beliefs N(0, 1) and N(0.5, 1.5^2): P(a = 1) = Phi(0.5 / sqrt(1 + 2.25)).
    mu = np.broadcast_to([[0.0, 0.5]], (N, 2))
    rho = np.broadcast_to(-np.log([[1.0, 1.5]]), (N, 2))
    g = np.random.default_rng(0)
    freq = float(thompson_actions(mu, rho, g).mean())
    expected = 0.5 * (1 + math.erf(0.5 / math.sqrt(3.25) / math.sqrt(2)))
    # 4 standard errors of a Bernoulli mean over N draws.
    assert abs(freq - expected) < 4 * math.sqrt(expected * (1 - expected) / N)


def test_thompson_is_greedy_when_certain():
    mu = np.broadcast_to([[0.0, 1.0, 0.5]], (100, 3))
    rho = np.full((100, 3), 20.0)
    assert bool((thompson_actions(mu, rho, np.random.default_rng(0)) == 1).all())


def test_egreedy_frequencies():
    values = np.broadcast_to([[0.0, 3.0, 1.0, 2.0]], (N, 4))
    g = np.random.default_rng(1)
    actions = egreedy_actions(values, 0.3, g)
    counts = np.bincount(actions, minlength=4) / N
    np.testing.assert_allclose(counts, [0.075, 0.775, 0.075, 0.075], atol=0.01)
    assert bool((egreedy_actions(values, 0.0, g) == 1).all())
    with pytest.raises(ValueError, match="eps"):
        egreedy_actions(values, 1.5, g)


def test_greedy_and_shape_errors():
    assert greedy_actions(np.array([[1.0, 2.0], [3.0, -1.0]])).tolist() == [1, 0]
    with pytest.raises(ValueError, match=r"\[E, A\]"):
        greedy_actions(np.zeros(3))


def test_linear_schedule_and_apex():
    s = LinearSchedule(1.0, 0.01, 0.1, 200_000)
    assert s(0) == 1.0
    assert s(10_000) == pytest.approx(0.505)
    assert s(20_000) == pytest.approx(0.01)
    assert s(150_000) == pytest.approx(0.01)
    assert apex_epsilon(0, 8) == pytest.approx(0.4)
    assert apex_epsilon(7, 8) == pytest.approx(0.4**8)


def test_policy_is_seeded_and_checks_inputs():
    mu, rho = np.zeros((64, 5)), np.zeros((64, 5))
    a = Policy("thompson", seed=3)((mu, rho), 0)
    b = Policy("thompson", seed=3)((mu, rho), 0)
    c = Policy("thompson", seed=4)((mu, rho), 0)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    with pytest.raises(ValueError, match="Q-belief"):
        Policy("thompson", seed=0)(mu, 0)
    p = Policy("egreedy", seed=0, schedule=LinearSchedule(1.0, 0.0, 1.0, 100))
    assert p.epsilon(50) == pytest.approx(0.5)
    assert Policy("egreedy", seed=0, fixed_eps=0.2).epsilon(10**6) == 0.2


def test_shared_thompson_draw_is_greedy_while_sigmas_are_equal():
    """The author's variant: one eps per env for all actions; equal sigmas keep the argmax."""
    mu = np.broadcast_to([[0.0, 0.3, 0.1]], (2_000, 3))
    rho = np.zeros((2_000, 3))  # sigma = 1 for every action, far above the mean gaps
    g = np.random.default_rng(0)
    assert bool((thompson_actions(mu, rho, g, shared=True) == 1).all())
    per_action = thompson_actions(mu, rho, np.random.default_rng(0))
    assert 0.2 < float((per_action != 1).mean()) < 0.8


def test_shared_thompson_draw_follows_the_upper_or_lower_envelope():
    # a0: N(0, 0.1^2), a1: N(-0.1, 1): a1 wins when eps > 0.1 / 0.9, i.e. P = 1 - Phi(1/9).
    mu = np.broadcast_to([[0.0, -0.1]], (N, 2))
    rho = np.broadcast_to(-np.log([[0.1, 1.0]]), (N, 2))
    freq = float(thompson_actions(mu, rho, np.random.default_rng(3), shared=True).mean())
    expected = 1 - 0.5 * (1 + math.erf((1 / 9) / math.sqrt(2)))
    assert abs(freq - expected) < 4 * math.sqrt(expected * (1 - expected) / N)


def test_thompson_rho_bounds_clip_sigma_to_the_variance_floor():
    low, high = rho_bounds(0.1, 1e4)
    assert (low, high) == pytest.approx((-0.5 * math.log(1e4), -0.5 * math.log(0.1)))
    # sigma = exp(-1000) = 0 unclipped (greedy); at the floor sigma = sqrt(0.1) for both
    # actions, so a0 wins when N(0, 0.2) exceeds the gap 0.3: P = 1 - Phi(0.3 / sqrt(0.2)).
    mu = np.broadcast_to([[0.0, 0.3]], (N, 2))
    certain = np.full((N, 2), 1e3)
    assert bool((thompson_actions(mu, certain, np.random.default_rng(0)) == 1).all())
    g = np.random.default_rng(0)
    freq = float((thompson_actions(mu, certain, g, rho_bounds=(low, high)) == 0).mean())
    expected = 1 - 0.5 * (1 + math.erf(0.3 / math.sqrt(0.2) / math.sqrt(2)))
    assert abs(freq - expected) < 4 * math.sqrt(expected * (1 - expected) / N)
    policy = Policy("thompson", seed=0, thompson_draw="shared", rho_bounds=(low, high))
    assert policy((mu, -certain), 0).shape == (N,)  # sigma = exp(1000) clipped to 100
    with pytest.raises(ValueError, match="thompson_draw"):
        Policy("thompson", seed=0, thompson_draw="both")


def test_actions_are_int64_and_uniform_draws_cover_the_actions():
    policy = Policy("thompson", seed=0)
    actions = policy((np.zeros((4, 3), np.float32), np.zeros((4, 3), np.float32)), 0)
    assert actions.dtype == np.int64 and actions.shape == (4,)
    uniform = policy.uniform(30_000, 12)
    assert uniform.dtype == np.int64
    np.testing.assert_allclose(np.bincount(uniform, minlength=12) / 30_000, 1 / 12, atol=0.01)
