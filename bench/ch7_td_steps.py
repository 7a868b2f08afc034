"""Diagnostic: how far one ADFQ update moves a belief's mean toward its TD target, split by the
sign of the TD error (chapter-7 cause 1: with sigma_w^2 = 1 against sigma^2 near the 0.1 floor,
over-estimates are corrected slowly).

Plays random-action episodes of ``adfq/ATTN-v0``, reads the beliefs of a trained network (or of
a fresh one) at s and s', and for every transition prints the median fraction
``(mu_post - mu) / (r + gamma max_b mu(s', b) - mu)`` of ``adfq.core.adfq_rho_update``, for
negative and positive TD errors, with the run's ``algo.noise_var`` and ``algo.var_floor``.

Run: ``deploy/venv-run python bench/ch7_td_steps.py [--weights FILE.safetensors] [--episodes 10]
[--set algo.noise_var=0.01 ...]``.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from rich.console import Console
from rich.table import Table

from adfq.config import load_config
from adfq.core import adfq_rho_update
from adfq.nets import build_network
from adfq.policies import network_weights
from envs import env_factory, env_spaces


def transitions(episodes: int) -> tuple[torch.Tensor, ...]:
    """(obs, action [N, 1], reward, next obs) of random-action training episodes."""
    env = env_factory("adfq/ATTN-v0")()
    rng = np.random.default_rng(0)
    rows: list[tuple] = []
    for episode in range(episodes):
        obs, _ = env.reset(seed=900 + episode)
        done = False
        while not done:
            action = int(rng.integers(env.action_space.n))
            nxt, reward, terminated, truncated, _ = env.step(action)
            rows.append((obs, action, reward, nxt))
            obs, done = nxt, terminated or truncated
    env.close()
    obs, act, rew, nxt = zip(*rows, strict=True)
    return (
        torch.as_tensor(np.array(obs)),
        torch.as_tensor(act)[:, None],
        torch.as_tensor(rew, dtype=torch.float32),
        torch.as_tensor(np.array(nxt)),
    )


def main() -> None:
    """Measure and print the step fractions."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", help="a learner checkpoint or state dict (default: fresh)")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--set", action="append", default=[], help="config override")
    args = parser.parse_args()
    torch.set_num_threads(1)
    cfg = load_config(None, args.set, base="attn")
    space, num_actions = env_spaces(cfg.env.id, cfg.env.kwargs)
    net = build_network(cfg, space, num_actions).eval()
    if args.weights:
        from safetensors.torch import load_file

        net.load_state_dict(network_weights(load_file(args.weights)))
    obs, act, rew, nxt = transitions(args.episodes)
    with torch.no_grad():
        here, there = net.packed(obs), net.packed(nxt)
    prior = torch.cat([here.gather(1, act), here.gather(1, act + num_actions)], dim=1)
    never = torch.zeros(len(rew), dtype=torch.bool)
    algo = cfg.algo
    post = adfq_rho_update(
        prior, there, rew, algo.gamma, never, algo.noise_var, var_floor=algo.var_floor
    )
    td = rew + algo.gamma * there[:, :num_actions].max(dim=1).values - prior[:, 0]
    step = (post[:, 0] - prior[:, 0]) / td
    table = Table(
        title=f"ADFQ mean step, noise_var {algo.noise_var:g}, var_floor {algo.var_floor:g}"
    )
    for column in ("TD error", "transitions", "step fraction (median)", "IQR", "|TD| median"):
        table.add_column(column, justify="right")
    for name, mask in (("< 0 (over-estimate)", td < -1e-3), ("> 0", td > 1e-3)):
        s = step[mask]
        table.add_row(
            name,
            str(int(mask.sum())),
            f"{s.median():.3f}",
            f"{s.quantile(0.25):.3f}-{s.quantile(0.75):.3f}",
            f"{td[mask].abs().median():.2f}",
        )
    Console().print(table)


if __name__ == "__main__":
    main()
