"""Evaluation protocols per env family, chosen from the env id (no ``if`` chains elsewhere).

A protocol plays fixed, seeded episode sets with a policy and returns a flat dict of scalar
results (means with their SDs, ``None`` where a metric is undefined, e.g. a resilience with
no loss) and names its *headline* metric (higher is better), which picks the best version
and leads the dashboards. The seeds depend only on the protocol, never on the run, so every
evaluation of every version of every run plays the same episodes and the curves compare.

Registering (an env family adds one line)::

    register("adfq/MyEnv-v0", EvalProtocol("mine", "return_mean", run_fn))
    register("ale:", ...)            # a key ending in ':' or '*' matches ids by prefix

``lookup(env_id)`` gives the exact entry, else the longest matching prefix, else
``DEFAULT`` (``evaluator.episodes`` episodes at ``evaluator.eps``). A protocol's ``run``
takes an :class:`EvalContext` (the run config, a policy factory ``make_policy(eps, seed)``,
an env factory ``make_env(**overrides)``) and returns the results; :func:`run_protocol`
adds the protocol's name and headline.

Registered: tracking (chapter 7, section 7.4.3 sets of ``envs.tracking.evaluation``),
CartPole (section 5.4.1: episodes at epsilon = 0.05 with the Fig 5.6 overestimation inputs),
Atari (section 5.4.2: ``evaluator.episodes`` episodes, epsilon from the config), the
tabular Loop/Maze (Fig 4.8: semi-greedy epsilon = 0.05, episodes bounded by 1.5 x the
optimal path) and the stand-up envs (section 3.6.3, ``envs.standup.evaluation``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np

from adfq.config import RunConfig, derive_seed

__all__ = [
    "DEFAULT",
    "EVAL_SEED",
    "REPORT_BASE_SEED",
    "SELECTION_BASE_SEED",
    "EvalContext",
    "EvalProtocol",
    "EvaluationStopped",
    "lookup",
    "register",
    "registered",
    "return_episodes",
    "run_protocol",
]

EVAL_SEED = 0
"""Root of every protocol seed: the same episodes for every run, whatever its own seed."""
REPORT_BASE_SEED = 0
"""Tracking episode sets of the reported tables (``adfq-train evaluate``, ``reproduce``)."""
SELECTION_BASE_SEED = 1
"""Tracking episode sets of the live evaluator, which picks a run's best version: other
episodes than the reported ones, so the selection does not flatter the reported figures."""
PLAYOFF_BASE_SEED = 2
"""Tracking episode sets of the end-of-run playoff between the best version and the final
weights (``evaluator.playoff_episodes``): neither the reported nor the live selection's."""
THESIS_EPS = 0.05
"""Evaluation epsilon of sections 4.4 (semi-greedy) and 5.4.1 (CartPole)."""

Result = dict[str, float | int | None]


class Agent(Protocol):
    """What a protocol plays: ``act(obs) -> action``; optional ``reset(env)`` after each reset
    and ``last_value`` (the predicted value of the last chosen action, for Fig 5.6)."""

    def act(self, obs: Any) -> int: ...


PolicyFactory = Callable[[float, int], Agent]
"""``make_policy(eps, seed)``: a fresh policy with this epsilon and seed of its own draws."""


class EvaluationStopped(Exception):
    """``EvalContext.should_stop`` said stop between episodes (the service is shutting down)."""


