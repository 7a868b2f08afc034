"""The ADFQ belief update: one pure, batched function on torch tensors (thesis 4.3-4.5, 4.8).

A Q-belief is a Gaussian N(mu, var) per state-action pair. Observing a
transition (s, a, r, s') gives the likelihood of the TD target r + gamma * V(s')
with V(s') = max_b Q(s', b); the posterior (Eq 4.2 / 4.9) is not Gaussian, and
ADF projects it back onto a Gaussian by matching moments.

`adfq_update` is the analytic ADF estimate of Eq 4.16-4.22 with sigma_w (Eq
4.24-4.26): each next action b contributes one Gaussian of the mixture Eq 4.20,
whose mean mu*_b solves the piecewise-linear Eq 4.18. That equation is solved
exactly: mu*_b is the root of the strictly increasing function
    phi(m) = (m - mubar_b) / varbar_b - sum_{b' != b} [t_b' - m]_+ / v_b',
so, with the competing targets t_b' sorted in descending order, the active set
is the top-k of them for the first k whose linear root mu_k is not below the
(k+1)-th target (an interval search over the sorted targets, no iteration).
The search walks the sorted targets once per component, adding one competitor at a time
(O(A^2) per transition).

The arithmetic is one compiled loop over the rows (numba, `_posterior_rows`), behind a torch
interface (tensors in, tensors out on the input's device). A learner's batch is small (B = 32)
and the update is about 80 elementwise operations per row, so vectorised numpy or torch spend
nearly all their time in per-operation overhead (0.5-2 us per op): at B = 32, A = 12 the loop
takes about 30 us where the vectorised update took about 300 (bench/learner_step.py). It is
compiled on first use and cached beside this file. The author's code computed the ADFQ targets
in numpy too. A CUDA learner pays one small copy to the host and back per update.

`fast_adfq_update` is Fast ADFQ (Eq 4.31): the same IVW components mubar_b,
varbar_b, weighted by c_b * nu_b instead of the peak heights k*_b.

`adfq_rho_update(..., select_beliefs=...)` is a double estimator, not in the thesis: one
network's beliefs (the online one's) give the weights w*_b of Eq 4.20, which next action is
the best; the other's (the target's) give each action's value alone, (mubar_b, varbar_b) of
Eq 4.26, without the competing targets that carry the max. Its small-variance limit is Double
Q-learning's target, as the plain update's is Q-learning's (Theorem 3).

Decisions on edge cases (not all are in the thesis):
- All arithmetic runs in float64 whatever the input dtype; results are cast
  back. Ties between TD targets keep action order (a stable sort). Log-weights
  reach ~1e9-1e16 in magnitude when variances are tiny, so weights are
  normalised in log space (softmax of log-weights).
- `var_floor` (default 1e-10, the thesis's bound of section 4.7.1) bounds the
  stored variances: the prior and next-state variances on input and the
  posterior variance on output, so a belief never collapses to a point. It is
  not applied to the scaled next-state variance gamma^2 var' inside the update
  (the author's code floors the output only): that term is kept above
  `_MIN_INTERNAL_VAR` (1e-30) alone, which only matters when gamma is ~0 and
  keeps 1 / (gamma^2 var') finite.
- The posterior variance is computed as sum_b w_b (var*_b + (mu*_b - mean)^2),
  algebraically Eq 4.22 but without its cancellation (mu^2 ~ 1e6 next to
  variances ~ 1e-10).
- sigma_w^2 (`noise_var`) enters c_b, mubar_b and varbar_b only (Eq 4.25-4.26);
  the competing-target terms of Eq 4.16-4.19 keep gamma^2 var_{s',b'}. That is the
  thesis's limit sigma_w << gamma sigma_{s',b} (Eq 4.24, appendix B). With
  `noise_in_competitors` they carry gamma^2 var_{s',b'} + sigma_w^2 too, as when every next
  action's target has its own noise. That is nearer the exact likelihood where sigma_w
  dominates: there the upward step is no longer several times the downward one
  (bench/ch7_target_bias.py).
- A terminal transition has no next state: its posterior is the Gaussian
  product of the prior with N(r, terminal_var + sigma_w^2). The variance of
  that product does not depend on how surprising r was.
- One action (A = 1) is allowed: there are no competing targets and the update
  is the Gaussian product of the prior with the single TD target.
- Fast ADFQ: nu_b is eps or 1 (Eq 4.31). Its log, log(eps), is added to the
  log-weights, so eps cancels exactly when every nu_b equals eps (the weights
  are then c_b normalised, never 0/0 or uniform by underflow). eps = 0 is the
  exact limit eps -> 0: components with nu_b = eps get weight zero unless every
  component has nu_b = eps. A finite eps stops mattering once variances are
  tiny (log c_b ~ -1e10 next to log eps ~ -18): the weight then follows the TD
  target nearest the prior mean, while the limit keeps Eq 4.29-4.30's ordering.
- The functions produce targets, not a differentiable graph: inputs are detached.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import torch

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
_F64 = np.float64
_NUMPY_DTYPES: dict[torch.dtype, type[np.floating]] = {
    torch.float32: np.float32,
    torch.float64: np.float64,
}
_jit = numba.njit(cache=True, nogil=True, error_model="numpy")


# ----------------------------------------------------------------------- the compiled rows
@_jit
def _row_terms(
    mu, s, means, spreads, rho, r, g, noise, var_floor, sort, order, t, v, varbar, mubar, logc,
    competitors,
):  # fmt: skip
    """One transition's per-next-action terms, in descending order of the TD target when
    `sort` (stable: ties keep action order), else in action order; `order[k]` is the action
    at position k. t = r + gamma mu' and v = gamma^2 var' (var' floored; `spreads` are the
    variances, or with `rho` the network's rho = -log sigma; with `competitors` sigma_w^2 is
    added to v, so the competing-target terms carry it too), then Eq 4.25-4.26: varbar, mubar
    (the inverse-variance average of the prior and the noisy target) and log c_b."""
    num_actions = means.shape[0]
    for k in range(num_actions):
        order[k] = k
        t[k] = r + g * means[k]
    if sort:
        for k in range(1, num_actions):
            index, key = order[k], t[k]
            j = k - 1
            while j >= 0 and t[j] < key:
                t[j + 1], order[j + 1] = t[j], order[j]
                j -= 1
            t[j + 1], order[j + 1] = key, index
    for k in range(num_actions):
        spread = float(spreads[order[k]])
        var = math.exp(-2.0 * spread) if rho else spread
        v[k] = max(g * g * max(var, var_floor), _MIN_INTERNAL_VAR)
        if competitors:
            v[k] += noise
            vw = v[k]
        else:
            vw = v[k] + noise
        joint = s + vw
        varbar[k] = s * vw / joint
        mubar[k] = varbar[k] * (mu / s + t[k] / vw)
        logc[k] = -0.5 * (_LOG_2PI + math.log(joint)) - 0.5 * (t[k] - mu) ** 2 / joint


@_jit
def _row_mixture(t, v, mubar, varbar, logc, mu_star, var_star, log_k):
    """The components of Eq 4.20 for targets in descending order: mu*_p (the root of Eq 4.18),
    its variance and log k*_p (Eq 4.19), per position p.

    The competitors above the root are the sorted positions j < c other than p for the first
    candidate c whose linear root is not below the next target t_c (phi is increasing)."""
    num_actions = t.shape[0]
    for p in range(num_actions):
        prec_bar = 1.0 / varbar[p]
        mubar_prec = mubar[p] * prec_bar
        sum_prec, sum_t_prec = 0.0, 0.0
        active, root, den = num_actions, 0.0, prec_bar
        for c in range(num_actions + 1):
            if c == p:
                continue
            den = prec_bar + sum_prec
            root = (mubar_prec + sum_t_prec) / den
            if c == num_actions or root >= t[c]:
                active = c
                break
            sum_prec += 1.0 / v[c]
            sum_t_prec += t[c] / v[c]
        penalty = 0.0
        for j in range(active):
            if j != p:
                penalty += (t[j] - root) ** 2 / v[j]
        mu_star[p] = root
        var_star[p] = 1.0 / den
        log_k[p] = (
            logc[p]
            + 0.5 * (math.log(var_star[p]) - math.log(varbar[p]))
            - 0.5 * (root - mubar[p]) ** 2 / varbar[p]
            - 0.5 * penalty
        )


@_jit
def _row_softmax(log_w, w):
    """Normalised weights `w` of unnormalised log-weights."""
    top = log_w.max()
    for k in range(log_w.shape[0]):
        w[k] = math.exp(log_w[k] - top)
    w /= w.sum()


@_jit
def _row_moments(means, variances, log_w, w):
    """Mean and variance of a Gaussian mixture with unnormalised log-weights, as
    sum w (var + (mean - m)^2) (Eq 4.22 without its cancellation)."""
    _row_softmax(log_w, w)
    m = 0.0
    for k in range(means.shape[0]):
        m += w[k] * means[k]
    var = 0.0
    for k in range(means.shape[0]):
        var += w[k] * (variances[k] + (means[k] - m) ** 2)
    return m, var


@_jit
def _terminal(mu, s, r, obs_var):
    """The Gaussian product of the prior with N(r, obs_var): (mean, var)."""
    var = s * obs_var / (s + obs_var)
    return var * (mu / s + r / obs_var), var


@_jit
def _scratch(num_actions):
    """The per-row buffers the loops reuse: the sort order, then t, v, varbar, mubar, logc,
    mu_star, var_star, log_k and the weights, each [A]."""
    rows = np.empty((9, num_actions))
    return (np.empty(num_actions, np.int64), rows[0], rows[1], rows[2], rows[3], rows[4],
            rows[5], rows[6], rows[7], rows[8])  # fmt: skip


@_jit
def _posterior_rows(
    mu, spread, means, spreads, rho, r, g, terminal, noise, var_floor, terminal_var, fast, eps,
    competitors, out,
):  # fmt: skip
    """The posterior of every row into `out`: ADFQ (Eq 4.16-4.22), or with `fast` Fast ADFQ
    (Eq 4.31; eps < 0 stands for the limit eps -> 0). The prior's and next actions' spreads
    are variances, `out` [B, 2] the mean and variance; or with `rho` the network's rho =
    -log sigma, `out` [B, 3] the mean, rho and sigma. Variances are floored at `var_floor`
    on input and output."""
    rows, num_actions = means.shape
    order, t, v, varbar, mubar, logc, mu_star, var_star, log_k, w = _scratch(num_actions)
    for i in range(rows):
        m, r_i, noise_i = float(mu[i]), float(r[i]), float(noise[i])
        s = math.exp(-2.0 * float(spread[i])) if rho else float(spread[i])
        s = max(s, var_floor)
        if terminal[i]:
            mean, var = _terminal(m, s, r_i, terminal_var + noise_i)
        else:
            _row_terms(
                m, s, means[i], spreads[i], rho, r_i, float(g[i]), noise_i, var_floor, not fast,
                order, t, v, varbar, mubar, logc, competitors,
            )  # fmt: skip
            if fast:
                _fast_log_weights(t, mubar, logc, eps, log_k)
                mean, var = _row_moments(mubar, varbar, log_k, w)
            else:
                _row_mixture(t, v, mubar, varbar, logc, mu_star, var_star, log_k)
                mean, var = _row_moments(mu_star, var_star, log_k, w)
        var = max(var, var_floor)
        out[i, 0] = mean
        if rho:
            out[i, 1] = -0.5 * math.log(var)
            out[i, 2] = math.sqrt(var)
        else:
            out[i, 1] = var


@_jit
def _double_posterior_rows(
    mu, spread, means, spreads, sel_means, sel_spreads, r, g, terminal, noise, var_floor,
    terminal_var, competitors, out,
):  # fmt: skip
    """ADFQ with a double estimator into `out` [B, 3] (mean, rho, sigma; spreads are rho).
    The selecting beliefs `sel_*` (the online network) decide which next action is the best:
    their mixture weights w*_b of Eq 4.20. The evaluating beliefs `means`, `spreads` (the
    target network) give each action's value alone: the Gaussian product of the prior with
    that action's TD target, (mubar_b, varbar_b) of Eq 4.25-4.26, without the competing
    targets that carry the max. Small variances make it Double Q-learning's target."""
    rows, num_actions = means.shape
    order, t, v, varbar, mubar, logc, mu_star, var_star, log_k, w = _scratch(num_actions)
    log_w = np.empty(num_actions)
    for i in range(rows):
        m, r_i, noise_i = float(mu[i]), float(r[i]), float(noise[i])
        s = max(math.exp(-2.0 * float(spread[i])), var_floor)
        if terminal[i]:
            mean, var = _terminal(m, s, r_i, terminal_var + noise_i)
        else:
            g_i = float(g[i])
            _row_terms(
                m, s, sel_means[i], sel_spreads[i], True, r_i, g_i, noise_i, var_floor, True,
                order, t, v, varbar, mubar, logc, competitors,
            )  # fmt: skip
            _row_mixture(t, v, mubar, varbar, logc, mu_star, var_star, log_k)
            for k in range(num_actions):
                log_w[order[k]] = log_k[k]
            _row_terms(
                m, s, means[i], spreads[i], True, r_i, g_i, noise_i, var_floor, False,
                order, t, v, varbar, mubar, logc, competitors,
            )  # fmt: skip
            mean, var = _row_moments(mubar, varbar, log_w, w)
        var = max(var, var_floor)
        out[i, 0] = mean
        out[i, 1] = -0.5 * math.log(var)
        out[i, 2] = math.sqrt(var)


