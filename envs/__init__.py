"""The project's gymnasium environments, registered on import.

`gymnasium.make("envs:adfq/Loop-v0")` imports this package and so registers
every id below; entry points are strings, so an env's module (and its heavy
dependencies) loads only when that env is made.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from functools import partial
from typing import Any

import gymnasium

_REGISTRY: dict[str, dict] = {
    "adfq/Loop-v0": {"entry_point": "envs.classic.loop:LoopEnv"},
    "adfq/Maze-v0": {"entry_point": "envs.classic.maze:MazeEnv"},
    "adfq/SimpleMDP-v0": {"entry_point": "envs.classic.simple_mdp:SimpleMDPEnv"},
    "adfq/CartPole-v0": {
        "entry_point": "envs.classic.cartpole:CartPoleEnv",
        "max_episode_steps": 200,
    },
    "adfq/StochasticCartPole-v0": {
        "entry_point": "envs.classic.cartpole:StochasticCartPoleEnv",
        "max_episode_steps": 200,
    },
    "adfq/TargetTracking-v0": {"entry_point": "envs.tracking.envs:TargetTrackingV0Env"},
    "adfq/TargetTracking-v1": {"entry_point": "envs.tracking.envs:TargetTrackingV1Env"},
    "adfq/ATTN-v0": {"entry_point": "envs.tracking.envs:ATTNEnv"},
    "adfq/StandupPose-v0": {"entry_point": "envs.standup.env:StandupPoseEnv"},
    "adfq/Standup-v0": {"entry_point": "envs.standup.env:StandupEnv"},
}


def register_all() -> None:
    """Register every project env id with gymnasium (idempotent)."""
    for env_id, kwargs in _REGISTRY.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, **kwargs)


register_all()


def env_factory(env_id: str, kwargs: dict[str, Any] | None = None) -> Callable[[], gymnasium.Env]:
    """A zero-argument constructor of env `env_id` (what actors, learner and evaluator build).

    ``ale:<Game>`` ids build the Atari pipeline of ``envs.atari``; anything else goes through
    ``gymnasium.make`` with the project's ids registered. The constructor pickles by reference,
    so a fresh worker process (``AsyncVectorEnv``) imports this package, and so the ids, first.
    """
    options = dict(kwargs or {})
    if env_id.startswith("ale:"):
        from envs.atari import make_atari

        return partial(make_atari, env_id.removeprefix("ale:"), **options)
    return partial(make_env, env_id, options)


def make_env(env_id: str, options: dict[str, Any]) -> gymnasium.Env:
    """``gymnasium.make(env_id, **options)`` with the project's ids registered.

    Chapter 6's ``adfq/TargetTracking-v0`` is meant: gymnasium's "out of date" warning (in
    colour, once per process, so once per async worker) is not shown for it.
    """
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r".*is out of date\. You should consider")
        return gymnasium.make(env_id, **options)


def env_spaces(env_id: str, kwargs: dict[str, Any] | None = None) -> tuple[Any, int]:
    """(observation space, number of actions) of env `env_id`, from one throwaway instance."""
    env = env_factory(env_id, kwargs)()
    try:
        return env.observation_space, int(env.action_space.n)
    finally:
        env.close()
