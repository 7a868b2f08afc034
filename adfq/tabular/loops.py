"""Learning loops of the chapter-4 tabular experiments, batched over seeds (thesis 4.6-4.8).

What the experiments of `reproduce tabular` and the agent tests share: per-seed random
streams (`SeedStreams`), a domain with its Q* and evaluation bound (`Domain`, `make_domain`),
the agent factory (`make_agent`), the author's first-reward initial means (`initial_means`),
learning from a fixed random trajectory (`random_trajectory`, `learn_on_trajectory`, Fig 4.5
and 4.7), online learning with the semi-greedy evaluation (`learn_online`,
`evaluate_semi_greedy`, Fig 4.8 and 4.9) and the exact optimality check (`steps_to_optimal`).

Every random number comes from a stream seeded with (seed, purpose) alone, so seed b's numbers
are the same whatever seeds run beside it. Models are any `FiniteMDP`, such as
`envs.classic.tabular.TabularModel`: this package imports no environment.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from adfq.tabular.agents import ADFQAgent, DoubleQAgent, QLearningAgent, TabularAgent
from adfq.tabular.exploration import epsilon_greedy
from adfq.tabular.initial import first_reward_init
from adfq.tabular.ktd import KTDQAgent
from adfq.tabular.planning import policy_iteration

__all__ = [
    "FiniteMDP",
    "SeedStreams",
    "Domain",
    "make_domain",
    "make_agent",
    "initial_means",
    "random_trajectory",
    "learn_on_trajectory",
    "evaluate_semi_greedy",
    "learn_online",
    "steps_to_optimal",
]

# Stream purposes: each seed owns one independent generator per purpose.
_TRAJECTORY, _ACT, _UPDATE, _ENV, _EVAL, _INIT = range(6)
# Random-exploration steps the first-reward rule may take per seed before giving up (mean 0).
_INIT_MAX_STEPS = 100_000
_OPTIMAL_TOL = 1e-6
_RULES = {"TS": "ts", "eps": "eps", "Boltzmann": "boltzmann", "active": "active"}

Advance = Callable[[int], Any] | None
"""An optional progress callback, called with the number of steps just taken."""


FiniteMDP = Any
"""A finite MDP, duck-typed (`envs.classic.tabular.TabularModel` is one). The loops read its
sizes `num_states`, `num_actions`, `gamma`, `initial_state`; the K outcomes of every pair,
`next_state`, `reward`, `prob` [S, A, K]; `transition`, `expected_reward` [S, A, S];
`terminal`, `reachable` [S] bool; and `sample(state, action, u)`, which draws (next_state,
reward, terminal) [B] for [B] states, actions and uniforms."""


class SeedStreams:
    """Per-seed uniform random streams, drawn in chunks.

    Row b of every block comes from the generator seeded with (seeds[b],
    purpose) alone, so a seed's stream is the same in any batch.

    Args:
        seeds: [B] integer seeds.
        purpose: stream id, so different uses of one seed are independent.
        width: uniforms per seed per draw.
        chunk: draws generated at once per seed.
    """

    def __init__(self, seeds: list[int], purpose: int, width: int, chunk: int = 1024) -> None:
        self._rngs = [np.random.default_rng([int(s), purpose]) for s in seeds]
        self._width = width
        self._chunk = chunk
        self._buf = np.empty((0, len(seeds), width))
        self._pos = 0

    def next(self) -> np.ndarray:
        """[B, width] uniforms in [0, 1)."""
        if self._pos >= self._buf.shape[0]:
            self._buf = np.stack([g.random((self._chunk, self._width)) for g in self._rngs], 1)
            self._pos = 0
        out = self._buf[self._pos]
        self._pos += 1
        return out


@dataclass(frozen=True)
class Domain:
    """One experiment domain: its model, Q*, and the evaluation protocol.

    Attributes:
        key: short id ("loop-det", "maze-stoch", ...).
        title: plot title.
        model: the (possibly stochastic) model the agents learn in.
        steps: T_H.
        q_star: [S, A] optimal values of `model`.
        eval_mask: [S, A] bool, reachable non-terminal pairs (the RMSE's support).
        bound: evaluation episode length, ceil(1.5 x the optimal path length).
        optimal_return: return of the optimal path in the deterministic variant.
        stochastic: True if `model` differs from its deterministic variant (slip > 0).
    """

    key: str
    title: str
    model: FiniteMDP
    steps: int
    q_star: np.ndarray
    eval_mask: np.ndarray
    bound: int
    optimal_return: float
    stochastic: bool = False

    @property
    def episodic(self) -> bool:
        """True if the domain has terminal states."""
        return bool(self.model.terminal.any())


def make_domain(key: str, title: str, model: FiniteMDP, det: FiniteMDP, steps: int) -> Domain:
    """Build a `Domain`: Q* of `model`; path length and optimal return from `det`.

    Args:
        key: short id.
        title: plot title.
        model: the model agents learn in.
        det: its deterministic variant (defines the optimal path).
        steps: T_H.

    Returns:
        The domain.
    """
    q_star = policy_iteration(model.transition, model.expected_reward, model.gamma, model.terminal)
    q_det = policy_iteration(det.transition, det.expected_reward, det.gamma, det.terminal)
    # Optimal path: in the deterministic variant, steps of the optimal policy from
    # the start to a terminal state, or back to the start in a non-episodic domain.
    s, length, ret = det.initial_state, 0, 0.0
    while True:
        a = int(q_det[s].argmax())
        nxt, r, term = det.sample(np.array([s]), np.array([a]), np.zeros(1))
        length, ret, s = length + 1, ret + float(r[0]), int(nxt[0])
        if bool(term[0]) or s == det.initial_state or length > det.num_states:
            break
    mask = np.repeat((model.reachable & ~model.terminal)[:, None], model.num_actions, 1)
    stochastic = model is not det and not np.array_equal(model.prob, det.prob)
    return Domain(key, title, model, steps, q_star, mask, math.ceil(1.5 * length), ret, stochastic)


def make_agent(
    algo: str,
    num_seeds: int,
    model: FiniteMDP,
    *,
    init: float | np.ndarray = 0.0,
    epsilon: float = 0.1,
    adfq: Mapping[str, Any] | None = None,
    q: Mapping[str, Any] | None = None,
) -> TabularAgent:
    """The agent named `algo` ("ADFQ-TS", "Q-learning-eps", "KTD-Q-active", ...) for `model`.

    Args:
        algo: the algorithm (ADFQ, Fast ADFQ, Q-learning, Double Q, KTD-Q), then "-" and the
            behaviour rule (TS, eps, Boltzmann, active or random); no rule: random.
        num_seeds: B.
        model: the domain's model (sizes, gamma; its terminal states start at 0).
        init: initial means / Q-values of ADFQ, Q-learning and Double Q, a float or [B].
        epsilon: epsilon of the epsilon-greedy rule.
        adfq: more keyword arguments of `ADFQAgent` (init_var, var_floor, noise_var, ...).
        q: more keyword arguments of `QLearningAgent` and `DoubleQAgent` (alpha0, n0).

    Raises:
        ValueError: on an unknown algorithm.
    """
    base, _, behaviour = algo.rpartition("-")
    if behaviour not in (*_RULES, "random"):
        base, behaviour = algo, "random"
    init_t = torch.as_tensor(init, dtype=torch.float64)
    terminal = torch.from_numpy(model.terminal)
    args = (num_seeds, model.num_states, model.num_actions, model.gamma)
    common: dict[str, Any] = {"exploration": _RULES.get(behaviour, "random"), "epsilon": epsilon}
    if base in ("ADFQ", "Fast ADFQ"):
        return ADFQAgent(
            *args,
            **common,
            init_mean=init_t,
            terminal_states=terminal,
            fast=base == "Fast ADFQ",
            **(adfq or {}),
        )
    q_args: dict[str, Any] = {"init_value": init_t, "terminal_states": terminal, **(q or {})}
    if base == "Q-learning":
        return QLearningAgent(*args, **common, **q_args)
    if base == "Double Q":
        return DoubleQAgent(*args, **common, **q_args)
    if base == "KTD-Q":
        return KTDQAgent(*args, **common)
    raise ValueError(f"algo: unknown algorithm {algo!r}")


def initial_means(model: FiniteMDP, seeds: list[int], value: float | None) -> np.ndarray:
    """[B] initial means: `value`, or where it is None the author's first-reward rule per seed.

    The rule runs a uniformly random policy from the start state on each seed's own stream
    until the first nonzero reward or the end of an episode (at most 100 000 steps).
    """
    if value is not None:
        return np.full(len(seeds), float(value))
    streams = SeedStreams(seeds, _INIT, 2)
    s = np.full(len(seeds), model.initial_state, dtype=np.int64)
    rewards, terminals = [], []
    stopped = np.zeros(len(seeds), dtype=bool)
    for _ in range(_INIT_MAX_STEPS):
        u = streams.next()
        a = np.minimum((u[:, 0] * model.num_actions).astype(np.int64), model.num_actions - 1)
        s, r, term = model.sample(s, a, u[:, 1])
        rewards.append(r)
        terminals.append(term)
        stopped |= (r != 0) | term
        if stopped.all():
            break
    return first_reward_init(
        np.stack(rewards), np.stack(terminals), model.gamma, bool(model.terminal.any())
    )


def random_trajectory(model: FiniteMDP, seeds: list[int], steps: int) -> dict[str, np.ndarray]:
    """A uniformly random behaviour trajectory per seed, reset to the start after a terminal.

    Args:
        model: the domain.
        seeds: [B] seeds; seed b's trajectory depends on seeds[b] alone.
        steps: T transitions.

    Returns:
        dict of [T, B] arrays: state, action, reward, next_state, terminal.
    """
    u = np.stack(
        [np.random.default_rng([int(s), _TRAJECTORY]).random((steps, 2)) for s in seeds], axis=1
    )
    n_b = len(seeds)
    out = {
        "state": np.zeros((steps, n_b), dtype=np.int64),
        "action": np.zeros((steps, n_b), dtype=np.int64),
        "reward": np.zeros((steps, n_b)),
        "next_state": np.zeros((steps, n_b), dtype=np.int64),
        "terminal": np.zeros((steps, n_b), dtype=bool),
    }
    s = np.full(n_b, model.initial_state, dtype=np.int64)
    for t in range(steps):
        a = np.minimum((u[t, :, 0] * model.num_actions).astype(np.int64), model.num_actions - 1)
        nxt, r, term = model.sample(s, a, u[t, :, 1])
        for key, val in (
            ("state", s),
            ("action", a),
            ("reward", r),
            ("next_state", nxt),
            ("terminal", term),
        ):
            out[key][t] = val
        s = np.where(term, model.initial_state, nxt)
    return out


def learn_on_trajectory(
    agent: TabularAgent,
    traj: dict[str, np.ndarray],
    seeds: list[int],
    record_every: int,
    q_star: np.ndarray,
    mask: np.ndarray,
    advance: Advance = None,
) -> dict[str, np.ndarray]:
    """Feed a fixed trajectory to an agent; record RMSE to Q* and sum of Q.

    Args:
        agent: a batched agent with B = len(seeds).
        traj: [T, B] arrays from `random_trajectory`.
        seeds: [B] seeds (for the agent's update noise, e.g. Double Q's coin).
        record_every: record after every this many steps (and at step 0).
        q_star: [S, A] optimal values.
        mask: [S, A] bool pairs that the RMSE and the sum run over.
        advance: optional callable(n) for a progress bar.

    Returns:
        dict with "steps" [N], "rmse" [N, B] and "sum_q" [N, B].
    """
    steps = traj["state"].shape[0]
    tensors = {k: torch.from_numpy(v) for k, v in traj.items()}
    tensors["reward"] = tensors["reward"].to(agent.dtype)
    width = agent.update_noise_width
    streams = SeedStreams(seeds, _UPDATE, width) if width else None
    q_star_t = torch.from_numpy(q_star)
    mask_t = torch.from_numpy(mask)
    record, rmse, sum_q = [], [], []

    def _record(t: int) -> None:
        q = agent.q_means().to(torch.float64)
        err = torch.where(mask_t, q - q_star_t, 0.0)
        record.append(t)
        rmse.append((err.pow(2).sum((1, 2)) / mask_t.sum()).sqrt().numpy().copy())
        sum_q.append(torch.where(mask_t, q, 0.0).sum((1, 2)).numpy().copy())

    _record(0)
    for t in range(steps):
        u = None if streams is None else torch.from_numpy(streams.next())
        agent.update(
            tensors["state"][t],
            tensors["action"][t],
            tensors["reward"][t],
            tensors["next_state"][t],
            tensors["terminal"][t],
            u,
        )
        if (t + 1) % record_every == 0 or t + 1 == steps:
            _record(t + 1)
            if advance is not None:
                advance(record[-1] - record[-2])
    return {"steps": np.array(record), "rmse": np.stack(rmse), "sum_q": np.stack(sum_q)}


def _greedy_is_optimal(q: np.ndarray, model: FiniteMDP, v_star0: float) -> np.ndarray:
    """[B] whether each seed's greedy policy (ties to the lowest action) is optimal at the start.

    V^pi is computed for all seeds at once by iterating the Bellman expectation
    backup over the model's K outcomes until the remaining error bound
    gamma^n max|R| / (1 - gamma) is below 1e-9 (sparse, so much cheaper than a
    dense S x S solve per seed).
    """
    policy = q.argmax(-1)  # [B, S]
    states = np.arange(model.num_states)[None, :]
    nxt = model.next_state[states, policy]  # [B, S, K]
    prob = model.prob[states, policy]
    reward = (prob * model.reward[states, policy]).sum(-1)
    live = ~model.terminal[nxt]
    r_max = max(float(np.abs(model.reward).max()), 1e-12)
    n_iter = math.ceil(math.log(1e-9 * (1 - model.gamma) / r_max) / math.log(model.gamma))
    v = np.zeros(policy.shape)
    rows = np.arange(policy.shape[0])[:, None, None]
    for _ in range(max(n_iter, 1)):
        v = reward + model.gamma * (prob * np.where(live, v[rows, nxt], 0.0)).sum(-1)
    v0 = v[:, model.initial_state]
    return v0 >= v_star0 - _OPTIMAL_TOL * max(1.0, abs(v_star0))


def evaluate_semi_greedy(
    q: np.ndarray, dom: Domain, streams: SeedStreams, episodes: int, epsilon: float
) -> np.ndarray:
    """[B] mean undiscounted return of semi-greedy episodes, at most `dom.bound` steps each.

    Actions are epsilon-greedy on q [B, S, A] (random tie-breaking); an episode also ends at a
    terminal. `streams` gives episodes x (A + 2) uniforms per seed and step.
    """
    model = dom.model
    n_b, n_a = q.shape[0], model.num_actions
    rows = np.repeat(np.arange(n_b), episodes)
    s = np.full(n_b * episodes, model.initial_state, dtype=np.int64)
    ret = np.zeros(n_b * episodes)
    done = np.zeros(n_b * episodes, dtype=bool)
    for _ in range(dom.bound):
        u = streams.next().reshape(n_b * episodes, n_a + 2)
        a = epsilon_greedy(
            torch.from_numpy(q[rows, s]), torch.from_numpy(u[:, : n_a + 1]), epsilon
        ).numpy()
        nxt, r, term = model.sample(s, a, u[:, n_a + 1])
        ret += np.where(done, 0.0, r)
        done |= term
        s = np.where(done, s, nxt)
    return ret.reshape(n_b, episodes).mean(1)


def learn_online(
    agent: TabularAgent,
    dom: Domain,
    seeds: list[int],
    steps: int,
    eval_every: int,
    eval_episodes: int,
    advance: Advance = None,
    eval_epsilon: float = 0.05,
) -> dict[str, np.ndarray]:
    """Learn with the agent's behaviour policy; evaluate every `eval_every` steps.

    Args:
        agent: a batched agent with B = len(seeds).
        dom: the domain (model, bound, optimal values).
        seeds: [B] seeds of the action, env and evaluation streams.
        steps: learning steps.
        eval_every: evaluation period.
        eval_episodes: Monte Carlo episodes per seed per evaluation.
        advance: optional callable(n) for a progress bar.
        eval_epsilon: epsilon of the semi-greedy evaluation policy.

    Returns:
        dict with "steps" [N], "eval_return" [N, B] and "optimal" [N, B] bool.
    """
    model = dom.model
    act_streams = SeedStreams(seeds, _ACT, agent.noise_width)
    env_streams = SeedStreams(seeds, _ENV, 1)
    width = agent.update_noise_width
    upd_streams = SeedStreams(seeds, _UPDATE, width) if width else None
    eval_streams = SeedStreams(seeds, _EVAL, eval_episodes * (model.num_actions + 2))
    v_star0 = float(dom.q_star[model.initial_state].max())
    s = np.full(len(seeds), model.initial_state, dtype=np.int64)
    record, returns, optimal = [], [], []

    def _record(t: int) -> None:
        q = agent.q_means().to(torch.float64).numpy()
        record.append(t)
        returns.append(evaluate_semi_greedy(q, dom, eval_streams, eval_episodes, eval_epsilon))
        optimal.append(_greedy_is_optimal(q, model, v_star0))

    _record(0)
    for t in range(steps):
        s_t = torch.from_numpy(s)
        a = agent.act(s_t, torch.from_numpy(act_streams.next()).to(agent.dtype))
        nxt, r, term = model.sample(s, a.numpy(), env_streams.next()[:, 0])
        u = None if upd_streams is None else torch.from_numpy(upd_streams.next())
        agent.update(
            s_t, a, torch.from_numpy(r).to(agent.dtype), torch.from_numpy(nxt),
            torch.from_numpy(term), u,
        )  # fmt: skip
        s = np.where(term, model.initial_state, nxt)
        if (t + 1) % eval_every == 0 or t + 1 == steps:
            _record(t + 1)
            if advance is not None:
                advance(record[-1] - record[-2])
    return {
        "steps": np.array(record),
        "eval_return": np.stack(returns),
        "optimal": np.stack(optimal),
    }


def steps_to_optimal(steps: np.ndarray, optimal: np.ndarray) -> np.ndarray:
    """[B] first recorded step from which the policy stays optimal; NaN if never.

    Args:
        steps: [N] recorded steps.
        optimal: [N, B] bool optimality of the greedy policy at each record.
    """
    # Suffix-and: optimal at this record and at every later one.
    stays = np.flip(np.logical_and.accumulate(np.flip(optimal, 0), 0), 0)
    first = stays.argmax(0)
    return np.where(stays.any(0), steps[first].astype(float), np.nan)
