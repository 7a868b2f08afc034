"""Tabular learners of thesis chapter 3: Q-learning in symmetric spaces (LS, Algorithm 6), the
non-LS baselines, and tabular ADFQ on the same spaces.

Each learner sees the robot's pose vector u = [q, φ, θ] and acts on the env's action table
A ∪ B (``SymmetricSpaces.action_poses``). Its ``SpaceView`` says what it calls a state:

- "ls": s_t = min(s, s̄) (thesis 3.4): rows are S, columns A ∪ B. In a state of X the robot is
  the mirror of row s̄, so every column is read as its mirrored action; an experienced
  (x, b) updates Q(x̄, b̄), the entry that stands for both pairs (Algorithm 6, lines 7–16).
- "all": non-LS(46): rows S ∪ X, columns A ∪ B, no symmetry.
- "s": non-LS(28): rows S, columns A, the nearest centroid of Z only.

Q-learning (section 3.5): Boltzmann actions p(a|s) ∝ exp(Q(s, a)/τ), τ = 0.3; γ = 0.9;
α = c · p(u|s) / (1 + visits(s, a)) with p(u|s) = exp(−‖u − z_s‖²/2σ²)/√(2πσ²), σ = 0.2,
c = 0.5 (so α < 1). The prior-knowledge initial Q (section 3.6.2) puts ``prior_penalty`` on
actions of the other region (B actions in F states and the reverse), 0 elsewhere.
``ADFQLearner`` keeps a Gaussian belief per entry, updated by ``adfq.core.adfq_update``
(thesis Eq 4.16–4.22), and acts by Thompson sampling; its initial means are the same prior.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from envs.standup.poses import STAND
from envs.standup.symmetric import BACKWARD, FORWARD, SymmetricSpaces

VIEWS = ("ls", "all", "s")


@dataclass(frozen=True)
class LearnerSettings:
    """Constants of the chapter-3 learners (thesis 3.5 unless marked ours)."""

    tau: float = 0.3
    """Boltzmann temperature τ."""
    gamma: float = 0.9
    """Discount γ."""
    c: float = 0.5
    """Learning-rate scale c."""
    sigma: float = 0.2
    """Spherical standard deviation σ of p(u|s) [rad]."""
    prior_penalty: float = -1.0
    """Initial Q of actions in the other region (ours: the thesis's value is in a figure only;
    −1 is one step's worst reward term)."""
    prior_bonus: float = 1.0
    """Initial Q of the manual motion's next pose (ours: thesis 3.6.1 uses M_F and M_B "for
    prior knowledge"; a state that is not a key pose takes the successor of its nearest key pose
    of the same region). Boltzmann at τ = 0.3 then picks it about 3 times in 10 among 68."""
    unchanged_penalty: float = -2.0
    """Added to the reward when the learner's state does not change, except in the stand state
    (the author's ``standup_Sym.lua``; without it lying still is the cheapest policy)."""
    adfq_init_var: float = 0.15
    """ADFQ initial belief variance (ours): Boltzmann at τ is the argmax of Q plus Gumbel noise
    of scale τ, whose variance is π²τ²/6 = 0.148 at τ = 0.3, so Thompson sampling starts out
    exploring as much as the Q-learners (measured at 850 steps, greedy successes of 15: 0 with
    σ0² = 1, 2 with 0.1, 8 with 0.03)."""
    adfq_noise_var: float = 0.0
    """ADFQ TD-target noise σ_w² (deterministic simulation)."""


def boltzmann_probabilities(values: np.ndarray, tau: float) -> np.ndarray:
    """p(a) ∝ exp(Q(a)/τ) ``[A]`` from Q values ``[A]`` (max-shifted, so no overflow).

    Raises:
        ValueError: on τ ≤ 0 or a non-1-D ``values``.
    """
    if not tau > 0:
        raise ValueError(f"tau: must be > 0 (got {tau})")
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 1:
        raise ValueError(f"values: expected shape [A] (got {values.shape})")
    e = np.exp((values - values.max()) / tau)
    return e / e.sum()


def state_density(distance: float, sigma: float) -> float:
    """p(u|s) = exp(−d²/2σ²)/√(2πσ²) for d = ‖u − z_s‖₂ (thesis 3.5.2)."""
    return math.exp(-(distance**2) / (2.0 * sigma**2)) / math.sqrt(2.0 * math.pi * sigma**2)


def learning_rate(distance: float, visits: float, c: float, sigma: float) -> float:
    """α = c · p(u|s) / (1 + visits(s, a)), visits counted before this update."""
    return c * state_density(distance, sigma) / (1.0 + visits)


class SpaceView:
    """What a learner calls its state and actions over ``spaces`` (see the module docstring).

    Raises:
        ValueError: on an unknown view name.
    """

    def __init__(self, spaces: SymmetricSpaces, view: str) -> None:
        if view not in VIEWS:
            raise ValueError(f"view: must be one of {VIEWS} (got {view!r})")
        self.spaces, self.view = spaces, view
        n_s, n_x = spaces.n_s, spaces.n_x
        self.n_rows = n_s + n_x if view == "all" else n_s
        self.n_cols = n_s if view == "s" else n_s + n_x
        self.identity = np.arange(self.n_cols)
        self.mirror = spaces.mirror_actions()

    def state(self, u: np.ndarray) -> tuple[int, np.ndarray, float]:
        """(row, column → env action ``[n_cols]``, ‖u − z‖₂ to the matched centroid)."""
        sp = self.spaces
        if self.view == "s":
            k = sp.nearest(u, within=sp.n_s)
            return k, self.identity, self._distance(u, k)
        k = sp.nearest(u)
        if self.view == "all" or k < sp.n_s:
            return k, self.identity, self._distance(u, k)
        return sp.mirror_state(k), self.mirror, self._distance(u, k)

    def _distance(self, u: np.ndarray, k: int) -> float:
        return float(np.linalg.norm(self.spaces.all_centroids[k] - np.asarray(u, np.float64)))

    def row_region(self, row: int) -> str:
        """F / B / FB of a row."""
        sp = self.spaces
        return sp.regions[row] if row < sp.n_s else sp.regions[sp.mirror_state(row)]

    def prior(self, penalty: float, bonus: float) -> np.ndarray:
        """The prior-knowledge initial Q ``[n_rows, n_cols]``: ``penalty`` across regions,
        ``bonus`` on the manual motion's next pose (``SymmetricSpaces.manual_successor``)."""
        sp = self.spaces
        q = np.zeros((self.n_rows, self.n_cols))
        for row in range(self.n_rows):
            r = self.row_region(row)
            for col in range(self.n_cols):
                if {r, sp.action_region(col)} == {FORWARD, BACKWARD}:
                    q[row, col] = penalty
            nxt = sp.manual_successor(row)
            if nxt < self.n_cols:
                q[row, nxt] = bonus
        return q


class QLearner:
    """Tabular Q-learning on a ``SpaceView``: LS with view "ls", non-LS(46) "all", (28) "s".

    Args:
        spaces: the symmetric spaces.
        view: "ls", "all" or "s".
        settings: τ, γ, c, σ and the prior.
        seed: seeds the Boltzmann draws.
    """

    def __init__(
        self,
        spaces: SymmetricSpaces,
        view: str,
        settings: LearnerSettings | None = None,
        seed: int = 0,
    ) -> None:
        self.settings = settings or LearnerSettings()
        self.view = SpaceView(spaces, view)
        self.q = self.view.prior(self.settings.prior_penalty, self.settings.prior_bonus)
        self.visits = np.zeros_like(self.q)
        self.stand_row = [k.name for k in spaces.poses].index(STAND.name)
        self.rng = np.random.default_rng(seed)

    def values(self) -> np.ndarray:
        """The table that ``greedy`` maximises ``[n_rows, n_cols]``."""
        return self.q

    def act(self, u: np.ndarray) -> int:
        """A Boltzmann-drawn env action for pose vector u."""
        row, cols, _ = self.view.state(u)
        p = boltzmann_probabilities(self.q[row], self.settings.tau)
        return int(cols[self.rng.choice(len(p), p=p)])

    def greedy(self, u: np.ndarray) -> int:
        """The env action of the largest value in u's state."""
        row, cols, _ = self.view.state(u)
        return int(cols[int(np.argmax(self.values()[row]))])

    def _entry(self, u: np.ndarray, action: int) -> tuple[int, int, float]:
        row, cols, dist = self.view.state(u)
        hit = np.flatnonzero(cols == action)
        if hit.size == 0:
            raise ValueError(
                f"action: {action} is not among this learner's {self.view.n_cols} actions"
            )
        return row, int(hit[0]), dist

    def update(
        self, u: np.ndarray, action: int, reward: float, u_next: np.ndarray, terminal: bool
    ) -> tuple[int, int, float]:
        """One Q update for (u, action, reward, u_next); returns (row, column, α) it used."""
        s = self.settings
        row, col, dist = self._entry(u, action)
        alpha = learning_rate(dist, self.visits[row, col], s.c, s.sigma)
        nxt, _, _ = self.view.state(u_next)
        reward = self.shaped(reward, row, nxt)
        target = reward + (0.0 if terminal else s.gamma * float(self.q[nxt].max()))
        self.q[row, col] += alpha * (target - self.q[row, col])
        self.visits[row, col] += 1.0
        return row, col, alpha

    def shaped(self, reward: float, row: int, next_row: int) -> float:
        """The env reward plus ``unchanged_penalty`` when the state stayed (not the stand)."""
        if row == next_row and row != self.stand_row:
            return reward + self.settings.unchanged_penalty
        return reward

    def full_table(self) -> np.ndarray:
        """The Q of every pair of S ∪ X × A ∪ B ``[n_s + n_x, n_s + n_x]`` this table implies
        (view "ls" only): Q(x, b) = Q(x̄, b̄)."""
        if self.view.view != "ls":
            raise ValueError("full_table: only the LS view stores the symmetric pairs")
        sp = self.view.spaces
        mirror = self.view.mirror
        values = self.values()
        full = np.empty((sp.n_s + sp.n_x, sp.n_s + sp.n_x))
        full[: sp.n_s] = values
        for x in range(sp.n_s, sp.n_s + sp.n_x):
            full[x] = values[sp.mirror_state(x)][mirror]
        return full


class ADFQLearner(QLearner):
    """Tabular ADFQ on a ``SpaceView``: Gaussian beliefs, ``adfq.core.adfq_update``, Thompson
    sampling; ``greedy`` maximises the means."""

    def __init__(
        self,
        spaces: SymmetricSpaces,
        view: str = "ls",
        settings: LearnerSettings | None = None,
        seed: int = 0,
    ) -> None:
        super().__init__(spaces, view, settings, seed)
        self.var = np.full_like(self.q, self.settings.adfq_init_var)

    def act(self, u: np.ndarray) -> int:
        row, cols, _ = self.view.state(u)
        draw = self.q[row] + np.sqrt(self.var[row]) * self.rng.standard_normal(self.view.n_cols)
        return int(cols[int(np.argmax(draw))])

    def update(
        self, u: np.ndarray, action: int, reward: float, u_next: np.ndarray, terminal: bool
    ) -> tuple[int, int, float]:
        import torch

        from adfq.core import adfq_update

        s = self.settings
        row, col, _ = self._entry(u, action)
        nxt, _, _ = self.view.state(u_next)
        reward = self.shaped(reward, row, nxt)
        mean, var = adfq_update(
            torch.tensor([self.q[row, col]], dtype=torch.float64),
            torch.tensor([self.var[row, col]], dtype=torch.float64),
            torch.tensor(self.q[nxt][None], dtype=torch.float64),
            torch.tensor(self.var[nxt][None], dtype=torch.float64),
            torch.tensor([reward], dtype=torch.float64),
            s.gamma,
            torch.tensor([bool(terminal)]),
            s.adfq_noise_var,
        )
        old_var = self.var[row, col]
        self.q[row, col], self.var[row, col] = float(mean[0]), float(var[0])
        self.visits[row, col] += 1.0
        return row, col, float(1.0 - self.var[row, col] / old_var)


def pose_of(obs: np.ndarray) -> np.ndarray:
    """u = [q, φ, θ] ``[N_JOINTS + 2]`` from a ``StandupPoseEnv`` observation."""
    from envs.standup.body.spec import N_JOINTS

    return np.asarray(obs[: N_JOINTS + 2], dtype=np.float64)


def learn(learner: QLearner, env, steps: int, seed: int = 0) -> list[dict[str, float]]:
    """Run ``steps`` env steps of ``learner`` on a ``StandupPoseEnv`` whose action table is A ∪ B,
    updating after every step; episodes restart from seeded random falls.

    Returns:
        one record per finished episode: steps, return, success, mean α.
    """
    episodes: list[dict[str, float]] = []
    done, episode = 0, 0
    while done < steps:
        obs, _ = env.reset(seed=seed * 1_000_003 + episode)
        u = pose_of(obs)
        ret, alphas, n = 0.0, [], 0
        while True:
            a = learner.act(u)
            obs, r, term, trunc, _ = env.step(a)
            u_next = pose_of(obs)
            alphas.append(learner.update(u, a, r, u_next, term)[2])
            u, ret, n, done = u_next, ret + r, n + 1, done + 1
            if term or trunc or done >= steps:
                break
        episodes.append(
            {"steps": n, "return": ret, "success": float(term), "alpha": float(np.mean(alphas))}
        )
        episode += 1
    return episodes
