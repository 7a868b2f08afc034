"""A DQfD-style warm start of the learner from a teacher's episodes (config ``warm_start``).

Before the first env step the learner plays ``warm_start.episodes`` training-distribution
episodes with a scripted teacher (``envs.tracking.teachers``), then takes
``warm_start.updates`` updates on them alone: its own loss plus ``weight`` times DQfD's
large-margin loss on the teacher's action (``adfq.losses.large_margin_loss``), through its own
optimiser and target copies. With ``keep_weight`` > 0 every later update adds that loss on
``keep_batch`` demonstrations too, as DQfD does. The inline trainer and the learner service
both call :func:`warm_start`. The teacher plans without a time budget and every draw is
seeded, so a warm start is reproducible. Why and what it measured: docs/reproducing.md.
"""

from __future__ import annotations

import logging
import threading
import time

import numpy as np
import torch
from tensordict import TensorDict

from adfq.batches import transition_rows
from adfq.config import RunConfig, derive_seed
from adfq.losses import large_margin_loss, loss_terms, packed_beliefs
from envs import env_factory
from envs.tracking.teachers import make_teacher
from services.learner.core import LearnerCore

log = logging.getLogger(__name__)

_LOG_EVERY = 1000
"""Pretraining updates between progress lines."""


def teacher_episodes(cfg: RunConfig, stop: threading.Event | None = None) -> TensorDict:
    """The transitions [N] of ``cfg.warm_start.episodes`` episodes of ``cfg.env`` played by
    ``cfg.warm_start.teacher``, on reset seeds derived from the run's seed (``warm-start``);
    fewer when ``stop`` is set."""
    ws = cfg.warm_start
    env = env_factory(cfg.env.id, cfg.env.kwargs)()
    teacher = make_teacher(ws.teacher)
    columns: dict[str, list] = {k: [] for k in ("obs", "act", "rew", "next", "term", "trunc")}
    try:
        for episode in range(ws.episodes):
            if stop is not None and stop.is_set() and columns["act"]:
                break
            obs, _ = env.reset(seed=derive_seed(cfg.seed, "warm-start", episode))
            teacher.reset(env)
            done = False
            while not done:
                action = teacher.act(obs)
                next_obs, reward, terminated, truncated, _ = env.step(action)
                step = (obs, action, reward, next_obs, terminated, truncated)
                for key, value in zip(columns, step, strict=True):
                    columns[key].append(value)
                obs, done = next_obs, terminated or truncated
    finally:
        env.close()
    return transition_rows(
        np.stack(columns["obs"]).astype(np.float32),
        np.asarray(columns["act"], dtype=np.int64),
        np.asarray(columns["rew"], dtype=np.float32),
        np.stack(columns["next"]).astype(np.float32),
        np.asarray(columns["term"], dtype=bool),
        np.asarray(columns["trunc"], dtype=bool),
        np.full(len(columns["act"]), -1, dtype=np.int64),
    )


def margin_loss(learner: LearnerCore, demos: TensorDict, rows: torch.Tensor) -> torch.Tensor:
    """The mean large-margin loss of the learner's online network on ``demos[rows]``."""
    values = packed_beliefs(learner.net, demos["observation"][rows])[:, : learner.num_actions]
    return large_margin_loss(values, demos["action"][rows], learner.cfg.warm_start.margin).mean()


def pretrain(
    learner: LearnerCore,
    demos: TensorDict,
    stop: threading.Event | None = None,
    logger: logging.Logger = log,
) -> list[dict[str, float]]:
    """``warm_start.updates`` updates on uniform batches of ``demos``: the learner's loss plus
    ``weight`` x the large-margin loss, clipped like its updates; stops early when ``stop`` is
    set. Returns a progress record every ``_LOG_EVERY`` updates (and the last)."""
    cfg = learner.cfg
    ws = cfg.warm_start
    generator = torch.Generator().manual_seed(derive_seed(cfg.seed, "warm-start-batches"))
    records: list[dict[str, float]] = []
    for step in range(ws.updates):
        if stop is not None and stop.is_set():
            break
        rows = torch.randint(len(demos), (cfg.learner.batch_size,), generator=generator)
        batch = demos[rows]
        total, terms, _ = loss_terms(learner.loss, batch)
        supervised = margin_loss(learner, batch, torch.arange(len(batch)))
        learner.optimizer.zero_grad(set_to_none=True)
        (total + ws.weight * supervised).backward()
        if cfg.learner.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(learner.params, cfg.learner.grad_clip)
        learner.optimizer.step()
        learner.target_updater.step()
        if (step + 1) % _LOG_EVERY == 0 or step == ws.updates - 1:
            record = {
                "update": step + 1,
                "loss": terms["loss"].item(),
                "margin_loss": supervised.item(),
                "q_mean": terms["q_mean"].item(),
            }
            records.append(record)
            logger.info(
                "warm start: update %d/%d, loss %.3g, margin loss %.3g, q_mean %.3g",
                step + 1,
                ws.updates,
                record["loss"],
                record["margin_loss"],
                record["q_mean"],
            )
    return records


def keep_margin(learner: LearnerCore, demos: TensorDict) -> None:
    """Set the learner's ``auxiliary_loss`` to ``keep_weight`` x the large-margin loss on
    ``keep_batch`` demonstrations drawn afresh for each update."""
    ws = learner.cfg.warm_start
    generator = torch.Generator().manual_seed(derive_seed(learner.cfg.seed, "warm-start-keep"))

    def term() -> torch.Tensor:
        rows = torch.randint(len(demos), (ws.keep_batch,), generator=generator)
        return ws.keep_weight * margin_loss(learner, demos, rows)

    learner.auxiliary_loss = term


def warm_start(
    learner: LearnerCore,
    fresh: bool = True,
    stop: threading.Event | None = None,
    logger: logging.Logger = log,
) -> TensorDict | None:
    """Play the teacher, pretrain (when ``fresh``: not for a learner restored from its
    checkpoint) and keep the margin as configured, logging to ``logger``; returns the
    demonstrations (None when ``warm_start.teacher`` is ``none`` or nothing would use them)."""
    ws = learner.cfg.warm_start
    if ws.teacher == "none" or (not (fresh and ws.updates > 0) and ws.keep_weight == 0):
        return None
    start = time.perf_counter()
    demos = teacher_episodes(learner.cfg, stop)
    logger.info(
        "warm start: %d steps of %d %s episodes in %.0f s",
        len(demos),
        ws.episodes,
        ws.teacher,
        time.perf_counter() - start,
    )
    if fresh:
        start = time.perf_counter()
        pretrain(learner, demos, stop, logger)
        logger.info("warm start: %d updates in %.0f s", ws.updates, time.perf_counter() - start)
    if ws.keep_weight > 0:
        keep_margin(learner, demos)
    return demos
