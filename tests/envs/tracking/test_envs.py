"""Tracking envs: gymnasium contract, determinism, layout, initialisation, dynamics rules."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs  # noqa: F401  (registers the ids)
from envs.tracking import ATTN_MAP_SHAPE, ATTN_MAP_SIZE, attn_obs_dim, feature_dim
from envs.tracking.envs import ATTNEnv, TargetTrackingV0Env, TargetTrackingV1Env

# gymnasium flags "-v0 is out of date" because a TargetTracking-v1 id exists; it is by design.
OUT_OF_DATE = "ignore:.*out of date.*:DeprecationWarning"
IDS = ["adfq/TargetTracking-v0", "adfq/TargetTracking-v1", "adfq/ATTN-v0"]


@pytest.mark.filterwarnings(OUT_OF_DATE)
@pytest.mark.parametrize("env_id", IDS)
@pytest.mark.parametrize("render_mode", [None, "rgb_array"])
def test_check_env(env_id, render_mode):
    env = gym.make(f"envs:{env_id}", render_mode=render_mode)
    check_env(env.unwrapped)
    assert env.action_space == gym.spaces.Discrete(12)


def _rollout(env, seed, steps=40):
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(123)
    out = [obs]
    rewards = []
    for _ in range(steps):
        obs, r, *_ = env.step(int(rng.integers(12)))
        out.append(obs)
        rewards.append(r)
    return np.array(out), np.array(rewards)


@pytest.mark.parametrize("cls", [TargetTrackingV0Env, TargetTrackingV1Env, ATTNEnv])
def test_seeded_reset_is_deterministic(cls):
    kwargs = {"map_name": "train", "num_targets": 2}
    a, b, c = cls(**kwargs), cls(**kwargs), cls(**kwargs)
    oa, ra = _rollout(a, 5)
    ob, rb = _rollout(b, 5)
    oc, _ = _rollout(c, 6)
    assert np.array_equal(oa, ob) and np.array_equal(ra, rb)
    assert np.array_equal(a.map.occupied, b.map.occupied)
    assert not np.array_equal(oa[0], oc[0])


def test_time_limit_truncates_and_never_terminates():
    env = TargetTrackingV1Env(episode_len=7)
    env.reset(seed=0)
    for t in range(7):
        _, _, term, trunc, _ = env.step(4)
        assert not term and trunc == (t == 6)


def test_observation_layouts():
    env = ATTNEnv(num_targets=2)
    obs, _ = env.reset(seed=1)
    assert obs.shape == (attn_obs_dim(2),) == (ATTN_MAP_SIZE + feature_dim(2),)
    maps = obs[:ATTN_MAP_SIZE].reshape(ATTN_MAP_SHAPE)
    assert np.array_equal(maps, env.visit.patches(env.agent))
    feats = obs[ATTN_MAP_SIZE:]
    assert np.allclose(feats, env.features(env.last_scan).astype(np.float32), atol=1e-5)
    per = feats[:12].reshape(2, 6)
    d = env.belief.mean[:, :2] - env.agent[:2]
    assert np.allclose(per[:, 0], np.hypot(d[:, 0], d[:, 1]), rtol=1e-5)
    assert np.allclose(per[:, 4], env.belief.logdet(), rtol=1e-5)
    v1 = TargetTrackingV1Env(num_targets=3)
    assert v1.reset(seed=0)[0].shape == (feature_dim(3),) == (20,)


@pytest.mark.parametrize("blocked", [True, False])
def test_initialisation_ranges_and_blocking(blocked):
    env = TargetTrackingV1Env(map_name="train", a2b=(15, 20), b2t=(0, 3), blocked=blocked)
    for seed in range(5):
        env.reset(seed=seed)
        b, t, x = env.belief.mean[0, :2], env.targets[0, :2], env.agent[:2]
        # The reported belief is one prediction step on from the sampled one (zero velocity).
        assert 15 - 1e-9 <= np.linalg.norm(b - x) <= 20 + 1e-9
        assert np.linalg.norm(t - b) <= 3 + 1e-9
        clear = env.map.line_of_sight(x, np.stack([b, t]))
        assert (not clear.any()) if blocked else clear.all()
        assert not env.map.collides(np.stack([x, b, t])).any()


def test_targets_frozen_until_first_seen():
    env = TargetTrackingV1Env(map_name="empty", a2b=(15, 20), b2t=(15, 20), freeze_until_seen=True)
    env.reset(seed=0)
    start = env.targets.copy()
    for _ in range(20):
        _, _, _, _, info = env.step(11)  # spin in place: v = 0
        if info["observed"].any():
            break
        assert np.array_equal(env.targets, start)
    moving = TargetTrackingV1Env(map_name="empty")
    moving.reset(seed=0)
    before = moving.targets.copy()
    moving.step(11)
    assert not np.array_equal(moving.targets, before)


def _facing_the_west_wall(**options) -> TargetTrackingV1Env:
    """An empty-map env whose agent faces the west border wall 1.5 m away: action 4 (2 m/s
    straight) would end 0.5 m from it, a collision attempt."""
    env = TargetTrackingV1Env(map_name="empty", **options)
    env.reset(seed=0)
    env.agent[:] = (1.5, 30.0, math.pi)
    return env


def test_collision_attempt_keeps_position_and_penalises():
    env = _facing_the_west_wall()
    _, r, _, _, info = env.step(4)
    assert info["collision"] and info["num_collisions"] == 1
    assert tuple(env.agent[:2]) == (1.5, 30.0)
    assert r <= -1.0


def test_collision_penalty_is_what_a_step_into_a_wall_costs_below_min_0_r():
    rewards = {}
    for penalty in (1.0, 10.0):
        env = _facing_the_west_wall(collision_penalty=penalty)
        _, rewards[penalty], _, _, info = env.step(4)
        assert info["collision"]
    assert rewards[10.0] == pytest.approx(rewards[1.0] - 9.0)
    with pytest.raises(ValueError, match="collision_penalty"):
        TargetTrackingV1Env(map_name="empty", collision_penalty=-1.0)


def test_reward_scale_multiplies_chapter7_reward_and_penalty_and_nothing_else():
    steps = {}
    for scale in (1.0, 0.01):
        env = _facing_the_west_wall(reward_scale=scale)
        wall = env.step(4)  # into the wall: the penalty is scaled too
        free = env.step(2)
        steps[scale] = (wall, free, env.belief.logdet().copy())
    (wall1, free1, logdet1), (wall2, free2, logdet2) = steps[1.0], steps[0.01]
    assert wall1[4]["collision"] and wall2[4]["collision"]
    assert wall2[1] == pytest.approx(0.01 * wall1[1]) and free2[1] == pytest.approx(0.01 * free1[1])
    assert (free1[0] == free2[0]).all() and (logdet1 == logdet2).all()  # the episode is the same
    with pytest.raises(ValueError, match="reward_scale"):
        TargetTrackingV1Env(map_name="empty", reward_scale=0.0)


def test_chapter7_reward_without_observation_is_from_the_prediction():
    env = TargetTrackingV1Env(map_name="empty", a2b=(15, 20), b2t=(0, 3), freeze_until_seen=True)
    _, info = env.reset(seed=3)
    prev = info["logdet_pred"]
    env.agent[2] = math.atan2(*(env.agent[:2] - env.belief.mean[0, :2])[::-1])  # look away
    _, r, _, _, info = env.step(11)
    assert not info["observed"].any()
    assert r == pytest.approx(0.1 * float(np.mean(-prev)))


def test_chapter6_reward_unobserved_is_obstacle_penalty():
    env = TargetTrackingV0Env()
    env.reset(seed=0)
    env.agent[:2] = (50.0, 50.0)
    env.targets[0, :2] = (90.0, 90.0)
    _, r, _, _, info = env.step(11)
    assert not info["observed"].any() and r == 0.0  # no obstacle in view
    env.agent[:] = (2.0, 50.0, math.pi)  # border 1.8 m ahead: p = 0.25 / o_r^2
    _, r, _, _, _ = env.step(11)
    o_r = env.last_scan.closest()[0]
    assert r == pytest.approx(-0.25 / o_r**2) and o_r < 2.0


def test_bad_arguments():
    with pytest.raises(ValueError, match="map_name"):
        TargetTrackingV1Env(map_name="moon")
    with pytest.raises(ValueError, match="num_targets"):
        ATTNEnv(num_targets=0)
    with pytest.raises(ValueError, match="a2b"):
        TargetTrackingV1Env(a2b=(5, 1))
    env = TargetTrackingV1Env()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(12)
    with pytest.raises(ValueError, match="options"):
        env.reset(options={"nope": 1})


def _start_is_blocked(env):
    x, b, t = env.agent[:2], env.belief.mean[0, :2], env.targets[0, :2]
    clear = env.map.line_of_sight(x, np.stack([b, t]))
    return "blocked" if not clear.any() else "clear" if clear.all() else "mixed"


@pytest.mark.parametrize("cls", [TargetTrackingV1Env, ATTNEnv])
def test_training_starts_are_half_occluded(cls):
    # The published get_init_pose_random draws blocked = True / False with probability 1/2
    # on obstacle maps; unconstrained placement occludes only ~8 % of chapter-7 starts.
    env = cls()
    kinds = []
    for seed in range(40):
        env.reset(seed=seed)
        kinds.append(_start_is_blocked(env))
    assert "mixed" not in kinds
    assert 10 <= kinds.count("blocked") <= 30
    free = cls(p_blocked=None)
    kinds = []
    for seed in range(40):
        free.reset(seed=seed)
        kinds.append(_start_is_blocked(free))
    assert kinds.count("blocked") < 10
    with pytest.raises(ValueError, match="p_blocked"):
        cls(p_blocked=1.5)


@pytest.mark.parametrize("blocked", [True, False])
def test_the_last_step_summarises_the_episode(blocked):
    """``info["episode_summary"]`` on the last step only: the start as drawn, whether and when
    the target was first observed (from the per-step flags), reach and collisions."""
    env = TargetTrackingV1Env(
        map_name="train", a2b=(15, 20), b2t=(0, 3), blocked=blocked, episode_len=40
    )
    env.reset(seed=3)
    belief0, target0 = env.belief.mean[0, :2].copy(), env.targets[0, :2].copy()
    agent0 = env.agent[:2].copy()
    actions = np.random.default_rng(3).integers(env.action_space.n, size=40)
    flags, farthest = [], 0.0
    for t, a in enumerate(actions):
        _, _, _, truncated, info = env.step(int(a))
        flags.append(bool(info["observed"][0]))
        farthest = max(farthest, float(np.linalg.norm(env.agent[:2] - belief0)))
        assert ("episode_summary" in info) == (t == 39) == truncated
    summary = info["episode_summary"]
    assert set(summary) == {"a2b", "b2t", "blocked", "found", "first_sight", "reach", "collisions"}
    assert all(isinstance(v, float) for v in summary.values())
    assert 15 <= summary["a2b"] <= 20 and summary["b2t"] <= 3
    assert summary["a2b"] == pytest.approx(np.linalg.norm(belief0 - agent0), abs=1e-9)
    assert summary["b2t"] == pytest.approx(np.linalg.norm(target0 - belief0), abs=1e-9)
    assert summary["blocked"] == float(blocked)
    assert summary["found"] == float(any(flags))
    assert summary["first_sight"] == (flags.index(True) + 1 if any(flags) else -1)
    assert summary["reach"] == pytest.approx(max(farthest, summary["a2b"]), abs=1e-9)
    assert summary["collisions"] == info["num_collisions"]


def test_a_target_in_front_is_found_on_the_first_step():
    env = TargetTrackingV1Env(map_name="empty", a2b=(3, 4), b2t=(0, 0.5), blocked=False)
    for seed in range(20):  # a start with the belief and target in the sensor's view
        env.reset(seed=seed)
        _, _, _, _, info = env.step(11)  # spin in place
        if info["observed"][0]:
            break
    env.episode_len = env.t + 1
    _, _, _, _, info = env.step(11)
    summary = info["episode_summary"]
    assert summary["found"] == 1.0 and summary["first_sight"] <= env.t
    assert summary["blocked"] == 0.0 and summary["collisions"] == 0.0
