"""Behaviour and evaluation policies over a run's network (thesis 5.4, 7.3).

The action rules themselves (Thompson sampling, epsilon-greedy, greedy, the schedules) are
numpy functions in ``adfq.actions``, re-exported here, so the same rule acts for a torch network
and for its numpy twin (``adfq.numpy_nets``). Importing this module does not import torch, so
a torch-free actor or evaluator can use it.

The evaluation policy (``NetworkPolicy``) is epsilon-greedy on a trained network's means (Q
for DQN, mu for ADFQ), as every thesis protocol evaluates (sections 4.4, 5.4, 7.4.3); one class
for the live evaluator, ``adfq-train evaluate``, ``render-episode`` and ``reproduce``.
Epsilon (the author's ``test_eps``, 0.05) matters on tracking: a purely greedy policy repeats
one bad choice against a wall for the rest of an episode.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from adfq.actions import (
    LinearSchedule,
    Policy,
    apex_epsilon,
    egreedy_actions,
    greedy_actions,
    rho_bounds,
    thompson_actions,
)
from adfq.numpy_nets import NumpyNetwork

if TYPE_CHECKING:
    import torch

__all__ = [
    "LinearSchedule",
    "NetworkPolicy",
    "Policy",
    "apex_epsilon",
    "build_acting_network",
    "build_eval_network",
    "egreedy_actions",
    "greedy_actions",
    "network_outputs",
    "network_weights",
    "rho_bounds",
    "thompson_actions",
]


def build_eval_network(
    cfg: Any, obs_space: Any, num_actions: int, seed: int | None = None
) -> torch.nn.Module:
    """The run's network in eval mode without gradients (weights are loaded afterwards),
    initialised from ``seed`` (default: the run's "eval-net" seed)."""
    import torch

    from adfq.config import derive_seed
    from adfq.nets import build_network

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(derive_seed(cfg.seed, "eval-net") if seed is None else seed)
        net = build_network(cfg, obs_space, num_actions)
    return net.eval().requires_grad_(False)


def build_acting_network(
    cfg: Any, obs_space: Any, num_actions: int, network: str, seed: int | None = None
) -> torch.nn.Module | NumpyNetwork:
    """The network an actor or evaluator plays: ``"torch"`` (``build_eval_network``) or
    ``"numpy"``, its twin, which needs no torch and has no weights until they are loaded."""
    if network == "numpy":
        return NumpyNetwork.from_config(cfg, obs_space.shape, num_actions)
    if network == "torch":
        return build_eval_network(cfg, obs_space, num_actions, seed)
    raise ValueError(f"network: must be 'torch' or 'numpy' (got {network!r})")


def network_outputs(
    net: torch.nn.Module | NumpyNetwork, obs: np.ndarray
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """The network's outputs for observations [E, *obs] as numpy: Q [E, A] or (mu, rho)."""
    if isinstance(net, NumpyNetwork):
        return net(obs)
    import torch

    with torch.no_grad():
        out = net(torch.from_numpy(obs))
    if isinstance(out, tuple):
        return out[0].cpu().numpy(), out[1].cpu().numpy()
    return out.cpu().numpy()


def network_weights(tensors: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The online network's weights of a learner checkpoint (``net.*`` keys, prefix dropped);
    a plain state dict passes unchanged."""
    if any(k.startswith("net.") for k in tensors):
        return {k.removeprefix("net."): v for k, v in tensors.items() if k.startswith("net.")}
    return dict(tensors)


class NetworkPolicy:
    """``act(obs) -> action``: epsilon-greedy on the network's means.

    ``last_value`` is the predicted value (mean) of the last chosen action, the Fig 5.6
    overestimation input.

    Args:
        net: the network (a Q network, or a Q-belief network returning ``(mu, rho)``): a torch
            module, or its ``NumpyNetwork`` twin.
        eps: probability of a uniformly random action.
        seed: seed of the epsilon draws.
    """

    def __init__(
        self, net: torch.nn.Module | NumpyNetwork, eps: float = 0.0, seed: int = 0
    ) -> None:
        self.net = net
        self.policy = Policy("egreedy", seed=seed, fixed_eps=eps)
        self.last_value: float | None = None

    @classmethod
    def from_weights(
        cls,
        cfg: Any,
        weights: dict[str, torch.Tensor],
        obs_space: Any,
        num_actions: int,
        eps: float = 0.0,
        seed: int = 0,
    ) -> NetworkPolicy:
        """The policy of a run's network (``cfg``) with these weights (a state dict or a
        learner checkpoint's tensors)."""
        net = build_eval_network(cfg, obs_space, num_actions)
        net.load_state_dict(network_weights(weights))
        return cls(net, eps, seed)

    def act(self, obs: Any) -> int:
        x = np.asarray(obs)[None]
        if x.dtype != np.uint8:  # uint8 frames stay uint8: the network scales them by 1/255
            x = x.astype(np.float32, copy=False)
        out = network_outputs(self.net, x)
        values = out[0] if isinstance(out, tuple) else out
        action = int(self.policy(values, 0)[0])
        self.last_value = float(values[0, action])
        return action
