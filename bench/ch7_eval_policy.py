"""Probe: does a trained ATTN model search better when it acts by its beliefs' samples?

The protocol plays a model epsilon-greedy on its means (the author's ``test_eps`` 0.05; the
thesis is silent). Training acted by Thompson sampling, and it found far targets in 27-53 % of
episodes. This plays the same checkpoints on the same chapter-7 sets three ways, so the
columns differ only in the action rule: epsilon-greedy on mu (the protocol), Thompson sampling
with a draw per action (the training policy), and with one draw shared by all actions (the
author's). If sampling finds more far targets, the beliefs hold a search that the mean alone
does not act out; if not, the search is missing from the values themselves.

Run: ``deploy/venv-run python bench/ch7_eval_policy.py --run-dir runs/R [--run-dir ...]
[--checkpoint best|latest] [--episodes 10] [--base-seed 3] [--out F.json]``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
from _ch7_play import ch7_sets
from rich.console import Console
from rich.table import Table

from adfq.actions import Policy, rho_bounds
from adfq.config import RunConfig, load_config
from adfq.policies import NetworkPolicy, build_eval_network, network_outputs
from envs import env_factory
from envs.tracking.evaluation import evaluate, summarize
from services.plumbing.rundir import RunDir
from services.runners.evaluate import checkpoint_file, load_weights


class SampledPolicy:
    """``act(obs) -> action`` by Thompson sampling on a Q-belief network's (mu, rho)."""

    def __init__(self, net: Any, cfg: RunConfig, draw: str, seed: int) -> None:
        self.net = net
        bounds = rho_bounds(cfg.algo.var_floor, cfg.algo.var_ceiling)
        self.policy = Policy("thompson", seed=seed, thompson_draw=draw, rho_bounds=bounds)

    def act(self, obs: Any) -> int:
        mu, rho = network_outputs(self.net, np.asarray(obs, dtype=np.float32)[None])
        return int(self.policy((mu, rho), 0)[0])


def methods_of(run_dir: Path, checkpoint: str) -> tuple[RunConfig, dict[str, Any], int]:
    """The run's config, the three policies of its checkpoint, and the checkpoint's version."""
    cfg = load_config(RunDir(run_dir).config)
    env = env_factory(cfg.env.id, cfg.env.kwargs)()
    net = build_eval_network(cfg, env.observation_space, int(env.action_space.n))
    weights, meta = load_weights(checkpoint_file(run_dir, checkpoint)[0])
    net.load_state_dict(weights)
    methods = {
        "eps-greedy on mu": NetworkPolicy(net, 0.05, 0),
        "thompson, per action": SampledPolicy(net, cfg, "per_action", 0),
        "thompson, shared": SampledPolicy(net, cfg, "shared", 0),
    }
    return cfg, methods, int(meta.get("version", -1))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run-dir", type=Path, action="append", required=True)
    parser.add_argument("--checkpoint", default="best")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--base-seed", type=int, default=3)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    torch.set_num_threads(1)
    console = Console()
    sets = ch7_sets(args.episodes, args.base_seed)
    records = []
    table = Table(
        title=f"{args.checkpoint} checkpoints, {args.episodes} episodes per set, "
        f"protocol_sets(base_seed={args.base_seed})"
    )
    for column in (
        "run",
        "policy",
        "in-sight J",
        "nav train/unseen",
        "disc train/unseen",
        "mean disc.",
        "collisions (nav, train)",
    ):
        table.add_column(column, justify="right")
    for run_dir in args.run_dir:
        cfg, methods, version = methods_of(run_dir, args.checkpoint)
        rows = summarize(
            evaluate(methods, sets, cfg.env.id, progress=False, base_kwargs=cfg.env.kwargs)
        )
        for name in methods:
            by_set = {r["set"]: r for r in rows if r["method"] == name}
            found = [
                by_set[s]["discovered"]
                for s in (
                    "navigation/train",
                    "navigation/unseen",
                    "discovery/train",
                    "discovery/unseen",
                )
            ]
            record = {
                "run": str(run_dir),
                "version": version,
                "policy": name,
                "in_sight_J_bar": by_set["in-sight/q=0.02"]["J_bar"],
                "found": found,
                "mean_discovery": float(np.mean(found)),
                "collisions": by_set["navigation/train"]["collisions"],
            }
            records.append(record)
            table.add_row(
                run_dir.name,
                name,
                f"{record['in_sight_J_bar']:.2f}",
                f"{found[0]:.0%} / {found[1]:.0%}",
                f"{found[2]:.0%} / {found[3]:.0%}",
                f"{record['mean_discovery']:.2f}",
                f"{record['collisions']:.1f}",
            )
        console.print(f"{run_dir}: v{version} played")
    console.print(table)
    for name in dict.fromkeys(r["policy"] for r in records):
        mine = [r["mean_discovery"] for r in records if r["policy"] == name]
        console.print(f"{name}: mean disc. {np.mean(mine):.3f} over {len(mine)} models")
    if args.out is not None:
        args.out.write_text(
            json.dumps(
                {"args": {k: str(v) for k, v in vars(args).items()}, "rows": records},
                indent=1,
                default=float,
            )
        )


if __name__ == "__main__":
    main()
