"""Probe: does a warm start from a teacher's search let ADFQ keep and improve it? (DQfD-style)

The clone probes (``bench/ch7_clone.py``) show that the ATTN observation holds a search that
finds 80-100 % of chapter 7's discovery targets, and that 30 000 steps of reinforcement learning
do not find it. This probe runs the inline ``attn`` run with the config's ``warm_start``
(``services/learner/warm_start.py``): the learner first trains on a teacher's episodes, its own
ADFQ loss plus DQfD's large-margin loss on the teacher's action (Hester et al. 2018), then the
run trains as usual (``--keep-weight``: with the margin loss kept on a few demonstrations in
every update). The pretrained network and the final weights both play the chapter-7 sets; the
in-run evaluations are written beside.

Run: ``deploy/venv-run python bench/ch7_warmstart.py [--teacher guided] [--episodes 300]
[--updates 5000] [--margin 0.8] [--weight 1.0] [--keep-weight 0] [--steps 30000] [--seed 0]
[--eval-episodes 10] [--base-seed 3] [--set section.field=value ...] [--out F.json]``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch
from _ch7_play import ch7_sets, play
from rich.console import Console

from adfq.config import load_config
from adfq.policies import NetworkPolicy, build_eval_network
from envs import env_factory
from envs.tracking.teachers import TEACHERS
from services.learner.core import LearnerCore
from services.runners.inline import train


def main() -> None:
    """Warm-start, train, evaluate the pretrained and the final weights, print the tables."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--teacher", choices=sorted(TEACHERS), default="guided")
    parser.add_argument("--episodes", type=int, default=300, help="teacher episodes")
    parser.add_argument("--updates", type=int, default=5000, help="pretraining updates")
    parser.add_argument("--margin", type=float, default=0.8)
    parser.add_argument("--weight", type=float, default=1.0, help="large-margin loss weight")
    parser.add_argument("--keep-weight", type=float, default=0.0, help="and in every update")
    parser.add_argument("--steps", type=int, default=30_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-episodes", type=int, default=10, help="episodes per set")
    parser.add_argument("--base-seed", type=int, default=3, help="protocol_sets(base_seed)")
    parser.add_argument("--set", action="append", default=[], help="config override")
    parser.add_argument("--out", type=Path, help="write the summary rows as JSON here")
    args = parser.parse_args()
    torch.set_num_threads(1)
    console = Console()
    overrides = [
        f"seed={args.seed}",
        f"learner.total_steps={args.steps}",
        f"warm_start.teacher={args.teacher}",
        f"warm_start.episodes={args.episodes}",
        f"warm_start.updates={args.updates}",
        f"warm_start.margin={args.margin}",
        f"warm_start.weight={args.weight}",
        f"warm_start.keep_weight={args.keep_weight}",
        *args.set,
    ]
    cfg = load_config(None, overrides, base="attn")
    env = env_factory(cfg.env.id, cfg.env.kwargs)()
    net = build_eval_network(cfg, env.observation_space, int(env.action_space.n))
    sets = ch7_sets(args.eval_episodes, args.base_seed)
    tag = f"{args.teacher} warm start, {args.updates} updates, seed {args.seed}"
    results: dict[str, list] = {}
    start = time.perf_counter()

    def evaluate_pretrained(learner: LearnerCore) -> None:
        console.print(f"warm start took {time.perf_counter() - start:.0f} s")
        net.load_state_dict(learner.state_dict())
        policy = {"pretrained": NetworkPolicy(net, 0.05, 0)}
        results["pretrained"] = play(
            policy, sets, f"{tag}: pretrained", console, env_kwargs=cfg.env.kwargs
        )

    history = train(cfg, progress=False, before_training=evaluate_pretrained)
    console.print(f"trained {history.env_steps} steps in {time.perf_counter() - start:.0f} s")
    net.load_state_dict(history.final_weights)
    results["final"] = play(
        {"final": NetworkPolicy(net, 0.05, 0)},
        sets,
        f"{tag}: final",
        console,
        env_kwargs=cfg.env.kwargs,
    )
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        record = {
            "args": {k: str(v) for k, v in vars(args).items()},
            "rows": results["pretrained"] + results["final"],
            "evals": history.evals,
        }
        args.out.write_text(json.dumps(record, indent=1, default=float))


if __name__ == "__main__":
    main()
