"""KTD-Q: Kalman Temporal Differences for Q-learning (Geist & Pietquin 2010; thesis 4.2, 4.7).

The Q-table is the hidden state theta ([p] with p = S * A, one entry per (s, a)),
modelled as a random walk theta_t = theta_{t-1} + v_t, and each reward is a
noisy observation r_t = g_t(theta_t) + n_t of the Bellman residual
g_t(theta) = theta[s, a] - gamma * max_b theta[s', b] (no bootstrap after a
terminal s'). The filter keeps a mean and a full covariance P [p, p] per seed;
one step is:

    prediction  P <- P + P_v
    sigma points  theta^(0) = mean, theta^(+-j) = mean +- sqrt(p + kappa) * col_j(sqrt(P)),
                  weights W_0 = kappa / (p + kappa), W_j = 1 / (2 (p + kappa))
    statistics  r_hat = sum W g(theta^(j)), P_thetar = sum W (theta^(j) - mean)(g^(j) - r_hat),
                P_r = sum W (g^(j) - r_hat)^2 + P_n
    correction  K = P_thetar / P_r, mean += K (r - r_hat), P -= K P_r K^T.

g reads only the d <= A + 1 distinct entries z = theta[(s, a), (s', .)]. The
square root of P is the Cholesky factor of P with the parameters ordered so
that z comes first: its first d columns are [L_z; P_rest,z L_z^{-T}] (L_z the
Cholesky factor of P_zz) and its other columns are zero on z. So only 2d sigma
points change g and the other 2(p - d) evaluate g at the mean: the full
p-dimensional unscented transform, with its sqrt(p + kappa) spread, costs
O(d^3 + p d) per step instead of a p x p Cholesky, and gives exactly what the
textbook transform gives on the reordered parameters (a test checks this).
P_thetar = sum_j W sqrt(p + kappa) S_j (g^(+j) - g^(-j)) with S = P_thetaz L_z^{-T};
the rank-one correction of P is O(p^2).

Active learning (Geist & Pietquin's exploration for KTD-Q): the behaviour
action is drawn with probability proportional to the standard deviation of
Q(s, a), sqrt(P[(s, a), (s, a)]).

Hyperparameters not given in the thesis (Appendix E has none for the tabular
runs) are our choices: prior mean 0 and variance 10, observation noise
P_n = 1, no evolution noise (P_v = 0, a stationary target), kappa = 0.
"""

from __future__ import annotations

from typing import Any

import torch

from adfq.tabular import exploration
from adfq.tabular.agents import TabularAgent, Transition, check_range

__all__ = ["KTDQAgent"]

# Added to the diagonal of P_zz before its Cholesky factorisation, relative to
# its mean diagonal: rounding can leave the 2 x 2 ... (A+1) x (A+1) block a hair
# from positive definite after many rank-one downdates.
_CHOL_JITTER = 1e-12


