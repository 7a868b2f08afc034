"""The vectorised ADFQ update that `adfq.core` replaced (numpy and torch ops over the whole
batch, as of 2026-12-24), kept for one test: the compiled row loop must agree with it to
rounding on the inputs the stability tests cover. The algorithm is described in
`adfq.core`; this copy is not imported by the package.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import numpy as np
import torch
import torch.nn.functional as F

__all__ = [
    "adfq_update",
    "adfq_rho_update",
    "adfq_mixture",
    "fast_adfq_update",
    "VAR_FLOOR",
    "TERMINAL_VAR",
]

VAR_FLOOR = 1e-10
TERMINAL_VAR = 1e-3
# Lower bound of gamma^2 var' in the arithmetic only (gamma = 0 would divide by zero); far
# below any configured floor so it never moves a mean where gamma^2 var' is representable.
_MIN_INTERNAL_VAR = 1e-30
_LOG_2PI = math.log(2.0 * math.pi)
# Rows per chunk of the mixture: about this many entries of its [b, A, A+1] intermediates
# (measured best of 2^13 .. 2^17 on a 2 MiB-L2 core, bench/adfq_update.py).
_CHUNK_ELEMENTS = 1 << 16
_F64 = np.float64
_NUMPY_DTYPES = {torch.float32: np.float32, torch.float64: np.float64}


_Values = torch.Tensor | np.ndarray
"""What `_prepare` reads: the public functions' tensors, or arrays they derived from them."""


def _array(x: _Values) -> np.ndarray:
    """`x` as a float64 numpy array on the CPU (shares memory when it already is one)."""
    if isinstance(x, np.ndarray):
        return np.asarray(x, dtype=_F64)
    return np.asarray(x.detach().cpu().numpy(), dtype=_F64)


def _tensor(x: np.ndarray, like: torch.Tensor) -> torch.Tensor:
    """`x` as a tensor of `like`'s dtype on `like`'s device."""
    dtype = _NUMPY_DTYPES.get(like.dtype)
    if dtype is not None and like.device.type == "cpu":
        return torch.from_numpy(np.ascontiguousarray(x, dtype=dtype))
    return torch.from_numpy(x).to(device=like.device, dtype=like.dtype)


def _per_row(x: float | torch.Tensor, batch: int, name: str) -> float | np.ndarray:
    """A float stays a float; a [B] tensor becomes float64 [B, 1]; other shapes raise."""
    if not torch.is_tensor(x):
        return float(x)
    if x.dim() == 0:
        return float(x)
    if x.shape != (batch,):
        raise ValueError(f"{name}: expected a float or shape [{batch}], got {tuple(x.shape)}")
    return _array(x)[:, None]


class _Prepared(NamedTuple):
    """Float64 numpy quantities shared by both updates.

    Per sample [B]: mu, s (prior var), r, obs_var (terminal_var + sigma_w^2), terminal.
    Per next action [B, A], in descending order of the TD target when `sorted_by_target`:
    t (r + gamma mu'), v (gamma^2 var'), varbar, mubar (Eq 4.26), logc (log c_b, Eq 4.25).
    """

    mu: np.ndarray
    s: np.ndarray
    r: np.ndarray
    obs_var: np.ndarray | float
    terminal: np.ndarray
    t: np.ndarray
    v: np.ndarray
    varbar: np.ndarray
    mubar: np.ndarray
    logc: np.ndarray
    order: np.ndarray | None


