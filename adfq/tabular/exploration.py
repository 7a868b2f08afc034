"""Action selection for batched tabular agents, driven by caller-supplied uniforms.

Every rule here turns values of the current states ([B, A]) and a block of
uniform random numbers ([B, A + 1], one row per seed) into actions [B]. The
randomness comes from the caller so that each seed can own an independent
stream: a batch of B seeds then acts exactly as the same seeds run one at a
time. Column 0 decides explore/exploit (or is the inverse-CDF draw); columns
1..A break ties among equal maxima or carry the Thompson noise.
Thompson sampling and epsilon-greedy are those of thesis section 4.7.1;
Boltzmann and KTD-Q's uncertainty-proportional rule are its baselines.
"""

from __future__ import annotations

import torch

__all__ = [
    "noise_width",
    "greedy",
    "epsilon_greedy",
    "thompson",
    "boltzmann",
    "proportional",
    "uniform_random",
]

# Uniforms are clamped into the open interval before the normal quantile.
_U_EPS = 1e-12


def noise_width(num_actions: int) -> int:
    """Uniforms per seed that one call of any rule here consumes (A + 1)."""
    return num_actions + 1


def _check(values: torch.Tensor, u: torch.Tensor) -> None:
    if values.dim() != 2:
        raise ValueError(f"values: expected shape [B, A], got {tuple(values.shape)}")
    want = (values.shape[0], values.shape[1] + 1)
    if tuple(u.shape) != want:
        raise ValueError(f"u: expected shape [B, A + 1] = {list(want)}, got {tuple(u.shape)}")


def greedy(values: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """Argmax of `values` [B, A], ties broken uniformly with u[:, 1:]; returns [B] long."""
    _check(values, u)
    is_max = values >= values.max(-1, keepdim=True).values
    return torch.where(is_max, 1.0 + u[:, 1:].to(values.dtype), 0.0).argmax(-1)


def uniform_random(values: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """A uniformly random action per row, from u[:, 0]; returns [B] long."""
    _check(values, u)
    a = values.shape[1]
    return (u[:, 0] * a).long().clamp_(0, a - 1)


def epsilon_greedy(values: torch.Tensor, u: torch.Tensor, epsilon: float) -> torch.Tensor:
    """With probability epsilon a uniform action (from u[:, 1]), else greedy.

    Raises:
        ValueError: if epsilon is outside [0, 1] or shapes mismatch.
    """
    if not 0.0 <= epsilon <= 1.0:
        raise ValueError(f"epsilon: must be in [0, 1] (got {epsilon})")
    _check(values, u)
    a = values.shape[1]
    explore = u[:, 0] < epsilon
    random_action = (u[:, 1] * a).long().clamp_(0, a - 1)
    return torch.where(explore, random_action, greedy(values, u))


def thompson(means: torch.Tensor, variances: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """Thompson sampling: argmax of one draw q ~ N(means, variances) per action.

    Where all means of a row are equal (e.g. at a state never updated), the action is
    uniformly random instead, as in the author's code: the draw would otherwise favour the
    actions whose variance differs for no reason tied to their value.

    Args:
        means: [B, A] belief means.
        variances: [B, A] belief variances.
        u: [B, A + 1] uniforms; u[:, 1:] become the normal draws, u[:, 0] the uniform action.

    Returns:
        [B] long actions.
    """
    _check(means, u)
    z = torch.special.ndtri(u[:, 1:].to(means.dtype).clamp(_U_EPS, 1.0 - _U_EPS))
    sampled = (means + variances.clamp_min(0.0).sqrt() * z).argmax(-1)
    tied = (means == means[:, :1]).all(-1)
    return torch.where(tied, uniform_random(means, u), sampled)


def _inverse_cdf(probs: torch.Tensor, u0: torch.Tensor) -> torch.Tensor:
    cum = probs.cumsum(-1)
    return (u0.to(probs.dtype)[:, None] * cum[:, -1:] >= cum).sum(-1).clamp_(0, probs.shape[1] - 1)


def boltzmann(values: torch.Tensor, u: torch.Tensor, temperature: float) -> torch.Tensor:
    """Sample a ~ softmax(values / temperature) by inverse CDF with u[:, 0].

    Raises:
        ValueError: if temperature is not > 0 or shapes mismatch.
    """
    if not temperature > 0.0:
        raise ValueError(f"temperature: must be > 0 (got {temperature})")
    _check(values, u)
    return _inverse_cdf(torch.softmax(values / temperature, dim=-1), u[:, 0])


def proportional(weights: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """Sample a with probability weights[a] / sum(weights) (uniform if all are 0).

    Args:
        weights: [B, A] non-negative weights (e.g. standard deviations of Q).
        u: [B, A + 1] uniforms; u[:, 0] is the inverse-CDF draw.

    Returns:
        [B] long actions.
    """
    _check(weights, u)
    w = weights.clamp_min(0.0)
    w = torch.where(w.sum(-1, keepdim=True) > 0, w, torch.ones_like(w))
    return _inverse_cdf(w, u[:, 0])
