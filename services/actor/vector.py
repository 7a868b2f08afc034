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

__all__ = ["ASYNC_CONTEXT", "SUMMARY_KEY", "VectorKind", "make_vector_env", "reset", "step"]

VectorKind = Literal["sync", "async"]

SUMMARY_KEY = "episode_summary"
"""The info key under which an env describes an episode on its last step (a flat dict of
numbers); an actor adds it to that episode's record."""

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
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[int, dict]]:
    """Act once in every env.

    Args:
        vec: a vector env made by ``make_vector_env``.
        actions: [E] int.

    Returns:
        ``(next_obs, reward, terminated, truncated, obs, summaries)``: next_obs [E, *obs] holds
        the real last observation of an env whose episode ended; obs [E, *obs] is what each env
        shows now (the reset observation there); reward [E] float64; terminated, truncated [E]
        bool. Both are copies of the vector env's buffer in the wire dtype (uint8 kept, the rest
        float32), and one array when no episode ended (neither is written to afterwards).
        summaries maps an env whose episode ended to its last step's
        ``info["episode_summary"]`` (floats), for envs that give one.
    """
    obs, reward, terminated, truncated, info = vec.step(actions)
    now = _wire(obs, copy=True)
    ended = np.flatnonzero(np.logical_or(terminated, truncated))
    if len(ended) == 0:
        return now, reward, terminated, truncated, now, {}
    next_obs = now.copy()
    for i in ended:
        next_obs[i] = info["final_obs"][i]
    return next_obs, reward, terminated, truncated, now, _summaries(info, ended)


def _summaries(info: dict, ended: np.ndarray) -> dict[int, dict]:
    """Each ended env's ``episode_summary`` from the vector env's stacked ``final_info``."""
    final = info.get("final_info", {})
    stacked, has = final.get(SUMMARY_KEY), final.get("_" + SUMMARY_KEY)
    if stacked is None or has is None:
        return {}
    return {
        int(i): {key: float(column[i]) for key, column in stacked.items() if key[0] != "_"}
        for i in ended
        if has[i]
    }


def _wire(obs: np.ndarray, copy: bool) -> np.ndarray:
    """Observations as the wire carries them: uint8 kept, the rest float32."""
    dtype = obs.dtype if obs.dtype in (np.uint8, np.float32) else np.float32
    return np.array(obs, dtype=dtype, copy=copy)
