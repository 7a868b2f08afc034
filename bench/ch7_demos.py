"""Probe: is chapter 7's gap exploration or value learning? Train ADFQ on planner demonstrations.

The planner clone (``bench/ch7_clone.py``) shows that the ATTN observation holds what
navigation needs. This probe puts search-planner episodes of the training distribution into
the replay before an inline ``attn`` run starts (a DQfD-style prefill, no extra loss). If the
run then navigates, what the main job lacks is experience of purposeful navigation
(exploration); if it does not, ADFQ's value learning does not extract navigation from such
data in the budget (the update or the bootstrapping rounds). With the preset's 5 000-slot FIFO
replay the demonstrations are gone after ~5 000 actor steps; ``--set replay.capacity=40000``
keeps them for the whole run (run the same capacity without ``--demos`` as the control).

The demonstrations are cached (``--cache``, keyed by episodes and plan budget), so a screen of
several variants plans once. The final weights play the chapter-7 sets like ``ch7_clone``, on
the run's env options; ``--also-on KEY=VALUE`` plays them a second time with those env options
changed (e.g. ``obstacle_grow=0``: a model trained among larger obstacles on the usual maps),
written beside ``--out`` as ``*.also.json``.

Run: ``deploy/venv-run python bench/ch7_demos.py [--demos 40] [--budget 0.1] [--steps 30000]
[--seed 0] [--eval-episodes 10] [--base-seed 3] [--set section.field=value ...] [--out F.json]
[--also-on env_option=value ...]``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch
from _ch7_play import ch7_sets, play
from rich.console import Console
from tensordict import TensorDict

from adfq.config import load_config
from adfq.policies import NetworkPolicy, build_eval_network
from envs import env_factory
from envs.tracking.planner import SearchPlanner
from services.learner.warm_start import play_teacher
from services.runners.inline import train

DEMO_SEED = 70_000
"""Reset seeds of the demonstration episodes: DEMO_SEED + i, apart from the actors' seeds."""


def plan_episodes(episodes: int, budget: float, env_kwargs: dict) -> TensorDict:
    """The planner's transitions [N] of ``episodes`` training-distribution episodes."""
    env = env_factory("adfq/ATTN-v0", env_kwargs)()
    seeds = range(DEMO_SEED, DEMO_SEED + episodes)
    data = play_teacher(env, SearchPlanner(time_budget=budget), seeds)
    env.close()
    return data


def demonstrations(episodes: int, budget: float, env_kwargs: dict, cache: Path) -> TensorDict:
    """``plan_episodes``, read from ``cache`` when it was planned before with these settings."""
    path = cache / f"demos-{episodes}-{budget}.pt"
    if path.exists():
        columns = torch.load(path)
        return TensorDict.from_dict(columns, batch_size=[len(columns["action"])])
    data = plan_episodes(episodes, budget, env_kwargs)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(data.to_dict(), path)
    return data


def main() -> None:
    """Plan (or load) the demonstrations, train, evaluate the final weights, print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demos", type=int, default=40, help="planner episodes (0: none)")
    parser.add_argument("--budget", type=float, default=0.1, help="planner seconds per plan")
    parser.add_argument("--steps", type=int, default=30_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-episodes", type=int, default=10, help="episodes per set")
    parser.add_argument("--base-seed", type=int, default=3, help="protocol_sets(base_seed)")
    parser.add_argument("--set", action="append", default=[], help="config override")
    parser.add_argument("--cache", type=Path, default=Path("runs/ch7-demos"))
    parser.add_argument(
        "--out",
        type=Path,
        help="write the summary rows as JSON here (the in-run evaluations and the training "
        "episodes beside)",
    )
    parser.add_argument(
        "--also-on",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="play the final weights again with this env option changed",
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    console = Console()
    overrides = [f"seed={args.seed}", f"learner.total_steps={args.steps}", *args.set]
    also_on = [f"env.kwargs.{item}" for item in args.also_on]
    try:
        cfg = load_config(None, overrides, base="attn")
        other_env = load_config(None, overrides + also_on, base="attn").env.kwargs
    except ValueError as err:
        parser.error(str(err))
    prefill = None
    if args.demos:
        start = time.perf_counter()
        prefill = demonstrations(args.demos, args.budget, cfg.env.kwargs, args.cache)
        console.print(f"{len(prefill)} demonstration steps ({time.perf_counter() - start:.0f} s)")
    start = time.perf_counter()
    history = train(cfg, progress=False, prefill=prefill)
    console.print(f"trained {history.env_steps} steps in {time.perf_counter() - start:.0f} s")
    if args.out is not None:
        curve = args.out.with_suffix(".evals.json")
        curve.parent.mkdir(parents=True, exist_ok=True)
        curve.write_text(json.dumps(history.evals, indent=1, default=float))
        args.out.with_suffix(".episodes.json").write_text(json.dumps(history.episodes))
    env = env_factory(cfg.env.id, cfg.env.kwargs)()
    net = build_eval_network(cfg, env.observation_space, int(env.action_space.n))
    net.load_state_dict(history.final_weights)
    title = f"{args.demos} demonstrations, {args.set or 'preset'}, seed {args.seed}"
    sets = ch7_sets(args.eval_episodes, args.base_seed)
    play(
        {"adfq": NetworkPolicy(net, 0.05, 0)},
        sets,
        title,
        console,
        args.out,
        args,
        env_kwargs=cfg.env.kwargs,
    )
    if args.also_on:
        changed = ", ".join(args.also_on)
        play(
            {f"adfq on {changed}": NetworkPolicy(net, 0.05, 0)},
            sets,
            f"{title}, played on {changed}",
            console,
            None if args.out is None else args.out.with_suffix(".also.json"),
            args,
            env_kwargs=other_env,
        )


if __name__ == "__main__":
    main()
