"""Behaviour and evaluation policies, batched over environments (thesis 5.4, 7.3).

Thompson sampling draws one independent sample q ~ N(mu(s, a), sigma(s, a)^2) for every action
and every environment from the Q-belief and takes the argmax [124] (thesis 7.4.1); the
``shared`` draw is the author's variant, one eps ~ N(0, 1) per environment and step for all
actions, argmax mu + sigma * eps, which is greedy while the sigmas are equal; epsilon-greedy takes a
uniformly random action with probability epsilon (annealed linearly, 1.0 -> 0.01 over the first
10 % of the run in chapter 5) and the greedy action otherwise; greedy is the argmax of the means.
Every random draw comes from a seeded ``torch.Generator`` so a run is reproducible.

The evaluation policy (``NetworkPolicy``) is epsilon-greedy on a trained network's means (Q
for DQN, mu for ADFQ), as every thesis protocol evaluates (sections 4.4, 5.4, 7.4.3); one class
for the live evaluator, ``adfq-train evaluate``, ``render-episode`` and ``reproduce``.
Epsilon (the author's ``test_eps``, 0.05) matters on tracking: a purely greedy policy repeats
one bad choice against a wall for the rest of an episode.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

__all__ = [
    "LinearSchedule",
    "NetworkPolicy",
    "Policy",
    "apex_epsilon",
    "build_eval_network",
    "egreedy_actions",
    "greedy_actions",
    "network_weights",
    "rho_bounds",
    "thompson_actions",
]


@dataclass(frozen=True)
class LinearSchedule:
    """Epsilon from ``start`` to ``end`` linearly over ``fraction * total_steps``, then ``end``."""

    start: float
    end: float
    fraction: float
    total_steps: int

    def __call__(self, step: int) -> float:
        """Epsilon at environment step ``step`` (>= 0)."""
        horizon = self.fraction * self.total_steps
        if horizon <= 0:
            return self.end
        t = min(max(step, 0) / horizon, 1.0)
        return self.start + t * (self.end - self.start)


def apex_epsilon(actor_id: int, num_actors: int, base: float = 0.4, alpha: float = 7.0) -> float:
    """Ape-X's fixed per-actor epsilon: base^(1 + alpha * i / (N - 1)) (base for N = 1)."""
    if num_actors <= 1:
        return base
    return base ** (1.0 + alpha * actor_id / (num_actors - 1))


def _check_2d(name: str, x: torch.Tensor) -> None:
    if x.dim() != 2:
        raise ValueError(f"{name} must be [E, A], got shape {tuple(x.shape)}")


def greedy_actions(values: torch.Tensor) -> torch.Tensor:
    """argmax_a values: [E, A] -> [E] int64 (ties go to the lowest index)."""
    _check_2d("values", values)
    return values.argmax(dim=1)


def egreedy_actions(
    values: torch.Tensor, eps: float, generator: torch.Generator | None = None
) -> torch.Tensor:
    """Epsilon-greedy: [E, A] values -> [E] int64 actions.

    Raises:
        ValueError: eps outside [0, 1] or values not 2-D.
    """
    _check_2d("values", values)
    if not 0.0 <= eps <= 1.0:
        raise ValueError(f"eps must be in [0, 1], got {eps}")
    num_envs, num_actions = values.shape
    # Draw both random tensors every call so the generator advances the same way whatever eps.
    explore = torch.rand(num_envs, generator=generator, device=values.device) < eps
    random = torch.randint(num_actions, (num_envs,), generator=generator, device=values.device)
    return torch.where(explore, random, values.argmax(dim=1))


def thompson_actions(
    mu: torch.Tensor,
    rho: torch.Tensor,
    generator: torch.Generator | None = None,
    *,
    shared: bool = False,
    rho_bounds: tuple[float, float] | None = None,
) -> torch.Tensor:
    """Thompson sampling: argmax_a of q ~ N(mu, exp(-rho)^2).

    Args:
        mu: [E, A] belief means.
        rho: [E, A] -log of the belief standard deviations.
        generator: source of the normal draws.
        shared: one draw per env for all actions ([E, 1], the author's variant) instead of
            one per (env, action).
        rho_bounds: (low, high) rho is clipped into first, so sigma stays finite.

    Returns:
        [E] int64 actions.
    """
    _check_2d("mu", mu)
    if rho.shape != mu.shape:
        raise ValueError(f"rho shape {tuple(rho.shape)} != mu shape {tuple(mu.shape)}")
    if rho_bounds is not None:
        rho = rho.clamp(*rho_bounds)
    shape = (mu.shape[0], 1) if shared else mu.shape
    noise = torch.randn(shape, generator=generator, device=mu.device, dtype=mu.dtype)
    return (mu + torch.exp(-rho) * noise).argmax(dim=1)