@_jit
def _fast_log_weights(t, mubar, logc, eps, log_w):
    """log(c_b nu_b) of Eq 4.31: nu_b = eps where mubar_b lies below the largest competing
    target (b+ for b != b+, the second largest for b+), else 1. eps < 0: the limit eps -> 0,
    which drops those components unless every one is below."""
    num_actions = t.shape[0]
    best = 0
    for k in range(1, num_actions):
        if t[k] > t[best]:
            best = k
    second = -math.inf
    for k in range(num_actions):
        if k != best:
            second = max(second, t[k])
    below = 0
    for k in range(num_actions):
        threshold = second if k == best else t[best]
        log_w[k] = -math.inf if mubar[k] < threshold else 0.0
        if log_w[k] < 0.0:
            below += 1
    for k in range(num_actions):
        if log_w[k] < 0.0:
            if eps > 0.0:
                log_w[k] = math.log(eps)
            elif below == num_actions:
                log_w[k] = 0.0
        log_w[k] += logc[k]


@_jit
def _mixture_rows(
    mu, var, means, nvars, r, g, noise, var_floor, competitors, mu_out, var_out, weight_out
):
    """The components (mu*_b, var*_b, w*_b) of Eq 4.20 of every row, in action order."""
    rows, num_actions = means.shape
    order, t, v, varbar, mubar, logc, mu_star, var_star, log_k, w = _scratch(num_actions)
    for i in range(rows):
        s = max(float(var[i]), var_floor)
        _row_terms(
            float(mu[i]), s, means[i], nvars[i], False, float(r[i]), float(g[i]),
            float(noise[i]), var_floor, True, order, t, v, varbar, mubar, logc, competitors,
        )  # fmt: skip
        _row_mixture(t, v, mubar, varbar, logc, mu_star, var_star, log_k)
        _row_softmax(log_k, w)
        for k in range(num_actions):
            b = order[k]
            mu_out[i, b], var_out[i, b], weight_out[i, b] = mu_star[k], var_star[k], w[k]


