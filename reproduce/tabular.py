"""`adfq-train reproduce tabular`: the finite-MDP experiments of thesis chapter 4.

Reproduces, for B seeds run as one batch per algorithm:
- Fig 4.5: sum of Q over all state-action pairs while learning the simple MDP
  of Fig 4.3 (2 and 10 actions) from random exploration, with the optimal sum;
- Fig 4.7: RMSE ||Q - Q*|| (means for Bayesian agents) while learning from fixed
  random trajectories (one per seed, shared by all algorithms) in Loop and
  Maze, deterministic and stochastic (T_H = 10 000 / 30 000);
- Fig 4.8: online learning with each algorithm's own behaviour policy, the
  semi-greedy policy (epsilon = 0.05 around argmax mu) evaluated over 10
  episodes every T_H / 100 steps, each bounded by 1.5 x the optimal path length
  or ended at the goal; the plotted value is the mean episode reward;
- Fig 4.9: ADFQ against Fast ADFQ in Maze (RMSE and evaluation).

Q* comes from exact policy iteration on the same `TabularModel` that
generates the transitions. The run folder receives one PNG per figure (mean
+- std bands over seeds), `curves.npz` with every curve, and `results.md`: the
final RMSE and steps-to-optimal table and a summary of the thesis's claims as
measured. Every random number comes from per-seed streams, so a run is
reproducible and a seed's numbers do not depend on how many seeds run beside it.

Hyperparameters are fields of `TabularSettings` (CLI options of the command) and
default to the author's tabular code (coco66/ADFQ `classic_adfq`, see docs/reproducing.md,
"The author's settings"): initial means of ADFQ, Q-learning and
Double Q from the first nonzero reward of random exploration in online learning
(r / (1 - gamma) in Loop, r in Maze, 0 at terminal states) and 0.001 on the
fixed trajectories of Fig 4.7 (the author's script for that experiment passes
0.001); ADFQ variance 100, floor 1e-5; in
the stochastic domains only, TD noise 0.001 / (1 + visits) and the per-(s, a)
replay (200 stored, batches of 20 averaged); epsilon 0.1; Q-learning alpha0 0.5
with n0 = 0.01 T_H / (alpha0 - 0.01). Fig 4.5 keeps initial values 0 (it plots
the sum of Q from the start).

Definitions used in the tables (not fixed by the thesis):
- RMSE is over reachable non-terminal state-action pairs.
- Evaluation ("semi-greedy"): epsilon-greedy (`eval_epsilon`) on the means with
  random tie-breaking, undiscounted return of `eval_episodes` episodes per seed
  from the start state.
- Steps-to-optimal: first evaluation step from which the greedy policy
  (ties to the lowest action) stays optimal at every later evaluation, judged
  exactly: its value at the start state, by policy evaluation on the model, is
  within 1e-6 of V*. Seeds that never get there count as not reached.
- Converged: final mean RMSE <= 10 % of the RMS of Q*.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

if TYPE_CHECKING:
    import numpy as np

    from adfq.tabular.agents import TabularAgent
    from envs.classic.tabular import TabularModel

__all__ = [
    "TabularSettings",
    "Domain",
    "make_domain",
    "random_trajectory",
    "learn_on_trajectory",
    "learn_online",
    "steps_to_optimal",
    "run",
    "command",
    "SeedStreams",
]

# Stream purposes: each seed owns one independent generator per purpose.
_TRAJECTORY, _ACT, _UPDATE, _ENV, _EVAL, _INIT = range(6)
# Random-exploration steps the first-reward rule may take per seed before giving up (mean 0).
_INIT_MAX_STEPS = 100_000
_CONVERGED_FRACTION = 0.1
_OPTIMAL_TOL = 1e-6


@dataclass(frozen=True)
class TabularSettings:
    """Sizes and hyperparameters of one reproduction (defaults: the author's tabular code).

    Attributes:
        seeds: number of trials (seeds 0 .. seeds - 1), run as one batch.
        loop_steps: T_H in Loop (10 000 in the thesis).
        maze_steps: T_H in Maze (30 000 in the thesis).
        simple_steps: learning steps in the simple MDP (Fig 4.5).
        eval_points: evaluations per run (every T_H / eval_points steps; 100 in the thesis).
        eval_episodes: Monte Carlo episodes per seed per evaluation (10 in the author's code).
        ktd_maze_steps: steps of KTD-Q in Maze (its p x p covariance with p = 1056
            makes every step cost ~1M multiply-adds per seed); at most maze_steps.
        init_mean: initial mean / Q of ADFQ, Q-learning and Double Q in online learning
            (Fig 4.8 / 4.9); None: the author's first-nonzero-reward rule
            (`adfq.tabular.initial`).
        offline_init_mean: the same for learning on fixed random trajectories (Fig 4.7 / 4.9
            RMSE); 0.001 as in the author's script for that experiment (`run_adfq.py`); None:
            the rule.
        init_var: ADFQ's initial variance.
        var_floor: ADFQ's floor on stored variances (author 1e-5; thesis text 1e-10).
        td_noise: ADFQ's sigma_w^2 in the stochastic domains (0 in the deterministic ones).
        noise_decay: divide td_noise by 1 + visits(s, a), as the author's code does.
        replay_size: ADFQ's per-(s, a) replay memory in the stochastic domains (0: off).
        replay_batch: transitions of the current (s, a) per replayed update (averaged).
        epsilon: epsilon of the epsilon-greedy behaviour policies.
        eval_epsilon: epsilon of the semi-greedy evaluation policy.
        q_alpha0: Q-learning / Double Q initial learning rate alpha0.
        q_n0: learning-rate offset n0; None: the author's 0.01 T_H / (alpha0 - 0.01), rounded.
    """

    seeds: int
    loop_steps: int
    maze_steps: int
    simple_steps: int
    eval_points: int
    eval_episodes: int
    ktd_maze_steps: int
    init_mean: float | None = None
    offline_init_mean: float | None = 0.001
    init_var: float = 100.0
    var_floor: float = 1e-5
    td_noise: float = 0.001
    noise_decay: bool = True
    replay_size: int = 200
    replay_batch: int = 20
    epsilon: float = 0.1
    eval_epsilon: float = 0.05
    q_alpha0: float = 0.5
    q_n0: float | None = None

    def __post_init__(self) -> None:
        for name in (
            "seeds",
            "loop_steps",
            "maze_steps",
            "simple_steps",
            "eval_points",
            "eval_episodes",
            "ktd_maze_steps",
        ):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: must be >= 1 (got {getattr(self, name)})")
        for name in ("loop_steps", "maze_steps"):
            if getattr(self, name) < self.eval_points:
                raise ValueError(f"{name}: must be >= eval_points ({self.eval_points})")
        for name in ("init_var", "var_floor", "replay_batch"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be > 0 (got {getattr(self, name)})")
        for name in ("td_noise", "replay_size"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}: must be >= 0 (got {getattr(self, name)})")
        for name in ("epsilon", "eval_epsilon"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name}: must be in [0, 1] (got {getattr(self, name)})")
        if not self.q_alpha0 > 0.01 and self.q_n0 is None:
            raise ValueError(f"q_alpha0: must be > 0.01 for the automatic n0 (got {self.q_alpha0})")
        if not self.q_alpha0 > 0:
            raise ValueError(f"q_alpha0: must be > 0 (got {self.q_alpha0})")
        if self.q_n0 is not None and self.q_n0 < 0:
            raise ValueError(f"q_n0: must be >= 0 (got {self.q_n0})")

    def n0(self, steps: int) -> float:
        """Q-learning's n0 for a run of T_H = `steps`: `q_n0`, or the author's rule."""
        if self.q_n0 is not None:
            return float(self.q_n0)
        return float(round(0.01 * steps / (self.q_alpha0 - 0.01)))

    @classmethod
    def full(cls, seeds: int = 10, **overrides: Any) -> TabularSettings:
        """The thesis's sizes (10 trials, T_H = 10 000 / 30 000); `overrides` replace fields."""
        base = cls(
            seeds=seeds,
            loop_steps=10_000,
            maze_steps=30_000,
            simple_steps=2_000,
            eval_points=100,
            eval_episodes=10,
            ktd_maze_steps=3_000,
        )
        return dataclasses.replace(base, **overrides)

    @classmethod
    def quick(cls, seeds: int = 2, **overrides: Any) -> TabularSettings:
        """A small version for smoke tests and a first look (well under a minute)."""
        base = cls(
            seeds=seeds,
            loop_steps=400,
            maze_steps=400,
            simple_steps=100,
            eval_points=5,
            eval_episodes=1,
            ktd_maze_steps=40,
        )
        return dataclasses.replace(base, **overrides)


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
        import numpy as np

        self._rngs = [np.random.default_rng([int(s), purpose]) for s in seeds]
        self._width = width
        self._chunk = chunk
        self._buf = np.empty((0, len(seeds), width))
        self._pos = 0

    def next(self) -> np.ndarray:
        """[B, width] uniforms in [0, 1)."""
        import numpy as np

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
    model: TabularModel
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


def make_domain(key: str, title: str, model: TabularModel, det: TabularModel, steps: int) -> Domain:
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
    import numpy as np

    from adfq.tabular.planning import policy_iteration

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


def _domains(settings: TabularSettings) -> list[Domain]:
    from envs.classic.loop import loop_model
    from envs.classic.maze import maze_model

    out = []
    for name, factory, steps in (
        ("loop", loop_model, settings.loop_steps),
        ("maze", maze_model, settings.maze_steps),
    ):
        det = factory(False)
        out.append(make_domain(f"{name}-det", f"{name.title()} (deterministic)", det, det, steps))
        out.append(
            make_domain(f"{name}-stoch", f"{name.title()} (stochastic)", factory(True), det, steps)
        )
    return out


def _make_agent(
    algo: str,
    num_seeds: int,
    model: TabularModel,
    settings: TabularSettings | None = None,
    *,
    steps: int = 10_000,
    stochastic: bool = False,
    init: float | np.ndarray | None = None,
) -> TabularAgent:
    """The agent named `algo` ("ADFQ-TS", "Q-learning-eps", ...) with the run's hyperparameters.

    Args:
        algo: algorithm and behaviour rule.
        num_seeds: B.
        model: the domain's model (sizes, gamma, terminal states).
        settings: hyperparameters (default `TabularSettings.full()`'s).
        steps: T_H (Q-learning's automatic n0 depends on it).
        stochastic: turn on ADFQ's TD noise and replay (the author does so in slippery domains).
        init: initial means / Q-values, a float or [B]; default `settings.init_mean` or 0.
    """
    import torch

    from adfq.tabular.agents import ADFQAgent, DoubleQAgent, QLearningAgent
    from adfq.tabular.ktd import KTDQAgent

    cfg = settings if settings is not None else TabularSettings.full()
    base, _, behaviour = algo.rpartition("-")
    if behaviour not in ("TS", "eps", "Boltzmann", "active", "random"):
        base, behaviour = algo, "random"
    rule = {"TS": "ts", "eps": "eps", "Boltzmann": "boltzmann", "active": "active"}.get(
        behaviour, "random"
    )
    if init is None:
        init = 0.0 if cfg.init_mean is None else cfg.init_mean
    init_t = torch.as_tensor(init, dtype=torch.float64)
    terminal = torch.from_numpy(model.terminal)
    args = (num_seeds, model.num_states, model.num_actions, model.gamma)
    common = {"exploration": rule, "epsilon": cfg.epsilon}
    if base in ("ADFQ", "Fast ADFQ"):
        return ADFQAgent(
            *args,
            **common,
            init_mean=init_t,
            init_var=cfg.init_var,
            var_floor=cfg.var_floor,
            noise_var=cfg.td_noise if stochastic else 0.0,
            noise_decay=cfg.noise_decay,
            replay_size=cfg.replay_size if stochastic else 0,
            replay_batch=cfg.replay_batch,
            terminal_states=terminal,
            fast=base == "Fast ADFQ",
        )
    q_args = {
        "alpha0": cfg.q_alpha0,
        "n0": cfg.n0(steps),
        "init_value": init_t,
        "terminal_states": terminal,
    }
    if base == "Q-learning":
        return QLearningAgent(*args, **common, **q_args)
    if base == "Double Q":
        return DoubleQAgent(*args, **common, **q_args)
    if base == "KTD-Q":
        return KTDQAgent(*args, **common)
    raise ValueError(f"algo: unknown algorithm {algo!r}")


def initial_means(model: TabularModel, seeds: list[int], value: float | None) -> np.ndarray:
    """[B] initial means: `value`, or where it is None the author's first-reward rule per seed.

    The rule runs a uniformly random policy from the start state on each seed's own stream
    until the first nonzero reward or the end of an episode (at most 100 000 steps).
    """
    import numpy as np

    from adfq.tabular.initial import first_reward_init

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


def random_trajectory(model: TabularModel, seeds: list[int], steps: int) -> dict[str, np.ndarray]:
    """A uniformly random behaviour trajectory per seed, reset to the start after a terminal.

    Args:
        model: the domain.
        seeds: [B] seeds; seed b's trajectory depends on seeds[b] alone.
        steps: T transitions.

    Returns:
        dict of [T, B] arrays: state, action, reward, next_state, terminal.
    """
    import numpy as np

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
    advance: Any = None,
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
    import numpy as np
    import torch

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


def _greedy_is_optimal(q: np.ndarray, model: TabularModel, v_star0: float) -> np.ndarray:
    """[B] whether each seed's greedy policy (ties to the lowest action) is optimal at the start.

    V^pi is computed for all seeds at once by iterating the Bellman expectation
    backup over the model's K outcomes until the remaining error bound
    gamma^n max|R| / (1 - gamma) is below 1e-9 (sparse, so much cheaper than a
    dense S x S solve per seed).
    """
    import numpy as np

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


def _evaluate(
    q: np.ndarray, dom: Domain, streams: SeedStreams, episodes: int, epsilon: float
) -> np.ndarray:
    """[B] mean undiscounted return of semi-greedy episodes, at most `dom.bound` steps each.

    Actions are epsilon-greedy on q (random tie-breaking); an episode also ends at a terminal.
    """
    import numpy as np
    import torch

    from adfq.tabular.exploration import epsilon_greedy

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
    advance: Any = None,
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
    import numpy as np
    import torch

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
        returns.append(_evaluate(q, dom, eval_streams, eval_episodes, eval_epsilon))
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
    import numpy as np

    # Suffix-and: optimal at this record and at every later one.
    stays = np.flip(np.logical_and.accumulate(np.flip(optimal, 0), 0), 0)
    first = stays.argmax(0)
    return np.where(stays.any(0), steps[first].astype(float), np.nan)


FIG45_ALGOS = ("ADFQ", "Q-learning", "Double Q", "KTD-Q")
FIG47_ALGOS = ("ADFQ", "Q-learning", "KTD-Q", "Double Q")
FIG48_ALGOS = (
    "ADFQ-TS",
    "ADFQ-eps",
    "Q-learning-eps",
    "Q-learning-Boltzmann",
    "KTD-Q-eps",
    "KTD-Q-active",
)
FIG49_ALGOS = ("Fast ADFQ-TS", "Fast ADFQ-eps")


def _moving_average(x: np.ndarray, window: int = 4) -> np.ndarray:
    import numpy as np

    if x.shape[0] < window:
        return x
    kernel = np.ones(window) / window
    pad = np.concatenate([np.repeat(x[:1], window - 1, 0), x], 0)
    return np.apply_along_axis(lambda c: np.convolve(c, kernel, mode="valid"), 0, pad)


def _band(ax: Any, steps: np.ndarray, values: np.ndarray, label: str, smooth: bool = False) -> None:
    mean, std = values.mean(1), values.std(1)
    if smooth:
        mean, std = _moving_average(mean), _moving_average(std)
    (line,) = ax.plot(steps, mean, label=label)
    ax.fill_between(steps, mean - std, mean + std, color=line.get_color(), alpha=0.2)


def _first_below(steps: np.ndarray, curve: np.ndarray, threshold: float) -> float:
    """First recorded step at which `curve` [N] is <= threshold; inf if never."""
    import numpy as np

    below = np.flatnonzero(curve <= threshold)
    return float(steps[below[0]]) if below.size else math.inf


def _fmt(values: np.ndarray, digits: int = 3) -> str:
    import numpy as np

    values = values[np.isfinite(values)]
    if values.size == 0:
        return "n/a"
    return f"{values.mean():.{digits}g} ± {values.std():.{digits}g}"


def _fmt_steps(first: np.ndarray) -> str:
    import numpy as np

    ok = np.isfinite(first)
    if not ok.any():
        return f"not reached (0/{first.size})"
    return f"{first[ok].mean():.0f} ± {first[ok].std():.0f} ({ok.sum()}/{first.size})"


def run(
    *,
    quick: bool = False,
    seeds: int | None = None,
    run_dir: Path | str | None = None,
    settings: TabularSettings | None = None,
    show_progress: bool = True,
    **overrides: Any,
) -> Path:
    """Run the chapter-4 tabular experiments and write plots, curves and results.md.

    Args:
        quick: use `TabularSettings.quick()` instead of the thesis's sizes.
        seeds: number of trials (default 10, or 2 with quick).
        run_dir: output folder (default runs/tabular-<timestamp>/).
        settings: explicit sizes; overrides quick and seeds.
        show_progress: draw a rich progress bar.
        overrides: `TabularSettings` fields replacing those of the quick / full sizes.

    Returns:
        The run folder.

    Raises:
        ValueError: if seeds < 1 or an override is out of range.
    """
    import torch

    if seeds is not None and seeds < 1:
        raise ValueError(f"seeds: must be >= 1 (got {seeds})")
    if settings is None:
        make = TabularSettings.quick if quick else TabularSettings.full
        settings = make(**overrides) if seeds is None else make(seeds, **overrides)
    elif overrides:
        settings = dataclasses.replace(settings, **overrides)
    out = (
        Path(run_dir)
        if run_dir is not None
        else Path("runs") / time.strftime("tabular-%Y%m%d-%H%M%S")
    )
    out.mkdir(parents=True, exist_ok=True)
    # One thread: the per-step tensors are tiny, and extra threads only contend.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return _run(settings, out, show_progress)
    finally:
        torch.set_num_threads(threads)


def _run(settings: TabularSettings, out: Path, show_progress: bool) -> Path:
    """The body of `run` (settings resolved, output folder created)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from envs.classic.simple_mdp import simple_mdp_model

    seed_list = list(range(settings.seeds))
    domains = _domains(settings)
    simple = [simple_mdp_model(2), simple_mdp_model(10)]

    def ktd_steps(dom: Domain, algo: str) -> int:
        if algo.startswith("KTD") and dom.key.startswith("maze"):
            return min(settings.ktd_maze_steps, dom.steps)
        return dom.steps

    total = len(FIG45_ALGOS) * settings.simple_steps * 2
    for dom in domains:
        total += sum(ktd_steps(dom, a) for a in FIG47_ALGOS + FIG48_ALGOS)
        if dom.key.startswith("maze"):
            total += dom.steps * (1 + len(FIG49_ALGOS))
    curves: dict[str, np.ndarray] = {}
    started = time.perf_counter()
    with Progress(
        TextColumn("{task.description:<44}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} steps"),
        TimeElapsedColumn(),
        disable=not show_progress,
    ) as progress:
        task = progress.add_task("tabular", total=total)

        def advance(n: int) -> None:
            progress.advance(task, n)

        # Fig 4.5: sum of Q in the simple MDP under random exploration.
        fig45: dict[str, dict[str, dict[str, np.ndarray]]] = {}
        for model in simple:
            key = f"simple-{model.num_actions}"
            traj = random_trajectory(model, seed_list, settings.simple_steps)
            q_star = make_domain(key, key, model, model, 1).q_star
            mask = np.repeat((~model.terminal)[:, None], model.num_actions, 1)
            fig45[key] = {}
            for algo in FIG45_ALGOS:
                progress.update(task, description=f"Fig 4.5 {key} {algo}")
                agent = _make_agent(
                    algo, len(seed_list), model, settings, steps=settings.simple_steps, init=0.0
                )
                fig45[key][algo] = learn_on_trajectory(
                    agent, traj, seed_list, 1, q_star, mask, advance
                )
            fig45[key]["q_star_sum"] = {"value": np.array(q_star[mask].sum())}

        # Initial means: one per seed and domain, shared by every algorithm of a figure.
        inits = {d.key: initial_means(d.model, seed_list, settings.init_mean) for d in domains}
        offline_inits = {
            d.key: initial_means(d.model, seed_list, settings.offline_init_mean) for d in domains
        }

        def make(algo: str, dom: Domain, offline: bool = False) -> TabularAgent:
            return _make_agent(
                algo,
                len(seed_list),
                dom.model,
                settings,
                steps=dom.steps,
                stochastic=dom.stochastic,
                init=(offline_inits if offline else inits)[dom.key],
            )

        # Fig 4.7 (+ Fast ADFQ of Fig 4.9): RMSE on fixed random trajectories.
        fig47: dict[str, dict[str, dict[str, np.ndarray]]] = {}
        for dom in domains:
            traj = random_trajectory(dom.model, seed_list, dom.steps)
            record_every = max(1, dom.steps // settings.eval_points)
            fig47[dom.key] = {}
            algos = FIG47_ALGOS + (("Fast ADFQ",) if dom.key.startswith("maze") else ())
            for algo in algos:
                progress.update(task, description=f"Fig 4.7 {dom.key} {algo}")
                n = ktd_steps(dom, algo)
                part = {k: v[:n] for k, v in traj.items()}
                agent = make(algo, dom, offline=True)
                fig47[dom.key][algo] = learn_on_trajectory(
                    agent, part, seed_list, record_every, dom.q_star, dom.eval_mask, advance
                )

        # Fig 4.8 (+ Fast ADFQ of Fig 4.9): online learning and greedy evaluation.
        fig48: dict[str, dict[str, dict[str, np.ndarray]]] = {}
        for dom in domains:
            eval_every = max(1, dom.steps // settings.eval_points)
            fig48[dom.key] = {}
            algos = FIG48_ALGOS + (FIG49_ALGOS if dom.key.startswith("maze") else ())
            for algo in algos:
                progress.update(task, description=f"Fig 4.8 {dom.key} {algo}")
                fig48[dom.key][algo] = learn_online(
                    make(algo, dom),
                    dom,
                    seed_list,
                    ktd_steps(dom, algo),
                    eval_every,
                    settings.eval_episodes,
                    advance,
                    settings.eval_epsilon,
                )
    elapsed = time.perf_counter() - started

    for group, data in (("fig45", fig45), ("fig47", fig47), ("fig48", fig48)):
        for dkey, per_algo in data.items():
            for algo, arrays in per_algo.items():
                for name, arr in arrays.items():
                    curves[f"{group}/{dkey}/{algo}/{name}"] = arr
    np.savez_compressed(out / "curves.npz", **curves)

    # Plots.
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, model in zip(axes, simple, strict=True):
        key = f"simple-{model.num_actions}"
        for algo in FIG45_ALGOS:
            _band(ax, fig45[key][algo]["steps"], fig45[key][algo]["sum_q"], algo)
        ax.axhline(float(fig45[key]["q_star_sum"]["value"]), color="k", label="sum Q*")
        ax.set_title(f"Simple MDP, |A| = {model.num_actions}")
        ax.set_xlabel("steps")
        ax.set_ylabel("sum of Q(s, a)")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "fig4_5_simple_mdp.png", dpi=110)
    plt.close(fig)

    def grid(name: str, data: dict, algos: tuple[str, ...], metric: str, smooth: bool) -> None:
        fig, axes = plt.subplots(2, 2, figsize=(11, 8))
        for ax, dom in zip(axes.ravel(), domains, strict=True):
            for algo in algos:
                if algo in data[dom.key]:
                    arr = data[dom.key][algo]
                    _band(ax, arr["steps"], arr[metric], algo, smooth)
            if metric == "eval_return":
                ax.axhline(dom.optimal_return, color="k", lw=0.8, label="optimal")
                ax.set_ylabel(f"return (bound {dom.bound} steps)")
            else:
                ax.set_ylabel("RMSE to Q*")
            ax.set_title(dom.title)
            ax.set_xlabel("steps")
            ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out / name, dpi=110)
        plt.close(fig)

    grid("fig4_7_rmse.png", fig47, FIG47_ALGOS, "rmse", False)
    grid("fig4_8_eval.png", fig48, FIG48_ALGOS, "eval_return", True)

    mazes = [d for d in domains if d.key.startswith("maze")]
    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    for col, dom in enumerate(mazes):
        for algo in ("ADFQ", "Fast ADFQ"):
            arr = fig47[dom.key][algo]
            _band(axes[0, col], arr["steps"], arr["rmse"], algo)
        for algo in ("ADFQ-TS", "ADFQ-eps") + FIG49_ALGOS:
            arr = fig48[dom.key][algo]
            _band(axes[1, col], arr["steps"], arr["eval_return"], algo, True)
        axes[1, col].axhline(dom.optimal_return, color="k", lw=0.8, label="optimal")
        axes[0, col].set_title(f"{dom.title}: RMSE to Q*")
        axes[1, col].set_title(f"{dom.title}: greedy evaluation")
        for ax in axes[:, col]:
            ax.set_xlabel("steps")
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "fig4_9_fast_adfq.png", dpi=110)
    plt.close(fig)

    (out / "results.md").write_text(
        _report(settings, domains, fig45, fig47, fig48, elapsed, inits), encoding="utf-8"
    )
    return out


def _init_text(value: float | None) -> str:
    if value is None:
        return (
            "from the first nonzero reward r of random exploration (r / (1 - gamma) in Loop, "
            "r in Maze, 0 if an episode ends first)"
        )
    return f"{value:g}"


def _report(
    settings: TabularSettings,
    domains: list[Domain],
    fig45: dict,
    fig47: dict,
    fig48: dict,
    elapsed: float,
    inits: dict[str, np.ndarray],
) -> str:
    """The markdown of results.md: tables, then the summary of the thesis's claims."""
    import numpy as np

    lines = [
        "# Tabular ADFQ experiments (thesis chapter 4)",
        "",
        f"Seeds: {settings.seeds}; T_H: Loop {settings.loop_steps}, Maze {settings.maze_steps}; "
        f"simple MDP {settings.simple_steps} steps; evaluation every T_H/{settings.eval_points} "
        f"steps, {settings.eval_episodes} episodes per seed; KTD-Q in Maze "
        f"{min(settings.ktd_maze_steps, settings.maze_steps)} steps. Wall time {elapsed:.0f} s.",
        "",
        "Hyperparameters (defaults: the author's tabular code, coco66/ADFQ `classic_adfq`): "
        "initial means / Q-values of ADFQ, Q-learning and Double Q (terminal states 0): "
        f"online (Fig 4.8) {_init_text(settings.init_mean)}, per domain mean over seeds "
        + ", ".join(f"{k} {v.mean():.3g}" for k, v in inits.items())
        + f"; fixed trajectories (Fig 4.7) {_init_text(settings.offline_init_mean)}"
        + f". ADFQ variance {settings.init_var:g}, floor {settings.var_floor:g} on stored "
        f"variances; in the stochastic domains only: TD noise sigma_w^2 = {settings.td_noise:g}"
        + (" / (1 + visits(s, a))" if settings.noise_decay else "")
        + (
            f" and replay of the current (s, a) ({settings.replay_size} stored per pair, "
            f"{settings.replay_batch} posteriors from one prior, averaged)"
            if settings.replay_size
            else ", no replay"
        )
        + f". epsilon = {settings.epsilon:g}; Q-learning / Double Q alpha0 = "
        f"{settings.q_alpha0:g}, n0 = "
        + ", ".join(f"{settings.n0(n):g} (T_H {n})" for n in sorted({d.steps for d in domains}))
        + "; Boltzmann temperature 0.1; KTD-Q P0 = 10 I, P_n = 1, P_v = 0, kappa = 0, initial "
        "mean 0. Fig 4.5: initial values 0, no noise or replay.",
        "",
        f"Evaluation (Fig 4.8): epsilon-greedy (epsilon = {settings.eval_epsilon:g}) on the means, "
        f"{settings.eval_episodes} episodes per seed every T_H/{settings.eval_points} steps; "
        "each episode ends at a terminal state or after the step bound ceil(1.5 x optimal path "
        "length): " + ", ".join(f"{d.key} {d.bound}" for d in domains) + " steps.",
        "",
        "## Fig 4.7 / 4.9: RMSE to Q* on fixed random trajectories",
        "",
        "final RMSE (mean ± std over seeds); in brackets the mean RMSE over the run",
        "",
    ]
    algos47 = list(FIG47_ALGOS) + ["Fast ADFQ"]
    lines.append("| algorithm | " + " | ".join(d.key for d in domains) + " |")
    lines.append("|---" * (len(domains) + 1) + "|")
    for algo in algos47:
        cells = []
        for dom in domains:
            arr = fig47[dom.key].get(algo)
            if arr is None:
                cells.append("-")
                continue
            cells.append(
                f"{_fmt(arr['rmse'][-1])} [{arr['rmse'].mean():.3g}]"
                + (f" (at {arr['steps'][-1]})" if arr["steps"][-1] < dom.steps else "")
            )
        lines.append(f"| {algo} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "## Fig 4.8 / 4.9: steps to an optimal greedy policy (online learning)",
        "",
        "Exact check: first evaluation step from which the greedy policy stays optimal; "
        "mean ± std over the seeds that reached it (reached / seeds); in brackets the final "
        "semi-greedy evaluation return, the plotted value (return of the optimal path: "
        + ", ".join(f"{d.key} {d.optimal_return:g}" for d in domains)
        + "; the semi-greedy policy's mean is a little lower). Maze: the author's own code "
        "reaches the optimum only near the end of 30 000 steps; `--maze-steps` runs longer.",
        "",
        "| algorithm | " + " | ".join(d.key for d in domains) + " |",
        "|---" * (len(domains) + 1) + "|",
    ]
    for algo in FIG48_ALGOS + FIG49_ALGOS:
        cells = []
        for dom in domains:
            arr = fig48[dom.key].get(algo)
            if arr is None:
                cells.append("-")
                continue
            first = steps_to_optimal(arr["steps"], arr["optimal"])
            cells.append(f"{_fmt_steps(first)} [{arr['eval_return'][-1].mean():.3g}]")
        lines.append(f"| {algo} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "## Fig 4.5: sum of Q in the simple MDP (random exploration)",
        "",
        "| algorithm | " + " | ".join(f"{k.split('-')[1]} actions" for k in fig45) + " |",
        "|---" * (len(fig45) + 1) + "|",
    ]
    for algo in FIG45_ALGOS:
        cells = [_fmt(fig45[k][algo]["sum_q"][-1]) for k in fig45]
        lines.append(f"| {algo} | " + " | ".join(cells) + " |")
    lines.append(
        "| sum Q* | "
        + " | ".join(f"{float(fig45[k]['q_star_sum']['value']):.3g}" for k in fig45)
        + " |"
    )

    # Summary of the three claims, from the numbers above.
    lines += ["", "## Summary", ""]
    faster = []
    for dom in domains:
        threshold = _CONVERGED_FRACTION * float(np.sqrt((dom.q_star[dom.eval_mask] ** 2).mean()))
        runs = fig47[dom.key]
        adfq, ql = runs["ADFQ"]["rmse"].mean(1), runs["Q-learning"]["rmse"].mean(1)
        hit_adfq = _first_below(runs["ADFQ"]["steps"], adfq, threshold)
        hit_ql = _first_below(runs["Q-learning"]["steps"], ql, threshold)
        if math.isfinite(hit_adfq) or math.isfinite(hit_ql):
            ok = hit_adfq < hit_ql
            how = f"steps to RMSE <= {threshold:.3g}: ADFQ {hit_adfq:g}, Q-learning {hit_ql:g}"
        else:
            ok = adfq.mean() < ql.mean() and adfq[-1] < ql[-1]
            how = f"neither reached RMSE <= {threshold:.3g}"
        faster.append(ok)
        lines.append(
            f"- {dom.key}: {how}; mean RMSE over the run ADFQ {adfq.mean():.3g} vs Q-learning "
            f"{ql.mean():.3g}; final {adfq[-1]:.3g} vs {ql[-1]:.3g} -> "
            + ("ADFQ faster" if ok else "ADFQ not faster")
        )
    lines.append(
        "- Claim 'ADFQ reaches Q* faster than Q-learning in all four Loop/Maze variants': "
        + ("**held**" if all(faster) else f"**did not hold** ({sum(faster)}/4 variants)")
        + " (criterion: the seed-mean RMSE reaches 10 % of the RMS of Q* first; where neither "
        "does, lower mean RMSE over the run and lower final RMSE)."
    )
    under = []
    for k in fig45:
        star = float(fig45[k]["q_star_sum"]["value"])
        dq = fig45[k]["Double Q"]["sum_q"]
        half = dq[dq.shape[0] // 2 :].mean()
        under.append(half < star and dq[-1].mean() < star)
        lines.append(
            f"- {k}: Double Q sum of Q, mean over the second half {half:.3g}, final "
            f"{dq[-1].mean():.3g}, vs sum Q* {star:.3g}; Q-learning final "
            f"{fig45[k]['Q-learning']['sum_q'][-1].mean():.3g}, ADFQ final "
            f"{fig45[k]['ADFQ']['sum_q'][-1].mean():.3g}"
        )
    lines.append(
        "- Claim 'Double Q-learning underestimates in the simple MDP': "
        + ("**held**" if all(under) else f"**did not hold** ({sum(under)}/2 variants)")
        + " (criterion: below sum Q* both at the end and on average over the second half)."
    )
    ktd_fail = []
    for dom in domains:
        rms_star = float(np.sqrt((dom.q_star[dom.eval_mask] ** 2).mean()))
        final = fig47[dom.key]["KTD-Q"]["rmse"][-1].mean()
        converged = final <= _CONVERGED_FRACTION * rms_star
        if dom.key.endswith("stoch"):
            ktd_fail.append(not converged)
        lines.append(
            f"- {dom.key}: KTD-Q final RMSE {final:.3g} (converged if <= "
            f"{_CONVERGED_FRACTION * rms_star:.3g}) -> "
            + ("converged" if converged else "not converged")
        )
    for k in fig45:
        star = float(fig45[k]["q_star_sum"]["value"])
        final = fig45[k]["KTD-Q"]["sum_q"][-1].mean()
        lines.append(f"- {k}: KTD-Q final sum of Q {final:.3g} vs sum Q* {star:.3g}")
    lines.append(
        "- Claim 'KTD-Q fails to converge in the stochastic domains': "
        + ("**held**" if all(ktd_fail) else f"**did not hold** ({sum(ktd_fail)}/2 variants)")
        + " (criterion: final RMSE above 10 % of the RMS of Q* in stochastic Loop and Maze)."
    )
    return "\n".join(lines) + "\n"


def command(
    quick: Annotated[
        bool, typer.Option("--quick", help="Small sizes: a first look in well under a minute.")
    ] = False,
    seeds: Annotated[
        int | None, typer.Option("--seeds", min=1, help="Number of trials (default 10; 2 quick).")
    ] = None,
    run_dir: Annotated[
        Path | None, typer.Option("--run-dir", help="Output folder (default runs/tabular-<time>).")
    ] = None,
    maze_steps: Annotated[
        int | None,
        typer.Option("--maze-steps", min=1, help="T_H in Maze (default 30 000; 400 quick)."),
    ] = None,
    init_mean: Annotated[
        float | None,
        typer.Option(
            "--init-mean",
            help="Initial means / Q (e.g. 0.001, the author's run scripts); "
            "default: the first-nonzero-reward rule.",
        ),
    ] = None,
    offline_init_mean: Annotated[
        float | None,
        typer.Option(
            "--offline-init-mean",
            help="Initial means / Q on the fixed trajectories of Fig 4.7 (default 0.001).",
        ),
    ] = 0.001,
    offline_rule: Annotated[
        bool,
        typer.Option("--offline-rule", help="Fig 4.7: use the first-reward rule instead."),
    ] = False,
    var_floor: Annotated[
        float, typer.Option("--var-floor", help="ADFQ's floor on stored variances.")
    ] = 1e-5,
    td_noise: Annotated[
        float, typer.Option("--td-noise", help="ADFQ's sigma_w^2 in the stochastic domains.")
    ] = 0.001,
    noise_decay: Annotated[
        bool,
        typer.Option("--noise-decay/--no-noise-decay", help="Divide the TD noise by 1 + visits."),
    ] = True,
    replay_size: Annotated[
        int,
        typer.Option(
            "--replay-size", help="ADFQ's per-(s, a) replay in stochastic domains (0: off)."
        ),
    ] = 200,
    replay_batch: Annotated[
        int, typer.Option("--replay-batch", help="Replayed transitions averaged per update.")
    ] = 20,
    epsilon: Annotated[
        float, typer.Option("--epsilon", help="Epsilon of the epsilon-greedy behaviour.")
    ] = 0.1,
    eval_epsilon: Annotated[
        float, typer.Option("--eval-epsilon", help="Epsilon of the semi-greedy evaluation.")
    ] = 0.05,
    q_alpha0: Annotated[
        float, typer.Option("--q-alpha0", help="Q-learning / Double Q alpha0.")
    ] = 0.5,
    q_n0: Annotated[
        float | None,
        typer.Option(
            "--q-n0", help="Learning-rate offset n0 (default 0.01 T_H / (alpha0 - 0.01))."
        ),
    ] = None,
) -> None:
    """Reproduce the chapter-4 tabular figures (4.5, 4.7, 4.8, 4.9) and results.md."""
    overrides: dict[str, Any] = {
        "init_mean": init_mean,
        "offline_init_mean": None if offline_rule else offline_init_mean,
        "var_floor": var_floor,
        "td_noise": td_noise,
        "noise_decay": noise_decay,
        "replay_size": replay_size,
        "replay_batch": replay_batch,
        "epsilon": epsilon,
        "eval_epsilon": eval_epsilon,
        "q_alpha0": q_alpha0,
        "q_n0": q_n0,
    }
    if maze_steps is not None:
        overrides["maze_steps"] = maze_steps
    make = TabularSettings.quick if quick else TabularSettings.full
    try:
        settings = make(**overrides) if seeds is None else make(seeds, **overrides)
    except ValueError as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(2) from err
    out = run(run_dir=run_dir, settings=settings)
    typer.echo(f"results: {out / 'results.md'}")