@dataclass
class EvalContext:
    """Everything a protocol's ``run`` gets.

    Attributes:
        cfg: the run config (env id and kwargs, ``evaluator`` section).
        make_policy: builds the policy under evaluation.
        make_env: ``make_env(**overrides)``: the run's env with these constructor options
            on top of ``cfg.env.kwargs`` (default: :func:`default_make_env`).
        episodes: episodes per set instead of the config's (``adfq-train evaluate
            --episodes``); None: ``evaluator.episodes`` / ``evaluator.protocol_episodes``.
        should_stop: polled between episodes; True raises :class:`EvaluationStopped`.
        base_seed: the tracking sets' ``base_seed`` (:data:`SELECTION_BASE_SEED` live,
            :data:`REPORT_BASE_SEED` for the reported tables).
    """

    cfg: RunConfig
    make_policy: PolicyFactory
    make_env: Callable[..., Any] | None = None
    episodes: int | None = None
    should_stop: Callable[[], bool] = field(default=lambda: False)
    base_seed: int = SELECTION_BASE_SEED

    def __post_init__(self) -> None:
        if self.make_env is None:
            self.make_env = default_make_env(self.cfg)
        if self.episodes is not None and self.episodes < 1:
            raise ValueError(f"episodes: must be >= 1 (got {self.episodes})")

    def env(self, **overrides: Any) -> Any:
        """A new env of the run with ``overrides``."""
        assert self.make_env is not None
        return self.make_env(**overrides)

    def check_stop(self) -> None:
        """Raise :class:`EvaluationStopped` when asked to stop."""
        if self.should_stop():
            raise EvaluationStopped


@dataclass(frozen=True)
class EvalProtocol:
    """One family's protocol.

    Attributes:
        name: short name shown in results ("tracking", "cartpole", ...).
        headline: result key that ranks versions (higher is better); when a result lacks it
            (or it is None), ``return_mean`` ranks instead.
        run: ``run(ctx) -> results``.
        baselines: name -> ``factory(budget_s) -> PolicyFactory`` of reference policies that
            can play the identical episodes (``evaluate --against``); ``budget_s`` is the
            baseline's time per decision/plan in seconds.
        report: the thesis's full protocol, what ``adfq-train evaluate`` plays (None: ``run``).
        report_episodes: its episodes per set when none are asked for (None: the config's).
        reference: what the thesis's agent reached, result key -> value (the dashboard's
            reference lines; ``reproduce`` quotes them).
    """

    name: str
    headline: str
    run: Callable[[EvalContext], Result]
    baselines: Mapping[str, Callable[[float], PolicyFactory]] = field(default_factory=dict)
    report: Callable[[EvalContext], Result] | None = None
    report_episodes: int | None = None
    reference: Mapping[str, float] = field(default_factory=dict)


def default_make_env(cfg: RunConfig) -> Callable[..., Any]:
    """``make_env(**overrides)`` building ``cfg.env`` through ``envs.env_factory``."""
    from envs import env_factory

    return lambda **kw: env_factory(cfg.env.id, {**cfg.env.kwargs, **kw})()


def _mean_sd(values: list[float]) -> tuple[float | None, float | None]:
    """(mean, SD) of the finite values, (None, None) if there are none."""
    ok = [v for v in values if v is not None and math.isfinite(v)]
    if not ok:
        return None, None
    return float(np.mean(ok)), float(np.std(ok))


def return_episodes(
    ctx: EvalContext,
    eps: float,
    episodes: int,
    tag: str = "returns",
    max_steps: int | None = None,
) -> Result:
    """Play ``episodes`` seeded episodes of the run's env: returns and Fig 5.6's inputs.

    Args:
        ctx: the context.
        eps: epsilon of the policy.
        episodes: how many.
        tag: names the seed stream (protocols with their own episode sets use their own).
        max_steps: end an episode after this many steps (None: the env's own limits).

    Returns:
        ``episodes``, ``eps``, ``return_mean``/``return_std``, ``length_mean`` and, when the
        policy reports ``last_value``, ``q_mean`` (mean predicted value of the chosen
        actions) and ``discounted_return_mean`` (mean discounted return-to-go from the same
        states, a truncated episode's tail not counted).
    """
    gamma = ctx.cfg.algo.gamma
    env = ctx.env()
    policy = ctx.make_policy(eps, derive_seed(EVAL_SEED, tag, "policy"))
    returns, lengths, q_values, to_go = [], [], [], []
    try:
        for i in range(episodes):
            ctx.check_stop()
            obs, _ = env.reset(seed=derive_seed(EVAL_SEED, tag, "episode", i))
            if hasattr(policy, "reset"):
                policy.reset(env)
            rewards: list[float] = []
            while True:
                action = policy.act(obs)
                value = getattr(policy, "last_value", None)
                if value is not None:
                    q_values.append(float(value))
                obs, reward, terminated, truncated, _ = env.step(action)
                rewards.append(float(reward))
                if terminated or truncated or (max_steps is not None and len(rewards) >= max_steps):
                    break
            returns.append(sum(rewards))
            lengths.append(len(rewards))
            g, tail = 0.0, []
            for r in reversed(rewards):
                g = r + gamma * g
                tail.append(g)
            to_go.extend(reversed(tail))
    finally:
        env.close()
    out: Result = {
        "episodes": episodes,
        "eps": eps,
        "return_mean": float(np.mean(returns)),
        "return_std": float(np.std(returns)),
        "length_mean": float(np.mean(lengths)),
    }
    if q_values:
        out["q_mean"] = float(np.mean(q_values))
        out["discounted_return_mean"] = float(np.mean(to_go))
    return out


