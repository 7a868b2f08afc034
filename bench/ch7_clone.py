"""Probe: does the ATTN observation hold what navigation needs? Clone the search planner.

Chapter 7's agent must find an occluded target 15-20 m away. If a network that imitates the
search planner's actions from the same observations (supervised, a few thousand planner steps
on the training distribution of ``adfq/ATTN-v0``) navigates, the observation suffices and what
fails is reinforcement learning finding the behaviour; if the clone cannot navigate either, the
observation is the suspect. The clone is the ATTN network of the ``attn`` preset with a Q head
(``algo.kind=dqn``), trained with cross-entropy on the planner's actions, and evaluated like a
trained model: epsilon-greedy (0.05) on its outputs, on the chapter-7 navigation, discovery and
in-sight (q = 0.02) sets; the planner plays the same episodes for reference.

Run: ``deploy/venv-run python bench/ch7_clone.py [--episodes 60] [--budget 0.2] [--epochs 30]
[--eval-episodes 10] [--base-seed 3] [--set net.conv_padding=same ...]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from _ch7_play import ch7_sets, play
from rich.console import Console

from adfq.config import load_config
from adfq.nets import build_network
from adfq.policies import NetworkPolicy
from envs import env_factory
from envs.tracking.planner import SearchPlanner


def collect(episodes: int, budget: float, env_kwargs: dict) -> tuple[torch.Tensor, torch.Tensor]:
    """(observations [N, D], planner actions [N]) of ``episodes`` training-distribution episodes."""
    env = env_factory("adfq/ATTN-v0", env_kwargs)()
    planner = SearchPlanner(time_budget=budget)
    obs_list, actions = [], []
    for episode in range(episodes):
        obs, _ = env.reset(seed=50_000 + episode)
        planner.reset(env)
        done = False
        while not done:
            action = planner.act(obs)
            obs_list.append(np.asarray(obs, dtype=np.float32))
            actions.append(action)
            obs, _, terminated, truncated, _ = env.step(action)
            done = terminated or truncated
    env.close()
    return torch.as_tensor(np.stack(obs_list)), torch.as_tensor(np.array(actions))


def fit(cfg, obs: torch.Tensor, actions: torch.Tensor, epochs: int, console: Console):
    """The ATTN network trained to predict the planner's action (90 % train / 10 % held out)."""
    from envs import env_spaces

    space, num_actions = env_spaces(cfg.env.id, cfg.env.kwargs)
    torch.manual_seed(cfg.seed)
    net = build_network(cfg, space, num_actions)
    optimizer = torch.optim.Adam(net.parameters(), cfg.learner.lr)
    order = np.random.default_rng(cfg.seed).permutation(len(obs))
    held, train = order[: len(obs) // 10], order[len(obs) // 10 :]
    for epoch in range(epochs):
        np.random.default_rng(epoch).shuffle(train)
        for start in range(0, len(train), 64):
            rows = train[start : start + 64]
            loss = torch.nn.functional.cross_entropy(net(obs[rows]), actions[rows])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        if epoch == epochs - 1 or epoch % 10 == 0:
            with torch.no_grad():
                acc = [
                    (net(obs[r]).argmax(1) == actions[r]).float().mean().item()
                    for r in (train[:2000], held)
                ]
            console.print(f"epoch {epoch}: accuracy train {acc[0]:.2f}, held out {acc[1]:.2f}")
    return net.eval().requires_grad_(False)


def main() -> None:
    """Collect, fit, evaluate the clone and the planner, print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=60, help="planner episodes to clone")
    parser.add_argument("--budget", type=float, default=0.2, help="planner seconds per plan")
    parser.add_argument("--epochs", type=int, default=30)
    parser.add_argument("--eval-episodes", type=int, default=10, help="episodes per set")
    parser.add_argument("--base-seed", type=int, default=3, help="protocol_sets(base_seed)")
    parser.add_argument("--set", action="append", default=[], help="config override")
    args = parser.parse_args()
    torch.set_num_threads(1)
    console = Console()
    cfg = load_config(None, ["algo.kind=dqn", "algo.policy=egreedy", *args.set], base="attn")
    start = time.perf_counter()
    obs, actions = collect(args.episodes, args.budget, cfg.env.kwargs)
    console.print(f"collected {len(obs)} planner steps in {time.perf_counter() - start:.0f} s")
    net = fit(cfg, obs, actions, args.epochs, console)
    planner = SearchPlanner(time_budget=args.budget)
    methods = {"clone": NetworkPolicy(net, 0.05, 0), "planner": planner}
    sets = ch7_sets(args.eval_episodes, args.base_seed)
    play(methods, sets, f"planner clone, {args.eval_episodes} episodes per set", console)


if __name__ == "__main__":
    main()
