"""Inline trainer: the actor, replay, learner and evaluator cores wired in one process, no network
(the DQN training loop of thesis 5.2 with the Deep ADFQ loss of 5.3; protocol of 5.4).

Loop per iteration t (one step in each of the actor's envs):
    actor.act(); every 8th iteration actor.take() -> replay.add(...) (the steps of 8
        iterations in one insert: a TorchRL insert costs about as much for 8 rows as for 1)
    if env_steps > learning_starts and t % train_freq == 0, updates_per_step times:
        replay.sample(batch) -> learner.update -> replay.update_priorities (prioritised)
        a newer learner version -> actor.set_weights (publish_every controls how often)
    at every multiple of evaluator.every_steps env steps (EvalSchedule, as the evaluator
    service): evaluator.evaluate(learner weights)

Everything random is seeded from ``cfg.seed`` (network init, env resets, policy draws, replay
sampling), so the same config gives the same history bit for bit on the same machine and
thread count. This is what tests and ``reproduce`` use; the distributed services run the same
cores.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import torch
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn
from tensordict import TensorDict

from adfq.config import RunConfig, derive_seed
from services.actor.core import ActorCore, make_env_factory
from services.evaluator.core import EvalSchedule, EvaluatorCore
from services.learner.core import LearnerCore
from services.learner.warm_start import warm_start
from services.replay.core import ReplayCore
from services.runners.inline_board import InlineBoard

__all__ = ["History", "train"]

_TRAIN_LOG_EVERY = 100
_INSERT_EVERY = 8
"""Iterations whose transitions go into the replay together. Sampling does not see the
newest of them until they go in: at most 7 steps late, against replays of thousands."""


@dataclass
class History:
    """What a run produced.

    Attributes:
        evals: evaluator results (``EvaluatorCore.evaluate`` dicts, with ``step``).
        train: learner metrics every 100 updates (with ``env_step``).
        episodes: the actor's finished training episodes.
        env_steps: total environment steps taken.
        updates: learner updates done.
        final_weights: the online network's final weights (CPU).
    """

    evals: list[dict[str, Any]] = field(default_factory=list)
    train: list[dict[str, Any]] = field(default_factory=list)
    episodes: list[dict[str, Any]] = field(default_factory=list)
    env_steps: int = 0
    updates: int = 0
    final_weights: dict[str, Any] = field(default_factory=dict)


def _progress(progress: bool | Progress) -> tuple[Progress | None, bool]:
    """(the bar to draw on, whether this call owns it)."""
    if isinstance(progress, Progress):
        return progress, False
    if not progress:
        return None, False
    bar = Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[info]}"),
        transient=True,
    )
    return bar, True


class _WeightsLink:
    """What ``actor.set_weights(learner.state_dict(), learner.version)`` does, in one process:
    the learner's online tensors copied in place into the actor's network, and the version.

    The state-dict round trip (a CPU copy of every tensor, then ``load_state_dict``'s per-module
    checks) costs about 0.1 ms per update on CPU, a tenth of a CartPole learner update; the
    tensors and the result are the same, so runs stay bit for bit what they were.
    """

    def __init__(self, actor: ActorCore, learner: LearnerCore) -> None:
        theirs, ours = actor.net.state_dict(), learner.net.state_dict()
        if theirs.keys() != ours.keys():
            raise ValueError("actor and learner networks differ")
        self._actor, self._learner = actor, learner
        self._pairs = [(theirs[k], ours[k]) for k in theirs]

    def __call__(self) -> None:
        with torch.no_grad():
            for dst, src in self._pairs:
                dst.copy_(src)
        self._actor.version = self._learner.version


def train(
    cfg: RunConfig,
    progress: bool | Progress = True,
    eval_callback: Callable[[dict[str, Any]], None] | None = None,
    env_factory: Callable[[], gym.Env] | None = None,
    prefill: TensorDict | None = None,
    tensorboard_dir: Path | None = None,
    before_training: Callable[[LearnerCore], None] | None = None,
) -> History:
    """Train one run in this process.

    Args:
        cfg: the run config; ``learner.total_steps`` env steps are taken.
        progress: show a rich progress bar with the latest evaluation; pass a running
            ``rich.progress.Progress`` to draw the run as a task on it (needs an ``info``
            field in its columns or none that reads it).
        eval_callback: called with every evaluation result as it is made.
        env_factory: builds an env (default: from ``cfg.env``).
        prefill: transitions put into the replay before the first step (demonstrations,
            e.g. ``bench/ch7_demos.py``); they count toward neither env steps nor warm-up.
        tensorboard_dir: write TensorBoard event files here (the run folder's
            ``tensorboard/``): the learner's, replay's and actor's stats every 100 updates
            and at the end, and every evaluation (``services.runners.inline_board``).
        before_training: called with the learner before the first env step, after the
            configured warm start (``bench/ch7_warmstart.py`` evaluates the pretrained model).

    Returns:
        The run's History.
    """
    factory = env_factory or make_env_factory(cfg.env)
    actor = ActorCore(cfg, 0, factory, incarnation=0)
    learner = LearnerCore(cfg, actor.observation_space, actor.num_actions)
    replay = ReplayCore(cfg.replay_schedule(), seed=derive_seed(cfg.seed, "replay"))
    evaluator = EvaluatorCore(cfg, factory)
    if prefill is not None:
        replay.add(prefill)
    warm_start(learner)
    if before_training is not None:
        before_training(learner)
    actor.set_weights(learner.state_dict(), learner.version)
    publish = _WeightsLink(actor, learner)
    history = History()
    lc = cfg.learner
    schedule = EvalSchedule(cfg.evaluator.every_steps)
    iteration = 0
    board = InlineBoard(cfg.name, tensorboard_dir) if tensorboard_dir is not None else None
    metrics: dict[str, Any] = {}

    bar, own_bar = _progress(progress)
    task = None
    if bar is not None:
        task = bar.add_task(
            f"{cfg.name} {cfg.algo.kind}/{cfg.algo.policy} seed {cfg.seed}",
            total=lc.total_steps,
            info="",
        )
        if own_bar:
            bar.start()
    try:
        while actor.env_steps < lc.total_steps:
            actor.act()
            iteration += 1
            if iteration % _INSERT_EVERY == 0 or actor.env_steps >= lc.total_steps:
                taken = actor.take()  # None when n-step windows completed nothing yet
                if taken is not None:
                    replay.add(taken)
            history.episodes.extend(actor.pop_episodes())
            if (
                actor.env_steps > lc.learning_starts
                and replay.inserted >= lc.batch_size
                and iteration % lc.train_freq == 0
            ):
                for _ in range(lc.updates_per_step):
                    batch, indices = replay.sample(lc.batch_size)
                    metrics, priorities = learner.update(batch)
                    if cfg.replay.prioritized:
                        replay.update_priorities(indices, priorities)
                    if learner.step % _TRAIN_LOG_EVERY == 0:
                        history.train.append({**metrics, "env_step": actor.env_steps})
                        if board is not None:
                            board.publish(actor, replay, learner, metrics)
                if learner.version > actor.version:
                    publish()
            if schedule.due(actor.env_steps):
                result = evaluator.evaluate(learner.state_dict(), learner.version, actor.env_steps)
                history.evals.append(result)
                schedule.taken(actor.env_steps)
                if board is not None:
                    board.evaluation(result)
                if eval_callback is not None:
                    eval_callback(result)
                if bar is not None and task is not None:
                    bar.update(task, info=f"eval {result['return_mean']:.1f}")
            if bar is not None and task is not None and iteration % 500 == 0:
                bar.update(task, completed=actor.env_steps)
    finally:
        actor.close()
        if board is not None:
            board.publish(actor, replay, learner, metrics)
            board.close()
        if bar is not None and task is not None:
            if own_bar:
                bar.stop()
            else:
                bar.remove_task(task)
    history.env_steps = actor.env_steps
    history.updates = learner.step
    history.final_weights = learner.state_dict()
    return history
