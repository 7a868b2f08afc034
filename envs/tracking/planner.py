"""Search-based baseline planner (the thesis's ARVI comparison, sections 6.2 and 7.4.1).

No public ARVI implementation is usable, so this is our own anytime planner with the same
ingredients: it searches sequences of the 12 motion primitives over a 12-step horizon,
predicts every belief with the env's own Kalman model (``A``, ``W(q_b)``, the range-bearing
``H`` at the predicted belief mean, observed iff that mean would be in range, field of view and
line of sight), and maximises the information objective ``-sum_k sum_i log det Sigma_i``. It
knows the map: moves that would collide are never expanded. The search is a breadth-first
beam over depths with pruning

- spatial redundancy: of the nodes that reach the same (0.5 m cell, 30 degree heading bin)
  only the best is kept (an analogue of ARVI's epsilon-redundant covariances);
- a beam: at most ``beam_width`` nodes survive each depth;

and it is anytime: before each depth it checks the time already spent against
``time_budget`` (T_ARVI = 0.5 s), stops early when the next depth would not fit (or a node
budget is exhausted) and returns the best sequence found at the deepest finished depth. It
applies ``controls_per_plan`` = 5 controls of each plan and then replans (earlier if the agent
is not where the plan expected, e.g. when a target blocked a move). When no belief can be
observed the objective is flat, so a small term on the distance to the nearest belief breaks
ties (ARVI likewise follows the belief). :class:`RandomPolicy` and the one-step greedy planner
(:func:`greedy_policy`) are the reference points. Every policy has ``act(obs) -> action`` and
``reset(env)``, which the evaluation calls after each ``env.reset``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from envs.tracking.agent import ACTIONS, NUM_ACTIONS, se2_step_batch
from envs.tracking.sensor import HALF_FOV, SENSOR_RANGE


@dataclass
class PlanStats:
    """What the last search did.

    Attributes:
        depth: deepest depth completed (<= horizon).
        nodes: nodes generated (children evaluated), pruned ones included.
        elapsed: seconds spent searching.
        stopped: ``"horizon"``, ``"time"`` or ``"nodes"``: why the search ended.
        value: objective of the returned sequence.
    """

    depth: int = 0
    nodes: int = 0
    elapsed: float = 0.0
    stopped: str = "horizon"
    value: float = 0.0


@dataclass
class SearchPlanner:
    """Anytime beam search over motion primitives maximising ``-sum log det Sigma``.

    Attributes:
        horizon: planning depth in steps (12 in the thesis).
        controls_per_plan: controls of a plan applied before replanning (5).
        time_budget: seconds per plan; None for no time limit.
        max_nodes: cap on generated nodes per plan; None for no cap.
        beam_width: nodes kept per depth after pruning.
        distance_weight: weight of the tie-breaking distance to the nearest belief (per metre).
        cell: spatial pruning bin in metres.
        heading_bins: heading bins for pruning.
        goal: an (x, y) point the tie-breaking distance is measured to instead of the nearest
            belief mean (a scripted search sets it to its next waypoint); None: the beliefs.
    """

    horizon: int = 12
    controls_per_plan: int = 5
    time_budget: float | None = 0.5
    max_nodes: int | None = None
    beam_width: int = 64
    distance_weight: float = 0.01
    cell: float = 0.5
    heading_bins: int = 12
    goal: np.ndarray | None = None
    stats: PlanStats = field(default_factory=PlanStats)

    def __post_init__(self) -> None:
        if self.horizon < 1:
            raise ValueError(f"horizon: must be >= 1 (got {self.horizon})")
        if not 1 <= self.controls_per_plan <= self.horizon:
            raise ValueError(
                f"controls_per_plan: must be in [1, horizon] (got {self.controls_per_plan})"
            )
        if self.beam_width < 1:
            raise ValueError(f"beam_width: must be >= 1 (got {self.beam_width})")
        self._env: Any = None
        self._queue: list[int] = []
        self._expected: list[np.ndarray] = []

    def reset(self, env: Any) -> None:
        """Bind to an env after its reset (reads its map, pose and beliefs when planning)."""
        self._env = env.unwrapped
        self._queue = []
        self._expected = []

    def act(self, obs: Any) -> int:
        """Next control: the head of the current plan, replanning when it is used up.

        Raises:
            RuntimeError: if :meth:`reset` was not called with an env.
        """
        if self._env is None:
            raise RuntimeError("SearchPlanner.act() before reset(env)")
        if self._expected and not np.allclose(self._env.agent, self._expected[0], atol=1e-6):
            self._queue = []
        if not self._queue:
            self._queue = self.plan()[: self.controls_per_plan]
            self._expected = [self._env.agent.copy()]
        action = self._queue.pop(0)
        nxt = se2_step_batch(self._expected[0][None], ACTIONS[action][None])[0]
        self._expected = [nxt]
        return action

    def plan(self) -> list[int]:
        """Search from the bound env's current state.

        Returns:
            The best action sequence found (length = depth reached, >= 1).
        """
        env = self._env
        t0 = time.perf_counter()
        gm = env.map
        belief = env.belief
        a_mat, w_mat, v_mat = belief.A, belief.W, belief.V
        mean = belief.mean.copy()
        poses = env.agent[None, :].copy()
        covs = belief.cov[None].copy()
        value = np.zeros(1)
        seqs = np.zeros((1, 0), dtype=np.int64)
        stats = PlanStats()
        best_seq = np.array([NUM_ACTIONS - 2])  # v = 0, omega = 0: always collision-free
        last_depth_time = 0.0
        for depth in range(1, self.horizon + 1):
            m = poses.shape[0]
            elapsed = time.perf_counter() - t0
            if depth > 1 and self.time_budget is not None:
                if elapsed + last_depth_time > self.time_budget:
                    stats.stopped = "time"
                    break
            if depth > 1 and self.max_nodes is not None:
                if stats.nodes + m * NUM_ACTIONS > self.max_nodes:
                    stats.stopped = "nodes"
                    break
            d0 = time.perf_counter()
            child_pose = se2_step_batch(
                np.repeat(poses, NUM_ACTIONS, axis=0), np.tile(ACTIONS, (m, 1))
            )
            parent = np.repeat(np.arange(m), NUM_ACTIONS)
            action = np.tile(np.arange(NUM_ACTIONS), m)
            stats.nodes += child_pose.shape[0]
            still = ACTIONS[action, 0] == 0.0
            ok = still | ~gm.collides(child_pose[:, :2])
            child_pose, parent, action = child_pose[ok], parent[ok], action[ok]
            mean = mean @ a_mat.T if depth > 1 else mean
            child_cov = covs[parent]
            child_cov = self._update(child_cov, child_pose, mean, v_mat, gm)
            logdet = np.linalg.slogdet(child_cov)[1]  # [K, n]
            child_val = value[parent] - logdet.sum(axis=1)
            child_cov = a_mat @ child_cov @ a_mat.T + w_mat
            points = mean[:, :2] if self.goal is None else np.asarray(self.goal)[None, :2]
            dist = np.min(
                np.hypot(
                    points[None, :, 0] - child_pose[:, None, 0],
                    points[None, :, 1] - child_pose[:, None, 1],
                ),
                axis=1,
            )
            score = child_val - self.distance_weight * dist
            keep = self._prune(child_pose, score)
            poses, covs = child_pose[keep], child_cov[keep]
            value = child_val[keep]
            seqs = np.concatenate([seqs[parent[keep]], action[keep, None]], axis=1)
            best = int(np.argmax(score[keep]))
            best_seq = seqs[best]
            stats.depth = depth
            stats.value = float(value[best])
            last_depth_time = time.perf_counter() - d0
        stats.elapsed = time.perf_counter() - t0
        self.stats = stats
        return [int(a) for a in best_seq]

    def _update(
        self,
        cov: np.ndarray,
        poses: np.ndarray,
        mean: np.ndarray,
        v_mat: np.ndarray,
        gm: Any,
    ) -> np.ndarray:
        """Kalman covariance update ``[K, n, 4, 4]`` where the mean would be observed."""
        d = mean[None, :, :2] - poses[:, None, :2]  # [K, n, 2]
        r2 = np.maximum(d[..., 0] ** 2 + d[..., 1] ** 2, 1e-12)
        r = np.sqrt(r2)
        bearing = (np.arctan2(d[..., 1], d[..., 0]) - poses[:, None, 2] + math.pi) % (
            2 * math.pi
        ) - math.pi
        vis = (r <= SENSOR_RANGE) & (np.abs(bearing) <= HALF_FOV)
        if vis.any():
            ki, ni = np.nonzero(vis)
            vis[ki, ni] = gm.line_of_sight(poses[ki, :2], mean[ni, :2])
        if not vis.any():
            return cov
        ki, ni = np.nonzero(vis)
        h = np.zeros((ki.size, 2, 4))
        dd, rr, rr2 = d[ki, ni], r[ki, ni], r2[ki, ni]
        h[:, 0, 0] = dd[:, 0] / rr
        h[:, 0, 1] = dd[:, 1] / rr
        h[:, 1, 0] = -dd[:, 1] / rr2
        h[:, 1, 1] = dd[:, 0] / rr2
        p = cov[ki, ni]
        ht = np.swapaxes(h, 1, 2)
        s = h @ p @ ht + v_mat
        gain = p @ ht @ np.linalg.inv(s)
        out = cov.copy()
        out[ki, ni] = p - gain @ h @ p
        return out

    def _prune(self, poses: np.ndarray, score: np.ndarray) -> np.ndarray:
        """Indices kept: best per (cell, heading bin), then the top ``beam_width``."""
        ix = np.floor(poses[:, 0] / self.cell).astype(np.int64)
        iy = np.floor(poses[:, 1] / self.cell).astype(np.int64)
        ih = np.floor((poses[:, 2] + math.pi) / (2 * math.pi) * self.heading_bins).astype(np.int64)
        key = (ix * 100003 + iy) * (self.heading_bins + 1) + ih
        order = np.lexsort((-score, key))
        first = np.ones(order.size, dtype=bool)
        first[1:] = key[order][1:] != key[order][:-1]
        uniq = order[first]
        if uniq.size > self.beam_width:
            uniq = uniq[np.argsort(-score[uniq])[: self.beam_width]]
        return uniq


class RandomPolicy:
    """Uniformly random primitives from a seeded generator (the lower reference point)."""

    def __init__(self, seed: int = 0) -> None:
        self.seed = seed
        self.rng = np.random.default_rng(seed)

    def reset(self, env: Any) -> None:
        """Nothing to bind; the generator keeps running across episodes."""

    def act(self, obs: Any) -> int:
        return int(self.rng.integers(NUM_ACTIONS))


def greedy_policy(**kwargs: Any) -> SearchPlanner:
    """The one-step greedy planner: horizon 1, replanning every step."""
    return SearchPlanner(horizon=1, controls_per_plan=1, **kwargs)