def _prepare(
    prior_mean: _Values,
    prior_var: _Values,
    next_means: _Values,
    next_vars: _Values,
    reward: _Values,
    gamma: float | torch.Tensor,
    terminal: _Values,
    noise_var: float | torch.Tensor,
    var_floor: float,
    terminal_var: float,
    sort: bool,
) -> _Prepared:
    """The float64 quantities of `_Prepared` (inputs as `adfq.core` validates them).

    With `sort`, the per-action quantities come in descending order of t and `order` holds
    the permutation; two actions stay unsorted (`_mixture_two`) and `order` is None.
    """
    batch = prior_mean.shape[0]
    if isinstance(terminal, torch.Tensor):
        terminal = terminal.detach().cpu().numpy()
    g = _per_row(gamma, batch, "gamma")
    noise = _per_row(noise_var, batch, "noise_var")
    noise = np.maximum(noise, 0.0) if isinstance(noise, np.ndarray) else max(noise, 0.0)
    mu = _array(prior_mean)
    s = np.maximum(_array(prior_var), var_floor)
    r = _array(reward)
    t = r[:, None] + g * _array(next_means)
    nv = _array(next_vars)
    order = None
    if sort and t.shape[1] != 2:
        order = np.argsort(-t, axis=1, kind="stable")
        t = np.take_along_axis(t, order, axis=1)
        nv = np.take_along_axis(nv, order, axis=1)
    v = np.maximum(g * g * np.maximum(nv, var_floor), _MIN_INTERNAL_VAR)
    vw = v + noise
    s_col, mu_col = s[:, None], mu[:, None]
    joint = s_col + vw
    varbar = s_col * vw / joint
    mubar = varbar * (mu_col / s_col + t / vw)
    logc = -0.5 * (_LOG_2PI + np.log(joint)) - 0.5 * np.square(t - mu_col) / joint
    obs_var = terminal_var + (noise[:, 0] if isinstance(noise, np.ndarray) else noise)
    return _Prepared(mu, s, r, obs_var, terminal, t, v, varbar, mubar, logc, order)


def _finish(
    q: _Prepared, mean: np.ndarray, var: np.ndarray, var_floor: float
) -> tuple[np.ndarray, np.ndarray]:
    """Put the terminal posterior where s' is terminal and floor the variance: [B], [B].

    The terminal posterior is the Gaussian product of the prior with N(r, terminal_var +
    sigma_w^2).
    """
    term_var = q.s * q.obs_var / (q.s + q.obs_var)
    term_mean = term_var * (q.mu / q.s + q.r / q.obs_var)
    mean = np.where(q.terminal, term_mean, mean)
    var = np.maximum(np.where(q.terminal, term_var, var), var_floor)
    return mean, var


