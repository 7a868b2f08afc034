"""Benchmark: time of one learner update (forward, target computation, backward, clipping, Adam
step, target sync) for Deep ADFQ against DQN and Double DQN at the same network and batch, on
the eager path and on the fast path (``learner.compile``), next to the same network's plain
training step (eager forward + backward + fused Adam on the batch, no target side).

The thesis notes that the ADFQ update costs O(|A|^2) per sample (every next action b is a
mixture component whose weight involves all other actions, Eq 4.20-4.22) against O(|A|) for the
max of Q-learning; this shows what that means inside a whole learner step, next to the cost of
the ADFQ posterior alone. Networks: the CartPole MLP (4 -> 64 -> 2 actions), the chapter-6
tracking MLP (8 -> 3 x 128 -> 12 actions), the ATTN network (25x25x5 map + 8 features,
2 convs + 3 x 512 -> 12 actions).

Printed, all measured side by side in this one process (round-robin over every variant, in a
new random order each round; on the CPU the time is the CPU time of the calling thread, which a
shared machine's other processes do not inflate; on CUDA the wall time to a synchronise): the
milliseconds of each variant; the ratios ADFQ / plain step (target for ATTN: <= 0.6), ADFQ /
DQN and ADFQ / Double DQN (target: <= 1.15), fast / eager per algorithm (medians of the
per-round ratios); the compile warm-up of each fast learner (its first update: up to a minute
or more the first time, seconds once inductor's on-disk cache holds the graphs); then the ADFQ
posterior alone against the Q-learning max over |A|.

With ``--breakdown`` (CPU, one thread), also where each eager update's time goes: inside
torch's operators or outside them (Python, numpy, the numba posterior), and how many operators
an update runs.

Run: ``.venv/bin/python bench/learner_step.py [--repeats 200] [--threads 1] [--batches 32]
[--no-fast] [--device cuda] [--breakdown]``.
"""

from __future__ import annotations

import argparse
import copy
import random
import statistics
import sys
import time
from collections.abc import Callable
from functools import partial

import gymnasium as gym
import torch

from adfq.config import load_config
from adfq.core import adfq_update, fast_adfq_update
from adfq.losses import packed_beliefs
from services.learner.core import LearnerCore

NETWORKS = {
    "cartpole mlp 64, |A|=2": (4, 2, ["net.body=mlp", "net.hidden=[64]"]),
    "tracking mlp 3x128, |A|=12": (8, 12, ["net.body=mlp", "net.hidden=[128,128,128]"]),
    "ATTN, |A|=12": (5 * 25 * 25 + 8, 12, ["net.body=attn", "net.hidden=[512,512,512]"]),
}
KINDS = ["adfq", "dqn", "double_dqn"]
LABELS = {"adfq": "ADFQ", "dqn": "DQN", "double_dqn": "DDQN"}


def _batch(obs_dim: int, num_actions: int, batch: int, g: torch.Generator) -> dict:
    return {
        "observation": torch.randn(batch, obs_dim, generator=g),
        "action": torch.randint(0, num_actions, (batch,), generator=g),
        "reward": torch.randn(batch, generator=g),
        "next_observation": torch.randn(batch, obs_dim, generator=g),
        "terminated": torch.rand(batch, generator=g) < 0.05,
        "truncated": torch.zeros(batch, dtype=torch.bool),
        "priority_weight": torch.ones(batch),
    }


class _Clock:
    """Seconds of one call: with one CPU thread, the CPU time of this thread (which other
    processes on a shared machine do not inflate); with several threads (their work is not on
    this one) or on CUDA (up to a synchronise), the wall time."""

    def __init__(self, device: torch.device, threads: int) -> None:
        self.cuda = device.type == "cuda"
        self.now = time.thread_time if not self.cuda and threads == 1 else time.perf_counter
        self.label = "CPU time of this thread" if self.now is time.thread_time else "wall time"

    def __call__(self, fn: Callable[[], object]) -> float:
        t0 = self.now()
        fn()
        if self.cuda:
            torch.cuda.synchronize()
        return self.now() - t0


def _samples(
    fns: dict[str, Callable[[], object]], repeats: int, clock: _Clock, warmup: int = 20
) -> dict[str, list[float]]:
    """Seconds of each callable per round, timed round-robin in a new order each round so
    that load changes on a shared machine hit every variant alike."""
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    order = list(fns)
    rng = random.Random(0)
    samples: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeats):
        rng.shuffle(order)
        for key in order:
            samples[key].append(clock(fns[key]))
    return samples


