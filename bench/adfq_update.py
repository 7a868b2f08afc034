"""Benchmark: throughput of the batched ADFQ posterior (thesis Eq 4.16-4.22) on CPU.

Measured side by side in one run, for B in {1, 64, 1024, 4096} transitions and A in {2, 12, 18}
next actions, on the same random beliefs (variances 1e-4 ... 1e2, 5 % terminal):
- `adfq.core.adfq_update` (one compiled numba loop over the rows);
- the vectorised numpy/torch update it replaced (`tests/adfq/vectorised_core.py`: sorted once,
  masked exact cumsums, chunks of rows, a closed form for two actions), which the tests hold the
  loop to;
- the DQN target r + gamma * max_b mu(s', b) on the same batch, the cost floor of any
  Q-learning-style target.

Timing: the calling thread's CPU time (`time.thread_time`), so that other processes on a shared
machine slow the figures less than wall time would; rounds of the two alternate and the best
round of each counts. Prints transitions per second, ns per transition and the ratio in a rich
table; `cost vs B=64` is ADFQ's ns per transition over its own at B = 64, same A.
Run: `deploy/venv-run python bench/adfq_update.py [--threads N] [--min-time S]`.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch
from rich.console import Console
from rich.table import Table

# The vectorised update lives beside the test that compares the two (repository root).
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from adfq.core import adfq_update  # noqa: E402
from tests.adfq import vectorised_core  # noqa: E402

BATCHES = (1, 64, 1024, 4096)
ACTIONS = (2, 12, 18)
GAMMA = 0.99
ROUNDS = 5


def _inputs(batch: int, actions: int, gen: torch.Generator) -> dict[str, torch.Tensor]:
    """Random beliefs with variances spread over 1e-4 ... 1e2 and TD errors of order 10."""

    def logu(*shape: int) -> torch.Tensor:
        return 10.0 ** (torch.rand(*shape, generator=gen, dtype=torch.float64) * 6.0 - 4.0)

    return {
        "prior_mean": torch.randn(batch, generator=gen, dtype=torch.float64) * 10.0,
        "prior_var": logu(batch),
        "next_means": torch.randn(batch, actions, generator=gen, dtype=torch.float64) * 10.0,
        "next_vars": logu(batch, actions),
        "reward": torch.randn(batch, generator=gen, dtype=torch.float64),
        "terminal": torch.rand(batch, generator=gen) < 0.05,
    }


def _rates(fns: list[Callable[[], object]], transitions: int, min_time: float) -> list[float]:
    """Transitions per CPU second of each fn: best of ROUNDS alternating rounds of >= min_time /
    ROUNDS each."""
    for fn in fns:
        fn()  # warm-up (allocator, dispatch caches)
    best = [float("inf")] * len(fns)
    for _ in range(ROUNDS):
        for i, fn in enumerate(fns):
            reps, start = 0, time.thread_time()
            while True:
                fn()
                reps += 1
                elapsed = time.thread_time() - start
                if elapsed >= min_time / ROUNDS:
                    break
            best[i] = min(best[i], elapsed / reps)
    return [transitions / b for b in best]


def main() -> None:
    """Parse options, measure every shape, print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--min-time", type=float, default=0.5, help="CPU seconds per measurement")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    gen = torch.Generator().manual_seed(0)

    table = Table(title=f"adfq_update throughput (CPU time, float64, {args.threads} thread(s))")
    columns = ("B", "A", "ADFQ tr/s", "ADFQ ns/tr", "cost vs B=64", "vectorised tr/s")
    for col in (*columns, "ADFQ / vectorised", "DQN target tr/s", "DQN / ADFQ"):
        table.add_column(col, justify="right")
    cost_64: dict[int, float] = {}
    with torch.no_grad():
        for batch in BATCHES:
            for actions in ACTIONS:
                x = _inputs(batch, actions, gen)

                def after(x: dict[str, torch.Tensor] = x) -> object:
                    return adfq_update(gamma=GAMMA, **x)

                def before(x: dict[str, torch.Tensor] = x) -> object:
                    return vectorised_core.adfq_update(gamma=GAMMA, **x)

                def dqn(x: dict[str, torch.Tensor] = x) -> object:
                    best = x["next_means"].max(dim=1).values
                    return x["reward"] + GAMMA * torch.where(x["terminal"], 0.0, best)

                r_after, r_before, r_dqn = _rates([after, before, dqn], batch, args.min_time)
                ns = 1e9 / r_after
                if batch == 64:
                    cost_64[actions] = ns
                rel = f"{ns / cost_64[actions]:.2f}" if actions in cost_64 else "-"
                table.add_row(
                    str(batch),
                    str(actions),
                    f"{r_after:,.0f}",
                    f"{ns:,.0f}",
                    rel,
                    f"{r_before:,.0f}",
                    f"{r_after / r_before:.1f}x",
                    f"{r_dqn:,.0f}",
                    f"{r_dqn / r_after:.1f}x",
                )
    Console(width=160).print(table)


if __name__ == "__main__":
    main()
