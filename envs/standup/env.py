"""Gymnasium envs of the stand-up task (thesis ch. 3): ``adfq/StandupPose-v0``, ``adfq/Standup-v0``.

An episode starts from a random fallen pose (prone or supine, random limbs, seeded). An action
is one representative pose (thesis 3.2): all joints move from the measured pose to its goal by
linear interpolation over ``motion_time``, hold it for ``settle_time``, and then the robot is
observed: the thesis code's 1 s motion, then a 0.5 s settle, at 120 Hz physics (the thesis code
observed at 2 s, at 240 Hz; the manual motions stand the robot up from all 15 evaluation poses
with either, in the same transitions, and this one runs 2.3x the actions per second:
``bench/standup_env.py``). The reward
is thesis 3.3's five-term sum (``envs.standup.reward``). Success — the stand pose reached with
|roll| < 0.4 rad and |pitch| < 0.5 rad, the thesis code's test — terminates; ``max_steps``
truncates.

``StandupPoseEnv`` observes the continuous pose (joint angles, IMU roll/pitch and rates, the
support pattern); ``StandupEnv`` observes the thesis's discrete state, the index of the nearest
representative pose in [q, roll, pitch] (the rule of thesis 3.2, with our key poses as centroids
until clustered ones exist).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from envs.standup.body.robot import Sim
from envs.standup.body.spec import LOWER, N_JOINTS, UPPER, mirror_joints, standing_torso_height
from envs.standup.poses import REPRESENTATIVE_POSES, STAND, KeyPose, fallen_pose
from envs.standup.reward import RewardConfig, reward_terms, reward_variables

STANDING_TORSO_HEIGHT = standing_torso_height()
"""Torso COM height of the upright robot in the zero pose [m] (0.3017)."""
_RATE_LIMIT = 50.0


@dataclass(frozen=True)
class StandupConfig:
    """Simulation, episode and success settings of the stand-up envs."""

    dt: float = 1.0 / 120.0
    """Physics time step [s] (the thesis code's 1/240 with ``control_substeps=2``,
    ``settle_time=1.0`` is its timing, at 43 % of the speed)."""
    solver_iterations: int = 20
    """pybullet constraint-solver iterations per step (pybullet's default 50 gives the same
    outcomes for M_F and M_B at 1.6× the cost)."""
    control_substeps: int = 1
    """Physics steps per servo command (120 Hz commands at the default dt)."""
    motion_time: float = 1.0
    """Duration of the linear interpolation to the goal pose [s]."""
    settle_time: float = 0.5
    """Hold time after the motion, before the observation [s]."""
    fall_time: float = 1.5
    """Time the robot falls and settles at reset, servos holding the random pose [s]."""
    spread: float = 0.5
    """Half-width of the random joint perturbation of fallen poses [rad]."""
    prone_probability: float = 0.5
    """Chance that a reset lies the robot on its chest rather than its back."""
    max_steps: int = 30
    """Actions per episode before truncation (the thesis code's declared timeout)."""
    success_roll: float = 0.4
    """|roll| bound of success [rad] (thesis code)."""
    success_pitch: float = 0.5
    """|pitch| bound of success [rad] (thesis code)."""
    stand_height_fraction: float = 0.85
    """Torso COM height, as a fraction of the upright one, above which the robot stands."""
    reward: RewardConfig = field(default_factory=RewardConfig)
    """Constants of the five reward terms."""


def mirror_observation(obs: np.ndarray) -> np.ndarray:
    """Left/right mirror of ``StandupPoseEnv`` observations ``[..., N_JOINTS + 8]`` (thesis 3.4).

    Joints by ``spec.mirror_joints``; roll and roll rate negate; pitch and pitch rate stay; the
    support pattern swaps feet and hands.
    """
    obs = np.asarray(obs)
    out = obs.copy()
    out[..., :N_JOINTS] = mirror_joints(obs[..., :N_JOINTS])
    out[..., N_JOINTS] = -obs[..., N_JOINTS]
    out[..., N_JOINTS + 2] = -obs[..., N_JOINTS + 2]
    support = obs[..., N_JOINTS + 4 :]
    out[..., N_JOINTS + 4 :] = support[..., [1, 0, 3, 2]]
    return out


class StandupPoseEnv(gymnasium.Env):
    """Stand up from a fallen pose; continuous pose observation, Discrete representative poses.

    Observation ``[N_JOINTS + 8]`` float32: joint angles [rad], roll, pitch [rad], roll and
    pitch rates [rad/s], support contacts [left foot, right foot, left hand, right hand].

    Args:
        render_mode: None or "rgb_array" (pybullet's TinyRenderer, headless).
        config: simulation and episode settings; defaults to ``StandupConfig()``.
        poses: the action table; defaults to ``poses.REPRESENTATIVE_POSES``.
        **overrides: ``StandupConfig`` fields replaced on top of ``config`` (numbers, so a run
            config's ``env.kwargs`` can set them, e.g. ``settle_time=0.5``).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 1}

    def __init__(
        self,
        render_mode: str | None = None,
        config: StandupConfig | None = None,
        poses: tuple[KeyPose, ...] = REPRESENTATIVE_POSES,
        **overrides: Any,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode: must be None or 'rgb_array' (got {render_mode!r})")
        self.render_mode = render_mode
        unknown = sorted(set(overrides) - {f.name for f in dataclasses.fields(StandupConfig)})
        if unknown:
            raise ValueError(f"{unknown[0]}: not a StandupConfig field")
        self.config = with_overrides(config, **overrides)
        self.poses = poses
        self.on_tick: Any = None
        """Called with no arguments after every control tick of an action (e.g. to film it)."""
        if not any(k is STAND for k in poses):
            raise ValueError("poses: the action table must contain poses.STAND")
        high = np.concatenate(
            [UPPER, [np.pi / 2, np.pi, _RATE_LIMIT, _RATE_LIMIT], np.ones(4)]
        ).astype(np.float32)
        low = np.concatenate(
            [LOWER, [-np.pi / 2, -np.pi, -_RATE_LIMIT, -_RATE_LIMIT], np.zeros(4)]
        ).astype(np.float32)
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self.action_space = spaces.Discrete(len(poses))
        self.sim = Sim(dt=self.config.dt)
        self._steps = 0
        self._init_observation()

    def _init_observation(self) -> None:
        """Called last by ``__init__``: a subclass that observes something else sets it up here."""

    # ------------------------------------------------------------------ gymnasium API

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Drop the robot in a random fallen pose; ``options={"side": "prone" | "supine"}``."""
        super().reset(seed=seed)
        options = options or {}
        cfg = self.config
        side = options.get("side")
        if side is None:
            side = "prone" if self.np_random.random() < cfg.prone_probability else "supine"
        q, quat = fallen_pose(self.np_random, side, cfg.spread)
        self.sim.reset()
        self.sim.p.setPhysicsEngineParameter(numSolverIterations=cfg.solver_iterations)
        self.sim.set_pose(q, base_pos=(0.0, 0.0, 1.0), base_orn=quat)
        lowest = min(
            self.sim.p.getAABB(self.sim.robot, i)[0][2]
            for i in [-1, *range(self.sim.p.getNumJoints(self.sim.robot))]
        )
        self.sim.set_pose(q, base_pos=(0.0, 0.0, 1.0 - lowest + 0.01), base_orn=quat)
        self.sim.step(round(cfg.fall_time / cfg.dt))
        self._steps = 0
        return self._observe(), {"side": side}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Move to representative pose ``action``, settle, observe; see the module docstring."""
        if not self.action_space.contains(action):
            raise ValueError(f"action: must be in [0, {self.action_space.n}) (got {action!r})")
        cfg = self.config
        goal = self.poses[int(action)]
        roll0, pitch0 = self.sim.attitude()
        height0 = self.sim.com_height()
        xi1 = self._move(goal.q)
        roll1, pitch1 = self.sim.attitude()
        height1 = self.sim.com_height()
        xi = reward_variables(
            xi1,
            (height0, height1),
            (pitch0, pitch1),
            (roll0, roll1),
            (goal.roll, goal.pitch),
            cfg.reward,
        )
        terms = reward_terms(xi, cfg.reward)
        self._steps += 1
        success = self.is_standing()
        truncated = not success and self._steps >= cfg.max_steps
        info = {"xi": xi, "reward_terms": terms, "success": success, "pose": goal.name}
        return self._observe(), float(terms.sum()), success, truncated, info

    def render(self) -> np.ndarray | None:
        """An RGB frame ``[120, 160, 3]`` uint8 in "rgb_array" mode, else None."""
        if self.render_mode != "rgb_array":
            return None
        return self.sim.render()

    def close(self) -> None:
        """Release the pybullet client."""
        self.sim.close()

    def move_to(self, q_goal: np.ndarray) -> float:
        """Execute an arbitrary goal pose ``[N_JOINTS]`` as an action would (no reward, no step
        count); returns ξ1. Used to collect pose data for clustering (thesis 3.2)."""
        return self._move(np.clip(np.asarray(q_goal, dtype=np.float64), LOWER, UPPER))

    # ------------------------------------------------------------------ internals

    def _move(self, goal: np.ndarray) -> float:
        """Interpolate to ``goal``, settle; return ξ1 accumulated over the control ticks."""
        cfg = self.config
        tick = cfg.control_substeps * cfg.dt
        n_move = max(1, round(cfg.motion_time / tick))
        n_settle = round(cfg.settle_time / tick)
        start = self.sim.joint_angles()
        omega = np.array(self.sim.p.getBaseVelocity(self.sim.robot)[1])
        xi1 = 0.0
        for k in range(1, n_move + n_settle + 1):
            phase = min(1.0, k / n_move)
            self.sim.command(start + phase * (goal - start))
            self.sim.step(cfg.control_substeps)
            omega_next = np.array(self.sim.p.getBaseVelocity(self.sim.robot)[1])
            xi1 += float(np.linalg.norm(omega_next - omega)) / tick
            omega = omega_next
            if self.on_tick is not None:
                self.on_tick()
        return xi1

    def is_standing(self) -> bool:
        """Success: torso up at standing height with |roll| and |pitch| within the bounds."""
        cfg = self.config
        roll, pitch = self.sim.attitude()
        height = float(self.sim.base_pose()[0][2])
        return bool(
            abs(roll) < cfg.success_roll
            and abs(pitch) < cfg.success_pitch
            and height > cfg.stand_height_fraction * STANDING_TORSO_HEIGHT
        )

    def _observe(self) -> np.ndarray:
        roll, pitch = self.sim.attitude()
        rates = self.sim.gyro()[:2]
        obs = np.concatenate(
            [self.sim.joint_angles(), [roll, pitch], rates, self.sim.support()]
        ).astype(np.float32)
        return np.clip(obs, self.observation_space.low, self.observation_space.high)


class StandupEnv(StandupPoseEnv):
    """``StandupPoseEnv`` observing the discrete state: the nearest representative pose.

    State i when i = argmin_k ‖z_k − u‖₂, u = [q, roll, pitch] and z_k = [q_goal, roll_goal,
    pitch_goal] of pose k (thesis 3.2).
    """

    def _init_observation(self) -> None:
        """The discrete state space, and the centroids a pose is matched against."""
        self.pose_observation_space = self.observation_space
        self.observation_space = spaces.Discrete(len(self.poses))
        self.centroids = np.array([np.concatenate([k.q, [k.roll, k.pitch]]) for k in self.poses])

    def state_index(self, u: np.ndarray) -> int:
        """The nearest centroid's index for u = [q, roll, pitch] ``[N_JOINTS + 2]``."""
        return int(np.argmin(np.linalg.norm(self.centroids - np.asarray(u), axis=1)))

    def _observe(self) -> Any:
        return self.state_index(np.concatenate([self.sim.joint_angles(), self.sim.attitude()]))


def with_overrides(config: StandupConfig | None = None, **changes: Any) -> StandupConfig:
    """``config`` (default ``StandupConfig()``) with fields replaced, e.g. ``settle_time=0.5``."""
    return dataclasses.replace(config or StandupConfig(), **changes)