def _ms(samples: list[float]) -> float:
    return 1e3 * statistics.median(samples)


def _ratio(num: list[float], den: list[float]) -> float:
    """Median of the per-round ratios (steadier than a ratio of medians under load)."""
    return statistics.median(a / b for a, b in zip(num, den, strict=True))


def _plain_step(core: LearnerCore, batch: dict) -> Callable[[], None]:
    """The plain training step of a copy of the learner's network on the batch's
    observations: eager forward, the mean square of its output, backward, fused Adam."""
    net = copy.deepcopy(core.net)
    params = [p for p in net.parameters() if p.requires_grad]
    optimizer = torch.optim.Adam(params, lr=core.cfg.learner.lr, fused=True)
    obs, device = batch["observation"], core.device

    def step() -> None:
        for p in params:
            p.grad = None
        packed_beliefs(net, obs.to(device)).square().mean().backward()
        optimizer.step()

    return step


def _updates(args: argparse.Namespace, clock: _Clock) -> None:
    """Time every variant per network and batch size, then print the three tables."""
    variants = ["eager", "fast"] if args.fast else ["eager"]
    rows, warmups = [], []
    for name, (obs_dim, num_actions, overrides) in NETWORKS.items():
        space = gym.spaces.Box(-1.0, 1.0, (obs_dim,))
        for batch_size in args.batches:
            batch = _batch(obs_dim, num_actions, batch_size, torch.Generator().manual_seed(0))
            fns: dict[str, Callable[[], object]] = {}
            for kind in KINDS:
                for variant in variants:
                    settings = [f"algo.kind={kind}", *overrides, f"learner.device={args.device}"]
                    if variant == "fast":
                        settings.append("learner.compile=true")
                    core = LearnerCore(load_config(None, settings), space, num_actions)
                    if variant == "fast":
                        t0 = time.perf_counter()
                        core.update(batch)
                        warmups.append((name, batch_size, kind, time.perf_counter() - t0))
                    fns[f"{kind} {variant}"] = partial(core.update, batch)
                    if kind == "adfq" and variant == "eager":
                        fns["plain"] = _plain_step(core, batch)
            rows.append((name, batch_size, _samples(fns, args.repeats, clock)))
            print(f"  measured {name}, B {batch_size}", file=sys.stderr, flush=True)

    cols = "/".join(variants)
    width = 8 * len(variants) - 1
    algos = "   ".join(f"{LABELS[k] + ' ' + cols:>{width}}" for k in KINDS)
    print(f"\n{'ms per update (' + cols + ')':30} {'B':>3} {'plain':>7}   {algos}")
    for name, batch_size, s in rows:
        cells = "   ".join(" ".join(f"{_ms(s[f'{k} {v}']):7.3f}" for v in variants) for k in KINDS)
        print(f"{name:30} {batch_size:>3} {_ms(s['plain']):7.3f}   {cells}")

    def ratios(s: dict[str, list[float]], num: str, den: str) -> str:
        return " ".join(
            f"{_ratio(s[f'{num} {v}'], s[den] if den == 'plain' else s[f'{den} {v}']):5.2f}"
            for v in variants
        )

    width = 6 * len(variants) - 1
    heads = "   ".join(f"{h:>{width}}" for h in ("ADFQ/plain", "ADFQ/DQN", "ADFQ/DDQN"))
    fast_col = "   fast/eager ADFQ DQN DDQN" if args.fast else ""
    print(f"\n{'ratios (' + cols + ')':30} {'B':>3}   {heads}{fast_col}")
    for name, batch_size, s in rows:
        line = (
            f"{name:30} {batch_size:>3}   {ratios(s, 'adfq', 'plain')}   "
            f"{ratios(s, 'adfq', 'dqn')}   {ratios(s, 'adfq', 'double_dqn')}"
        )
        if args.fast:
            line += "   " + " ".join(
                f"{_ratio(s[f'{k} fast'], s[f'{k} eager']):5.2f}" for k in KINDS
            )
        print(line)
    print("targets: ATTN ADFQ/plain <= 0.6; ADFQ/DQN <= 1.15 on every network")
    if warmups:
        print("\ncompile warm-up (the fast learner's first update), s")
        for name, batch_size, kind, seconds in warmups:
            print(f"{name:30} {batch_size:>3} {LABELS[kind]:>5} {seconds:7.1f}")