def rho_bounds(var_floor: float, var_ceiling: float) -> tuple[float, float]:
    """(low, high) of rho = -log sigma for variances in [var_floor, var_ceiling]."""
    return -0.5 * math.log(var_ceiling), -0.5 * math.log(var_floor)


class Policy:
    """A batched action rule over network outputs.

    Args:
        kind: "thompson", "egreedy" or "greedy".
        seed: seed of the policy's own generator.
        schedule: epsilon as a function of the env step (egreedy); ignored otherwise.
        fixed_eps: a constant epsilon (Ape-X actors, evaluation) instead of ``schedule``.
        thompson_draw: "per_action" or "shared" (see ``thompson_actions``).
        rho_bounds: thompson: the rho range of ``rho_bounds(var_floor, var_ceiling)``.

    Call with ``(outputs, step)`` where ``outputs`` is ``(mu, rho)`` for a Q-belief network or
    the Q values [E, A] of a Q network; returns [E] int64 actions.
    """

    def __init__(
        self,
        kind: str,
        seed: int,
        schedule: LinearSchedule | None = None,
        fixed_eps: float | None = None,
        thompson_draw: str = "per_action",
        rho_bounds: tuple[float, float] | None = None,
    ) -> None:
        if kind not in ("thompson", "egreedy", "greedy"):
            raise ValueError(f"policy: unknown kind {kind!r}")
        if kind == "egreedy" and schedule is None and fixed_eps is None:
            raise ValueError("policy 'egreedy' needs a schedule or a fixed_eps")
        if thompson_draw not in ("per_action", "shared"):
            raise ValueError(f"thompson_draw: unknown {thompson_draw!r}")
        self.shared_draw = thompson_draw == "shared"
        self.rho_bounds = rho_bounds
        self.kind = kind
        self.schedule = schedule
        self.fixed_eps = fixed_eps
        self.generator = torch.Generator().manual_seed(seed)

    def epsilon(self, step: int) -> float:
        """The epsilon used at ``step`` (0 for thompson and greedy)."""
        if self.kind != "egreedy":
            return 0.0
        if self.fixed_eps is not None:
            return self.fixed_eps
        assert self.schedule is not None
        return self.schedule(step)

    def __call__(
        self, outputs: torch.Tensor | tuple[torch.Tensor, torch.Tensor], step: int
    ) -> torch.Tensor:
        if self.kind == "thompson":
            if not isinstance(outputs, tuple):
                raise ValueError("Thompson sampling needs (mu, rho) from a Q-belief network")
            return thompson_actions(
                outputs[0],
                outputs[1],
                self.generator,
                shared=self.shared_draw,
                rho_bounds=self.rho_bounds,
            )
        values = outputs[0] if isinstance(outputs, tuple) else outputs
        if self.kind == "greedy":
            return greedy_actions(values)
        return egreedy_actions(values, self.epsilon(step), self.generator)


def build_eval_network(cfg: Any, obs_space: Any, num_actions: int) -> torch.nn.Module:
    """The run's network in eval mode without gradients (weights are loaded afterwards)."""
    from adfq.config import derive_seed
    from adfq.nets import build_network

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(derive_seed(cfg.seed, "eval-net"))
        net = build_network(cfg, obs_space, num_actions)
    return net.eval().requires_grad_(False)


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
        net: the network (a Q network, or a Q-belief network returning ``(mu, rho)``).
        eps: probability of a uniformly random action.
        seed: seed of the epsilon draws.
    """

    def __init__(self, net: torch.nn.Module, eps: float = 0.0, seed: int = 0) -> None:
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
        x = torch.as_tensor(np.asarray(obs, dtype=np.float32)).unsqueeze(0)
        with torch.no_grad():
            out = self.net(x)
        values = out[0] if isinstance(out, tuple) else out
        action = int(self.policy(values, 0)[0])
        self.last_value = float(values[0, action])
        return action