# ------------------------------------------------------------------ the torch interface
_Values = torch.Tensor | np.ndarray
_HOST_DTYPES = (np.float32, np.float64)


def _host(x: _Values) -> np.ndarray:
    """`x` as a numpy array on the CPU: a view where it is float32 or float64 already (the
    loop computes in float64 whatever it reads), else a float64 copy."""
    a = x if isinstance(x, np.ndarray) else x.detach().cpu().numpy()
    return a if a.dtype in _HOST_DTYPES else a.astype(_F64)


def _tensor(x: np.ndarray, like: torch.Tensor) -> torch.Tensor:
    """`x` as a tensor of `like`'s dtype on `like`'s device."""
    dtype = _NUMPY_DTYPES.get(like.dtype)
    if dtype is not None and like.device.type == "cpu":
        return torch.from_numpy(np.ascontiguousarray(x, dtype=dtype))
    return torch.from_numpy(x).to(device=like.device, dtype=like.dtype)


def _per_row(x: float | torch.Tensor, batch: int, name: str) -> np.ndarray:
    """A float or a [B] tensor as [B]; other shapes raise."""
    if torch.is_tensor(x) and x.dim() > 0:
        if x.shape != (batch,):
            raise ValueError(f"{name}: expected a float or shape [{batch}], got {tuple(x.shape)}")
        return _host(x)
    return np.full(batch, float(x))