# ---- families --------------------------------------------------------------------------------


def _returns(ctx: EvalContext) -> Result:
    """Default: ``evaluator.episodes`` episodes at ``evaluator.eps``."""
    ev = ctx.cfg.evaluator
    return return_episodes(ctx, ev.eps, ctx.episodes or ev.episodes)


def _cartpole(ctx: EvalContext) -> Result:
    """Section 5.4.1: ``evaluator.episodes`` (5) episodes at epsilon = 0.05."""
    return return_episodes(ctx, THESIS_EPS, ctx.episodes or ctx.cfg.evaluator.episodes)


TABULAR_BOUNDS = {"adfq/Loop-v0": 8, "adfq/Maze-v0": 42}
"""Step bound of a tabular evaluation episode, ceil(1.5 x the optimal path length) of the
deterministic domain (Loop 5 steps, Maze 28; ``reproduce tabular``'s ``make_domain``
derives them by policy iteration, which takes seconds)."""


def _tabular(ctx: EvalContext) -> Result:
    """Fig 4.8: semi-greedy (epsilon 0.05) episodes of at most 1.5 x the optimal path."""
    bound = TABULAR_BOUNDS[ctx.cfg.env.id]
    episodes = ctx.episodes or ctx.cfg.evaluator.episodes
    return {**return_episodes(ctx, THESIS_EPS, episodes, max_steps=bound), "bound": bound}


TRACKING_METRICS = {
    "J_bar": "J_bar",
    "eta": "eta",
    "discovered": "discovery",
    "collisions": "collisions",
}
"""Per-episode metric of ``envs.tracking.evaluation`` -> its name in the results."""


def tracking_sets(
    q: float, v_max: float, num_targets: int, episodes: int, base_seed: int = SELECTION_BASE_SEED
) -> list[Any]:
    """The chapter-7 sets of a live evaluation, each relabelled with its result prefix.

    One target: in-sight at the run's ``q`` and ``v_max`` (prefix ``insight``), navigation
    and discovery on training and unseen maps (``navigation``, ``navigation_unseen``,
    ``discovery``, ``discovery_unseen``). Two targets: the three two-target sets of section
    7.4.6 (``two_target_q<q>``). Seeds are those of ``protocol_sets(base_seed=base_seed)``.
    """
    from envs.tracking.evaluation import protocol_sets

    if num_targets >= 2:
        return [
            replace(s, label=f"two_target_q{s.value:g}")
            for s in protocol_sets(episodes, base_seed, protocols=("two-target",))
        ]
    chosen = protocol_sets(episodes, base_seed, protocols=("in-sight", "navigation", "discovery"))
    template = chosen[0]  # the in-sight set at q = 0.02: its map, ranges and seeds
    insight = replace(
        template,
        label="insight",
        env_kwargs={**template.env_kwargs, "q": q, "v_max": v_max},
        value=q,
    )
    names = {
        "navigation/train": "navigation",
        "navigation/unseen": "navigation_unseen",
        "discovery/train": "discovery",
        "discovery/unseen": "discovery_unseen",
    }
    return [insight] + [replace(s, label=names[s.label]) for s in chosen if s.label in names]


