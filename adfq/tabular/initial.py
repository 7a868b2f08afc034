"""The author's rule for the initial Q means: the first nonzero reward seen by random exploration.

The thesis does not state its tabular initial means. The author's code (coco66/ADFQ,
`classic_adfq`, `init_params`) uses, when no initial mean is given, the first nonzero reward r
that a uniformly random policy meets from the start state: every mean is r / (1 - gamma) in a
continuing domain (the value of earning r forever) and r in an episodic one; 0 if the episode
ends before any nonzero reward. Terminal states' means are 0 (the agents zero them through
`terminal_states`). This module is the rule on given reward sequences; the exploration itself
(an env or model sampler) belongs to the caller.
"""

from __future__ import annotations

import numpy as np

__all__ = ["first_reward_init"]


def first_reward_init(
    rewards: np.ndarray, terminal: np.ndarray, gamma: float, episodic: bool
) -> np.ndarray:
    """Initial mean per seed from random-exploration transitions.

    Args:
        rewards: [T, B] rewards of T random-exploration steps per seed, from the start state.
        terminal: [T, B] bool, True where the step ended the episode.
        gamma: discount in [0, 1).
        episodic: True if the domain has terminal states (then no 1 / (1 - gamma) scaling).

    Returns:
        [B] float64: r or r / (1 - gamma) for the first nonzero reward r; 0 where an episode
        ended first, or where neither happened within T steps.

    Raises:
        ValueError: on mismatched shapes or gamma outside [0, 1).
    """
    rewards = np.asarray(rewards, dtype=np.float64)
    terminal = np.asarray(terminal, dtype=bool)
    if rewards.ndim != 2 or terminal.shape != rewards.shape:
        raise ValueError(
            f"rewards, terminal: expected equal shapes [T, B], got {rewards.shape}, "
            f"{terminal.shape}"
        )
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"gamma: must be in [0, 1) (got {gamma})")
    # The reward of the step that ends an episode still counts (it is seen before the end).
    stop = (rewards != 0) | terminal
    found = stop.any(0)
    first = stop.argmax(0)
    r = np.where(found, rewards[first, np.arange(rewards.shape[1])], 0.0)
    return r if episodic else r / (1.0 - gamma)
