"""Policy iteration against Q* derived by hand (Loop, simple MDP) and by search (Maze)."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest

from adfq.tabular.planning import policy_evaluation, policy_iteration
from envs.classic.loop import loop_model
from envs.classic.maze import FLAG_CELLS, MAZE_LAYOUT, MAZE_MOVES, maze_model
from envs.classic.simple_mdp import TEN_ACTION_REWARDS, simple_mdp_model


def _q_star(model) -> np.ndarray:
    return policy_iteration(model.transition, model.expected_reward, model.gamma, model.terminal)


def test_loop_deterministic_closed_form() -> None:
    # The b-loop 0 -> 5 -> 6 -> 7 -> 8 -> 0 pays 2 on its 5th step, the a-loop 1 on its 5th:
    # V(0) = 2 g^4 / (1 - g^5); every other value follows by stepping back along a loop.
    g = 0.95
    v0 = 2 * g**4 / (1 - g**5)
    expected = np.zeros((9, 2))
    expected[0] = (g**4 + g**5 * v0, v0)
    for k, s in enumerate((1, 2, 3, 4)):  # k + 1 steps done on the a-loop
        expected[s] = g ** (3 - k) * 1 + g ** (4 - k) * v0
    for k, s in enumerate((5, 6, 7, 8)):
        stay = g ** (3 - k) * 2 + g ** (4 - k) * v0
        expected[s] = (g * v0, stay) if s != 8 else (stay, stay)
    np.testing.assert_allclose(_q_star(loop_model(False)), expected, rtol=1e-12)
    assert v0 == pytest.approx(7.2010, abs=1e-4)


def test_simple_mdp_thesis_values() -> None:
    q = _q_star(simple_mdp_model(2))
    np.testing.assert_allclose(q[1], [2.0, 3.0], atol=1e-12)
    np.testing.assert_allclose(q[0], [2.7, 2.7], atol=1e-12)
    np.testing.assert_allclose(q[2:], 0.0)


def test_simple_mdp_ten_actions() -> None:
    q = _q_star(simple_mdp_model(10))
    expected_s1 = np.array([0.2 * x + 0.8 * y for x, y in TEN_ACTION_REWARDS])
    np.testing.assert_allclose(q[1], expected_s1, atol=1e-12)
    np.testing.assert_allclose(q[0], 0.9 * expected_s1.max(), atol=1e-12)


def _maze_best_start_value(gamma: float) -> float:
    """max over flag sets of (#flags) gamma^(L - 1), L = BFS steps from S to G holding them."""
    rows, cols = len(MAZE_LAYOUT), len(MAZE_LAYOUT[0])
    start = ((0, 0), 0)
    dist = {start: 0}
    queue = deque([start])
    best = 0.0
    while queue:
        (r, c), flags = queue.popleft()
        if MAZE_LAYOUT[r][c] == "G":
            best = max(best, bin(flags).count("1") * gamma ** (dist[((r, c), flags)] - 1))
            continue
        for dr, dc in MAZE_MOVES:
            r2, c2 = r + dr, c + dc
            if not (0 <= r2 < rows and 0 <= c2 < cols) or MAZE_LAYOUT[r2][c2] == "W":
                continue
            f2 = flags | (1 << FLAG_CELLS.index((r2, c2)) if (r2, c2) in FLAG_CELLS else 0)
            if ((r2, c2), f2) not in dist:
                dist[((r2, c2), f2)] = dist[((r, c), flags)] + 1
                queue.append(((r2, c2), f2))
    return best


def test_maze_deterministic_start_value_matches_search() -> None:
    m = maze_model(False)
    q = _q_star(m)
    assert q[m.initial_state].max() == pytest.approx(_maze_best_start_value(0.95), rel=1e-10)
    assert np.all(q[m.terminal] == 0.0)


def test_stochastic_values_consistent() -> None:
    for model in (loop_model(True), maze_model(True)):
        q = _q_star(model)
        v = policy_evaluation(
            model.transition, model.expected_reward, model.gamma, model.terminal, q.argmax(1)
        )
        np.testing.assert_allclose(v, q.max(1), atol=1e-9)
        # The Bellman optimality equation holds at the fixed point.
        backup = (model.transition * (model.expected_reward + model.gamma * v)).sum(-1)
        np.testing.assert_allclose(np.where(model.terminal[:, None], 0.0, backup), q, atol=1e-9)
    assert _q_star(loop_model(True))[0].max() < _q_star(loop_model(False))[0].max()


def test_bad_inputs_raise() -> None:
    m = loop_model(False)
    with pytest.raises(ValueError, match="gamma"):
        policy_iteration(m.transition, m.expected_reward, 1.0, m.terminal)
    with pytest.raises(ValueError, match="R"):
        policy_iteration(m.transition, m.expected_reward[:, :, :3], 0.9, m.terminal)
    with pytest.raises(ValueError, match="sum to 1"):
        policy_iteration(0.5 * m.transition, m.expected_reward, 0.9, m.terminal)