def _tracking(ctx: EvalContext) -> Result:
    """Chapter 7: returns on the training distribution, then J-bar, eta, discovery rate and
    collision attempts (each with its SD) of every set of :func:`tracking_sets`;
    ``protocol_J_bar`` is the mean J-bar over all of their episodes (the headline)."""
    ev = ctx.cfg.evaluator
    out = return_episodes(ctx, ev.eps, ctx.episodes or ev.episodes)
    per_set = ctx.episodes or ev.protocol_episodes
    if per_set == 0:
        return out
    q, v_max, n = _tracking_task(ctx)
    out.update(_play_sets(ctx, tracking_sets(q, v_max, n, per_set, ctx.base_seed), n))
    out["protocol_episodes"] = per_set
    return out


def _tracking_report(ctx: EvalContext) -> Result:
    """Sections 7.4.3-7.4.6 in full: every set of ``protocol_sets`` (the in-sight grids over q
    and v_max, navigation and discovery on training and unseen maps; the two-target sets for
    N = 2), ``ctx.episodes`` episodes each on ``ctx.base_seed``'s seeds, labelled as the
    thesis's tables (``navigation/train_discovery``, ``in-sight/q=0.02_J_bar``, ...)."""
    from envs.tracking.evaluation import protocol_sets

    n = _tracking_task(ctx)[2]
    wanted = ("two-target",) if n >= 2 else ("in-sight", "navigation", "discovery")
    per_set = ctx.episodes or ctx.cfg.evaluator.protocol_episodes or 10
    out: Result = _play_sets(ctx, protocol_sets(per_set, ctx.base_seed, protocols=wanted), n)
    out["protocol_episodes"] = per_set
    out["base_seed"] = ctx.base_seed
    return out


def _tracking_task(ctx: EvalContext) -> tuple[float, float, int]:
    """(q, v_max, number of targets) of the run's tracking env, from one throwaway instance."""
    probe = ctx.env()
    u = probe.unwrapped
    try:
        return float(u.q), float(u.v_max), int(u.num_targets)
    finally:
        probe.close()


def _play_sets(ctx: EvalContext, sets: list[Any], num_targets: int) -> Result:
    """Each set's metrics (mean and SD over its episodes) and ``protocol_J_bar`` over all."""
    from envs.tracking.evaluation import run_episode

    ev = ctx.cfg.evaluator
    out: Result = {}
    all_j: list[float] = []
    for es in sets:
        env = ctx.env(**es.env_kwargs)
        policy = ctx.make_policy(ev.eps, derive_seed(EVAL_SEED, "tracking", es.label))
        rows = []
        try:
            for seed in es.seeds:
                ctx.check_stop()
                rows.append(run_episode(env, policy, seed, es.env_kwargs["q_b"]).metrics)
        finally:
            env.close()
        metrics = dict(TRACKING_METRICS)
        if num_targets >= 2:
            metrics.update(sd_J_bar="sd_J_bar", target_distance="target_distance")
        for key, name in metrics.items():
            mean, sd = _mean_sd([r[key] for r in rows])
            out[f"{es.label}_{name}"] = mean
            out[f"{es.label}_{name}_sd"] = sd
        all_j += [r["J_bar"] for r in rows]
    out["protocol_J_bar"], out["protocol_J_bar_sd"] = _mean_sd(all_j)
    return out


def _standup(ctx: EvalContext) -> Result:
    """Thesis 3.6.3: the 15 fixed fallen poses of ``envs.standup.evaluation`` (success rate,
    transitions to stand)."""
    from envs.standup.evaluation import protocol_results

    return protocol_results(ctx)


