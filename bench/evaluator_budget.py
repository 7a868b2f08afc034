"""Benchmark: CPU seconds of one live evaluation of a preset's default run (the budget:
the default ATTN run's evaluation under 60 s of CPU with the default ``evaluator.episodes``
and ``evaluator.protocol_episodes``).

It builds the evaluator core of the preset, loads untrained learner weights (the tracking
episodes have a fixed length, so the cost does not depend on the weights) and times
``evaluate`` with ``time.process_time`` (this process's CPU, whatever else shares the
machine) next to wall-clock seconds, ``--repeats`` times, on one torch thread as the service.

Usage: ``.venv/bin/python bench/evaluator_budget.py [--preset attn] [--repeats 2]``
"""

from __future__ import annotations

import argparse
import time

import torch

from adfq.config import load_config
from services.evaluator.core import EvaluatorCore
from services.learner.core import LearnerCore

BUDGET_CPU_S = 60.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="attn")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--set", action="append", default=[], help="config override a.b=v")
    args = parser.parse_args()
    torch.set_num_threads(1)
    cfg = load_config(None, args.set, base=args.preset)
    core = EvaluatorCore(cfg)
    weights = LearnerCore(cfg, core.env.observation_space, core.num_actions).state_dict()
    ev = cfg.evaluator
    print(
        f"{args.preset}: {cfg.env.id}, protocol {core.protocol.name}, evaluator.episodes "
        f"{ev.episodes}, protocol_episodes {ev.protocol_episodes}"
    )
    for i in range(args.repeats):
        cpu, wall = time.process_time(), time.perf_counter()
        result = core.evaluate(weights, version=0, step=0)
        cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
        print(
            f"evaluation {i + 1}: {cpu:.2f} s CPU ({cpu / BUDGET_CPU_S:.1%} of the "
            f"{BUDGET_CPU_S:.0f} s budget), {wall:.2f} s wall; headline "
            f"{result['headline']} = {result[result['headline']]}"
        )


if __name__ == "__main__":
    main()