class _Inputs:
    """The validated host arrays of one call: mu, spread (the prior's variance, or with `rho`
    its rho) [B]; means, spreads [B, A]; r, g (gamma), noise (sigma_w^2, at least 0) [B];
    terminal [B] bool."""

    def __init__(
        self,
        prior_mean: _Values,
        prior_spread: _Values,
        next_means: _Values,
        next_spreads: _Values,
        reward: _Values,
        gamma: float | torch.Tensor,
        terminal: _Values,
        noise_var: float | torch.Tensor,
        var_floor: float,
        rho: bool = False,
    ) -> None:
        spread_name, spreads_name = ("prior", "next_beliefs") if rho else ("prior_var", "next_vars")
        if len(prior_mean.shape) != 1:
            raise ValueError(f"prior_mean: expected shape [B], got {tuple(prior_mean.shape)}")
        batch = prior_mean.shape[0]
        for name, x in ((spread_name, prior_spread), ("reward", reward), ("terminal", terminal)):
            if tuple(x.shape) != (batch,):
                raise ValueError(f"{name}: expected shape [{batch}], got {tuple(x.shape)}")
        if len(next_means.shape) != 2 or next_means.shape[0] != batch or next_means.shape[1] < 1:
            raise ValueError(
                f"next_means: expected shape [{batch}, A], got {tuple(next_means.shape)}"
            )
        if next_spreads.shape != next_means.shape:
            raise ValueError(
                f"{spreads_name}: expected shape {tuple(next_means.shape)}, "
                f"got {tuple(next_spreads.shape)}"
            )
        if isinstance(terminal, torch.Tensor):
            if terminal.dtype != torch.bool:
                raise ValueError(f"terminal: expected dtype torch.bool, got {terminal.dtype}")
            terminal = terminal.detach().cpu().numpy()
        if not var_floor > 0:
            raise ValueError(f"var_floor: must be > 0 (got {var_floor})")
        self.var_floor, self.rho = float(var_floor), rho
        self.mu, self.spread = _host(prior_mean), _host(prior_spread)
        self.means, self.spreads = _host(next_means), _host(next_spreads)
        self.r = _host(reward)
        self.g = _per_row(gamma, batch, "gamma")
        self.noise = np.maximum(_per_row(noise_var, batch, "noise_var"), 0.0)
        self.terminal = np.asarray(terminal, dtype=np.bool_)

    def posterior(
        self,
        terminal_var: float,
        like: torch.Tensor,
        fast: bool = False,
        eps: float = 0.0,
        competitors: bool = False,
        select: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> torch.Tensor:
        """The posterior of every row (`_posterior_rows`) in `like`'s dtype and on its device:
        [B, 2] mean and variance, or with `rho` [B, 3] mean, rho and sigma. On the CPU the loop
        writes a float32 or float64 result in place. `select` (means, rho [B, A], with `rho`
        only): the beliefs that weight the components (`_double_posterior_rows`)."""
        on_cpu = like.device.type == "cpu"
        dtype = _NUMPY_DTYPES.get(like.dtype, _F64) if on_cpu else _F64
        out = np.empty((self.mu.shape[0], 3 if self.rho else 2), dtype=dtype)
        if select is not None:
            _double_posterior_rows(
                self.mu, self.spread, self.means, self.spreads, select[0], select[1], self.r,
                self.g, self.terminal, self.noise, self.var_floor, float(terminal_var),
                bool(competitors), out,
            )  # fmt: skip
            return torch.from_numpy(out).to(device=like.device, dtype=like.dtype)
        _posterior_rows(
            self.mu, self.spread, self.means, self.spreads, self.rho, self.r, self.g,
            self.terminal, self.noise, self.var_floor, float(terminal_var), fast,
            eps if eps > 0 else -1.0, bool(competitors), out,
        )  # fmt: skip
        return torch.from_numpy(out).to(device=like.device, dtype=like.dtype)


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
    noise_in_competitors: bool = False,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The components of the approximate posterior Eq 4.20, per next action b.

    Args are as for `adfq_update` (no terminal handling). Returns float64
    (mu_star [B, A], var_star [B, A], weight [B, A]) indexed by next action b,
    with weights summing to one over b (w*_b of Eq 4.20), on `prior_mean`'s device.
    """
    terminal = np.zeros(prior_mean.shape, dtype=bool)
    x = _Inputs(
        prior_mean, prior_var, next_means, next_vars, reward, gamma, terminal, noise_var,
        var_floor,
    )  # fmt: skip
    parts = [np.empty(x.means.shape) for _ in range(3)]
    _mixture_rows(
        x.mu, x.spread, x.means, x.spreads, x.r, x.g, x.noise, x.var_floor,
        bool(noise_in_competitors), *parts,
    )  # fmt: skip
    like = torch.empty(0, dtype=torch.float64, device=prior_mean.device)
    mu_out, var_out, weight_out = (_tensor(p, like) for p in parts)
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
    noise_in_competitors: bool = False,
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
        noise_in_competitors: add sigma_w^2 to the competing-target variances of Eq 4.16-4.19
            as well (module docstring); False is the thesis's Eq 4.24-4.26.

    Returns:
        (post_mean [B], post_var [B]) in the dtype and on the device of `prior_mean`.

    Raises:
        ValueError: on a shape or dtype mismatch.
    """
    x = _Inputs(
        prior_mean, prior_var, next_means, next_vars, reward, gamma, terminal, noise_var,
        var_floor,
    )  # fmt: skip
    post = x.posterior(terminal_var, prior_mean, competitors=noise_in_competitors)
    return post[:, 0], post[:, 1]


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
    noise_in_competitors: bool = False,
    select_beliefs: torch.Tensor | None = None,
) -> torch.Tensor:
    """`adfq_update` on beliefs as the deep network holds them, (mu, rho = -log sigma)
    (thesis 5.3), with every target of the deep ADFQ loss out of one call.

    Args:
        prior: [B, 2] (mu, rho) of Q(s, a).
        next_beliefs: [B, 2A] (mu | rho) of Q(s', b), the packed layout of `QBeliefNet`.
        reward, gamma, terminal, noise_var, terminal_var, var_floor, noise_in_competitors: as
            `adfq_update`; the variances exp(-2 rho) are floored at `var_floor`.
        select_beliefs: None, or [B, 2A] beliefs of Q(s', b) in the same layout (the online
            network's): a double estimator, not in the thesis (`_double_posterior_rows`). These
            beliefs give the mixture weights w*_b of Eq 4.20 (which next action is the best);
            `next_beliefs` give each action's value alone, (mubar_b, varbar_b) of Eq 4.26.

    Returns:
        [B, 3] in the dtype and on the device of `prior`: the posterior's mean, its
        rho = -log sigma and its sigma, computed in float64 before the one cast.

    Raises:
        ValueError: on a shape or dtype mismatch.
    """
    if len(prior.shape) != 2 or prior.shape[1] != 2:
        raise ValueError(f"prior: expected shape [B, 2], got {tuple(prior.shape)}")
    if len(next_beliefs.shape) != 2 or next_beliefs.shape[1] < 2 or next_beliefs.shape[1] % 2:
        raise ValueError(f"next_beliefs: expected shape [B, 2A], got {tuple(next_beliefs.shape)}")
    p, nb = _host(prior), _host(next_beliefs)
    a = nb.shape[1] // 2
    x = _Inputs(
        p[:, 0], p[:, 1], nb[:, :a], nb[:, a:], reward, gamma, terminal, noise_var, var_floor,
        rho=True,
    )  # fmt: skip
    select = None
    if select_beliefs is not None:
        if tuple(select_beliefs.shape) != tuple(next_beliefs.shape):
            raise ValueError(
                f"select_beliefs: expected shape {tuple(next_beliefs.shape)}, "
                f"got {tuple(select_beliefs.shape)}"
            )
        sb = _host(select_beliefs)
        select = (sb[:, :a], sb[:, a:])
    return x.posterior(terminal_var, prior, competitors=noise_in_competitors, select=select)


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
    """Fast ADFQ posterior of Q(s, a) (Eq 4.31), O(A) per transition.

    The mixture components are the IVW averages (mubar_b, varbar_b) of Eq 4.26
    with weights c_b nu_b, where nu_b = eps if mubar_b lies below the largest
    competing TD target (b+ for b != b+, b2+ for b = b+) and 1 otherwise.

    Args: as `adfq_update`, plus `eps` in [0, 1], the thesis's epsilon of Eq 4.27
        (0: the limit eps -> 0, see the module docstring).

    Returns:
        (post_mean [B], post_var [B]) in the dtype and on the device of `prior_mean`.

    Raises:
        ValueError: on a shape or dtype mismatch, or eps outside [0, 1].
    """
    if not 0.0 <= eps <= 1.0:
        raise ValueError(f"eps: must be in [0, 1] (got {eps})")
    x = _Inputs(
        prior_mean, prior_var, next_means, next_vars, reward, gamma, terminal, noise_var,
        var_floor,
    )  # fmt: skip
    post = x.posterior(terminal_var, prior_mean, fast=True, eps=eps)
    return post[:, 0], post[:, 1]