def _planner(budget_s: float) -> PolicyFactory:
    """The search planner of section 7.4.1 (ARVI), ``budget_s`` seconds per plan."""
    from envs.tracking.planner import SearchPlanner

    return lambda eps, seed: SearchPlanner(time_budget=budget_s)


def _random(budget_s: float) -> PolicyFactory:
    """Uniformly random actions (the chance level of every rate); ``budget_s`` is unused."""
    from envs.tracking.planner import RandomPolicy

    return lambda eps, seed: RandomPolicy(seed)


# ---- registry --------------------------------------------------------------------------------

DEFAULT = EvalProtocol("returns", "return_mean", _returns)
"""Protocol of an env id nothing matches."""

_PROTOCOLS: dict[str, EvalProtocol] = {}


def register(pattern: str, protocol: EvalProtocol) -> None:
    """Use ``protocol`` for env id ``pattern`` (a prefix when it ends in ':' or '*').

    Raises:
        ValueError: an empty pattern, or one already registered to another protocol.
    """
    if not pattern or pattern in ("*", ":"):
        raise ValueError(f"protocol pattern: must name an env id or prefix (got {pattern!r})")
    known = _PROTOCOLS.get(pattern)
    if known is not None and known != protocol:
        raise ValueError(f"protocol pattern {pattern!r}: already registered to {known.name!r}")
    _PROTOCOLS[pattern] = protocol


def registered() -> dict[str, EvalProtocol]:
    """A copy of the registry: pattern -> protocol."""
    return dict(_PROTOCOLS)


def lookup(env_id: str) -> EvalProtocol:
    """The protocol of ``env_id``: exact entry, else longest prefix, else :data:`DEFAULT`."""
    if env_id in _PROTOCOLS:
        return _PROTOCOLS[env_id]
    prefixes = [p for p in _PROTOCOLS if p.endswith((":", "*"))]
    hits = [p for p in prefixes if env_id.startswith(p.rstrip("*"))]
    return _PROTOCOLS[max(hits, key=len)] if hits else DEFAULT


def run_protocol(protocol: EvalProtocol, ctx: EvalContext, report: bool = False) -> dict[str, Any]:
    """``protocol.run(ctx)`` (``protocol.report`` with ``report`` where it has one) plus
    ``protocol`` (its name) and ``headline`` (the ranking key)."""
    play = protocol.report if report and protocol.report is not None else protocol.run
    results = play(ctx)
    headline = protocol.headline if results.get(protocol.headline) is not None else "return_mean"
    return {"protocol": protocol.name, "headline": headline, **results}


THESIS_ATTN = {
    "navigation_discovery": 0.93,
    "navigation_unseen_discovery": 0.93,
    "discovery_discovery": 0.93,
    "discovery_unseen_discovery": 0.96,
}
"""The discovery rates ATTN reaches in the thesis (section 7.4.5, training and unseen maps),
under the live evaluator's result keys (``tracking_sets``' labels)."""

TRACKING = EvalProtocol(
    "tracking",
    "protocol_J_bar",
    _tracking,
    {"planner": _planner, "random": _random},
    report=_tracking_report,
    report_episodes=10,
    reference=THESIS_ATTN,
)
CARTPOLE = EvalProtocol("cartpole", "return_mean", _cartpole)
ATARI = EvalProtocol("atari", "return_mean", _returns)
TABULAR = EvalProtocol("tabular", "return_mean", _tabular)
STANDUP = EvalProtocol("standup", "success_rate", _standup)

register("adfq/ATTN-v0", TRACKING)
register("adfq/TargetTracking-v1", TRACKING)
register("adfq/CartPole-v0", CARTPOLE)
register("adfq/StochasticCartPole-v0", CARTPOLE)
register("CartPole-v1", CARTPOLE)
register("ale:", ATARI)
register("adfq/Loop-v0", TABULAR)
register("adfq/Maze-v0", TABULAR)
register("adfq/StandupPose-v0", STANDUP)
register("adfq/Standup-v0", STANDUP)
