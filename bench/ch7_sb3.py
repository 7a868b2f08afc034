"""Probe: does a well-tested outside DQN learn chapter 7's navigation on our ATTN env?

Our ADFQ and our Double DQN control both keep a target in sight and find an occluded one about
as often as a random policy. If Stable-Baselines3's DQN (an independent learner, replay and
network, on the same env and the author's tracking-script settings: lr 1e-3, replay 5 000,
batch 32, warm-up 500, a target copy every 500 updates, epsilon 1 -> 0.02 over 10 %, gamma
0.99, gradient-norm clip 10) navigates, our learning stack is the suspect; if it does not
either, the task as our env poses it is (obstacles, training starts, reward). Its network is
an MLP over the flat observation (SB3's, not ours). The final weights play the chapter-7 sets
like ``bench/ch7_clone.py``: epsilon 0.05 on the Q-values.

Run: ``deploy/venv-run python bench/ch7_sb3.py [--steps 30000] [--seed 0] [--hidden 512,512,512]
[--eval-episodes 10] [--base-seed 3] [--out F.json]``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch
from _ch7_play import ch7_sets, play
from rich.console import Console
from stable_baselines3 import DQN

from adfq.config import load_config
from adfq.policies import NetworkPolicy
from envs import env_factory


class QValues(torch.nn.Module):
    """SB3's Q network as a module ``obs [B, D] -> Q [B, A]`` for ``NetworkPolicy``."""

    def __init__(self, model: DQN) -> None:
        super().__init__()
        self.q_net = model.q_net

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.q_net(obs)


def main() -> None:
    """Train SB3 DQN on the attn preset's env, evaluate the final weights, print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=30_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--hidden", default="512,512,512", help="MLP widths")
    parser.add_argument("--eval-episodes", type=int, default=10, help="episodes per set")
    parser.add_argument("--base-seed", type=int, default=3, help="protocol_sets(base_seed)")
    parser.add_argument("--out", type=Path, help="write the summary rows as JSON here")
    args = parser.parse_args()
    torch.set_num_threads(1)
    console = Console()
    cfg = load_config(None, [f"seed={args.seed}"], base="attn")
    env = env_factory(cfg.env.id, cfg.env.kwargs)()
    model = DQN(
        "MlpPolicy",
        env,
        learning_rate=1e-3,
        buffer_size=5_000,
        learning_starts=500,
        batch_size=32,
        gamma=0.99,
        train_freq=1,
        gradient_steps=1,
        target_update_interval=500,
        exploration_fraction=0.1,
        exploration_initial_eps=1.0,
        exploration_final_eps=0.02,
        max_grad_norm=10,
        policy_kwargs={"net_arch": [int(w) for w in args.hidden.split(",")]},
        seed=args.seed,
        device="cpu",
    )
    start = time.perf_counter()
    model.learn(total_timesteps=args.steps)
    console.print(f"trained {args.steps} steps in {time.perf_counter() - start:.0f} s")
    net = QValues(model).eval()
    title = f"SB3 DQN, MLP {args.hidden}, {args.steps} steps, seed {args.seed}"
    sets = ch7_sets(args.eval_episodes, args.base_seed)
    play(
        {"sb3-dqn": NetworkPolicy(net, 0.05, 0)},
        sets,
        title,
        console,
        args.out,
        args,
        env_kwargs=cfg.env.kwargs,
    )


if __name__ == "__main__":
    main()
