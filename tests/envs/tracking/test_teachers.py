"""The scripted searches: their rules on hand-made observations, and a whole episode."""

from __future__ import annotations

import numpy as np
import pytest

from envs import env_factory
from envs.tracking import ATTN_MAP_SHAPE, ATTN_MAP_SIZE, attn_obs_dim
from envs.tracking.agent import ACTIONS
from envs.tracking.planner import SearchPlanner
from envs.tracking.teachers import FrontierSearch, GuidedSearch, make_teacher


def _obs(distance=8.0, bearing=0.0, observed=0.0, unseen_in=None, obstacle_ahead=False):
    maps = np.zeros(ATTN_MAP_SHAPE, dtype=np.float32)
    if unseen_in is not None:
        maps[unseen_in][:] = -1.0
    if obstacle_ahead:
        maps[0][2, 12] = 1.0
    feats = np.zeros(attn_obs_dim(1) - ATTN_MAP_SIZE, dtype=np.float32)
    feats[[0, 1, 5]] = distance, bearing, observed
    return np.concatenate([maps.ravel(), feats])


def _motion(action):
    return tuple(ACTIONS[action])


def test_the_frontier_search_heads_for_the_least_scanned_patch_and_away_from_obstacles():
    search = FrontierSearch()
    assert _motion(search.act(_obs(unseen_in=3))) == (3.0, 0.0)  # further ahead: straight on
    assert _motion(search.act(_obs(unseen_in=1))) == (1.0, np.pi / 2)  # left patch: turn left
    assert _motion(search.act(_obs(unseen_in=2))) == (1.0, -np.pi / 2)
    v, w = _motion(search.act(_obs(unseen_in=3, obstacle_ahead=True)))
    assert v == 0.0 and abs(w) == pytest.approx(np.pi / 2)  # turn in place before the obstacle
    v, w = _motion(search.act(_obs(distance=30.0, bearing=1.0, unseen_in=2)))
    assert w == pytest.approx(np.pi / 2)  # too far from the belief: back toward it


@pytest.mark.parametrize("name", ["frontier", "guided"])
def test_a_teacher_plays_the_same_episode_twice_and_the_guided_one_starts_as_the_planner(name):
    env = env_factory("adfq/ATTN-v0", {"freeze_until_seen": True})()
    runs = []
    for _ in range(2):
        teacher, planner = make_teacher(name), SearchPlanner(time_budget=None)
        obs, _ = env.reset(seed=5)
        teacher.reset(env)
        planner.reset(env)
        first = (teacher.act(obs), planner.act(obs))
        actions = [first[0]]
        for _ in range(40):
            obs, *_ = env.step(actions[-1])
            actions.append(teacher.act(obs))
        runs.append(actions)
    assert runs[0] == runs[1]
    if isinstance(teacher, GuidedSearch):
        assert first[0] == first[1]
    with pytest.raises(ValueError, match="teacher: unknown 'sweep'"):
        make_teacher("sweep")