@functools.lru_cache(maxsize=64)
def _masks(num_actions: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Constant masks over (component p, candidate c = 0 .. A) and (p, sorted position j).

    Returns (keep [A, A+1] float64: 0 where c = p + 1, i.e. where position p itself would
    enter the sums; is_self [A, A+1] bool: c = p; others [A, A-1] int64: row p lists the
    positions other than p, in order).
    """
    c = torch.arange(num_actions + 1)
    p = torch.arange(num_actions)[:, None]
    keep = (c != p + 1).to(torch.float64)
    j = c[None, : num_actions - 1]
    return keep, c == p, j + (j >= p).long()


def _mixture_rows(
    t: np.ndarray, v: np.ndarray, mubar: np.ndarray, varbar: np.ndarray, logc: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The mixture of Eq 4.20 for rows of targets sorted in descending order (all [b, A]).

    Returns (mu_star, var_star, log_k), each [b, A]; log_k is the log peak height Eq 4.19.
    Candidate c = 0 .. A of component p makes the sorted positions j < c other than p active;
    its sums of 1 / v and t / v are exact cumsums over the sorted row with position p zeroed
    (no subtraction), held in [b, A, A+1] intermediates. Candidate c = p repeats c = p + 1's
    active set with the wrong next target, so it is never taken.

    The search over those intermediates runs in torch on views of the arrays (its vectorised
    kernels are 2-5 times faster than numpy's on [b, A, A+1] for A >= 12); it uses only
    exactly rounded operations, and the logs are taken in numpy as in `_mixture_two`, so two
    actions give the same bits either way.
    """
    rows, num_actions = t.shape
    keep, is_self, others = _masks(num_actions)
    tt, vt = torch.from_numpy(t), torch.from_numpy(v)
    pair = F.pad(torch.stack((vt.reciprocal(), tt / vt), dim=1), (1, 0))  # [b, 2, A+1]
    sums = (pair[:, :, None] * keep).cumsum(dim=3)  # [b, 2, A, A+1]
    prec_bar = torch.from_numpy(varbar).reciprocal()
    den = prec_bar[:, :, None] + sums[:, 0]
    mu_c = ((torch.from_numpy(mubar) * prec_bar)[:, :, None] + sums[:, 1]) / den
    next_target = torch.where(is_self, math.inf, F.pad(tt, (0, 1), value=-math.inf)[:, None])
    c_star = torch.argmax((mu_c >= next_target).to(torch.int8), dim=2, keepdim=True)
    mu_star = mu_c.gather(2, c_star)
    var_star = den.gather(2, c_star).squeeze(2).reciprocal().numpy()
    # The active competitors: sorted positions j < c_star other than p (summed over the
    # others only, in order, as the reduction order fixes the last bit).
    active = torch.arange(num_actions) < c_star
    excess_sq = (tt[:, None] - mu_star).square() / vt[:, None]
    excess_sq = torch.where(active, excess_sq, 0.0).gather(2, others.expand(rows, -1, -1))
    penalty = 0.5 * excess_sq.sum(dim=2).numpy()
    mu_star_rows = mu_star.squeeze(2).numpy()
    log_k = (
        logc
        + 0.5 * (np.log(var_star) - np.log(varbar))
        - 0.5 * np.square(mu_star_rows - mubar) / varbar
        - penalty
    )
    return mu_star_rows, var_star, log_k


def _mixture_two(q: _Prepared) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`_mixture_rows` for two actions, unsorted: each component has one competitor.

    Component b's competitor is the other action b'; it is active when the IVW mean lies below
    t_b'. Every sum of `_mixture_rows` then has one term or none, so the same operations in the
    same order give the same bits in about a third of the operations (small batches are all
    per-op overhead). Returns (mu_star, var_star, log_k), [B, 2], in action order.
    """
    t_other, v_other = q.t[:, ::-1], q.v[:, ::-1]
    prec_bar = 1.0 / q.varbar
    mubar_prec = q.mubar * prec_bar
    alone = mubar_prec / prec_bar
    active = ~(alone >= t_other)
    den = np.where(active, prec_bar + 1.0 / v_other, prec_bar)
    mu_star = np.where(active, (mubar_prec + t_other / v_other) / den, alone)
    var_star = 1.0 / den
    penalty = np.where(active, 0.5 * (np.square(t_other - mu_star) / v_other), 0.0)
    log_k = (
        q.logc
        + 0.5 * (np.log(var_star) - np.log(q.varbar))
        - 0.5 * np.square(mu_star - q.mubar) / q.varbar
        - penalty
    )
    return mu_star, var_star, log_k


def _mixture(q: _Prepared) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`_mixture_rows` over the batch in chunks of about `_CHUNK_ELEMENTS` [A, A+1] entries.

    Chunking keeps the [b, 2, A, A+1] intermediates in cache, so the cost per transition does
    not rise with B. Returns (mu_star, var_star, log_k), [B, A], in descending-target order
    (in action order for two actions, which `_prepare` leaves unsorted: `_mixture_two`).
    """
    batch, num_actions = q.t.shape
    if num_actions == 1:
        return q.mubar, q.varbar, q.logc
    if num_actions == 2:
        return _mixture_two(q)
    rows = max(1, _CHUNK_ELEMENTS // (num_actions * (num_actions + 1)))
    parts = (q.t, q.v, q.mubar, q.varbar, q.logc)
    if batch <= rows:
        return _mixture_rows(*parts)
    chunks = [_mixture_rows(*(x[i : i + rows] for x in parts)) for i in range(0, batch, rows)]
    mu_star, var_star, log_k = (np.concatenate(c) for c in zip(*chunks, strict=True))
    return mu_star, var_star, log_k


def _softmax(log_w: np.ndarray) -> np.ndarray:
    """Normalised weights of unnormalised log-weights [B, A], along A."""
    w = np.exp(log_w - log_w.max(axis=1, keepdims=True))
    return w / w.sum(axis=1, keepdims=True)


def _moments(
    means: np.ndarray, variances: np.ndarray, log_w: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Mean and variance of a Gaussian mixture with unnormalised log-weights: [B], [B]."""
    w = _softmax(log_w)
    mean = (w * means).sum(axis=1)
    var = (w * (variances + np.square(means - mean[:, None]))).sum(axis=1)
    return mean, var


def adfq_mixture(
    prior_mean: torch.Tensor,
    prior_var: torch.Tensor,
    next_means: torch.Tensor,
    next_vars: torch.Tensor,
    reward: torch.Tensor,
    gamma: float | torch.Tensor,
    noise_var: float | torch.Tensor = 0.0,
    *,
    var_floor: float = VAR_FLOOR,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """`adfq.core.adfq_mixture`, vectorised (its docstring has the arguments)."""
    terminal = np.zeros(prior_mean.shape, dtype=bool)
    q = _prepare(
        prior_mean, prior_var, next_means, next_vars, reward, gamma, terminal, noise_var,
        var_floor, TERMINAL_VAR, sort=True,
    )  # fmt: skip
    mu_star, var_star, log_k = _mixture(q)
    parts = [mu_star, var_star, _softmax(log_k)]
    if q.order is not None:
        inverse = np.argsort(q.order, axis=1)
        parts = [np.take_along_axis(x, inverse, axis=1) for x in parts]
    like = torch.empty(0, dtype=torch.float64, device=prior_mean.device)
    mu_out, var_out, weight_out = (_tensor(x, like) for x in parts)
    return mu_out, var_out, weight_out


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
    """`adfq.core.adfq_update`, vectorised (its docstring has the arguments)."""
    q = _prepare(
        prior_mean, prior_var, next_means, next_vars, reward, gamma, terminal, noise_var,
        var_floor, terminal_var, sort=True,
    )  # fmt: skip
    mean, var = _finish(q, *_moments(*_mixture(q)), var_floor)
    return _tensor(mean, prior_mean), _tensor(var, prior_mean)


def adfq_rho_update(
    prior: torch.Tensor,
    next_beliefs: torch.Tensor,
    reward: torch.Tensor,
    gamma: float | torch.Tensor,
    terminal: torch.Tensor,
    noise_var: float | torch.Tensor = 0.0,
    *,
    terminal_var: float = TERMINAL_VAR,
    var_floor: float = VAR_FLOOR,
) -> torch.Tensor:
    """`adfq.core.adfq_rho_update`, vectorised (its docstring has the arguments)."""
    p, nb = _array(prior), _array(next_beliefs)
    a = nb.shape[1] // 2
    q = _prepare(
        p[:, 0], np.exp(-2.0 * p[:, 1]), nb[:, :a], np.exp(-2.0 * nb[:, a:]), reward, gamma,
        terminal, noise_var, var_floor, terminal_var, sort=True,
    )  # fmt: skip
    mean, var = _finish(q, *_moments(*_mixture(q)), var_floor)
    return _tensor(np.stack((mean, -0.5 * np.log(var), np.sqrt(var)), axis=1), prior)


def fast_adfq_update(
    prior_mean: torch.Tensor,
    prior_var: torch.Tensor,
    next_means: torch.Tensor,
    next_vars: torch.Tensor,
    reward: torch.Tensor,
    gamma: float | torch.Tensor,
    terminal: torch.Tensor,
    noise_var: float | torch.Tensor = 0.0,
    *,
    eps: float = 0.0,
    terminal_var: float = TERMINAL_VAR,
    var_floor: float = VAR_FLOOR,
) -> tuple[torch.Tensor, torch.Tensor]:
    """`adfq.core.fast_adfq_update`, vectorised (its docstring has the arguments)."""
    if not 0.0 <= eps <= 1.0:
        raise ValueError(f"eps: must be in [0, 1] (got {eps})")
    q = _prepare(
        prior_mean, prior_var, next_means, next_vars, reward, gamma, terminal, noise_var,
        var_floor, terminal_var, sort=False,
    )  # fmt: skip
    t = q.t
    if t.shape[1] > 1:
        best_index = np.argmax(t, axis=1)[:, None]
        is_best = np.arange(t.shape[1]) == best_index
        best = np.take_along_axis(t, best_index, axis=1)
        second = np.where(is_best, -math.inf, t).max(axis=1, keepdims=True)
        threshold = np.where(is_best, second, best)
        small = q.mubar < threshold
        if eps > 0:
            log_nu = np.where(small, math.log(eps), 0.0)
        else:
            excluded = small & ~small.all(axis=1, keepdims=True)
            log_nu = np.where(excluded, -math.inf, 0.0)
    else:
        log_nu = np.zeros_like(t)
    mean, var = _finish(q, *_moments(q.mubar, q.varbar, q.logc + log_nu), var_floor)
    return _tensor(mean, prior_mean), _tensor(var, prior_mean)
