"""An actor's envs as one gymnasium vector env: ``SyncVectorEnv`` in the actor's process, or
``AsyncVectorEnv`` with one worker process per env for envs whose step is expensive (stand-up).

Both reset an env in the same step that ends its episode (``AutoresetMode.SAME_STEP``) and keep
the real last observation in ``info["final_obs"]``; ``step`` puts it back into the next
observations, so a transition stored at an episode end carries the observation the episode ended
on, never the reset one. Resets after the first are unseeded, as a plain ``env.reset()`` is: each
env draws from its own generator, seeded once, so the stream is the one the envs give when
stepped one by one.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Literal

import gymnasium as gym
import numpy as np
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv, VectorEnv

__all__ = ["ASYNC_CONTEXT", "VectorKind", "make_vector_env", "reset", "step"]

VectorKind = Literal["sync", "async"]

ASYNC_CONTEXT = "forkserver"
"""How async workers start: not ``fork``, which would copy the actor's Zenoh and torch threads'
locks into a child mid-use; a forkserver starts each worker quickly from a clean process."""


def make_vector_env(
    factory: Callable[[], gym.Env], num_envs: int, kind: VectorKind = "sync"
) -> VectorEnv:
    """``num_envs`` envs from ``factory``, stepped together.

    Args:
        factory: builds one env; for ``"async"`` it must pickle (``envs.env_factory``'s does).
        num_envs: how many envs.
        kind: ``"sync"`` (in this process, one after another) or ``"async"`` (a process each).

    Raises:
        ValueError: for an unknown ``kind``.
    """
    fns = [factory] * num_envs
    if kind == "sync":
        return SyncVectorEnv(fns, copy=False, autoreset_mode=AutoresetMode.SAME_STEP)
    if kind == "async":
        return AsyncVectorEnv(
            fns, copy=False, context=ASYNC_CONTEXT, autoreset_mode=AutoresetMode.SAME_STEP
        )
    raise ValueError(f"env.vector: must be 'sync' or 'async' (got {kind!r})")


def reset(vec: VectorEnv, seeds: Sequence[int]) -> np.ndarray:
    """Reset env i with ``seeds[i]``; the observations [E, *obs] (a copy, wire dtype)."""
    obs, _ = vec.reset(seed=list(seeds))
    return _wire(obs, copy=True)


def step(
    vec: VectorEnv, actions: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Act once in every env.

    Args:
        vec: a vector env made by ``make_vector_env``.
        actions: [E] int.

    Returns:
        ``(next_obs, reward, terminated, truncated, obs)``: next_obs [E, *obs] holds the real
        last observation of an env whose episode ended; obs [E, *obs] is what each env shows
        now (the reset observation there); reward [E] float64; terminated, truncated [E] bool.
        Both are copies of the vector env's buffer in the wire dtype (uint8 kept, the rest
        float32), and one array when no episode ended (neither is written to afterwards).
    """
    obs, reward, terminated, truncated, info = vec.step(actions)
    now = _wire(obs, copy=True)
    ended = np.flatnonzero(np.logical_or(terminated, truncated))
    if len(ended) == 0:
        return now, reward, terminated, truncated, now
    next_obs = now.copy()
    for i in ended:
        next_obs[i] = info["final_obs"][i]
    return next_obs, reward, terminated, truncated, now


def _wire(obs: np.ndarray, copy: bool) -> np.ndarray:
    """Observations as the wire carries them: uint8 kept, the rest float32."""
    dtype = obs.dtype if obs.dtype in (np.uint8, np.float32) else np.float32
    return np.array(obs, dtype=dtype, copy=copy)
