"""Diagnostic: the value each ADFQ target leads to, against Q-learning's, per transition.

For a transition (s, a, r, s') with the network's beliefs at s and s', the deep ADFQ update
moves mu(s, a) toward the posterior mean mu*(mu); repeated, it settles where mu*(mu) = mu.
That fixed point minus Q-learning's target r + gamma max_b mu(s', b) is the update's bias per
step, delta: a value function fed these targets sits about delta / (1 - gamma) above
Q-learning's. The max of independent Gaussian beliefs has a mean above the max of their
means, most when the next-state means are tied, so delta is largest where no action matters,
which in chapter 7 is where the target is lost. The table splits transitions by whether the
target is in sight at s' and by the gap between the two best next-state means.

Plays ``episodes`` episodes of the run's env with the checkpoint's greedy policy on mu
(epsilon ``--eps`` random), then finds each fixed point by bisection with the run's
``algo.noise_var``, ``algo.var_floor`` and ``algo.noise_in_competitors`` (or ``--set``
overrides) and also with next-state variances at the floor, which isolates the part of delta
the network's variances carry. It also prints the median fraction of the TD error one update
moves the mean, for negative and positive TD errors.

Run: ``deploy/venv-run python bench/ch7_target_bias.py --run-dir runs/X [--checkpoint best]
[--episodes 10] [--set algo.noise_var=0.01 ...]``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from rich.console import Console
from rich.table import Table
from safetensors.torch import load_file

from adfq.config import load_config
from adfq.core import adfq_update
from adfq.nets import build_network
from adfq.policies import network_weights
from envs import env_factory, env_spaces

BISECT_STEPS = 60


def play(cfg, net: torch.nn.Module, episodes: int, eps: float, seed: int) -> dict[str, np.ndarray]:
    """Transitions of epsilon-greedy episodes: obs, action, reward, next obs, terminal, seen'."""
    env = env_factory(cfg.env.id, cfg.env.kwargs)()
    rng = np.random.default_rng(seed)
    rows: dict[str, list] = {k: [] for k in ("obs", "act", "rew", "nxt", "term", "seen")}
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed * 1000 + episode)
        done = False
        while not done:
            if rng.random() < eps:
                action = int(rng.integers(env.action_space.n))
            else:
                with torch.no_grad():
                    packed = net.packed(torch.as_tensor(obs)[None])
                action = int(packed[0, : env.action_space.n].argmax())
            nxt, reward, terminated, truncated, info = env.step(action)
            for key, value in zip(
                rows,
                (obs, action, reward, nxt, terminated, bool(np.any(info["observed"]))),
                strict=True,
            ):
                rows[key].append(value)
            obs, done = nxt, terminated or truncated
    env.close()
    return {k: np.array(v) for k, v in rows.items()}


def fixed_points(
    prior_var: torch.Tensor,
    next_means: torch.Tensor,
    next_vars: torch.Tensor,
    reward: torch.Tensor,
    terminal: torch.Tensor,
    gamma: float,
    noise_var: float,
    var_floor: float,
    noise_in_competitors: bool,
) -> torch.Tensor:
    """[B] the mean m with mu*(m) = m for each transition, by bisection (mu* - m decreases in m)."""
    greedy = reward + gamma * next_means.max(dim=1).values * (~terminal)
    low, high = greedy - 1e4, greedy + 1e4
    for _ in range(BISECT_STEPS):
        mid = (low + high) / 2
        post, _ = adfq_update(
            mid, prior_var, next_means, next_vars, reward, gamma, terminal, noise_var,
            var_floor=var_floor, noise_in_competitors=noise_in_competitors,
        )  # fmt: skip
        above = post > mid
        low, high = torch.where(above, mid, low), torch.where(above, high, mid)
    return (low + high) / 2


