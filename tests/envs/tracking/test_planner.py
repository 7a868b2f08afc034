"""Baseline planner: tracks a slow, fully known target; anytime and node budgets."""

from __future__ import annotations

import numpy as np
import pytest

from envs.tracking.envs import TargetTrackingV1Env
from envs.tracking.evaluation import run_episode
from envs.tracking.planner import RandomPolicy, SearchPlanner, greedy_policy


def _env():
    # Empty map, target model known to the belief (q = q_b), slow target near its belief.
    return TargetTrackingV1Env(
        map_name="empty", q=0.05, q_b=0.05, v_max=1.0, a2b=(3, 8), b2t=(0, 1), episode_len=60
    )


def test_planner_keeps_a_slow_target_observed():
    env = _env()
    planner = SearchPlanner(horizon=6, controls_per_plan=3, time_budget=None, beam_width=32)
    jp, jr, seen = [], [], []
    for seed in range(2):
        res = run_episode(env, planner, seed, q_belief=0.05)
        jp.append(res.metrics["J_bar"])
        seen.append(res.observed.mean())
        jr.append(run_episode(env, RandomPolicy(seed), seed, q_belief=0.05).metrics["J_bar"])
        assert res.collisions == 0
    assert min(seen) > 0.8
    assert np.mean(jp) > np.mean(jr) + 0.3
    greedy = run_episode(env, greedy_policy(), 0, q_belief=0.05).metrics["J_bar"]
    assert greedy > np.mean(jr)


def test_node_budget_makes_the_search_stop_early():
    env = _env()
    env.reset(seed=0)
    full = SearchPlanner(time_budget=None)
    full.reset(env)
    seq = full.plan()
    assert full.stats.stopped == "horizon" and full.stats.depth == 12 and len(seq) == 12
    capped = SearchPlanner(time_budget=None, max_nodes=500)
    capped.reset(env)
    seq = capped.plan()
    assert capped.stats.stopped == "nodes" and capped.stats.nodes <= 500
    assert 1 <= capped.stats.depth < 12 and len(seq) == capped.stats.depth


def test_time_budget_is_anytime():
    env = _env()
    env.reset(seed=0)
    planner = SearchPlanner(time_budget=0.0)  # no time: only the first depth is searched
    planner.reset(env)
    seq = planner.plan()
    assert planner.stats.stopped == "time" and planner.stats.depth == 1 and len(seq) == 1
    assert 0 <= seq[0] < 12
    assert planner.act(None) in range(12)


def test_planner_never_collides_in_obstacle_maps():
    env = TargetTrackingV1Env(
        map_name="train", a2b=(15, 20), b2t=(0, 3), blocked=True, episode_len=40
    )
    res = run_episode(env, SearchPlanner(horizon=6, time_budget=None, beam_width=16), 1, 0.5)
    assert res.collisions == 0


def test_bad_config():
    with pytest.raises(ValueError, match="controls_per_plan"):
        SearchPlanner(horizon=3, controls_per_plan=5)
    with pytest.raises(RuntimeError, match="reset"):
        SearchPlanner().act(None)


def test_a_goal_replaces_the_belief_as_what_an_unobserved_search_heads_for():
    env = TargetTrackingV1Env(map_name="empty", a2b=(15, 16), b2t=(0, 1), episode_len=40)
    env.reset(seed=3)
    start = env.agent[:2].copy()
    belief = env.belief.mean[0, :2].copy()
    goal = start + (start - belief)  # the opposite way from the belief
    planner = SearchPlanner(horizon=6, time_budget=None, beam_width=32, goal=goal)
    planner.reset(env)
    for _ in range(20):
        env.step(planner.act(None))
    moved = env.agent[:2]
    assert np.linalg.norm(moved - goal) < np.linalg.norm(start - goal) - 5.0
    assert np.linalg.norm(moved - belief) > np.linalg.norm(start - belief)
