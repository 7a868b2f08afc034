"""Probe: does a warm start from a teacher's search let ADFQ keep and improve it? (DQfD-style)

The clone probes (``bench/ch7_clone.py``) show that the ATTN observation holds a search that
finds 80-100 % of chapter 7's discovery targets, and that 30 000 steps of reinforcement learning
do not find it. This probe starts an inline ``attn`` run from a network pretrained on a
teacher's episodes, as DQfD does (Hester et al. 2018): ``--updates`` updates on the
demonstrations alone, each the run's own ADFQ loss plus ``--weight`` times the large-margin
loss on the teacher's action (``adfq.losses.large_margin_loss``, margin ``--margin``), with the
run's optimiser and target copies. Then the run trains as usual; ``--prefill`` also puts the
demonstrations in its replay, and ``--keep-weight`` keeps the large-margin loss on a few
demonstrations in every update, as DQfD does. The pretrained network and the final weights both
play the chapter-7 sets. The teacher is ``GuidedSearch`` by default (the planner to the belief,
then a search written on the observation); demonstrations are cached like ``ch7_demos``'s.

Run: ``deploy/venv-run python bench/ch7_warmstart.py [--teacher guided] [--demos 50]
[--budget 0.05] [--updates 3000] [--margin 0.8] [--weight 1.0] [--prefill] [--steps 30000]
[--seed 0] [--eval-episodes 10] [--base-seed 3] [--set section.field=value ...] [--out F.json]``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch
from _ch7_play import ch7_sets, play
from ch7_clone import TEACHERS
from ch7_demos import demonstrations
from rich.console import Console
from tensordict import TensorDict

from adfq.config import load_config
from adfq.losses import large_margin_loss, loss_terms, packed_beliefs
from adfq.policies import NetworkPolicy, build_eval_network
from envs import env_factory
from services.learner.core import LearnerCore
from services.runners.inline import train


def pretrain(
    learner: LearnerCore,
    demos: TensorDict,
    updates: int,
    margin: float,
    weight: float,
    seed: int,
    console: Console,
) -> None:
    """``updates`` steps of the learner's loss plus ``weight`` x the large-margin loss on
    uniform batches of ``demos`` (the loss's layout), through the learner's own optimiser and
    target updater."""
    generator = torch.Generator().manual_seed(seed)
    batch = learner.cfg.learner.batch_size
    num_actions = learner.num_actions
    for step in range(updates):
        rows = torch.randint(len(demos), (batch,), generator=generator)
        td = demos[rows]
        total, terms, _ = loss_terms(learner.loss, td)
        values = packed_beliefs(learner.net, td["observation"])[:, :num_actions]
        supervised = large_margin_loss(values, td["action"], margin).mean()
        learner.optimizer.zero_grad(set_to_none=True)
        (total + weight * supervised).backward()
        learner.optimizer.step()
        learner.target_updater.step()
        if step % 500 == 0 or step == updates - 1:
            agree = (values.argmax(1) == td["action"]).float().mean().item()
            console.print(
                f"pretrain {step}: td {terms['loss'].item():.3f}, margin {supervised.item():.3f},"
                f" agreement {agree:.2f}, q {terms['q_mean'].item():.1f}"
            )


def margin_term(
    learner: LearnerCore, demos: TensorDict, batch: int, margin: float, weight: float, seed: int
):
    """A ``LearnerCore.auxiliary_loss``: ``weight`` x the large-margin loss of the online
    network on ``batch`` uniformly drawn demonstrations (DQfD keeps it on throughout)."""
    generator = torch.Generator().manual_seed(seed + 1)
    obs, actions = demos["observation"], demos["action"]

    def term() -> torch.Tensor:
        rows = torch.randint(len(obs), (batch,), generator=generator)
        values = packed_beliefs(learner.net, obs[rows])[:, : learner.num_actions]
        return weight * large_margin_loss(values, actions[rows], margin).mean()

    return term


def main() -> None:
    """Collect (or load) the demonstrations, pretrain, train, evaluate, print the tables."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--teacher", choices=TEACHERS, default="guided")
    parser.add_argument("--demos", type=int, default=50, help="teacher episodes")
    parser.add_argument("--budget", type=float, default=0.05, help="planner seconds per plan")
    parser.add_argument("--updates", type=int, default=3000, help="pretraining updates")
    parser.add_argument("--margin", type=float, default=0.8)
    parser.add_argument("--weight", type=float, default=1.0, help="large-margin loss weight")
    parser.add_argument("--prefill", action="store_true", help="demonstrations in the replay")
    parser.add_argument(
        "--keep-weight",
        type=float,
        default=0.0,
        help="large-margin loss weight during training, on --keep-batch demonstrations per"
        " update (0: pretraining only)",
    )
    parser.add_argument("--keep-batch", type=int, default=16)
    parser.add_argument("--steps", type=int, default=30_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-episodes", type=int, default=10, help="episodes per set")
    parser.add_argument("--base-seed", type=int, default=3, help="protocol_sets(base_seed)")
    parser.add_argument("--set", action="append", default=[], help="config override")
    parser.add_argument("--cache", type=Path, default=Path("runs/ch7-demos"))
    parser.add_argument("--out", type=Path, help="write the summary rows as JSON here")
    args = parser.parse_args()
    torch.set_num_threads(1)
    console = Console()
    overrides = [f"seed={args.seed}", f"learner.total_steps={args.steps}", *args.set]
    cfg = load_config(None, overrides, base="attn")
    start = time.perf_counter()
    demos = demonstrations(args.demos, args.budget, cfg.env.kwargs, args.cache, args.teacher)
    console.print(f"{len(demos)} demonstration steps ({time.perf_counter() - start:.0f} s)")
    env = env_factory(cfg.env.id, cfg.env.kwargs)()
    net = build_eval_network(cfg, env.observation_space, int(env.action_space.n))
    sets = ch7_sets(args.eval_episodes, args.base_seed)
    tag = f"{args.teacher} warm start, {args.updates} updates, seed {args.seed}"
    results: dict[str, list] = {}

    def warm_start(learner: LearnerCore) -> None:
        begin = time.perf_counter()
        pretrain(learner, demos, args.updates, args.margin, args.weight, args.seed, console)
        console.print(f"pretrained in {time.perf_counter() - begin:.0f} s")
        net.load_state_dict(learner.state_dict())
        policy = {"pretrained": NetworkPolicy(net, 0.05, 0)}
        results["pretrained"] = play(policy, sets, f"{tag}: pretrained", console)
        if args.keep_weight > 0:
            learner.auxiliary_loss = margin_term(
                learner, demos, args.keep_batch, args.margin, args.keep_weight, args.seed
            )

    start = time.perf_counter()
    history = train(
        cfg, progress=False, prefill=demos if args.prefill else None, before_training=warm_start
    )
    console.print(f"trained {history.env_steps} steps in {time.perf_counter() - start:.0f} s")
    net.load_state_dict(history.final_weights)
    results["final"] = play({"final": NetworkPolicy(net, 0.05, 0)}, sets, f"{tag}: final", console)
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
