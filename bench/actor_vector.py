"""Benchmark: env steps/s of one actor whose envs are a plain list, a SyncVectorEnv or an
AsyncVectorEnv (``env.vector``), with 1, 4 and 8 envs, on CartPole and the tracking env.

Each mode runs the same work per step: the network's forward pass and the behaviour policy on
all envs, a step of every env (resets included) and a TensorDict of transitions every
``actor.transitions_per_message``. The plain list is the loop the actor used before vector envs,
written out here; sync and async are ``ActorCore.step``. The three modes of one cell take turns
in short rounds, so a change in the machine's load falls on all of them alike; the table gives
wall-clock steps/s and each vector mode's ratio to the plain list. The async workers start
before the clock does.

Usage: ``.venv/bin/python bench/actor_vector.py [--seconds 2.4] [--rounds 4]``
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch

from adfq.batches import transition_rows
from adfq.config import RunConfig, derive_seed, load_config
from envs import env_factory
from services.actor.core import ActorCore

ENVS = (("CartPole", "cartpole", "adfq/CartPole-v0"), ("tracking", "tracking", None))
SIZES = (1, 4, 8)
MODES = ("plain", "sync", "async")


class PlainList:
    """The actor's loop over a list of envs, one ``env.step`` after another (the baseline)."""

    def __init__(self, cfg: RunConfig) -> None:
        self.actor = ActorCore(cfg, 0, incarnation=0)  # its network and policy, not its envs
        factory = env_factory(cfg.env.id, cfg.env.kwargs)
        self.envs = [factory() for _ in range(cfg.env.num_envs)]
        self.obs = [
            env.reset(seed=derive_seed(cfg.seed, "env", 0, i))[0] for i, env in enumerate(self.envs)
        ]
        self.per_message = cfg.actor.transitions_per_message
        self.pending: list[tuple] = []

    def step(self) -> None:
        """Act once in every env; a TensorDict of the transitions once enough are kept."""
        obs = np.stack(self.obs).astype(np.float32)
        with torch.no_grad():
            actions = self.actor.policy(self.actor.net(torch.from_numpy(obs)), 0).tolist()
        next_obs, rewards, terms, truncs = [], [], [], []
        for i, env in enumerate(self.envs):
            o, r, term, trunc, _ = env.step(actions[i])
            next_obs.append(o)
            rewards.append(float(r))
            terms.append(bool(term))
            truncs.append(bool(trunc))
            self.obs[i] = env.reset()[0] if term or trunc else o
        next_stack = np.stack(next_obs).astype(np.float32)
        self.pending.append((obs, actions, rewards, next_stack, terms, truncs))
        if len(self.pending) * len(self.envs) >= self.per_message:
            self.flush()

    def flush(self) -> None:
        """The kept steps as one TensorDict [N], as ``ActorCore.flush`` makes it."""
        obs, actions, rewards, next_obs, terms, truncs = zip(*self.pending, strict=True)
        flat = [[x for step in col for x in step] for col in (actions, rewards, terms, truncs)]
        transition_rows(
            torch.from_numpy(np.concatenate(obs)),
            torch.tensor(flat[0]),
            torch.tensor(flat[1], dtype=torch.float32),
            torch.from_numpy(np.concatenate(next_obs)),
            torch.tensor(flat[2]),
            torch.tensor(flat[3]),
            torch.full((len(flat[0]),), -1, dtype=torch.int64),
        )
        self.pending = []

    def close(self) -> None:
        """Close the envs."""
        self.actor.close()
        for env in self.envs:
            env.close()


def build(mode: str, cfg: RunConfig) -> PlainList | ActorCore:
    """The plain list, or an actor whose envs are a vector env of kind ``mode``."""
    if mode == "plain":
        return PlainList(cfg)
    return ActorCore(cfg.model_copy(update={"env": cfg.env.model_copy(update={"vector": mode})}))


def timed(runner, seconds: float) -> tuple[int, float]:
    """(env steps, wall seconds) of stepping ``runner`` for about ``seconds``."""
    n = len(runner.envs) if isinstance(runner, PlainList) else runner.num_envs
    steps, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(10):
            runner.step()
        steps += 10 * n
    return steps, time.perf_counter() - t0


def cell(cfg: RunConfig, seconds: float, rounds: int) -> dict[str, float]:
    """Steps/s of each mode on one config, the modes taking turns in ``rounds`` rounds."""
    runners = {mode: build(mode, cfg) for mode in MODES}
    for runner in runners.values():
        timed(runner, 0.05)  # warm-up: first forward pass, async workers' first steps
    totals = {mode: [0, 0.0] for mode in MODES}
    for _ in range(rounds):
        for mode, runner in runners.items():
            steps, wall = timed(runner, seconds / rounds)
            totals[mode][0] += steps
            totals[mode][1] += wall
    for runner in runners.values():
        runner.close()
    return {mode: steps / wall for mode, (steps, wall) in totals.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=2.4, help="timed seconds per mode")
    parser.add_argument("--rounds", type=int, default=4, help="turns the modes take per cell")
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"cores {os.cpu_count()}, load average {os.getloadavg()[0]:.1f} at start")
    rows = []
    for name, preset, env_id in ENVS:
        for n in SIZES:
            extra = [f"env.num_envs={n}"] + ([f"env.id={env_id}"] if env_id else [])
            cfg = load_config(None, extra, base=preset)
            rate = cell(cfg, args.seconds, args.rounds)
            rows.append((f"{name} ({cfg.env.id})", n, rate))
            print(f"  {name} x{n}: " + ", ".join(f"{m} {rate[m]:.0f}" for m in MODES), flush=True)
    print()
    print(
        "| env | envs | plain list steps/s | sync steps/s | async steps/s | sync / plain "
        "| async / plain |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|")
    for name, n, rate in rows:
        plain = rate["plain"]
        print(
            f"| {name} | {n} | {plain:.0f} | {rate['sync']:.0f} | {rate['async']:.0f} "
            f"| {rate['sync'] / plain:.2f} | {rate['async'] / plain:.2f} |"
        )
    print(f"load average {os.getloadavg()[0]:.1f} at the end")


if __name__ == "__main__":
    main()
