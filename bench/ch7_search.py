"""Probe: what a trained ATTN agent does when the target is not where the belief says.

Plays a run's checkpoint (ε 0.05 on μ, as every chapter-7 table) on the navigation and
discovery sets and reports, per set and split into found / not found: the step of the first
sight ("sighted"), how far the agent went from the initial belief mean ("reach"), its path
length, the distinct 4 m cells it entered, the steps it spent within 6 m of the belief mean
("near") and its collision attempts. A search that circles the belief shows as a short reach,
many near-belief steps and few cells for a long path.

Run: ``deploy/venv-run python bench/ch7_search.py --run-dir runs/X [--checkpoint best|latest]
[--episodes 20] [--base-seed 3]``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np
from rich.console import Console
from rich.table import Table
from safetensors.numpy import load_file

import envs  # noqa: F401  (registers the ids)
from adfq.config import load_config
from adfq.numpy_nets import NumpyNetwork
from adfq.policies import NetworkPolicy, network_weights
from envs.tracking.evaluation import protocol_sets

NEAR_M = 6.0
CELL_M = 4.0


def episode(env: gym.Env, policy: NetworkPolicy, seed: int) -> dict[str, float]:
    """One seeded episode's search figures."""
    obs, _ = env.reset(seed=seed)
    u = env.unwrapped
    belief0 = u.belief.mean[0, :2].copy()
    last = u.agent[:2].copy()
    found, path, reach, near, cells = None, 0.0, 0.0, 0, set()
    for t in range(10_000):
        obs, _, term, trunc, info = env.step(policy.act(obs))
        here = u.agent[:2].copy()
        path += float(np.linalg.norm(here - last))
        last = here
        cells.add(tuple((here // CELL_M).astype(int)))
        away = float(np.linalg.norm(here - belief0))
        reach, near = max(reach, away), near + (away < NEAR_M)
        if found is None and info["observed"].any():
            found = t
        if term or trunc:
            break
    return {
        "found": found is not None,
        "step": np.nan if found is None else found,
        "reach": reach,
        "path": path,
        "cells": len(cells),
        "near": near,
        "collisions": float(u.num_collisions),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run-dir", type=Path, required=True)
    parser.add_argument("--checkpoint", choices=("best", "latest"), default="best")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--base-seed", type=int, default=3)
    args = parser.parse_args()
    name = "best.safetensors" if args.checkpoint == "best" else "learner.safetensors"
    checkpoint = args.run_dir / "checkpoints" / name
    if not checkpoint.is_file():
        raise SystemExit(f"ch7_search: no {args.checkpoint} checkpoint at {checkpoint}")
    cfg = load_config(args.run_dir / "config.toml")
    weights = network_weights(load_file(str(checkpoint)))
    table = Table(title=f"{args.run_dir} ({args.checkpoint}), {args.episodes} episodes per set")
    columns = ("set", "target", "ep.", "sighted", "reach m", "path m", "cells", "near", "coll.")
    for column in columns:
        table.add_column(column, justify="right")
    sets = protocol_sets(args.episodes, args.base_seed, protocols=("navigation", "discovery"))
    for es in sets:
        env = gym.make("envs:adfq/ATTN-v0", **{**cfg.env.kwargs, **es.env_kwargs})
        net = NumpyNetwork.from_config(cfg, env.observation_space.shape, env.action_space.n)
        net.load_state_dict(weights)
        policy = NetworkPolicy(net, eps=0.05, seed=0)
        rows = [episode(env, policy, seed) for seed in es.seeds]
        env.close()
        for label, group in (("found", True), ("not found", False)):
            chosen = [r for r in rows if r["found"] == group]
            if not chosen:
                continue
            mean = {k: float(np.nanmean([r[k] for r in chosen])) for k in chosen[0]}
            table.add_row(
                es.label,
                label,
                str(len(chosen)),
                "-" if not group else f"{mean['step']:.0f}",
                f"{mean['reach']:.1f}",
                f"{mean['path']:.0f}",
                f"{mean['cells']:.0f}",
                f"{mean['near']:.0f}",
                f"{mean['collisions']:.1f}",
            )
    Console().print(table)


if __name__ == "__main__":
    main()
