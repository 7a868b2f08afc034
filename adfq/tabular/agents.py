"""Batched tabular agents: ADFQ, Fast ADFQ, Q-learning, Double Q-learning (thesis 4.6-4.8).

Every agent runs B independent seeds as one batch: its tables are [B, S, A]
and one call of `update` applies one transition per seed with a single
vectorised operation (no loop over seeds). Agents take plain tensors (states,
actions, rewards as [B] tensors), never env objects.

- `ADFQAgent`: Gaussian beliefs N(mu, var) per (s, a), initial variance 100;
  the posterior is `adfq.core.adfq_update` (Eq 4.16-4.22) or, with
  `fast=True`, `adfq.core.fast_adfq_update` (Eq 4.31). Exploration: Thompson
  sampling or epsilon-greedy on the means. Defaults follow the author's
  tabular code (coco66/ADFQ `classic_adfq`): variance floor 1e-5 on the stored
  variances (the thesis states 1e-10), TD noise sigma_w^2 = noise_var /
  (1 + visits(s, a)) with the current visit counted, and optionally the
  per-(s, a) experience replay of the author's stochastic runs: each step
  draws `replay_batch` stored transitions of the current (s, a), computes that
  many posteriors from the same prior and stores their average mean and
  variance.
- `QLearningAgent`: Q-learning (Eq 2.4) with the visit-count learning rate
  alpha_t = alpha0 (n0 + 1) / (n0 + t), alpha0 = 0.5 (section 4.7.1; t = visits
  of (s, a) including this one), epsilon-greedy or Boltzmann.
- `DoubleQAgent`: Double Q-learning (van Hasselt 2010): a fair coin per seed
  picks the table to update; the other table evaluates its argmax.

All agents share the interface of `TabularAgent`: `q_means()` [B, S, A],
`act(state, u)` and `update(state, action, reward, next_state, terminal, u)`,
where `u` carries the uniforms of each seed's own random stream. Initial
values are a float or one value per seed ([B], e.g. from the first-reward rule
of `adfq.tabular.initial`); states flagged in `terminal_states` start at 0.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import torch

from adfq.core import adfq_update, fast_adfq_update
from adfq.tabular import exploration

__all__ = ["TabularAgent", "Transition", "ADFQAgent", "QLearningAgent", "DoubleQAgent"]

_RANGE_RULES = {
    "> 0": lambda v: v > 0,
    ">= 0": lambda v: v >= 0,
    ">= 1": lambda v: v >= 1,
    ">= 2": lambda v: v >= 2,
    "in [0, 1)": lambda v: 0.0 <= v < 1.0,
    "in [0, 1]": lambda v: 0.0 <= v <= 1.0,
}


def check_range(name: str, value: Any, rule: str) -> Any:
    """`value` if it obeys `rule` (a key of `_RANGE_RULES`, e.g. ">= 0"); else a ValueError.

    Raises:
        ValueError: "<name>: must be <rule> (got <value>)".
    """
    if not _RANGE_RULES[rule](value):
        raise ValueError(f"{name}: must be {rule} (got {value})")
    return value


class Transition(NamedTuple):
    """One checked transition per seed, as `TabularAgent.update` hands it to `_update`."""

    state: torch.Tensor
    action: torch.Tensor
    reward: torch.Tensor
    next_state: torch.Tensor
    terminal: torch.Tensor
    u: torch.Tensor | None


def _initial_table(
    shape: tuple[int, int, int],
    init: float | torch.Tensor,
    terminal_states: torch.Tensor | None,
    dtype: torch.dtype,
) -> torch.Tensor:
    """[B, S, A] table holding `init` (a float or [B], one per seed), 0 at terminal states."""
    value = torch.as_tensor(init, dtype=dtype)
    if value.dim() == 0:
        table = torch.full(shape, float(value), dtype=dtype)
    elif tuple(value.shape) == (shape[0],):
        table = value[:, None, None].expand(shape).clone()
    else:
        raise ValueError(f"init: expected a float or shape [{shape[0]}], got {tuple(value.shape)}")
    if terminal_states is not None:
        if tuple(terminal_states.shape) != (shape[1],) or terminal_states.dtype != torch.bool:
            raise ValueError(
                f"terminal_states: expected a bool tensor of shape [{shape[1]}], got "
                f"{tuple(terminal_states.shape)} {terminal_states.dtype}"
            )
        table[:, terminal_states] = 0.0
    return table


class TabularAgent:
    """Base of the batched tabular agents: shapes, index checks, greedy action selection.

    Args:
        num_seeds: B, the number of independent seeds run as one batch.
        num_states: S.
        num_actions: A.
        gamma: discount in [0, 1).
        exploration: name of the behaviour rule (each subclass lists its own).
        epsilon: epsilon of the epsilon-greedy rule, in [0, 1].
        dtype: floating dtype of the tables.

    Raises:
        ValueError: on a non-positive size, gamma outside [0, 1) or an unknown exploration.

    A subclass passes these on (as `*sizes, **common`), keeps its tables and implements
    `_update`, which `update` calls after checking the shapes.
    """

    #: Exploration rules a subclass accepts.
    explorations: tuple[str, ...] = ("eps", "random", "greedy")
    #: Uniforms per seed that `update` consumes (its `u` is [B, width]); 0: `u` is not used.
    update_noise_width: int = 0

    def __init__(
        self,
        num_seeds: int,
        num_states: int,
        num_actions: int,
        gamma: float,
        *,
        exploration: str = "eps",
        epsilon: float = 0.1,
        dtype: torch.dtype = torch.float64,
    ) -> None:
        self.num_seeds = check_range("num_seeds", num_seeds, ">= 1")
        self.num_states = check_range("num_states", num_states, ">= 1")
        self.num_actions = check_range("num_actions", num_actions, ">= 2")
        self.gamma = float(check_range("gamma", gamma, "in [0, 1)"))
        if exploration not in self.explorations:
            raise ValueError(
                f"exploration: must be one of {self.explorations} (got {exploration!r})"
            )
        self.exploration = exploration
        self.epsilon = float(check_range("epsilon", epsilon, "in [0, 1]"))
        self.dtype = dtype
        self._rows = torch.arange(num_seeds)

    @property
    def needs_update_noise(self) -> bool:
        """True if `update` needs its `u` argument."""
        return self.update_noise_width > 0

    @property
    def noise_width(self) -> int:
        """Uniforms per seed that `act` consumes (A + 1)."""
        return exploration.noise_width(self.num_actions)

    def q_means(self) -> torch.Tensor:
        """[B, S, A] point estimates of Q (means for Bayesian agents)."""
        raise NotImplementedError

    def _check_batch(self, **tensors: torch.Tensor) -> None:
        for name, t in tensors.items():
            if tuple(t.shape) != (self.num_seeds,):
                raise ValueError(f"{name}: expected shape [{self.num_seeds}], got {tuple(t.shape)}")

    def _values_for_action(self, state: torch.Tensor) -> torch.Tensor:
        """[B, A] values the greedy part of the behaviour rule maximises."""
        return self.q_means()[self._rows, state]

    def act(self, state: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Behaviour action of every seed.

        Args:
            state: [B] long current states.
            u: [B, A + 1] uniforms in [0, 1), one row per seed's stream.

        Returns:
            [B] long actions.
        """
        self._check_batch(state=state)
        values = self._values_for_action(state)
        if self.exploration == "eps":
            return exploration.epsilon_greedy(values, u, self.epsilon)
        if self.exploration == "random":
            return exploration.uniform_random(values, u)
        return exploration.greedy(values, u)

    def greedy_action(self, state: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """[B] greedy action on `q_means()`, ties broken with u [B, A + 1]."""
        self._check_batch(state=state)
        return exploration.greedy(self.q_means()[self._rows, state], u)

    def update(
        self,
        state: torch.Tensor,
        action: torch.Tensor,
        reward: torch.Tensor,
        next_state: torch.Tensor,
        terminal: torch.Tensor,
        u: torch.Tensor | None = None,
    ) -> None:
        """Apply one transition per seed.

        Args:
            state: [B] long s.
            action: [B] long a.
            reward: [B] float r.
            next_state: [B] long s'.
            terminal: [B] bool, True where s' is terminal (no bootstrap).
            u: [B, update_noise_width] uniforms ([B] when the width is 1); required by
                agents with `needs_update_noise`.

        Raises:
            ValueError: a tensor not of shape [B], or `u` missing where it is needed.
        """
        self._check_batch(
            state=state, action=action, reward=reward, next_state=next_state, terminal=terminal
        )
        self._update(Transition(state, action, reward.to(self.dtype), next_state, terminal, u))

    def _update(self, t: Transition) -> None:
        """The agent's own update, on a checked transition (reward in the tables' dtype)."""
        raise NotImplementedError


class ADFQAgent(TabularAgent):
    """Tabular ADFQ: Gaussian beliefs updated by `adfq.core.adfq_update` (or Fast ADFQ).

    Args (besides `TabularAgent`'s):
        exploration: "ts" (Thompson sampling), "eps", "random" or "greedy".
        init_mean: initial belief mean, a float or [B] (one per seed).
        init_var: initial belief variance (100 in the thesis).
        var_floor: lower bound of every stored variance (1e-5 in the author's tabular runs,
            1e-10 in the thesis text); passed to the core as its `var_floor`.
        noise_var: sigma_w^2 of Eq 4.24-4.26 (0.001 in the author's stochastic runs).
        noise_decay: divide noise_var by 1 + visits(s, a) (this visit counted), as the author's
            code does; False keeps it constant.
        replay_size: per-(s, a) replay memory of the last `replay_size` transitions (200 in the
            author's stochastic runs); 0 disables replay.
        replay_batch: transitions of the current (s, a) drawn (with replacement) per step when
            replay is on (20 in the author's code); their posteriors are averaged.
        terminal_states: [S] bool; their means start at 0.
        fast: use Fast ADFQ (Eq 4.31) instead of ADFQ.

    Raises:
        ValueError: on a non-positive init_var / var_floor / replay_batch, or a negative
            noise_var / replay_size.
    """

    explorations = ("ts", "eps", "random", "greedy")

    def __init__(
        self,
        *sizes: Any,
        exploration: str = "ts",
        init_mean: float | torch.Tensor = 0.001,
        init_var: float = 100.0,
        var_floor: float = 1e-5,
        noise_var: float = 0.0,
        noise_decay: bool = True,
        replay_size: int = 0,
        replay_batch: int = 20,
        terminal_states: torch.Tensor | None = None,
        fast: bool = False,
        **common: Any,
    ) -> None:
        super().__init__(*sizes, exploration=exploration, **common)
        check_range("init_var", init_var, "> 0")
        self.var_floor = float(check_range("var_floor", var_floor, "> 0"))
        self.noise_var = float(check_range("noise_var", noise_var, ">= 0"))
        self.noise_decay = bool(noise_decay)
        self.replay_size = int(check_range("replay_size", replay_size, ">= 0"))
        self.replay_batch = int(check_range("replay_batch", replay_batch, ">= 1"))
        self.update_noise_width = self.replay_batch if self.replay_size else 0
        self.fast = fast
        shape, dtype = (self.num_seeds, self.num_states, self.num_actions), self.dtype
        self.means = _initial_table(shape, init_mean, terminal_states, dtype)
        self.variances = torch.full(shape, max(float(init_var), var_floor), dtype=dtype)
        self.visits = torch.zeros(shape, dtype=dtype)
        if self.replay_size:
            mem = (*shape, self.replay_size)
            self._mem_reward = torch.zeros(mem, dtype=dtype)
            self._mem_next = torch.zeros(mem, dtype=torch.long)
            self._mem_terminal = torch.zeros(mem, dtype=torch.bool)
            self._mem_count = torch.zeros(shape, dtype=torch.long)

    def q_means(self) -> torch.Tensor:
        return self.means

    def act(self, state: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        if self.exploration != "ts":
            return super().act(state, u)
        self._check_batch(state=state)
        rows = self._rows
        return exploration.thompson(self.means[rows, state], self.variances[rows, state], u)

    def td_noise(self, visits: torch.Tensor) -> torch.Tensor:
        """[B] sigma_w^2 for visit counts [B] that include the current visit."""
        if self.noise_decay:
            return self.noise_var / (1.0 + visits)
        return torch.full_like(visits, self.noise_var)

    def _replay_batch(
        self, t: Transition, u: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Store the transitions, then draw [B, K] (reward, next_state, terminal) of each (s, a).

        `u` is [B, K]: the uniforms that pick the K stored transitions.
        """
        state, action, reward, next_state, terminal, _ = t
        rows = self._rows
        count = self._mem_count[rows, state, action]
        slot = count % self.replay_size
        self._mem_reward[rows, state, action, slot] = reward
        self._mem_next[rows, state, action, slot] = next_state
        self._mem_terminal[rows, state, action, slot] = terminal
        self._mem_count[rows, state, action] = count + 1
        stored = (count + 1).clamp_max(self.replay_size)[:, None]
        idx = torch.minimum((u.to(torch.float64) * stored).long(), stored - 1)
        return (
            self._mem_reward[rows, state, action].gather(1, idx),
            self._mem_next[rows, state, action].gather(1, idx),
            self._mem_terminal[rows, state, action].gather(1, idx),
        )

    def _update(self, t: Transition) -> None:
        """The posterior of each seed's (s, a) (ADFQ or Fast ADFQ), over replay where it is on."""
        state, action, reward, next_state, terminal, u = t
        rows = self._rows
        step = fast_adfq_update if self.fast else adfq_update
        self.visits[rows, state, action] += 1.0
        noise = self.td_noise(self.visits[rows, state, action])
        prior_mean = self.means[rows, state, action]
        prior_var = self.variances[rows, state, action]
        if not self.replay_size:
            mean, var = step(
                prior_mean,
                prior_var,
                self.means[rows, next_state],
                self.variances[rows, next_state],
                reward,
                self.gamma,
                terminal,
                noise,
                var_floor=self.var_floor,
            )
        else:
            k = self.replay_batch
            want = (self.num_seeds, k)
            if u is None or u.numel() != want[0] * k:
                got = None if u is None else tuple(u.shape)
                raise ValueError(
                    f"u: replay needs [B, replay_batch] = {list(want)} uniforms, got {got}"
                )
            r_k, next_k, term_k = self._replay_batch(t, u.reshape(want))
            # All K posteriors start from the same prior (the author's batch update), and
            # their average mean and average (floored) variance become the new belief.
            mean, var = step(
                prior_mean.repeat_interleave(k),
                prior_var.repeat_interleave(k),
                self.means[rows[:, None], next_k].reshape(-1, self.num_actions),
                self.variances[rows[:, None], next_k].reshape(-1, self.num_actions),
                r_k.reshape(-1),
                self.gamma,
                term_k.reshape(-1),
                noise.repeat_interleave(k),
                var_floor=self.var_floor,
            )
            mean, var = mean.view(want).mean(1), var.view(want).mean(1)
        self.means[rows, state, action] = mean
        self.variances[rows, state, action] = var


class QLearningAgent(TabularAgent):
    """Tabular Q-learning with alpha_t = alpha0 (n0 + 1) / (n0 + t).

    Args (besides `TabularAgent`'s):
        exploration: "eps", "boltzmann", "random" or "greedy".
        temperature: Boltzmann temperature.
        alpha0: initial learning rate (0.5 in the thesis).
        n0: learning-rate decay offset (the thesis does not give it; `reproduce tabular` uses
            the author's 0.01 T_H / (alpha0 - 0.01), so that alpha_{T_H} ~ 0.01).
        init_value: initial Q, a float or [B] (one per seed); 0.001 in the author's run scripts.
        terminal_states: [S] bool; their values start at 0.
    """

    explorations = ("eps", "boltzmann", "random", "greedy")

    def __init__(
        self,
        *sizes: Any,
        init_value: float | torch.Tensor = 0.001,
        terminal_states: torch.Tensor | None = None,
        temperature: float = 0.1,
        alpha0: float = 0.5,
        n0: float = 100.0,
        **common: Any,
    ) -> None:
        super().__init__(*sizes, **common)
        self.temperature = float(check_range("temperature", temperature, "> 0"))
        self.alpha0 = float(check_range("alpha0", alpha0, "> 0"))
        self.n0 = float(check_range("n0", n0, ">= 0"))
        shape = (self.num_seeds, self.num_states, self.num_actions)
        self.q = _initial_table(shape, init_value, terminal_states, self.dtype)
        self.visits = torch.zeros(shape, dtype=self.dtype)

    def q_means(self) -> torch.Tensor:
        return self.q

    def learning_rate(self, visits: torch.Tensor) -> torch.Tensor:
        """alpha_t = alpha0 (n0 + 1) / (n0 + t) for visit counts t >= 1 ([B])."""
        return self.alpha0 * (self.n0 + 1.0) / (self.n0 + visits)

    def act(self, state: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        if self.exploration != "boltzmann":
            return super().act(state, u)
        self._check_batch(state=state)
        return exploration.boltzmann(self._values_for_action(state), u, self.temperature)

    def _update(self, t: Transition) -> None:
        """Q(s, a) towards r + gamma max_b Q(s', b) at the visit-count learning rate."""
        state, action, reward, next_state, terminal, _ = t
        rows = self._rows
        self.visits[rows, state, action] += 1.0
        bootstrap = torch.where(terminal, 0.0, self.q[rows, next_state].max(-1).values)
        target = reward + self.gamma * bootstrap
        old = self.q[rows, state, action]
        alpha = self.learning_rate(self.visits[rows, state, action])
        self.q[rows, state, action] = old + alpha * (target - old)


class DoubleQAgent(QLearningAgent):
    """Double Q-learning: tables Q^A, Q^B; `q_means()` is their average.

    A uniform u < 0.5 per seed updates Q^A towards r + gamma Q^B(s', argmax Q^A(s', .)),
    otherwise Q^B symmetrically; each table keeps its own visit counts.
    Acting (epsilon-greedy / Boltzmann) uses Q^A + Q^B.
    """

    update_noise_width = 1

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.q_b = self.q.clone()
        self.visits_b = torch.zeros_like(self.visits)

    def q_means(self) -> torch.Tensor:
        return 0.5 * (self.q + self.q_b)

    def _values_for_action(self, state: torch.Tensor) -> torch.Tensor:
        return 0.5 * (self.q[self._rows, state] + self.q_b[self._rows, state])

    def _update(self, t: Transition) -> None:
        """The coin's table towards r + gamma Q_other(s', argmax of the coin's table at s')."""
        state, action, reward, next_state, terminal, u = t
        if u is None:
            raise ValueError("u: DoubleQAgent.update needs [B] uniforms to pick the table")
        if u.dim() == 2:
            u = u[:, 0]
        self._check_batch(u=u)
        rows = self._rows
        pick_a = u < 0.5
        # Per seed, the coin decides which table is updated and which evaluates;
        # both cases are gathered side by side so the update stays one batched op.
        next_a, next_b = self.q[rows, next_state], self.q_b[rows, next_state]
        upd_next = torch.where(pick_a[:, None], next_a, next_b)
        ev_next = torch.where(pick_a[:, None], next_b, next_a)
        best = upd_next.argmax(-1)
        bootstrap = torch.where(terminal, 0.0, ev_next[rows, best])
        target = reward + self.gamma * bootstrap
        old = torch.where(pick_a, self.q[rows, state, action], self.q_b[rows, state, action])
        visits = torch.where(
            pick_a, self.visits[rows, state, action], self.visits_b[rows, state, action]
        )
        new = old + self.learning_rate(visits + 1.0) * (target - old)
        sel, other = pick_a, ~pick_a
        self.q[rows[sel], state[sel], action[sel]] = new[sel]
        self.q_b[rows[other], state[other], action[other]] = new[other]
        self.visits[rows[sel], state[sel], action[sel]] += 1.0
        self.visits_b[rows[other], state[other], action[other]] += 1.0
