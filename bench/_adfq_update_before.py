"""`adfq_update` as it was before issue 10 (commit 7b23430), kept for bench/adfq_update.py only.

The "before" column of the bench: the same function, one [B, A, A-1] pass over the whole batch.
"""

from __future__ import annotations

import math

import torch

__all__ = ["adfq_update"]

VAR_FLOOR = 1e-10
TERMINAL_VAR = 1e-3
# Lower bound of gamma^2 var' in the arithmetic only (gamma = 0 would divide by zero); far
# below any configured floor so it never moves a mean where gamma^2 var' is representable.
_MIN_INTERNAL_VAR = 1e-30
_LOG_2PI = math.log(2.0 * math.pi)


def _as_batch(x: float | torch.Tensor, batch: int, name: str, like: torch.Tensor) -> torch.Tensor:
    """Broadcast a float or a [B] tensor to a float64 [B] tensor, raising on other shapes."""
    t = torch.as_tensor(x, dtype=torch.float64, device=like.device)
    if t.dim() == 0:
        return t.expand(batch)
    if t.shape != (batch,):
        raise ValueError(f"{name}: expected a float or shape [{batch}], got {tuple(t.shape)}")
    return t


def _prepare(
    prior_mean: torch.Tensor,
    prior_var: torch.Tensor,
    next_means: torch.Tensor,
    next_vars: torch.Tensor,
    reward: torch.Tensor,
    gamma: float | torch.Tensor,
    terminal: torch.Tensor,
    noise_var: float | torch.Tensor,
    var_floor: float,
) -> dict[str, torch.Tensor]:
    """Validate shapes and build the float64 quantities shared by both updates.

    Returns a dict with, per sample [B] or per next action [B, A]:
    mu, s (prior var), t (TD targets r + gamma mu'), v (gamma^2 var'), vw (v + sigma_w^2),
    varbar, mubar (Eq 4.26), logc (log c_b, Eq 4.25), r, noise, terminal.
    """
    if prior_mean.dim() != 1:
        raise ValueError(f"prior_mean: expected shape [B], got {tuple(prior_mean.shape)}")
    batch = prior_mean.shape[0]
    for name, x in (("prior_var", prior_var), ("reward", reward), ("terminal", terminal)):
        if x.shape != (batch,):
            raise ValueError(f"{name}: expected shape [{batch}], got {tuple(x.shape)}")
    if next_means.dim() != 2 or next_means.shape[0] != batch or next_means.shape[1] < 1:
        raise ValueError(f"next_means: expected shape [{batch}, A], got {tuple(next_means.shape)}")
    if next_vars.shape != next_means.shape:
        raise ValueError(
            f"next_vars: expected shape {tuple(next_means.shape)}, got {tuple(next_vars.shape)}"
        )
    if terminal.dtype != torch.bool:
        raise ValueError(f"terminal: expected dtype torch.bool, got {terminal.dtype}")
    if not var_floor > 0:
        raise ValueError(f"var_floor: must be > 0 (got {var_floor})")

    f64 = torch.float64
    g = _as_batch(gamma, batch, "gamma", prior_mean)
    noise = _as_batch(noise_var, batch, "noise_var", prior_mean).clamp_min(0.0)
    mu = prior_mean.to(f64)
    s = prior_var.to(f64).clamp_min(var_floor)
    r = reward.to(f64)
    t = r[:, None] + g[:, None] * next_means.to(f64)
    v = (g[:, None] ** 2 * next_vars.to(f64).clamp_min(var_floor)).clamp_min(_MIN_INTERNAL_VAR)
    vw = v + noise[:, None]
    varbar = s[:, None] * vw / (s[:, None] + vw)
    mubar = varbar * (mu[:, None] / s[:, None] + t / vw)
    joint = s[:, None] + vw
    logc = -0.5 * (_LOG_2PI + torch.log(joint)) - 0.5 * (t - mu[:, None]) ** 2 / joint
    return {
        "mu": mu,
        "s": s,
        "t": t,
        "v": v,
        "vw": vw,
        "varbar": varbar,
        "mubar": mubar,
        "logc": logc,
        "r": r,
        "noise": noise,
        "terminal": terminal,
    }


