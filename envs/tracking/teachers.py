"""Scripted searches for a target that is not where its belief says: teachers for a warm start.

:class:`FrontierSearch` reads only the ATTN observation (``adfq/ATTN-v0``): until the target
is first seen it heads for whichever visit patch shows the most cells never scanned, and
after that it is the search planner. :class:`GuidedSearch` first drives to the belief with
the planner, as a search would, and only then searches. Both have the planner's interface,
``reset(env)`` after each ``env.reset`` and ``act(obs) -> action``. ``bench/ch7_clone.py``
clones them into the ATTN network; ``services/learner/warm_start.py`` pretrains on their
episodes (docs/reproducing.md, "What the agent does when the target is elsewhere").
"""

from __future__ import annotations

from typing import Any

import numpy as np

from envs.tracking import ATTN_MAP_SHAPE, ATTN_MAP_SIZE
from envs.tracking.agent import ACTIONS
from envs.tracking.planner import SearchPlanner

REACHED_M = 4.0
"""The belief mean within this distance counts as reached."""
NEAR_AHEAD = (slice(0, 8), slice(9, 16))
"""Rows and columns of the occupancy patch (ch 0) within about 3 m ahead and 1.2 m aside."""
MAX_REACH_M = 22.0
"""Beyond this distance from the belief the frontier search heads back toward it."""
_DISTANCE, _BEARING, _OBSERVED = 0, 1, 5
"""Indices of the first target's ``r_b``, ``alpha_b`` and ``observed`` among the features."""


def action_index(v: float, w: float) -> int:
    """The index of the (v [m/s], omega [rad/s]) motion primitive nearest to (v, w)."""
    return int(np.argmin(np.abs(ACTIONS[:, 0] - v) + np.abs(ACTIONS[:, 1] - w)))


class FrontierSearch:
    """A search written on the ATTN observation alone: until the target is first seen, go
    where the visit patches show the most cells never looked at (ch 1-4: left, right, ahead,
    behind; a free cell never scanned reads -1), turning away from an obstacle close ahead
    (ch 0) and back toward the belief beyond ``MAX_REACH_M``; after that, the planner.

    Args:
        budget: the planner's seconds per plan; None plans to its full depth every time
            (deterministic, and about as fast on this task).
    """

    def __init__(self, budget: float | None = None) -> None:
        self.planner = SearchPlanner(time_budget=budget)
        self.found = False

    def reset(self, env: Any) -> None:
        self.planner.reset(env)
        self.found = False

    def act(self, obs: Any) -> int:
        obs = np.asarray(obs)
        maps, feats = obs[:ATTN_MAP_SIZE].reshape(ATTN_MAP_SHAPE), obs[ATTN_MAP_SIZE:]
        distance, bearing = feats[_DISTANCE], feats[_BEARING]
        self.found = self.found or bool(feats[_OBSERVED] > 0.5)
        if self.found:
            return self.planner.act(obs)
        turn = 1.0 if maps[1].sum() <= maps[2].sum() else -1.0  # toward the less visited side
        if maps[0][NEAR_AHEAD].max() > 0.5:
            return action_index(0.0, turn * np.pi / 2)
        if distance > MAX_REACH_M:
            if abs(bearing) > 0.5:
                return action_index(1.0, np.sign(bearing) * np.pi / 2)
            return action_index(3.0, 0.0)
        unseen = [(maps[c] < -0.99).sum() for c in (1, 2, 3, 4)]
        best = int(np.argmax(unseen))
        if best == 2:
            return action_index(3.0, 0.0)
        if best == 3:
            return action_index(0.0, turn * np.pi / 2)
        return action_index(1.0, (1.0 if best == 0 else -1.0) * np.pi / 2)


class GuidedSearch(FrontierSearch):
    """The planner until the agent first comes within ``REACHED_M`` of the belief mean (or sees
    the target), then :class:`FrontierSearch`: navigation to the belief, then a search."""

    def __init__(self, budget: float | None = None) -> None:
        super().__init__(budget)
        self.reached = False

    def reset(self, env: Any) -> None:
        super().reset(env)
        self.reached = False

    def act(self, obs: Any) -> int:
        feats = np.asarray(obs)[ATTN_MAP_SIZE:]
        self.reached = self.reached or bool(feats[_DISTANCE] < REACHED_M)
        if not (self.reached or self.found or feats[_OBSERVED] > 0.5):
            return self.planner.act(obs)
        return super().act(obs)


TEACHERS = {
    "planner": lambda budget: SearchPlanner(time_budget=budget),
    "frontier": FrontierSearch,
    "guided": GuidedSearch,
}
"""The teachers by name, each a constructor of ``budget`` (the planner's ``time_budget``)."""


def make_teacher(name: str, budget: float | None = None) -> Any:
    """The teacher called ``name`` (a key of :data:`TEACHERS`).

    Raises:
        ValueError: for an unknown name.
    """
    if name not in TEACHERS:
        raise ValueError(f"teacher: unknown {name!r} (choose from {sorted(TEACHERS)})")
    return TEACHERS[name](budget)
