"""Exact posterior moments by numerical integration (thesis Eq 4.2 / 4.9), for tests.

The TD target is u + W with u = r + gamma V(s'), V(s') = max_b Q(s', b) (density
Eq 4.1) and W ~ N(0, sigma_w^2). Integrating W out analytically: given u, the
posterior of q is the Gaussian product of the prior N(mu, s) with N(u, sigma_w^2),
and u itself has density proportional to p_max(u) N(u; mu, s + sigma_w^2). So the
posterior moments are one-dimensional integrals over u, computed on a grid that
is refined onto where the mass is (the mass often sits far in a tail).
"""

from __future__ import annotations

import numpy as np
from scipy.special import log_ndtr, logsumexp


def _log_max_pdf(u: np.ndarray, t: np.ndarray, v: np.ndarray) -> np.ndarray:
    """log density at u [G] of max_b N(t_b, v_b) (Eq 4.1)."""
    z = (u[:, None] - t[None, :]) / np.sqrt(v)[None, :]
    log_cdf = log_ndtr(z)
    log_pdf = -0.5 * z**2 - 0.5 * np.log(2 * np.pi * v)[None, :]
    total_cdf = log_cdf.sum(axis=1, keepdims=True)
    return logsumexp(log_pdf + total_cdf - log_cdf, axis=1)


def _support(u: np.ndarray, log_density: np.ndarray) -> tuple[float, float]:
    """The interval of u where the density is within e^-60 of its peak, one step wider."""
    keep = np.flatnonzero(log_density > log_density.max() - 60.0)
    lo, hi = max(keep[0] - 1, 0), min(keep[-1] + 1, u.size - 1)
    return float(u[lo]), float(u[hi])


def posterior_moments(
    prior_mean: float,
    prior_var: float,
    next_means: np.ndarray,
    next_vars: np.ndarray,
    reward: float,
    gamma: float,
    noise_var: float = 0.0,
    points: int = 20001,
    refinements: int = 3,
) -> tuple[float, float]:
    """Mean and variance of the true posterior of Q(s, a) for one transition."""
    t = reward + gamma * np.asarray(next_means, dtype=np.float64)
    v = gamma**2 * np.asarray(next_vars, dtype=np.float64)
    spread = prior_var + noise_var

    def log_density(u: np.ndarray) -> np.ndarray:
        return _log_max_pdf(u, t, v) - 0.5 * (u - prior_mean) ** 2 / spread

    centres = np.concatenate([[prior_mean], t])
    widths = np.sqrt(np.concatenate([[spread], v]))
    lo, hi = float(np.min(centres - 14 * widths)), float(np.max(centres + 14 * widths))
    for _ in range(refinements):
        u = np.linspace(lo, hi, points)
        lo, hi = _support(u, log_density(u))
    u = np.linspace(lo, hi, points)
    logd = log_density(u)
    dens = np.exp(logd - logd.max())
    z = np.trapezoid(dens, u)
    shrink = prior_var / spread
    given_u_mean = prior_mean + shrink * (u - prior_mean)
    given_u_var = prior_var * noise_var / spread
    mean = np.trapezoid(dens * given_u_mean, u) / z
    var = given_u_var + np.trapezoid(dens * (given_u_mean - mean) ** 2, u) / z
    return float(mean), float(var)
