"""Transition batches in the one layout the wire, the replay and the loss share.

`transition_rows` builds the TensorDict `[N]` an actor sends
(`services.plumbing.wire.TRANSITION_COLUMNS`,
TorchRL's keys) from per-transition arrays, so no caller spells the nested keys out by hand.
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDict


def transition_rows(
    observation: Any,
    action: Any,
    reward: Any,
    next_observation: Any,
    terminated: Any,
    truncated: Any,
    weights_version: Any,
) -> TensorDict:
    """A TensorDict `[N]` in the `services.plumbing.wire.TRANSITION_COLUMNS` layout from
    per-transition tensors.

    Arguments are torch tensors or numpy arrays (`[N]` or `[N, 1]` for the reward and flags),
    `weights_version` an int or `[N]`; `done` is `terminated | truncated`. Dtypes are kept, so
    a wrong one still fails `encode`.
    """
    obs = torch.as_tensor(observation)
    n = obs.shape[0]
    term = torch.as_tensor(terminated).reshape(n, 1)
    trunc = torch.as_tensor(truncated).reshape(n, 1)
    version = torch.as_tensor(weights_version)
    return TensorDict(
        {
            "observation": obs,
            "action": torch.as_tensor(action),
            "next": {
                "observation": torch.as_tensor(next_observation),
                "reward": torch.as_tensor(reward).reshape(n, 1),
                "done": term | trunc,
                "terminated": term,
                "truncated": trunc,
            },
            "weights_version": version.expand(n) if version.dim() == 0 else version,
        },
        batch_size=[n],
    )