def _posterior(args: argparse.Namespace, clock: _Clock) -> None:
    print("\nADFQ posterior alone vs the Q-learning max, batch 32 (|A| sweep)")
    print(f"{'|A|':>4} {'adfq_update ms':>15} {'fast_adfq ms':>13} {'max ms':>8} {'adfq/max':>9}")
    for num_actions in (2, 4, 9, 12, 18, 36, 72):
        x = (
            torch.randn(32),
            torch.rand(32) + 0.1,
            torch.randn(32, num_actions),
            torch.rand(32, num_actions) + 0.1,
            torch.randn(32),
            0.99,
            torch.zeros(32, dtype=torch.bool),
        )
        t = _samples(
            {
                "adfq": partial(adfq_update, *x),
                "fast": partial(fast_adfq_update, *x),
                "max": partial(torch.amax, x[2], 1),
            },
            args.repeats,
            clock,
        )
        print(
            f"{num_actions:>4} {_ms(t['adfq']):15.3f} {_ms(t['fast']):13.3f} "
            f"{_ms(t['max']):8.4f} {_ratio(t['adfq'], t['max']):9.0f}"
        )


def _breakdown(args: argparse.Namespace) -> None:
    """Where each eager update's time goes: inside torch's operators (their self time under
    ``torch.profiler``, backward included) and outside them (Python, the TensorDict, numpy and
    the numba posterior), with the operators per update. Wall time, as the profiler measures:
    run it on a quiet machine; the profiler's own cost per operator is in both columns."""
    from torch.profiler import ProfilerActivity, profile

    rounds = max(20, args.repeats // 2)
    print(f"\nwhere an eager update's wall time goes (torch.profiler, {rounds} updates each)")
    print(f"{'network':30} {'algo':>5} {'ms':>7} {'in ops':>7} {'outside':>8} {'ops':>5}")
    for name, (obs_dim, num_actions, overrides) in NETWORKS.items():
        space = gym.spaces.Box(-1.0, 1.0, (obs_dim,))
        batch = _batch(obs_dim, num_actions, 32, torch.Generator().manual_seed(0))
        for kind in KINDS:
            cfg = load_config(None, [f"algo.kind={kind}", *overrides])
            core = LearnerCore(cfg, space, num_actions)
            for _ in range(10):
                core.update(batch)
            with profile(activities=[ProfilerActivity.CPU]) as prof:
                t0 = time.perf_counter()
                for _ in range(rounds):
                    core.update(batch)
                total = (time.perf_counter() - t0) / rounds * 1e3
            events = prof.key_averages()
            in_ops = sum(e.self_cpu_time_total for e in events) / rounds / 1e3
            ops = sum(e.count for e in events if e.key.startswith("aten::")) / rounds
            print(
                f"{name:30} {LABELS[kind]:>5} {total:7.3f} {in_ops:7.3f} "
                f"{max(total - in_ops, 0.0):8.3f} {ops:5.0f}"
            )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=200, help="timed rounds")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    parser.add_argument("--batches", default="32", help="comma-separated batch sizes (default: 32)")
    parser.add_argument("--no-fast", dest="fast", action="store_false", help="skip learner.compile")
    parser.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    parser.add_argument(
        "--breakdown", action="store_true", help="also split each update into ops and the rest"
    )
    args = parser.parse_args()
    if args.device == "cuda" and not torch.cuda.is_available():
        sys.exit("bench/learner_step.py: --device cuda: no CUDA device is available here")
    args.batches = [int(b) for b in args.batches.split(",")]
    torch.set_num_threads(args.threads)
    clock = _Clock(torch.device(args.device), args.threads)
    gpu = f" ({torch.cuda.get_device_name()})" if args.device == "cuda" else ""
    print(
        f"torch {torch.__version__}, {args.device}{gpu}, {args.threads} CPU thread(s), "
        f"{clock.label}, median of {args.repeats} interleaved rounds"
    )
    _updates(args, clock)
    _posterior(args, clock)
    if args.breakdown and args.device == "cpu" and args.threads == 1:
        _breakdown(args)


if __name__ == "__main__":
    main()
