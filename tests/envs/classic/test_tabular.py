"""The chapter-4 domains: exact semantics, sampling statistics, gymnasium contract."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs  # noqa: F401  (registers the ids)
from envs.classic.loop import LoopEnv, loop_model
from envs.classic.maze import FLAG_CELLS, FREE_CELLS, MazeEnv, maze_decode, maze_model, maze_state
from envs.classic.simple_mdp import TEN_ACTION_REWARDS, SimpleMDPEnv, simple_mdp_model
from envs.classic.tabular import resolve_slip

UP, RIGHT, DOWN, LEFT = range(4)


def _det(model, s: int, a: int) -> tuple[int, float, bool]:
    """The intended outcome (u = 0 selects outcome 0, probability 1 - slip)."""
    nxt, r, term = model.sample(np.array([s]), np.array([a]), np.zeros(1))
    return int(nxt[0]), float(r[0]), bool(term[0])


def test_loop_every_deterministic_transition() -> None:
    m = loop_model(False)
    expected = {
        (0, 0): (1, 0.0), (0, 1): (5, 0.0),
        (1, 0): (2, 0.0), (1, 1): (2, 0.0), (2, 0): (3, 0.0), (2, 1): (3, 0.0),
        (3, 0): (4, 0.0), (3, 1): (4, 0.0), (4, 0): (0, 1.0), (4, 1): (0, 1.0),
        (5, 0): (0, 0.0), (5, 1): (6, 0.0), (6, 0): (0, 0.0), (6, 1): (7, 0.0),
        (7, 0): (0, 0.0), (7, 1): (8, 0.0), (8, 0): (0, 2.0), (8, 1): (0, 2.0),
    }  # fmt: skip
    for (s, a), (nxt, r) in expected.items():
        assert m.transition[s, a, nxt] == 1.0, (s, a)
        assert _det(m, s, a) == (nxt, r, False), (s, a)
    assert not m.terminal.any()


def test_loop_env_walks_both_loops() -> None:
    env = LoopEnv()
    obs, _ = env.reset(seed=0)
    assert obs == 0
    seen = [env.step(1)[:2] for _ in range(5)]
    assert seen == [(5, 0.0), (6, 0.0), (7, 0.0), (8, 0.0), (0, 2.0)]
    seen = [env.step(0)[:2] for _ in range(5)]
    assert seen == [(1, 0.0), (2, 0.0), (3, 0.0), (4, 0.0), (0, 1.0)]


def test_loop_slip_executes_other_action() -> None:
    m = loop_model(True)
    assert m.transition[0, 0, 5] == pytest.approx(0.1)
    assert m.transition[6, 1, 0] == pytest.approx(0.1)
    assert m.transition[4, 0, 0] == 1.0 and m.transition[8, 1, 0] == 1.0
    env = LoopEnv(slip=True)
    env.reset(seed=3)
    slips = 0
    for _ in range(3000):
        nxt = env.step(0)[0]  # from 0, a goes to 1; a slip to 5
        slips += nxt == 5
        env.reset()
    assert 0.08 < slips / 3000 < 0.12


def test_maze_layout_and_indexing() -> None:
    m = maze_model(False)
    assert len(FREE_CELLS) == 33 and m.num_states == 264 and m.num_actions == 4
    assert FLAG_CELLS == ((0, 2), (4, 6), (5, 0))
    assert m.initial_state == maze_state(0, 0, 0)
    assert m.terminal.sum() == 8 and all(
        maze_decode(s)[:2] == (0, 6) for s in np.flatnonzero(m.terminal)
    )
    for s in range(m.num_states):
        assert maze_state(*maze_decode(s)) == s
    with pytest.raises(ValueError, match="not a free cell"):
        maze_state(0, 1, 0)  # a wall


def test_maze_walls_flags_and_goal() -> None:
    m = maze_model(False)
    start = maze_state(0, 0, 0)
    assert _det(m, start, RIGHT) == (start, 0.0, False)  # wall at (0, 1)
    assert _det(m, start, UP) == (start, 0.0, False)  # off the grid
    assert _det(m, start, LEFT) == (start, 0.0, False)
    assert _det(m, start, DOWN) == (maze_state(1, 0, 0), 0.0, False)
    assert _det(m, maze_state(0, 3, 0), LEFT) == (maze_state(0, 2, 0b001), 0.0, False)
    assert _det(m, maze_state(4, 5, 0b001), RIGHT) == (maze_state(4, 6, 0b011), 0.0, False)
    assert _det(m, maze_state(4, 0, 0), DOWN) == (maze_state(5, 0, 0b100), 0.0, False)
    assert _det(m, maze_state(4, 6, 0b010), DOWN) == (maze_state(4, 6, 0b010), 0.0, False)  # wall
    for flags, reward in ((0b000, 0.0), (0b010, 1.0), (0b101, 2.0), (0b111, 3.0)):
        assert _det(m, maze_state(1, 6, flags), UP) == (maze_state(0, 6, flags), reward, True)
        assert _det(m, maze_state(0, 5, flags), RIGHT) == (maze_state(0, 6, flags), reward, True)


def test_maze_slip_goes_right_of_intended() -> None:
    m = maze_model(True)
    s = maze_state(2, 3, 0)
    for action, intended, slipped in (
        (UP, (1, 3), (2, 4)),
        (RIGHT, (2, 4), (3, 3)),
        (DOWN, (3, 3), (2, 2)),
        (LEFT, (2, 2), (1, 3)),
    ):
        assert m.transition[s, action, maze_state(*intended, 0)] == pytest.approx(0.9)
        assert m.transition[s, action, maze_state(*slipped, 0)] == pytest.approx(0.1)
    # From S, DOWN reaches (1, 0); its slip goes LEFT, off the grid, so the agent stays at S.
    env = MazeEnv(slip=True)
    env.reset(seed=5)
    stayed = 0
    for _ in range(3000):
        start, _ = env.reset()
        stayed += env.step(DOWN)[0] == start
    assert 0.08 < stayed / 3000 < 0.12


@pytest.mark.parametrize("num_actions", [2, 10])
def test_simple_mdp_rewards_and_probabilities(num_actions: int) -> None:
    env = SimpleMDPEnv(num_actions=num_actions)
    pairs = ((10.0, 0.0), (-5.0, 5.0)) if num_actions == 2 else TEN_ACTION_REWARDS
    env.reset(seed=11)
    for a, (x, y) in enumerate(pairs):
        high = 0
        n = 1500
        for _ in range(n):
            obs, _ = env.reset()
            obs, r, term, trunc, _ = env.step(int(a == 0))  # any action leads to s1
            assert (obs, r, term, trunc) == (1, 0.0, False, False)
            obs, r, term, trunc, _ = env.step(a)
            assert obs == 2 + a and term and not trunc
            assert r in (x, y)
            high += r == x and x != y
        if x != y:
            assert 0.17 < high / n < 0.23


def test_simple_mdp_model_expected_rewards() -> None:
    m = simple_mdp_model(2)
    assert m.num_states == 4 and m.terminal.tolist() == [False, False, True, True]
    assert m.expected_reward[1, 0, 2] == pytest.approx(2.0)
    assert m.expected_reward[1, 1, 3] == pytest.approx(3.0)
    assert m.transition[0, 1, 1] == 1.0


@pytest.mark.parametrize(
    ("env_id", "kwargs"),
    [
        ("adfq/Loop-v0", {}),
        ("adfq/Loop-v0", {"slip": True}),
        ("adfq/Maze-v0", {}),
        ("adfq/Maze-v0", {"slip": 0.1}),
        ("adfq/SimpleMDP-v0", {}),
        ("adfq/SimpleMDP-v0", {"num_actions": 10}),
    ],
)
def test_check_env_and_seeded_determinism(env_id: str, kwargs: dict) -> None:
    env = gymnasium.make(f"envs:{env_id}", **kwargs)
    check_env(env.unwrapped, skip_render_check=True)

    def rollout(seed: int) -> list:
        e = gymnasium.make(f"envs:{env_id}", **kwargs)
        e.action_space.seed(seed)
        obs, _ = e.reset(seed=seed)
        out = [obs]
        for _ in range(200):
            step = e.step(e.action_space.sample())
            out.append(step[:3])
            if step[2] or step[3]:
                out.append(e.reset()[0])
        return out

    assert rollout(7) == rollout(7)
    if kwargs.get("slip") or env_id.endswith("SimpleMDP-v0"):
        assert rollout(7) != rollout(8)


def test_bad_options_raise() -> None:
    with pytest.raises(ValueError, match="slip"):
        LoopEnv(slip=1.5)
    with pytest.raises(ValueError, match="num_actions"):
        SimpleMDPEnv(num_actions=3)
    assert resolve_slip(True) == 0.1 and resolve_slip(False) == 0.0
    env = LoopEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(2)
