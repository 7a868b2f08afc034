"""CartPole env semantics (thesis 5.4.1, Eq 5.3), gymnasium contract, seeding."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs  # noqa: F401
from envs.classic.cartpole import CARTPOLE_SPEC, CartPoleEnv, StochasticCartPoleEnv

IDS = ["adfq/CartPole-v0", "adfq/StochasticCartPole-v0"]


@pytest.mark.parametrize("env_cls", [CartPoleEnv, StochasticCartPoleEnv])
def test_check_env(env_cls):
    check_env(env_cls(), skip_render_check=True)


def _balance(obs):
    # A PD rule on the pole angle keeps it up for the whole episode.
    return int(obs[2] + 0.5 * obs[3] > 0)


@pytest.mark.parametrize("env_id", IDS)
def test_episode_is_truncated_at_200_with_reward_one(env_id):
    env = gym.make(env_id)
    obs, _ = env.reset(seed=0)
    total, steps = 0.0, 0
    while True:
        obs, r, terminated, truncated, _ = env.step(_balance(obs))
        total += r
        steps += 1
        if terminated or truncated:
            break
    assert (steps, total, truncated, terminated) == (200, 200.0, True, False)


def test_falling_pole_terminates():
    env = gym.make(IDS[0])
    env.reset(seed=0)
    steps = 0
    while steps < 200:
        obs, r, terminated, truncated, _ = env.step(1)
        steps += 1
        assert r == 1.0
        if terminated:
            break
    assert terminated and not truncated and steps < 100
    assert abs(obs[0]) > CARTPOLE_SPEC.x_limit or abs(obs[2]) > CARTPOLE_SPEC.theta_limit


def test_forces():
    det = CartPoleEnv()
    det.reset(seed=1)
    assert det.step(0)[4]["force"] == -10.0
    assert det.step(1)[4]["force"] == 10.0
    sto = StochasticCartPoleEnv()
    sto.reset(seed=1)
    forces = []
    for i in range(2000):
        if i % 10 == 0:
            sto.reset()
        forces.append(sto.step(i % 2)[4]["force"])
    forces = np.array(forces)
    right, left = forces[1::2], forces[0::2]
    # Eq 5.3: |F| = 10 (n + 0.5), n ~ U(0, 1): uniform on [5, 15], mean 10, std 10/sqrt(12).
    assert (right >= 5).all() and (right <= 15).all() and (left <= -5).all() and (left >= -15).all()
    assert abs(np.abs(forces).mean() - 10.0) < 0.3
    assert abs(np.abs(forces).std() - 10 / np.sqrt(12)) < 0.3


@pytest.mark.parametrize("env_id", IDS)
def test_seeded_runs_repeat(env_id):
    def roll(seed):
        env = gym.make(env_id)
        obs, _ = env.reset(seed=seed)
        out = [obs]
        for i in range(30):
            out.append(env.step(i % 2)[0])
        return np.stack(out)

    assert np.array_equal(roll(5), roll(5))
    assert not np.array_equal(roll(5), roll(6))