class KTDQAgent(TabularAgent):
    """Batched KTD-Q with a full parameter covariance per seed.

    Args (besides `TabularAgent`'s):
        exploration: "eps", "active" (std-proportional), "random" or "greedy".
        init_var: prior variance of every Q(s, a) (P_0 = init_var * I).
        obs_noise: observation-noise variance P_n.
        evolution_var: evolution-noise variance added to P's diagonal every step (P_v).
        kappa: unscented-transform parameter (>= 0).
    """

    explorations = ("eps", "active", "random", "greedy")

    def __init__(
        self,
        *sizes: Any,
        exploration: str = "active",
        init_var: float = 10.0,
        obs_noise: float = 1.0,
        evolution_var: float = 0.0,
        kappa: float = 0.0,
        **common: Any,
    ) -> None:
        super().__init__(*sizes, exploration=exploration, **common)
        check_range("init_var", init_var, "> 0")
        self.obs_noise = float(check_range("obs_noise", obs_noise, "> 0"))
        self.evolution_var = float(check_range("evolution_var", evolution_var, ">= 0"))
        self.kappa = float(check_range("kappa", kappa, ">= 0"))
        p = self.num_states * self.num_actions
        self.num_params = p
        self.theta = torch.zeros(self.num_seeds, p, dtype=self.dtype)
        eye = torch.eye(p, dtype=self.dtype)
        self.cov = (float(init_var) * eye).expand(self.num_seeds, p, p).clone()
        self._diag = torch.arange(p)

    def q_means(self) -> torch.Tensor:
        return self.theta.view(self.num_seeds, self.num_states, self.num_actions)

    def q_variances(self) -> torch.Tensor:
        """[B, S, A] marginal variances diag(P)."""
        d = self.cov[:, self._diag, self._diag]
        return d.view(self.num_seeds, self.num_states, self.num_actions)

    def act(self, state: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        if self.exploration != "active":
            return super().act(state, u)
        self._check_batch(state=state)
        std = self.q_variances()[self._rows, state].clamp_min(0.0).sqrt()
        return exploration.proportional(std, u)

    def _residual(self, z: torch.Tensor, gamma_eff: torch.Tensor) -> torch.Tensor:
        """g(z) = z_0 - gamma_eff * max_b z_{1+b} for z [..., B, d]."""
        return z[..., 0] - gamma_eff * z[..., 1:].max(-1).values

    def _update(self, t: Transition) -> None:
        """One prediction and unscented correction of each seed's filter (module docstring)."""
        state, action, reward, next_state, terminal, _ = t
        n_b, n_a, p = self.num_seeds, self.num_actions, self.num_params
        if self.evolution_var > 0:
            self.cov[:, self._diag, self._diag] += self.evolution_var
        i = state * n_a + action
        nxt = next_state[:, None] * n_a + torch.arange(n_a)[None, :]
        # A next-state entry equal to (s, a) itself (a self-loop) would make P_zz
        # singular; that slot is replaced by an independent dummy coordinate and g
        # reads z_0 in its place.
        dup = nxt == i[:, None]
        idx = torch.cat([i[:, None], torch.where(dup, i[:, None], nxt)], dim=1)  # [B, d]
        d = n_a + 1
        p_thz = torch.gather(self.cov, 2, idx[:, None, :].expand(n_b, p, d))  # [B, p, d]
        p_zz = torch.gather(p_thz, 1, idx[:, :, None].expand(n_b, d, d))  # [B, d, d]
        dup_z = torch.cat([torch.zeros(n_b, 1, dtype=torch.bool), dup], dim=1)  # [B, d]
        keep = (~dup_z[:, :, None]) & (~dup_z[:, None, :])
        eye = torch.eye(d, dtype=self.dtype).expand(n_b, d, d)
        p_zz = torch.where(keep, p_zz, torch.where(dup_z[:, :, None], eye, 0.0 * eye))
        p_thz = torch.where(dup_z[:, None, :], 0.0, p_thz)
        scale = p_zz.diagonal(dim1=1, dim2=2).mean(-1).clamp_min(1e-30)
        p_zz = p_zz + (_CHOL_JITTER * scale)[:, None, None] * eye
        chol = torch.linalg.cholesky(p_zz)  # [B, d, d]
        # S^T = L_z^{-1} P_ztheta: the theta-part of the d sigma directions that move z.
        s_t = torch.linalg.solve_triangular(chol, p_thz.transpose(1, 2), upper=False)  # [B, d, p]

        spread = (p + self.kappa) ** 0.5
        w_j = 1.0 / (2.0 * (p + self.kappa))
        w_rest = 1.0 - 2.0 * d * w_j  # weight of all sigma points that leave z at its mean
        z_mean = torch.gather(self.theta, 1, idx)  # [B, d]
        z_mean = torch.where(dup_z, z_mean[:, :1], z_mean)
        cols = spread * chol.transpose(1, 2)  # [B, d(direction), d(component)]
        cols = torch.where(dup_z[:, None, :], cols[:, :, :1], cols)
        z_plus = z_mean[:, None, :] + cols
        z_minus = z_mean[:, None, :] - cols
        gamma_eff = (~terminal).to(self.dtype) * self.gamma
        g0 = self._residual(z_mean, gamma_eff)  # [B]
        g_plus = self._residual(z_plus, gamma_eff[:, None])  # [B, d]
        g_minus = self._residual(z_minus, gamma_eff[:, None])
        r_hat = w_rest * g0 + w_j * (g_plus + g_minus).sum(-1)
        p_r = (
            w_rest * (g0 - r_hat) ** 2
            + w_j * ((g_plus - r_hat[:, None]) ** 2 + (g_minus - r_hat[:, None]) ** 2).sum(-1)
            + self.obs_noise
        )
        p_thr = w_j * spread * torch.einsum("bjp,bj->bp", s_t, g_plus - g_minus)  # [B, p]
        gain = p_thr / p_r[:, None]
        innovation = reward - r_hat
        self.theta += gain * innovation[:, None]
        # P -= K P_r K^T, written as K P_thetar^T (P_thetar = K P_r): one batched rank-one update.
        self.cov.baddbmm_(gain[:, :, None], p_thr[:, None, :], alpha=-1.0)
