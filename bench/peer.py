"""Benchmark: env steps/s of the inline trainer against Stable-Baselines3's DQN on one config.

The config, the same for all three: CartPole (`adfq/CartPole-v0`), batch 32, one learner update
per env step (SB3: train_freq 1, gradient_steps 1) after 1 000 learning-start steps, replay
50 000, Adam lr 1e-3, one hidden layer of 64, target copy every 500 updates, gradient norm
clipped at 10, epsilon 1 -> 0.02 over the first 10 % of the steps, one torch thread, CPU, seed
0, no evaluation. Runs, interleaved round by round so that load on a shared machine hits all
alike: SB3 `DQN("MlpPolicy")`, our inline trainer with DQN, our inline trainer with Deep
ADFQ. Each run is timed around `learn` / `train` (model construction left out for SB3; ours
includes building its cores, a fraction of a second), by wall clock and by the thread's CPU
time. Prints env steps/s and the ratio to SB3 of the same round (median over rounds) as a rich
table; the learner-speed targets: inline DQN >= 2 x SB3, inline ADFQ >= 1.5 x SB3.
Run: `deploy/venv-run python bench/peer.py [--steps N] [--rounds R]`.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import torch
from rich.console import Console
from rich.table import Table

from adfq.config import RunConfig, load_config
from services.actor.core import make_env_factory
from services.runners.inline import train

ENV_ID = "adfq/CartPole-v0"
LEARNING_STARTS = 1000
TARGETS = {"inline DQN": 2.0, "inline ADFQ": 1.5}


def _config(kind: str, steps: int) -> RunConfig:
    """The cartpole preset on the deterministic CartPole, evaluation off."""
    return load_config(
        None,
        [
            f"algo.kind={kind}",
            f"env.id={ENV_ID}",
            f"learner.total_steps={steps}",
            f"learner.learning_starts={LEARNING_STARTS}",
            "learner.target_update_every=500",
            "learner.grad_clip=10",
            "algo.eps_fraction=0.1",
            f"evaluator.every_steps={10 * steps}",
            "seed=0",
        ],
        base="cartpole",
    )


def _sb3(steps: int) -> Callable[[], None]:
    """An SB3 DQN on the same settings, ready to `learn(steps)`."""
    from stable_baselines3 import DQN

    cfg = _config("dqn", steps)
    model = DQN(
        "MlpPolicy",
        make_env_factory(cfg.env)(),
        learning_rate=cfg.learner.lr,
        buffer_size=cfg.replay.capacity,
        learning_starts=LEARNING_STARTS,
        batch_size=cfg.learner.batch_size,
        gamma=cfg.algo.gamma,
        train_freq=1,
        gradient_steps=1,
        target_update_interval=cfg.learner.target_update_every,
        exploration_fraction=cfg.algo.eps_fraction,
        exploration_initial_eps=cfg.algo.eps_start,
        exploration_final_eps=cfg.algo.eps_end,
        max_grad_norm=cfg.learner.grad_clip,
        policy_kwargs={"net_arch": list(cfg.net.hidden)},
        device="cpu",
        seed=cfg.seed,
        verbose=0,
    )
    return lambda: model.learn(total_timesteps=steps)


def _inline(kind: str, steps: int) -> Callable[[], None]:
    """Our inline trainer on the same settings."""
    cfg = _config(kind, steps)

    def run() -> None:
        history = train(cfg, progress=False)
        if history.env_steps != steps or history.updates != steps - LEARNING_STARTS:
            raise SystemExit(f"inline {kind}: {history.env_steps} steps, {history.updates} updates")

    return run


def _timed(run: Callable[[], None], steps: int) -> tuple[float, float]:
    """(env steps per wall second, per CPU second of this thread)."""
    wall, cpu = time.perf_counter(), time.thread_time()
    run()
    return steps / (time.perf_counter() - wall), steps / (time.thread_time() - cpu)


def main() -> None:
    """Parse options, run the rounds, print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000, help="env steps per run")
    parser.add_argument("--rounds", type=int, default=1, help="interleaved rounds")
    args = parser.parse_args()
    if args.steps <= LEARNING_STARTS:
        raise SystemExit(f"--steps: must be > {LEARNING_STARTS} (got {args.steps})")
    torch.set_num_threads(1)
    makers: dict[str, Callable[[], Callable[[], None]]] = {
        "SB3 DQN": lambda: _sb3(args.steps),
        "inline DQN": lambda: _inline("dqn", args.steps),
        "inline ADFQ": lambda: _inline("adfq", args.steps),
    }
    rates: dict[str, list[tuple[float, float]]] = {name: [] for name in makers}
    console = Console(width=120)
    for round_ in range(args.rounds):
        for name, make in makers.items():
            rates[name].append(_timed(make(), args.steps))
            wall, cpu = rates[name][-1]
            console.print(f"round {round_ + 1}: {name}: {wall:,.0f} steps/s ({cpu:,.0f} per CPU s)")

    table = Table(
        title=f"CartPole, batch 32, 1 update/step, {args.steps:,} steps, 1 thread, "
        f"{args.rounds} interleaved round(s)"
    )
    for col in ("run", "env steps/s (wall)", "x SB3 (wall)", "steps/CPU s", "x SB3 (CPU)"):
        table.add_column(col, justify="right")
    table.add_column("target", justify="right")
    base = rates["SB3 DQN"]
    for name, runs in rates.items():
        ratio_wall = statistics.median(r[0] / b[0] for r, b in zip(runs, base, strict=True))
        ratio_cpu = statistics.median(r[1] / b[1] for r, b in zip(runs, base, strict=True))
        target = TARGETS.get(name)
        verdict = (
            "-"
            if target is None
            else f">= {target:.1f} {'ok' if ratio_wall >= target else 'MISSED'}"
        )
        table.add_row(
            name,
            f"{statistics.median(r[0] for r in runs):,.0f}",
            f"{ratio_wall:.2f}",
            f"{statistics.median(r[1] for r in runs):,.0f}",
            f"{ratio_cpu:.2f}",
            verdict,
        )
    console.print(table)


if __name__ == "__main__":
    main()
