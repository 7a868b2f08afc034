"""One sweep trial: an inline training run with median pruning on the evaluator's headline,
then the final metric on the sweep's own evaluation seeds."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

from adfq.config import RunConfig, derive_seed
from services.runners.sweep.report import DISCOVERY_SETS
from services.runners.sweep.space import (
    EVAL_EPS,
    INSIGHT_SET,
    SEED,
    SWEEP_BASE_SEED,
    TRACKING_ENV,
    SweepSettings,
    decode,
    trial_config,
)

if TYPE_CHECKING:
    pass


def headline(result: dict[str, Any]) -> float | None:
    """An evaluation's headline metric (``return_mean`` when it has none), None if undefined."""
    key = result.get("headline")
    value = result.get(key) if isinstance(key, str) else None
    if value is None:
        value = result.get("return_mean")
    if isinstance(value, int | float) and math.isfinite(value):
        return float(value)
    return None


def _policy(cfg: RunConfig, weights: dict[str, Any], env: Any) -> Any:
    """The evaluator's policy of these weights (epsilon ``EVAL_EPS``, draws from the seed)."""
    from adfq.policies import NetworkPolicy, build_eval_network

    net = build_eval_network(cfg, env.observation_space, int(env.action_space.n))
    net.load_state_dict(weights)
    return NetworkPolicy(net, eps=EVAL_EPS, seed=cfg.seed)


def tracking_sets(episodes: int) -> list[Any]:
    """The sweep's tracking sets: navigation and discovery (both maps), in-sight at q 0.02."""
    from envs.tracking.evaluation import protocol_sets

    chosen = protocol_sets(
        episodes=episodes,
        base_seed=SWEEP_BASE_SEED,
        protocols=("in-sight", "navigation", "discovery"),
    )
    return [s for s in chosen if s.label in DISCOVERY_SETS or s.label == INSIGHT_SET]


def return_seeds(episodes: int) -> list[int]:
    """Reset seeds of the final evaluation of a non-tracking trial."""
    return [derive_seed(SWEEP_BASE_SEED, "sweep-eval", i) for i in range(episodes)]


def final_metric(
    cfg: RunConfig, weights: dict[str, Any], episodes: int
) -> tuple[float, dict[str, float | None]]:
    """(objective, user attributes) of trained weights on the sweep's evaluation seeds."""
    from envs import env_factory

    env = env_factory(cfg.env.id, cfg.env.kwargs)()
    try:
        policy = _policy(cfg, weights, env)
        if cfg.env.id == TRACKING_ENV:
            return _tracking_metric(policy, episodes, cfg.env.kwargs)
        returns = []
        for seed in return_seeds(episodes):
            obs, _ = env.reset(seed=seed)
            total, done = 0.0, False
            while not done:
                obs, reward, terminated, truncated, _ = env.step(policy.act(obs))
                total += float(reward)
                done = terminated or truncated
            returns.append(total)
    finally:
        env.close()
    mean = sum(returns) / len(returns)
    sd = math.sqrt(sum((r - mean) ** 2 for r in returns) / len(returns))
    return mean, {"return_mean": mean, "return_sd": sd}


def _tracking_metric(
    policy: Any, episodes: int, env_kwargs: dict[str, Any]
) -> tuple[float, dict[str, float | None]]:
    """Mean discovery rate of the four navigation/discovery sets, played on the trial's env
    options under each set's own; per-set scores as attrs."""
    from envs.tracking.evaluation import evaluate, summarize

    played = evaluate(
        {"m": policy}, tracking_sets(episodes), TRACKING_ENV, progress=False, base_kwargs=env_kwargs
    )
    rows = summarize(played)
    attrs: dict[str, float | None] = {}
    for row in rows:
        for metric, name in (("discovered", "discovery"), ("collisions", "collisions")):
            value = row[metric]
            attrs[f"{row['set']}/{name}"] = value if math.isfinite(value) else None
        attrs[f"{row['set']}/J_bar"] = row["J_bar"] if math.isfinite(row["J_bar"]) else None
    rates = [attrs[f"{s}/discovery"] for s in DISCOVERY_SETS]
    return sum(r or 0.0 for r in rates) / len(rates), attrs


def run_trial(trial: Any, settings: SweepSettings, folder: Path) -> float:
    """Train and evaluate one trial in ``folder/trials/<number>/``; returns its final metric.

    Raises:
        optuna.TrialPruned: from the evaluation callback, out of ``train``, when the median
            pruner says so.
    """
    import optuna
    from safetensors.torch import save_file

    from services.plumbing.rundir import RunDir
    from services.runners.inline import train

    params = {k: decode(settings, k, v) for k, v in trial.params.items() if k != SEED}
    cfg = trial_config(settings, params, int(trial.params[SEED]))
    run = RunDir(folder / "trials" / str(trial.number))
    run.write_config_once(cfg)

    def report(result: dict[str, Any]) -> None:
        value, step = headline(result), int(result["step"])
        if value is None:
            return
        trial.report(value, step)
        if trial.should_prune():
            raise optuna.TrialPruned(f"env step {step}: {value:.4g} is below the median")

    history = train(cfg, progress=False, eval_callback=report, tensorboard_dir=run.tensorboard)
    metric, attrs = final_metric(cfg, history.final_weights, settings.episodes)
    for key, value in attrs.items():
        trial.set_user_attr(key, value)
    save_file(history.final_weights, str(run.root / "final.safetensors"))
    summary = {"metric": metric, "params": params, "seed": cfg.seed, "final": attrs}
    (run.root / "result.json").write_text(json.dumps({**summary, "evals": history.evals}))
    return metric