def main() -> None:
    """Play, solve and print the bias table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run-dir", type=Path, required=True)
    parser.add_argument("--checkpoint", choices=("best", "latest"), default="best")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--eps", type=float, default=0.2)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--set", action="append", default=[], help="config override")
    args = parser.parse_args()
    torch.set_num_threads(1)
    cfg = load_config(args.run_dir / "config.toml", args.set)
    name = "best.safetensors" if args.checkpoint == "best" else "learner.safetensors"
    space, num_actions = env_spaces(cfg.env.id, cfg.env.kwargs)
    net = build_network(cfg, space, num_actions).eval()
    net.load_state_dict(network_weights(load_file(str(args.run_dir / "checkpoints" / name))))
    data = play(cfg, net, args.episodes, args.eps, args.seed)
    with torch.no_grad():
        here = net.packed(torch.as_tensor(data["obs"])).double()
        there = net.packed(torch.as_tensor(data["nxt"])).double()
    act = torch.as_tensor(data["act"])[:, None]
    mu = here.gather(1, act)[:, 0]
    var = torch.exp(-2 * here.gather(1, act + num_actions)[:, 0])
    means, nvars = there[:, :num_actions], torch.exp(-2 * there[:, num_actions:])
    reward = torch.as_tensor(data["rew"], dtype=torch.float64)
    terminal = torch.as_tensor(data["term"], dtype=torch.bool)
    algo = cfg.algo
    greedy = reward + algo.gamma * means.max(dim=1).values * (~terminal)
    solve = dict(
        reward=reward, terminal=terminal, gamma=algo.gamma, noise_var=algo.noise_var,
        var_floor=algo.var_floor, noise_in_competitors=algo.noise_in_competitors,
    )  # fmt: skip
    delta = fixed_points(var, means, nvars, **solve) - greedy
    post, _ = adfq_update(mu, var, means, nvars, **solve)
    step = (post - mu) / (greedy - mu)
    floored = torch.full_like(nvars, algo.var_floor)
    delta_floor = fixed_points(var, means, floored, **solve) - greedy
    top2 = means.topk(2, dim=1).values
    gap = top2[:, 0] - top2[:, 1]
    seen = torch.as_tensor(data["seen"], dtype=torch.bool)
    table = Table(
        title=(
            f"{args.run_dir} ({args.checkpoint}): ADFQ fixed point - Q-learning target, "
            f"noise_var {algo.noise_var:g}, var_floor {algo.var_floor:g}, "
            f"noise_in_competitors {algo.noise_in_competitors}, "
            f"{len(reward)} transitions"
        )
    )
    columns = (
        "transitions", "share", "gap top-2 mu'", "sigma' (median)", "sigma (median)",
        "step, TD < 0", "step, TD > 0", "delta", "delta, sigma' at floor",
        "delta / (1 - gamma)", "mu (mean)",
    )  # fmt: skip
    table.add_column("s'")
    for column in columns:
        table.add_column(column, justify="right")
    sigma_next = nvars.sqrt().median(dim=1).values
    for label, mask in (
        ("target in sight", seen),
        ("target lost", ~seen),
        ("gap < 0.5", gap < 0.5),
        ("gap >= 0.5", gap >= 0.5),
        ("all", torch.ones_like(seen)),
    ):
        if not mask.any():
            continue
        table.add_row(
            label,
            str(int(mask.sum())),
            f"{float(mask.double().mean()):.2f}",
            f"{float(gap[mask].median()):.2f}",
            f"{float(sigma_next[mask].median()):.3f}",
            f"{float(var[mask].sqrt().median()):.3f}",
            f"{float(step[mask & (greedy < mu)].median()):.2f}",
            f"{float(step[mask & (greedy > mu)].median()):.2f}",
            f"{float(delta[mask].mean()):+.3f}",
            f"{float(delta_floor[mask].mean()):+.3f}",
            f"{float(delta[mask].mean()) / (1 - algo.gamma):+.0f}",
            f"{float(mu[mask].mean()):+.1f}",
        )
    Console().print(table)


if __name__ == "__main__":
    main()
