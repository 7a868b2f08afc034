"""Action rules, batched over environments, in numpy (thesis 5.4, 7.3): no torch import, so an
actor process that runs a numpy network (``adfq.numpy_nets``) never loads torch.

Thompson sampling draws one independent sample q ~ N(mu(s, a), sigma(s, a)^2) for every action
and every environment from the Q-belief and takes the argmax [124] (thesis 7.4.1); the
``shared`` draw is the author's variant, one eps ~ N(0, 1) per environment and step for all
actions, argmax mu + sigma * eps, which is greedy while the sigmas are equal; epsilon-greedy takes a
uniformly random action with probability epsilon (annealed linearly, 1.0 -> 0.01 over the first
10 % of the run in chapter 5) and the greedy action otherwise; greedy is the argmax of the means.
Every random draw comes from a seeded ``numpy.random.Generator`` so a run is reproducible.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "LinearSchedule",
    "Policy",
    "apex_epsilon",
    "egreedy_actions",
    "greedy_actions",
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


def rho_bounds(var_floor: float, var_ceiling: float) -> tuple[float, float]:
    """(low, high) of rho = -log sigma for variances in [var_floor, var_ceiling]."""
    return -0.5 * math.log(var_ceiling), -0.5 * math.log(var_floor)


def _as_2d(name: str, x: Any) -> np.ndarray:
    array = np.asarray(x)
    if array.ndim != 2:
        raise ValueError(f"{name} must be [E, A], got shape {array.shape}")
    return array


def greedy_actions(values: Any) -> np.ndarray:
    """argmax_a values: [E, A] -> [E] int64 (ties go to the lowest index)."""
    return _as_2d("values", values).argmax(axis=1).astype(np.int64)


def egreedy_actions(values: Any, eps: float, rng: np.random.Generator) -> np.ndarray:
    """Epsilon-greedy: [E, A] values -> [E] int64 actions.

    Raises:
        ValueError: eps outside [0, 1] or values not 2-D.
    """
    values = _as_2d("values", values)
    if not 0.0 <= eps <= 1.0:
        raise ValueError(f"eps must be in [0, 1], got {eps}")
    num_envs, num_actions = values.shape
    # Draw both random arrays every call so the generator advances the same way whatever eps.
    explore = rng.random(num_envs) < eps
    random = rng.integers(num_actions, size=num_envs)
    return np.where(explore, random, values.argmax(axis=1)).astype(np.int64)


def thompson_actions(
    mu: Any,
    rho: Any,
    rng: np.random.Generator,
    *,
    shared: bool = False,
    rho_bounds: tuple[float, float] | None = None,
) -> np.ndarray:
    """Thompson sampling: argmax_a of q ~ N(mu, exp(-rho)^2).

    Args:
        mu: [E, A] belief means.
        rho: [E, A] -log of the belief standard deviations.
        rng: source of the normal draws.
        shared: one draw per env for all actions ([E, 1], the author's variant) instead of
            one per (env, action).
        rho_bounds: (low, high) rho is clipped into first, so sigma stays finite.

    Returns:
        [E] int64 actions.
    """
    mu = _as_2d("mu", mu)
    rho = np.asarray(rho)
    if rho.shape != mu.shape:
        raise ValueError(f"rho shape {rho.shape} != mu shape {mu.shape}")
    if rho_bounds is not None:
        rho = np.clip(rho, *rho_bounds)
    shape = (mu.shape[0], 1) if shared else mu.shape
    noise = rng.standard_normal(shape)
    with np.errstate(over="ignore"):  # an unbounded rho of -1000 is sigma = inf: argmax stays
        return (mu + np.exp(-rho) * noise).argmax(axis=1).astype(np.int64)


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
    the Q values [E, A] of a Q network (numpy arrays or CPU tensors); returns [E] int64 actions.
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
        self.rng = np.random.default_rng(seed)

    def epsilon(self, step: int) -> float:
        """The epsilon used at ``step`` (0 for thompson and greedy)."""
        if self.kind != "egreedy":
            return 0.0
        if self.fixed_eps is not None:
            return self.fixed_eps
        assert self.schedule is not None
        return self.schedule(step)

    def __call__(self, outputs: Any, step: int) -> np.ndarray:
        if self.kind == "thompson":
            if not isinstance(outputs, tuple):
                raise ValueError("Thompson sampling needs (mu, rho) from a Q-belief network")
            return thompson_actions(
                outputs[0],
                outputs[1],
                self.rng,
                shared=self.shared_draw,
                rho_bounds=self.rho_bounds,
            )
        values = outputs[0] if isinstance(outputs, tuple) else outputs
        if self.kind == "greedy":
            return greedy_actions(values)
        return egreedy_actions(values, self.epsilon(step), self.rng)

    def uniform(self, num_envs: int, num_actions: int) -> np.ndarray:
        """[E] int64 uniformly random actions from the policy's generator (no network yet)."""
        return self.rng.integers(num_actions, size=num_envs).astype(np.int64)
