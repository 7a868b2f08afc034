"""Transition batches in the one layout the wire, the replay and the loss share.

`transition_columns` builds the flat `name -> numpy array` columns of N transitions
(`services.plumbing.wire.TRANSITION_COLUMNS`, TorchRL's keys flattened with "."), which a
torch-free actor sends as they are; `transition_rows` makes the nested TensorDict `[N]` of the
same columns (`rows_of`, which the wire's decode uses too). No caller spells the keys out by
hand.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from tensordict import TensorDict


def transition_columns(
    observation: Any,
    action: Any,
    reward: Any,
    next_observation: Any,
    terminated: Any,
    truncated: Any,
    weights_version: Any,
) -> dict[str, np.ndarray]:
    """The flat columns of N transitions.

    Arguments are numpy arrays or CPU tensors (`[N]` or `[N, 1]` for the reward and flags),
    `weights_version` an int or `[N]`; `done` is `terminated | truncated`. Dtypes are kept, so
    a wrong one still fails `encode`.
    """
    obs = np.asarray(observation)
    n = obs.shape[0]
    term = np.asarray(terminated).reshape(n, 1)
    trunc = np.asarray(truncated).reshape(n, 1)
    version = np.asarray(weights_version)
    return {
        "observation": obs,
        "action": np.asarray(action),
        "next.observation": np.asarray(next_observation),
        "next.reward": np.asarray(reward).reshape(n, 1),
        "next.done": term | trunc,
        "next.terminated": term,
        "next.truncated": trunc,
        "weights_version": np.full(n, version) if version.ndim == 0 else version,
    }


def transition_rows(
    observation: Any,
    action: Any,
    reward: Any,
    next_observation: Any,
    terminated: Any,
    truncated: Any,
    weights_version: Any,
) -> TensorDict:
    """The TensorDict `[N]` of `transition_columns(...)` (nested keys, shared memory)."""
    return rows_of(
        transition_columns(
            observation, action, reward, next_observation, terminated, truncated, weights_version
        )
    )


def rows_of(columns: dict[str, np.ndarray]) -> TensorDict:
    """The nested CPU TensorDict `[N]` of flat columns (`next.reward` -> `td["next", "reward"]`),
    sharing their memory: what the wire decodes and the replay stores."""
    import torch
    from tensordict import TensorDict

    n = next(iter(columns.values())).shape[0]
    flat = {key: torch.from_numpy(np.ascontiguousarray(v)) for key, v in columns.items()}
    return TensorDict(flat, batch_size=[n], device="cpu").unflatten_keys(".")
