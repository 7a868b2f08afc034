"""Gymnasium target-tracking environments of thesis chapters 6 and 7.

- ``TargetTrackingV0Env`` (``adfq/TargetTracking-v0``, chapter 6): reflecting double
  integrator with a fully known model, the feature observation of Eq 6.8-6.9 and the reward
  of Eq 6.7.
- ``TargetTrackingV1Env`` (``adfq/TargetTracking-v1``, chapter 7): repulsion and collision
  re-aim (Eq 7.3-7.9), a belief that knows only ``A`` and ``W(q_b)``, the feature observation
  and the reward ``0.1 mean(-log det Sigma)`` with a collision penalty.
- ``ATTNEnv`` (``adfq/ATTN-v0``): as v1, observation = five egocentric patches + features.

Step order (docs/reproducing.md, "Step order"): agent moves -> targets move -> observe and
Kalman update -> reward from the posterior -> Kalman predict -> observation from the
prediction -> visit map decay/refresh.
Episodes last ``episode_len`` (T = 100) steps and end with ``truncated=True``; the env never
terminates. Every random draw (map, poses, target noise, sensor noise) derives from the env's
``np_random``, so ``reset(seed=s)`` fixes the whole episode for a fixed action sequence. Target
motion and sensor noise draw from two child streams spawned at reset, so a target's noise
sequence does not depend on what the agent does (evaluation episodes stay comparable across
methods).

Observation layout (float32, Box):

- features, size ``6 N + 2``: per target i ``[r_b, alpha_b, rdot_b, alphadot_b,
  log det Sigma_{t+1|t}, observed]`` then ``[o_r, o_alpha]`` (closest obstacle in view, or
  (10, pi)). See :data:`envs.tracking.FEATURE_LAYOUT`.
- ATTN: ``5 * 25 * 25`` patch values (``[5, 25, 25]`` channels-first, see
  :mod:`envs.tracking.visitmap`) followed by the ``6 N + 2`` features.

Constructor options (all envs): ``num_targets``, ``map_name`` (``"empty"``, ``"train"``,
``"unseen"``), ``obstacle_grow`` (cells added around every obstacle of a random map; 4 makes
them the size of the author's, see :mod:`envs.tracking.obstacles`), ``map_size`` (metres, empty
maps), ``q`` (true target noise), ``q_b`` (belief noise), ``v_max``, ``a2b``/``b2t`` (initial
distance ranges), ``blocked`` (None, True, False), ``p_blocked``, ``freeze_until_seen``
(evaluation), ``episode_len``, ``collision_penalty`` (what a step into an obstacle costs in
chapter 7's reward, below ``min(0, r)``; 1 as the author's code),
``reward_scale`` (chapter 7's reward, penalty included, times this; 1 as the thesis: a probe of
how the learners' scale-dependent settings meet |Q| ~ 200), ``render_mode``; ATTN
also ``side_patch_ahead`` (metres forward of the left/right visit patches' centres, see
:func:`envs.tracking.visitmap.patch_centres`).
``reset(options=...)`` accepts ``a2b``, ``b2t`` and ``blocked`` to override them for one episode.

The last step's ``info["episode_summary"]`` describes the episode for training diagnostics (how
often far targets are found while learning, not only in evaluation): its start (``a2b``, ``b2t``,
means over targets, in metres; ``blocked``, 1.0 if every agent->target line of sight was blocked
at the start), ``found`` (the fraction of targets ever observed), ``first_sight`` (the step of the
first observation, -1 if none), ``reach`` (the farthest the agent got from its nearest initial
belief mean, m) and ``collisions``; all floats.

Occlusion of the initial pose: ``blocked=True``/``False`` requires the agent->belief and
agent->target lines of sight to be blocked/clear. With ``blocked=None`` on a map with obstacles,
each reset draws ``blocked = True`` with probability ``p_blocked`` (else False); the default 0.5
is what the published environment's ``get_init_pose_random`` does, so half the training
episodes start occluded (navigation practice). ``p_blocked=None`` leaves the placement
unconstrained, which puts only ~8 % of chapter-7 training starts behind an obstacle.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from envs.tracking.agent import ACTIONS, NUM_ACTIONS, TAU, se2_step
from envs.tracking.belief import KalmanBelief
from envs.tracking.gridmap import GridMap
from envs.tracking.obstacles import MAX_GROW, random_obstacle_map
from envs.tracking.sensor import (
    MEAS_COV,
    SENSOR_RANGE,
    RayScan,
    cast_rays,
    measure,
    observable,
    relative_polar,
)
from envs.tracking.targets import TargetModel
from envs.tracking.visitmap import NUM_PATCHES, PATCH_CELLS, VisitMap, patch_centres

MAP_NAMES = ("empty", "train", "unseen")
RANDOM_MAP_SIZE = 72.4
TARGET_CLEARANCE = 1.0
"""The agent keeps its position when a move would bring it this close (m) to a target."""

# Bounds each feature is clipped into, so observations always lie in the Box.
_FEAT_LOW = np.array([0.0, -math.pi, -30.0, -50.0, -100.0, 0.0], dtype=np.float32)
_FEAT_HIGH = np.array([200.0, math.pi, 30.0, 50.0, 100.0, 1.0], dtype=np.float32)
_OBST_LOW = np.array([0.0, -math.pi], dtype=np.float32)
_OBST_HIGH = np.array([SENSOR_RANGE, math.pi], dtype=np.float32)
_MAX_AGENT_TRIES = 1000
_MAX_TARGET_TRIES = 100


def _range(name: str, value: Any) -> tuple[float, float]:
    lo, hi = (float(v) for v in value)
    if not 0 <= lo <= hi:
        raise ValueError(f"{name}: must be (lo, hi) with 0 <= lo <= hi (got {value})")
    return lo, hi


class TrackingEnv(gym.Env):
    """Shared machinery of the three variants (not registered itself).

    Subclasses set ``target_kind`` ("v0"/"v1"), ``reward_kind`` ("ch6"/"ch7") and
    ``use_maps`` (ATTN patches), plus the per-variant defaults in :meth:`_defaults`.

    Raises (constructor):
        ValueError: for an unknown map name, N < 1, a bad range, non-positive q/v_max, or a
            p_blocked outside [0, 1].
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}
    target_kind = "v1"
    reward_kind = "ch7"
    use_maps = False

    def __init__(
        self,
        num_targets: int = 1,
        map_name: str | None = None,
        map_size: float | None = None,
        q: float | None = None,
        q_b: float | None = None,
        v_max: float | None = None,
        a2b: tuple[float, float] | None = None,
        b2t: tuple[float, float] | None = None,
        blocked: bool | None = None,
        p_blocked: float | None = 0.5,
        freeze_until_seen: bool = False,
        episode_len: int = 100,
        repulsion_squared: bool = False,
        side_patch_ahead: float = 0.0,
        collision_penalty: float = 1.0,
        reward_scale: float = 1.0,
        obstacle_grow: int = 0,
        render_mode: str | None = None,
    ) -> None:
        if int(num_targets) < 1:
            raise ValueError(f"num_targets: must be >= 1 (got {num_targets})")
        self.num_targets = n = int(num_targets)
        d = self._defaults(n)
        self.map_name = d["map_name"] if map_name is None else map_name
        if self.map_name not in MAP_NAMES:
            raise ValueError(f"map_name: must be one of {MAP_NAMES} (got {self.map_name!r})")
        self.map_size = float(d["map_size"] if map_size is None else map_size)
        self.q = float(d["q"] if q is None else q)
        self.q_b = float(d["q_b"] if q_b is None else q_b)
        self.v_max = float(d["v_max"] if v_max is None else v_max)
        for name, val in (("q", self.q), ("q_b", self.q_b), ("v_max", self.v_max)):
            if not val > 0:
                raise ValueError(f"{name}: must be > 0 (got {val})")
        self.a2b = _range("a2b", d["a2b"] if a2b is None else a2b)
        self.b2t = _range("b2t", d["b2t"] if b2t is None else b2t)
        self.blocked = blocked
        if not -20.0 <= side_patch_ahead <= 20.0:
            raise ValueError(f"side_patch_ahead: must be in [-20, 20] m (got {side_patch_ahead})")
        self.patch_centres = patch_centres(float(side_patch_ahead))
        self.p_blocked = p_blocked
        if self.p_blocked is not None and not 0.0 <= self.p_blocked <= 1.0:
            raise ValueError(f"p_blocked: must be None or in [0, 1] (got {self.p_blocked})")
        self.freeze_until_seen = bool(freeze_until_seen)
        if int(episode_len) < 1:
            raise ValueError(f"episode_len: must be >= 1 (got {episode_len})")
        self.episode_len = int(episode_len)
        self.repulsion_squared = bool(repulsion_squared)
        if not 0.0 <= collision_penalty <= 1000.0:
            raise ValueError(f"collision_penalty: must be in [0, 1000] (got {collision_penalty})")
        self.collision_penalty = float(collision_penalty)
        if not 0.0 < reward_scale <= 100.0:
            raise ValueError(f"reward_scale: must be in (0, 100] (got {reward_scale})")
        self.reward_scale = float(reward_scale)
        if int(obstacle_grow) != obstacle_grow or not 0 <= obstacle_grow <= MAX_GROW:
            raise ValueError(
                f"obstacle_grow: must be an integer in [0, {MAX_GROW}] cells (got {obstacle_grow})"
            )
        self.obstacle_grow = int(obstacle_grow)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode: must be None or 'rgb_array' (got {render_mode!r})")
        self.render_mode = render_mode

        self.feature_dim = 6 * n + 2
        low = np.concatenate([np.tile(_FEAT_LOW, n), _OBST_LOW])
        high = np.concatenate([np.tile(_FEAT_HIGH, n), _OBST_HIGH])
        if self.use_maps:
            m = NUM_PATCHES * PATCH_CELLS * PATCH_CELLS
            low = np.concatenate([-np.ones(m, dtype=np.float32), low])
            high = np.concatenate([np.ones(m, dtype=np.float32), high])
        self._low, self._high = low.astype(np.float32), high.astype(np.float32)
        self.observation_space = spaces.Box(self._low, self._high, dtype=np.float32)
        self.action_space = spaces.Discrete(NUM_ACTIONS)
        self._empty_map = GridMap.empty(self.map_size) if self.map_name == "empty" else None
        self.map: GridMap | None = None
        self.visit: VisitMap | None = None

    def _defaults(self, n: int) -> dict[str, Any]:
        single = n == 1
        return {
            "map_name": "train",
            "map_size": RANDOM_MAP_SIZE,
            "q": 0.5 if single else 0.2,
            "q_b": 0.5 if single else 0.2,
            "v_max": 3.5 if single else 1.0,
            "a2b": (5.0, 20.0) if single else (5.0, 10.0),
            "b2t": (0.0, 20.0) if single else (0.0, 10.0),
        }

    # ----------------------------------------------------------------------------- reset
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        opts = dict(options or {})
        unknown = set(opts) - {"a2b", "b2t", "blocked"}
        if unknown:
            raise ValueError(f"options: unknown keys {sorted(unknown)}")
        a2b = _range("a2b", opts.get("a2b", self.a2b))
        b2t = _range("b2t", opts.get("b2t", self.b2t))
        blocked = opts.get("blocked", self.blocked)
        rng = self.np_random
        if self.map_name == "empty":
            assert self._empty_map is not None
            self.map = self._empty_map
            self.map_layout: list[tuple[str, float]] = []
        else:
            self.map, self.map_layout = random_obstacle_map(rng, self.map_name, self.obstacle_grow)
            if blocked is None and self.p_blocked is not None:
                blocked = bool(rng.random() < self.p_blocked)
        self.target_model = TargetModel(
            self.map,
            self.q,
            self.v_max,
            kind=self.target_kind,
            repulsion_squared=self.repulsion_squared,
        )
        self.agent, belief_pos, target_pos = self._sample_initial(rng, a2b, b2t, blocked)
        self._target_rng, self._sensor_rng = (
            np.random.default_rng(int(k)) for k in rng.integers(0, 2**63 - 1, size=2)
        )
        n = self.num_targets
        self.targets = np.zeros((n, 4))
        self.targets[:, :2] = target_pos
        self.belief = KalmanBelief(
            belief_pos, self.q_b, MEAS_COV, bounds=self.map.size, v_max=self.v_max
        )
        self.belief.predict()
        self.logdet_pred = self.belief.logdet()
        self.seen = np.zeros(n, dtype=bool) if self.freeze_until_seen else np.ones(n, bool)
        self.observed = np.zeros(n, dtype=bool)
        self._start_summary(belief_pos, target_pos)
        self.control = (0.0, 0.0)
        self.t = 0
        self.num_collisions = 0
        self.history: dict[str, list[np.ndarray]] = {
            "agent": [self.agent.copy()],
            "targets": [self.targets[:, :2].copy()],
        }
        self.visit = VisitMap(self.map, self.patch_centres) if self.use_maps else None
        scan = cast_rays(self.agent, self.map)
        if self.visit is not None:
            self.visit.refresh(scan.scanned)
        self.last_scan = scan
        return self._observation(scan), self._info(False)

    def _sample_initial(
        self,
        rng: np.random.Generator,
        a2b: tuple[float, float],
        b2t: tuple[float, float],
        blocked: bool | None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        gm = self.map
        assert gm is not None
        w, h = gm.size
        for _ in range(_MAX_AGENT_TRIES):
            xy = rng.uniform((0.0, 0.0), (w, h))
            if gm.collides_point(xy[0], xy[1]):
                continue
            agent = np.array([xy[0], xy[1], rng.uniform(-math.pi, math.pi)])
            beliefs, targets = [], []
            for _i in range(self.num_targets):
                pair = self._sample_pair(rng, agent, a2b, b2t, blocked)
                if pair is None:
                    break
                beliefs.append(pair[0])
                targets.append(pair[1])
            else:
                return agent, np.array(beliefs), np.array(targets)
        raise RuntimeError(
            f"could not place the agent, beliefs and targets (a2b={a2b}, b2t={b2t}, "
            f"blocked={blocked}) after {_MAX_AGENT_TRIES} agent poses"
        )

    def _sample_pair(
        self,
        rng: np.random.Generator,
        agent: np.ndarray,
        a2b: tuple[float, float],
        b2t: tuple[float, float],
        blocked: bool | None,
    ) -> tuple[np.ndarray, np.ndarray] | None:
        gm = self.map
        assert gm is not None
        for _ in range(_MAX_TARGET_TRIES):
            r_b = rng.uniform(*a2b)
            ang_b = rng.uniform(-math.pi, math.pi)
            b = agent[:2] + r_b * np.array([math.cos(ang_b), math.sin(ang_b)])
            r_t = rng.uniform(*b2t)
            ang_t = ang_b + rng.uniform(-0.5 * math.pi, 0.5 * math.pi)
            t = b + r_t * np.array([math.cos(ang_t), math.sin(ang_t)])
            if gm.collides_point(b[0], b[1]) or gm.collides_point(t[0], t[1]):
                continue
            if math.hypot(t[0] - agent[0], t[1] - agent[1]) < TARGET_CLEARANCE:
                continue
            if blocked is not None:
                clear = gm.line_of_sight(agent[:2], np.stack([b, t]))
                if blocked and clear.any():
                    continue
                if not blocked and not clear.all():
                    continue
            return b, t
        return None

    # ------------------------------------------------------------------------------ step
    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self.map is None:
            raise RuntimeError("step() called before reset()")
        a = int(action)
        if not 0 <= a < NUM_ACTIONS or a != action:
            raise ValueError(f"action: must be an integer in [0, {NUM_ACTIONS}) (got {action})")
        v, w = ACTIONS[a]
        x, y, th = se2_step(self.agent[0], self.agent[1], self.agent[2], v, w, TAU)
        collision = self.map.collides_point(x, y)
        near_target = bool(
            (np.hypot(self.targets[:, 0] - x, self.targets[:, 1] - y) < TARGET_CLEARANCE).any()
        )
        if collision or near_target:
            self.agent[2] = th
        else:
            self.agent[:] = (x, y, th)
        self.num_collisions += int(collision)
        self.control = (float(v), float(w))

        for i in range(self.num_targets):
            if self.seen[i]:
                self.targets[i] = self.target_model.step(self.targets[i], self._target_rng)

        self.observed = observable(self.agent, self.targets[:, :2], self.map)
        self._track_summary()
        if self.freeze_until_seen:
            self.seen |= self.observed
        z = measure(self.agent, self.targets[:, :2], self._sensor_rng)
        self.belief.update(self.agent, z, self.observed)
        scan = cast_rays(self.agent, self.map)
        reward = self._reward(self.belief.logdet(), collision, scan)
        self.belief.predict()
        self.logdet_pred = self.belief.logdet()
        if self.visit is not None:
            speed = float(np.hypot(self.belief.mean[:, 2], self.belief.mean[:, 3]).mean())
            self.visit.decay(speed)
            self.visit.refresh(scan.scanned)
        self.last_scan = scan
        self.t += 1
        self.history["agent"].append(self.agent.copy())
        self.history["targets"].append(self.targets[:, :2].copy())
        truncated = self.t >= self.episode_len
        info = self._info(collision)
        if truncated:
            info["episode_summary"] = self.episode_summary()
        return self._observation(scan), reward, False, truncated, info

    def _start_summary(self, belief_pos: np.ndarray, target_pos: np.ndarray) -> None:
        """Keep what ``episode_summary`` reports of the episode's start; beliefs/targets [N, 2]."""
        gm = self.map
        assert gm is not None
        self._belief0 = np.array(belief_pos, dtype=float).reshape(-1, 2)
        self._start = {
            "a2b": float(np.hypot(*(self._belief0 - self.agent[:2]).T).mean()),
            "b2t": float(np.hypot(*(np.asarray(target_pos) - self._belief0).T).mean()),
            "blocked": float(not gm.line_of_sight(self.agent[:2], np.asarray(target_pos)).any()),
        }
        self._ever_observed = np.zeros(self.num_targets, dtype=bool)
        self._first_sight = -1
        self._reach = 0.0

    def _track_summary(self) -> None:
        """Update the summary's running figures after the agent moved and looked (step t+1)."""
        if self._first_sight < 0 and self.observed.any():
            self._first_sight = self.t + 1
        self._ever_observed |= self.observed
        away = np.hypot(*(self._belief0 - self.agent[:2]).T).min()
        self._reach = max(self._reach, float(away))

    def episode_summary(self) -> dict[str, float]:
        """The episode so far, as the last step's ``info["episode_summary"]`` reports it."""
        return {
            **self._start,
            "found": float(self._ever_observed.mean()),
            "first_sight": float(self._first_sight),
            "reach": self._reach,
            "collisions": float(self.num_collisions),
        }

    def _reward(self, logdet_post: np.ndarray, collision: bool, scan: RayScan) -> float:
        if self.reward_kind == "ch7":
            r = 0.1 * float(np.mean(-logdet_post))
            if collision:
                r = min(0.0, r) - self.collision_penalty
            return r * self.reward_scale
        o_r, _ = scan.closest()
        p = min(1.0, 0.25 / (o_r * o_r)) if o_r < SENSOR_RANGE else 0.0
        if not self.observed.any():
            return -p
        r = -p + 0.1 * float(np.mean(-logdet_post)) - 0.1 * float(np.std(logdet_post))
        return max(0.0, r) + float(self.observed.mean())

    # ------------------------------------------------------------------------ observation
    def features(self, scan: RayScan) -> np.ndarray:
        """The ``[6 N + 2]`` feature vector of Eq 6.8-6.9 (float64, unclipped)."""
        n = self.num_targets
        mean = self.belief.mean
        r, alpha = relative_polar(self.agent, mean[:, :2])
        v, w = self.control
        th = self.agent[2]
        d = mean[:, :2] - self.agent[:2]
        dv = mean[:, 2:] - np.array([v * math.cos(th), v * math.sin(th)])
        rs = np.maximum(r, 1e-6)
        r_dot = (d[:, 0] * dv[:, 0] + d[:, 1] * dv[:, 1]) / rs
        a_dot = (d[:, 0] * dv[:, 1] - d[:, 1] * dv[:, 0]) / (rs * rs) - w
        out = np.empty(6 * n + 2)
        per = out[: 6 * n].reshape(n, 6)
        per[:, 0] = r
        per[:, 1] = alpha
        per[:, 2] = r_dot
        per[:, 3] = a_dot
        per[:, 4] = self.logdet_pred
        per[:, 5] = self.observed
        out[6 * n :] = scan.closest()
        return out

    def _observation(self, scan: RayScan) -> np.ndarray:
        feats = self.features(scan)
        if self.visit is not None:
            obs = np.concatenate([self.visit.patches(self.agent).ravel(), feats])
        else:
            obs = feats
        return np.clip(obs, self._low, self._high).astype(np.float32)

    def _info(self, collision: bool) -> dict[str, Any]:
        return {
            "observed": self.observed.copy(),
            "logdet_pred": self.logdet_pred.copy(),
            "collision": bool(collision),
            "num_collisions": self.num_collisions,
            "targets": self.targets[:, :2].copy(),
        }

    def render(self) -> np.ndarray | None:
        """An RGB frame ``[H, W, 3]`` uint8 of the current state (``render_mode="rgb_array"``)."""
        if self.render_mode != "rgb_array":
            return None
        from envs.tracking.render import draw_frame

        return draw_frame(self)


class TargetTrackingV0Env(TrackingEnv):
    """Chapter 6: reflecting target, fully known model (q = q_b = 0.01), Eq 6.7 reward.

    Defaults: an empty 100 m map for one target, 27 m for several; belief 3-8 m from the
    agent (section 6.5 draws targets within 8 m), target within 2 m of its belief.
    """

    target_kind = "v0"
    reward_kind = "ch6"

    def _defaults(self, n: int) -> dict[str, Any]:
        return {
            "map_name": "empty",
            "map_size": 100.0 if n == 1 else 27.0,
            "q": 0.01,
            "q_b": 0.01,
            "v_max": 3.0,
            "a2b": (3.0, 8.0),
            "b2t": (0.0, 2.0),
        }


class TargetTrackingV1Env(TrackingEnv):
    """Chapter 7 vector environment (random training-library maps by default)."""


class ATTNEnv(TrackingEnv):
    """Chapter 7 ATTN environment: egocentric patches followed by the features."""

    use_maps = True


__all__ = ["ATTNEnv", "TargetTrackingV0Env", "TargetTrackingV1Env", "TrackingEnv"]
