"""The stand-up envs: gymnasium contract, seeding, rendering, and the manual motions standing up."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs  # noqa: F401  (registers the ids)
from envs.standup.body.spec import N_JOINTS
from envs.standup.env import StandupEnv, StandupPoseEnv, mirror_observation, with_overrides
from envs.standup.poses import M_B_ACTIONS, M_F_ACTIONS, REPRESENTATIVE_POSES, STAND_ACTION


@pytest.fixture(scope="module")
def env():
    e = StandupPoseEnv()
    yield e
    e.close()


def play(env: StandupPoseEnv, actions: tuple[int, ...]) -> tuple[bool, bool, list[float]]:
    rewards = []
    terminated = truncated = False
    for a in actions:
        _, r, terminated, truncated, info = env.step(a)
        rewards.append(r)
        assert info["success"] == terminated
        if terminated or truncated:
            break
    return terminated, truncated, rewards


def test_ids_are_registered_on_import():
    for env_id, obs_type in (
        ("adfq/StandupPose-v0", gymnasium.spaces.Box),
        ("adfq/Standup-v0", gymnasium.spaces.Discrete),
    ):
        e = gymnasium.make(env_id)
        assert isinstance(e.observation_space, obs_type)
        assert e.action_space.n == len(REPRESENTATIVE_POSES)
        e.close()


@pytest.mark.parametrize("env_id", ["adfq/StandupPose-v0", "adfq/Standup-v0"])
def test_passes_the_gymnasium_env_checker(env_id):
    e = gymnasium.make(env_id, render_mode="rgb_array").unwrapped  # unwrapped, but with a spec
    check_env(e, skip_render_check=False)
    e.close()


def test_seeded_resets_are_deterministic():
    a, b = StandupPoseEnv(), StandupPoseEnv()
    obs_a, _ = a.reset(seed=7)
    obs_b, _ = b.reset(seed=7)
    np.testing.assert_array_equal(obs_a, obs_b)
    np.testing.assert_array_equal(a.step(3)[0], b.step(3)[0])
    assert not np.array_equal(a.reset(seed=8)[0], obs_a)
    a.close()
    b.close()


def test_fallen_poses_lie_on_the_chosen_side(env):
    for seed, side, sign in ((0, "prone", 1.0), (1, "supine", -1.0)):
        obs, info = env.reset(seed=seed, options={"side": side})
        assert info["side"] == side
        assert sign * obs[N_JOINTS + 1] > 1.0  # pitch near ±π/2
        assert env.observation_space.contains(obs)


def test_rgb_array_render_is_a_camera_image():
    e = StandupPoseEnv(render_mode="rgb_array")
    e.reset(seed=0)
    frame = e.render()
    assert frame.dtype == np.uint8 and frame.shape == (120, 160, 3)
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 20
    e.close()
    assert StandupPoseEnv().render() is None


def test_manual_motion_m_f_stands_up_from_prone(env):
    env.reset(seed=0, options={"side": "prone"})
    terminated, truncated, rewards = play(env, M_F_ACTIONS)
    assert terminated and not truncated and len(rewards) == len(M_F_ACTIONS)
    assert env.is_standing()


def test_manual_motion_m_b_stands_up_from_supine(env):
    env.reset(seed=0, options={"side": "supine"})
    terminated, _, rewards = play(env, M_B_ACTIONS)
    assert terminated and len(rewards) == len(M_B_ACTIONS)


def test_step_limit_truncates_without_terminating():
    e = StandupPoseEnv(config=with_overrides(max_steps=2, motion_time=0.2, settle_time=0.1))
    e.reset(seed=0, options={"side": "prone"})
    _, _, term, trunc, _ = e.step(0)
    assert not term and not trunc
    _, _, term, trunc, _ = e.step(0)
    assert not term and trunc
    with pytest.raises(ValueError, match="action: must be in"):
        e.step(len(REPRESENTATIVE_POSES))
    e.close()


def test_discrete_state_is_the_nearest_representative_pose():
    e = StandupEnv()
    state, _ = e.reset(seed=0, options={"side": "prone"})
    assert e.observation_space.contains(state)
    for a in M_F_ACTIONS:
        state, *_ = e.step(a)
    assert state == STAND_ACTION
    e.close()


def test_observation_mirror_is_an_involution(env):
    obs, _ = env.reset(seed=3)
    mirrored = mirror_observation(obs)
    np.testing.assert_array_equal(mirror_observation(mirrored), obs)
    assert mirrored[N_JOINTS] == -obs[N_JOINTS] and mirrored[N_JOINTS + 1] == obs[N_JOINTS + 1]