def _terminal_posterior(
    q: dict[str, torch.Tensor], terminal_var: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Gaussian product of the prior with N(r, terminal_var + sigma_w^2): [B], [B]."""
    obs_var = terminal_var + q["noise"]
    var = q["s"] * obs_var / (q["s"] + obs_var)
    mean = var * (q["mu"] / q["s"] + q["r"] / obs_var)
    return mean, var


def _finish(
    q: dict[str, torch.Tensor],
    mean: torch.Tensor,
    var: torch.Tensor,
    terminal_var: float,
    var_floor: float,
    dtype: torch.dtype,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Put the terminal posterior where s' is terminal, floor the variance, cast to `dtype`."""
    term_mean, term_var = _terminal_posterior(q, terminal_var)
    mean = torch.where(q["terminal"], term_mean, mean)
    var = torch.where(q["terminal"], term_var, var).clamp_min(var_floor)
    return mean.to(dtype), var.to(dtype)


def _others_index(num_actions: int, device: torch.device) -> torch.Tensor:
    """[A, A-1] index table: row p lists the sorted positions other than p, in order."""
    j = torch.arange(num_actions - 1, device=device)
    p = torch.arange(num_actions, device=device)[:, None]
    return j[None, :] + (j[None, :] >= p).long()


def _mixture(q: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The Gaussian mixture of Eq 4.20 in descending-target order.

    Returns (mu_star [B, A], var_star [B, A], log_k [B, A]) where component p
    belongs to the p-th largest TD target; log_k is the log peak height Eq 4.19.
    """
    batch, num_actions = q["t"].shape
    order = torch.argsort(q["t"], dim=1, descending=True)
    t = q["t"].gather(1, order)
    v = q["v"].gather(1, order)
    mubar = q["mubar"].gather(1, order)
    varbar = q["varbar"].gather(1, order)
    logc = q["logc"].gather(1, order)

    if num_actions == 1:
        return mubar, varbar, logc

    idx = _others_index(num_actions, t.device)
    t_o = t[:, idx]
    v_o = v[:, idx]
    zero = torch.zeros(batch, num_actions, 1, dtype=t.dtype, device=t.device)
    prec_k = torch.cat([zero, torch.cumsum(1.0 / v_o, dim=2)], dim=2)
    wsum_k = torch.cat([zero, torch.cumsum(t_o / v_o, dim=2)], dim=2)
    prec_bar = (1.0 / varbar)[:, :, None]
    mu_k = (mubar[:, :, None] * prec_bar + wsum_k) / (prec_bar + prec_k)
    next_target = torch.cat([t_o, torch.full_like(zero, -math.inf)], dim=2)
    consistent = mu_k >= next_target
    k_star = torch.argmax(consistent.to(torch.int8), dim=2, keepdim=True)
    mu_star = mu_k.gather(2, k_star).squeeze(2)
    var_star = 1.0 / (prec_bar + prec_k.gather(2, k_star)).squeeze(2)

    active = torch.arange(num_actions - 1, device=t.device)[None, None, :] < k_star
    excess = torch.where(active, t_o - mu_star[:, :, None], torch.zeros_like(t_o))
    penalty = 0.5 * (excess**2 / v_o).sum(dim=2)
    log_k = (
        logc
        + 0.5 * (torch.log(var_star) - torch.log(varbar))
        - 0.5 * (mu_star - mubar) ** 2 / varbar
        - penalty
    )
    return mu_star, var_star, log_k


def _moments(
    means: torch.Tensor, variances: torch.Tensor, log_w: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and variance of a Gaussian mixture with unnormalised log-weights: [B], [B]."""
    w = torch.softmax(log_w, dim=1)
    mean = (w * means).sum(dim=1)
    var = (w * (variances + (means - mean[:, None]) ** 2)).sum(dim=1)
    return mean, var


@torch.no_grad()
def adfq_update(
    prior_mean: torch.Tensor,
    prior_var: torch.Tensor,
    next_means: torch.Tensor,
    next_vars: torch.Tensor,
    reward: torch.Tensor,
    gamma: float | torch.Tensor,
    terminal: torch.Tensor,
    noise_var: float | torch.Tensor = 0.0,
    *,
    terminal_var: float = TERMINAL_VAR,
    var_floor: float = VAR_FLOOR,
) -> tuple[torch.Tensor, torch.Tensor]:
    """ADFQ posterior of Q(s, a) after one transition (Eq 4.16-4.22 with sigma_w).

    Args:
        prior_mean: [B] mean of Q(s, a).
        prior_var: [B] variance of Q(s, a).
        next_means: [B, A] means of Q(s', b) for every next action b.
        next_vars: [B, A] variances of Q(s', b).
        reward: [B] rewards r.
        gamma: discount, a float or [B].
        terminal: [B] bool; True where s' is terminal (no bootstrap).
        noise_var: sigma_w^2 of the TD-target noise W (a variance), float or [B].
        terminal_var: observation variance of r at a terminal transition.
        var_floor: lower bound of the stored variances: prior_var and next_vars on input, the
            posterior variance on output (not of gamma^2 next_vars inside the update).

    Returns:
        (post_mean [B], post_var [B]) in the dtype of `prior_mean`.

    Raises:
        ValueError: on a shape or dtype mismatch.
    """
    q = _prepare(
        prior_mean, prior_var, next_means, next_vars, reward, gamma, terminal, noise_var, var_floor
    )
    return _finish(q, *_moments(*_mixture(q)), terminal_var, var_floor, prior_mean.dtype)
