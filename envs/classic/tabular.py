"""Exact tabular models of the chapter-4 domains and the gymnasium env that samples them.

Each finite domain of thesis 4.6-4.7 (the simple MDP of Fig 4.3, Loop and Maze
of Fig 4.6, after Dearden et al.) is written once as a `TabularModel`: for every
state-action pair a short list of K outcomes (next state, reward, probability).
Everything else is derived from that one table: the transition tensor P[s, a, s']
and expected rewards R[s, a, s'] that policy iteration (section 2.2.1) needs,
the batched sampler that the reproduce experiments use to run many seeds at once,
and `TabularEnv`, the gymnasium env that samples one transition at a time. So the
Q* an experiment is scored against and the dynamics an agent sees cannot disagree.

Terminal states are absorbing and worth 0: a transition into one ends the episode.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

__all__ = ["TabularModel", "TabularEnv", "resolve_slip", "DEFAULT_SLIP"]

#: Slip probability of the thesis's stochastic variants (section 4.7.2).
DEFAULT_SLIP = 0.1


def resolve_slip(slip: float | bool) -> float:
    """Turn a `slip` option into a probability.

    Args:
        slip: True for the thesis's stochastic variant (0.1), False for 0.0, or a
            probability in [0, 1].

    Returns:
        The slip probability as a float.

    Raises:
        ValueError: if the probability is outside [0, 1].
    """
    if isinstance(slip, bool | np.bool_):
        return DEFAULT_SLIP if slip else 0.0
    value = float(slip)
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"slip: must be a probability in [0, 1] (got {slip})")
    return value


@dataclass(frozen=True, eq=False)
class TabularModel:
    """A finite MDP as K outcomes per state-action pair.

    Attributes:
        name: short domain name ("loop", "maze", "simple_mdp").
        next_state: [S, A, K] int64 next state of each outcome.
        reward: [S, A, K] float64 reward of each outcome.
        prob: [S, A, K] float64 probability of each outcome; sums to 1 over K.
        terminal: [S] bool, absorbing zero-value states that end an episode.
        initial_state: the state every episode starts in.
        gamma: discount factor of the domain.
    """

    name: str
    next_state: np.ndarray
    reward: np.ndarray
    prob: np.ndarray
    terminal: np.ndarray
    initial_state: int
    gamma: float

    def __post_init__(self) -> None:
        shape = self.next_state.shape
        if len(shape) != 3:
            raise ValueError(f"next_state: expected shape [S, A, K], got {shape}")
        for field in ("reward", "prob"):
            if getattr(self, field).shape != shape:
                raise ValueError(
                    f"{field}: expected shape {shape}, got {getattr(self, field).shape}"
                )
        if self.terminal.shape != (shape[0],):
            raise ValueError(f"terminal: expected shape [{shape[0]}], got {self.terminal.shape}")
        if not np.allclose(self.prob.sum(-1), 1.0) or (self.prob < 0).any():
            raise ValueError("prob: each [s, a] row must be a distribution over K outcomes")
        if self.next_state.min() < 0 or self.next_state.max() >= shape[0]:
            raise ValueError("next_state: indices must lie in [0, S)")
        if not 0.0 <= self.gamma < 1.0:
            raise ValueError(f"gamma: must be in [0, 1) (got {self.gamma})")

    @property
    def num_states(self) -> int:
        """Number of states S."""
        return int(self.next_state.shape[0])

    @property
    def num_actions(self) -> int:
        """Number of actions A."""
        return int(self.next_state.shape[1])

    def _by_next_state(self, weights: np.ndarray) -> np.ndarray:
        """[S, A, S] sum of `weights` [S, A, K] over the outcomes that lead to each next state."""
        s, a, k = self.next_state.shape
        out = np.zeros((s, a, s))
        rows, cols = np.meshgrid(np.arange(s), np.arange(a), indexing="ij")
        for j in range(k):
            np.add.at(out, (rows, cols, self.next_state[:, :, j]), weights[:, :, j])
        return out

    @cached_property
    def transition(self) -> np.ndarray:
        """[S, A, S] probability P[s, a, s'] of each next state."""
        return self._by_next_state(self.prob)

    @cached_property
    def expected_reward(self) -> np.ndarray:
        """[S, A, S] expected reward R[s, a, s'] given the transition (0 where P = 0)."""
        total = self._by_next_state(self.prob * self.reward)
        p = self.transition
        return np.divide(total, p, out=np.zeros_like(total), where=p > 0)

    @cached_property
    def reachable(self) -> np.ndarray:
        """[S] bool, states reachable from the initial state under some policy."""
        seen = np.zeros(self.num_states, dtype=bool)
        seen[self.initial_state] = True
        frontier = [self.initial_state]
        support = self.transition.sum(1) > 0
        while frontier:
            s = frontier.pop()
            if self.terminal[s]:
                continue
            for nxt in np.flatnonzero(support[s] & ~seen):
                seen[nxt] = True
                frontier.append(int(nxt))
        return seen

    def sample(
        self, state: np.ndarray, action: np.ndarray, u: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Sample one transition for a batch of (state, action) pairs.

        Args:
            state: [B] int current states.
            action: [B] int actions.
            u: [B] uniforms in [0, 1) that pick the outcome (inverse CDF over K).

        Returns:
            (next_state [B] int64, reward [B] float64, terminal [B] bool).
        """
        cum = np.cumsum(self.prob[state, action], axis=-1)
        k = np.minimum((u[:, None] >= cum).sum(-1), cum.shape[-1] - 1)
        nxt = self.next_state[state, action, k]
        return nxt, self.reward[state, action, k], self.terminal[nxt]


class TabularEnv(gymnasium.Env):
    """A gymnasium env that steps a `TabularModel` (Discrete observations and actions).

    Episodes start in `model.initial_state` and end (terminated) on entering a
    terminal state; a domain without terminal states (Loop) never ends by itself.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, model: TabularModel) -> None:
        self.model = model
        self.observation_space = spaces.Discrete(model.num_states)
        self.action_space = spaces.Discrete(model.num_actions)
        self._state: int | None = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[int, dict[str, Any]]:
        super().reset(seed=seed)
        self._state = self.model.initial_state
        return self._state, {}

    def step(self, action: Any) -> tuple[int, float, bool, bool, dict[str, Any]]:
        if self._state is None:
            raise RuntimeError("step() called before reset()")
        if not self.action_space.contains(action):
            raise ValueError(f"action: must be in [0, {self.model.num_actions}) (got {action})")
        nxt, reward, terminal = self.model.sample(
            np.array([self._state]), np.array([int(action)]), self.np_random.random(1)
        )
        self._state = int(nxt[0])
        return self._state, float(reward[0]), bool(terminal[0]), False, {}
