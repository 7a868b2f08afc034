"""A DQfD-style warm start of the learner from a teacher's episodes (config ``warm_start``).

Before the first env step the learner plays ``warm_start.episodes`` training-distribution
episodes with a scripted teacher (``envs.tracking.teachers``), then takes
``warm_start.updates`` of its own updates on them alone, each with ``weight`` times DQfD's
large-margin loss on the teacher's action (``adfq.losses.large_margin_loss``) added. With
``keep_weight`` > 0 every later update adds that loss on ``keep_batch`` demonstrations too, as
DQfD does. The inline trainer and the learner service
both call :func:`warm_start`. The teacher plans without a time budget and every draw is
seeded, so a warm start is reproducible. Why and what it measured: docs/reproducing.md.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Iterable
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

from adfq.batches import transition_rows
from adfq.config import RunConfig, derive_seed
from adfq.losses import large_margin_loss, packed_beliefs
from envs import env_factory
from envs.tracking.teachers import make_teacher
from services.learner.core import LearnerCore
from services.plumbing.signals import StopEvent

log = logging.getLogger(__name__)

_LOG_EVERY = 1000
"""Pretraining updates between progress lines."""


def play_teacher(
    env: Any, teacher: Any, seeds: Iterable[int], stop: threading.Event | StopEvent | None = None
) -> TensorDict:
    """The transitions [N] of one episode of ``env`` per reset seed, played by ``teacher``
    (``reset(env)``, ``act(obs)``); fewer episodes when ``stop`` is set (at least one)."""
    columns: dict[str, list] = {k: [] for k in ("obs", "act", "rew", "next", "term", "trunc")}
    for seed in seeds:
        if stop is not None and stop.is_set() and columns["act"]:
            break
        obs, _ = env.reset(seed=seed)
        teacher.reset(env)
        done = False
        while not done:
            action = teacher.act(obs)
            next_obs, reward, terminated, truncated, _ = env.step(action)
            step = (obs, action, reward, next_obs, terminated, truncated)
            for key, value in zip(columns, step, strict=True):
                columns[key].append(value)
            obs, done = next_obs, terminated or truncated
    return transition_rows(
        np.stack(columns["obs"], dtype=np.float32),
        np.asarray(columns["act"], dtype=np.int64),
        np.asarray(columns["rew"], dtype=np.float32),
        np.stack(columns["next"], dtype=np.float32),
        np.asarray(columns["term"], dtype=bool),
        np.asarray(columns["trunc"], dtype=bool),
        -1,
    )


def teacher_episodes(cfg: RunConfig, stop: threading.Event | StopEvent | None = None) -> TensorDict:
    """``play_teacher`` of ``cfg.warm_start.episodes`` episodes of ``cfg.env`` by
    ``cfg.warm_start.teacher``, on reset seeds derived from the run's seed (``warm-start``)."""
    ws = cfg.warm_start
    env = env_factory(cfg.env.id, cfg.env.kwargs)()
    seeds = (derive_seed(cfg.seed, "warm-start", episode) for episode in range(ws.episodes))
    try:
        return play_teacher(env, make_teacher(ws.teacher), seeds, stop)
    finally:
        env.close()


def margin_loss(
    learner: LearnerCore, observation: torch.Tensor, action: torch.Tensor
) -> torch.Tensor:
    """The mean large-margin loss of the learner's online network on the teacher's ``action``
    [B] in ``observation`` [B, *obs]."""
    values = packed_beliefs(learner.net, observation)[:, : learner.num_actions]
    return large_margin_loss(values, action, learner.cfg.warm_start.margin).mean()


def pretrain(
    learner: LearnerCore,
    demos: TensorDict,
    stop: threading.Event | StopEvent | None = None,
    logger: logging.Logger = log,
) -> None:
    """``warm_start.updates`` of the learner's own updates on uniform batches of ``demos``,
    each with ``weight`` x the large-margin loss on that batch as its auxiliary loss; stops
    early when ``stop`` is set. They are not the run's updates: its step and version stay."""
    cfg = learner.cfg
    ws = cfg.warm_start
    generator = torch.Generator().manual_seed(derive_seed(cfg.seed, "warm-start-batches"))
    step, version = learner.step, learner.version
    try:
        for update in range(1, ws.updates + 1):
            if stop is not None and stop.is_set():
                break
            rows = torch.randint(len(demos), (cfg.learner.batch_size,), generator=generator)
            batch = demos[rows]
            learner.auxiliary_loss = lambda batch=batch: (
                ws.weight * margin_loss(learner, batch["observation"], batch["action"])
            )
            metrics, _ = learner.update(batch)
            if update % _LOG_EVERY == 0 or update == ws.updates:
                logger.info(
                    "warm start: update %d/%d, loss %.3g, margin term %.3g, q_mean %.3g",
                    update,
                    ws.updates,
                    metrics["loss"],
                    metrics["loss_auxiliary"],
                    metrics["q_mean"],
                )
    finally:
        learner.auxiliary_loss = None
        learner.step, learner.version = step, version


def keep_margin(learner: LearnerCore, demos: TensorDict) -> None:
    """Set the learner's ``auxiliary_loss`` to ``keep_weight`` x the large-margin loss on
    ``keep_batch`` demonstrations drawn afresh for each update."""
    ws = learner.cfg.warm_start
    generator = torch.Generator().manual_seed(derive_seed(learner.cfg.seed, "warm-start-keep"))
    observation, action = demos["observation"], demos["action"]

    def term() -> torch.Tensor:
        rows = torch.randint(len(action), (ws.keep_batch,), generator=generator)
        return ws.keep_weight * margin_loss(learner, observation[rows], action[rows])

    learner.auxiliary_loss = term


def warm_start(
    learner: LearnerCore,
    fresh: bool = True,
    stop: threading.Event | StopEvent | None = None,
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
