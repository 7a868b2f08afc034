"""The learner service: `LearnerCore` fed by replay over Zenoh (docs/design.md, "Services").

A prefetch thread keeps several sample queries to `replay/sample` in flight and decodes the
replies into a small bounded queue of TensorDicts, so the update loop never waits on a network
round trip or a decode (replay's rate limiter still grants every sample). Every
`publish_every` updates the weights go out on `weights` (BLOCK, their own priority) and a
queryable on the same key answers late joiners with the latest version; encoding and sending
run on their own thread (`WeightsBroadcaster`), so a large network (ATTN: 2.9 MB, about 3 ms to
encode and send) does not stall the updates. Priorities go
back on `replay/priorities` when replay is prioritised. Checkpoints (weights, target,
optimiser, step, version) are written after the first update, every
`learner.checkpoint_every_updates` updates or `checkpoint_every_s` seconds and on SIGTERM,
and resumed on start. Versions only ever increase across restarts, even after kill -9: the
learner reserves versions in blocks (`VERSION_BLOCK`) in a high-water file, written before it
publishes a version from a new block, and a restarted learner continues above the last
reservation, so actors that adopted a later version than the checkpoint's still take its
weights.
"""

from __future__ import annotations

import itertools
import math
import queue
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
import torch
import zenoh
from tensordict import TensorDict

from envs import env_spaces
from services.learner.core import LearnerCore
from services.learner.warm_start import warm_start
from services.plumbing import usage, wire
from services.plumbing.atomic import load_latest, previous_path
from services.plumbing.runtime import Endpoints, ServiceShell, run_service
from services.plumbing.stats import LearnerStats
from services.plumbing.transport import CONTROL, WEIGHTS, declare_publisher, serve
from services.plumbing.versions import reserve_versions, reserved_versions

REPLY_BYTES = 1 << 20
"""Observation bytes a sample reply aims at (`batches_per_reply`)."""
QUERY_TIMEOUT_S = 5.0
"""How long a sample query waits for replay's answer."""


def batches_per_reply(obs_space, batch_size: int) -> int:
    """Batches one sample reply carries: about `REPLY_BYTES` of observations, 1 to 16.

    Small batches share the per-message cost; large ones (ATTN: 0.8 MB a batch) go one per
    reply, so no decode of many megabytes holds the interpreter while the learner trains.
    """
    obs_bytes = math.prod(obs_space.shape) * np.dtype(obs_space.dtype).itemsize
    return max(1, min(16, REPLY_BYTES // max(1, 2 * obs_bytes * batch_size)))


class Prefetcher:
    """Background thread keeping sampled batches coming without a blocking round trip per update.

    Up to `in_flight` sample queries are outstanding at once (Reverb's
    `max_in_flight_samples_per_worker`), each asking for `batches` batches in one reply, so the
    per-message cost (query, sampling call, encode, decode) is shared by several updates. A new
    query goes out only while at most `batches` decoded batches wait, so the learner holds a
    bounded number of the samples the replay's rate limiter granted. Replies are decoded and
    split here, off the training thread; `get` hands out TensorDicts of `batch_size` rows
    (`wire.SAMPLE_COLUMNS` layout) in the order they were sampled.
    """

    def __init__(
        self, shell: ServiceShell, batch_size: int, batches: int = 16, in_flight: int = 2
    ) -> None:
        self.shell = shell
        self.batch_size = batch_size
        self.batches = batches
        self.in_flight = in_flight
        self.queue: queue.Queue[TensorDict] = queue.Queue(maxsize=batches * (in_flight + 1))
        self.not_ready = 0
        self.last_reason = ""
        self.round_trips = 0
        self._ids = itertools.count()
        self._querier = shell.own(
            shell.session.declare_querier(
                shell.keys.replay_sample,
                consolidation=zenoh.ConsolidationMode.NONE,
                timeout=QUERY_TIMEOUT_S,
                congestion_control=CONTROL.congestion,
                priority=CONTROL.priority,
                express=CONTROL.express,
            )
        )
        self._thread = threading.Thread(target=self._loop, name="learner-prefetch", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        shell = self.shell
        pending: deque[Any] = deque()
        resume_at = 0.0
        while not shell.stop.is_set():
            try:
                while (
                    len(pending) < self.in_flight
                    and self.queue.qsize() <= self.batches
                    and time.monotonic() >= resume_at
                ):
                    request = wire.SampleRequest(next(self._ids), self.batch_size, self.batches)
                    pending.append(self._querier.get(payload=wire.encode(request, shell.run)))
                if not pending:
                    shell.stop.wait(0.002)
                    continue
                data = self._first_reply(pending.popleft())
            except Exception as err:  # the session closes under us at shutdown
                if shell.stop.is_set():
                    return
                shell.log.warning("sample query failed: %s", err)
                shell.stop.wait(0.05)
                continue
            if data is None:
                resume_at = time.monotonic() + 0.05
                continue
            self.round_trips += 1
            reply = shell.decode(data, (wire.SampleReply, wire.NotReady), "sample reply")
            if isinstance(reply, wire.NotReady):
                self.not_ready += 1
                self.last_reason = reply.reason
                resume_at = time.monotonic() + 0.02
            elif reply is not None:
                for batch in reply.data.split(self.batch_size):
                    self._put(batch)

    def _first_reply(self, replies: Any) -> bytes | None:
        """The first reply's bytes (None when none came or it was an error, which is logged)."""
        for reply in replies:
            if reply.ok is not None:
                return reply.ok.payload.to_bytes()
            err = reply.err
            detail = err.payload.to_bytes().decode("utf-8", "replace") if err is not None else "?"
            self.shell.log.warning("sample query failed: %s", detail)
            return None
        return None

    def _put(self, batch: TensorDict) -> None:
        while not self.shell.stop.is_set():
            try:
                self.queue.put(batch, timeout=0.1)
                return
            except queue.Full:
                continue

    def get(self, timeout: float) -> TensorDict | None:
        try:
            return self.queue.get(timeout=timeout)
        except queue.Empty:
            return None


class WeightsBroadcaster:
    """Encodes and publishes weights on a background thread, always the newest waiting.

    The update loop hands over a CPU copy of the weights (`submit`) and goes on training; the
    thread encodes it, keeps the bytes for late joiners (`latest`) and puts them on `weights`.
    A copy submitted while the previous one is still being sent replaces any older one still
    waiting, so actors always get the newest version and versions only increase. `close`
    sends what is still waiting before the session closes.
    """

    def __init__(self, shell: ServiceShell, publisher: Any) -> None:
        self.shell = shell
        self.publisher = publisher
        self._waiting: wire.Weights | None = None
        self._latest = b""
        self._wake = threading.Condition()
        self._closing = False
        self._thread = threading.Thread(target=self._loop, name="learner-weights", daemon=True)
        self._thread.start()

    def submit(self, msg: wire.Weights) -> None:
        """Queue `msg` (its tensors must not change afterwards) in place of any waiting one."""
        with self._wake:
            self._waiting = msg
            self._wake.notify()

    def latest(self) -> bytes | None:
        """The encoded newest version sent, for the queryable (None before the first)."""
        with self._wake:
            return self._latest or None

    def _loop(self) -> None:
        while True:
            with self._wake:
                while self._waiting is None and not self._closing:
                    self._wake.wait()
                msg, self._waiting = self._waiting, None
            if msg is None:
                return
            self._send(msg)

    def _send(self, msg: wire.Weights) -> None:
        try:
            data = wire.encode(msg, self.shell.run)
            with self._wake:
                self._latest = data
            self.publisher.put(data)
        except Exception:  # a failed send must not end the broadcasts
            self.shell.log.exception("weights version %d not sent", msg.version)

    def close(self) -> None:
        """Stop the thread once it has sent what is waiting."""
        with self._wake:
            self._closing = True
            self._wake.notify()
        self._thread.join()


class LearnerService:
    """The learner loop. `run()` returns when the shell's stop event is set."""

    def __init__(self, shell: ServiceShell) -> None:
        self.shell = shell
        cfg = shell.cfg
        torch.manual_seed(cfg.seed)
        obs_space, num_actions = env_spaces(cfg.env.id, cfg.env.kwargs)
        self.core = LearnerCore(cfg, obs_space, num_actions)
        self.checkpoint_file = shell.folder.checkpoint
        resumed = self.checkpoint_file.exists() or previous_path(self.checkpoint_file).exists()
        if resumed:
            _, used = load_latest(self.checkpoint_file, self.core.restore, shell.log)
            shell.log.info(
                "resumed at step %d, version %d from %s", self.core.step, self.core.version, used
            )
        # Before the first weights go out: the actors wait for them.
        warm_start(self.core, fresh=not resumed, stop=shell.stop, logger=shell.log)
        # A warm start cut short by a stop leaves nothing to resume from: the next start
        # redoes it instead of continuing from half-pretrained weights.
        self._no_checkpoint = (
            not resumed and cfg.warm_start.teacher != "none" and shell.stop.is_set()
        )
        self.high_water_file = shell.folder.high_water
        published = reserved_versions(self.high_water_file)
        if published > self.core.version:
            shell.log.info("versions continue above %d (reserved before a restart)", published)
            self.core.version = published
        self.reserved = reserve_versions(self.high_water_file, self.core.version)
        self._checkpointed_step = self.core.step
        keys = shell.keys
        weights_pub = shell.own(declare_publisher(shell.session, keys.weights, WEIGHTS))
        self.priorities_pub = shell.own(
            declare_publisher(shell.session, keys.replay_priorities, CONTROL)
        )
        self.broadcaster = WeightsBroadcaster(shell, weights_pub)
        self._last_publish = 0.0
        self._unpublished = False
        self.publish_weights()
        self.weights_queryable = shell.own(
            serve(shell.session, keys.weights, lambda _request: self.broadcaster.latest())
        )
        self.prefetch = Prefetcher(
            shell, cfg.learner.batch_size, batches_per_reply(obs_space, cfg.learner.batch_size)
        )
        self._last_checkpoint = time.monotonic()
        self._metrics: dict = {}
        self._lags: list[int] = []
        self._rate = (time.monotonic(), self.core.step, usage.cpu_seconds())
        self.idle_s = 0.0

    def publish_weights(self) -> None:
        """Hand a copy of the current weights to the broadcaster (reserving versions first)."""
        if self.core.version >= self.reserved:
            self.reserved = reserve_versions(self.high_water_file, self.core.version)
        self.broadcaster.submit(
            wire.Weights(self.core.version, self.core.step, self.core.state_dict())
        )
        self._last_publish = time.monotonic()
        self._unpublished = False

    def run(self) -> None:
        """Update until stopped, then checkpoint."""
        shell = self.shell
        while not shell.stop.is_set():
            waited = time.monotonic()
            batch = self.prefetch.get(timeout=0.1)
            self.idle_s += time.monotonic() - waited
            if batch is not None:
                self._learn(batch)
            if self._checkpoint_due():
                self.checkpoint()
            if shell.stats_due():
                shell.publish_stats(self._stats())
        if self._unpublished:
            self.publish_weights()
        self.broadcaster.close()
        self.checkpoint()
        shell.publish_stats(self._stats())

    def _learn(self, batch: TensorDict) -> None:
        """One update on a sampled batch (`wire.SAMPLE_COLUMNS` layout, as decoded)."""
        index = batch["index"]
        version_before = self.core.version
        try:
            metrics, priorities = self.core.update(batch)
        except FloatingPointError as err:
            self.shell.log.error("%s; batch skipped", err)
            return
        self._metrics = metrics
        self._lags.extend((version_before - batch["weights_version"]).tolist())
        if self.shell.cfg.replay.prioritized:
            update = wire.PriorityUpdate(index.numpy(), priorities.numpy())
            self.priorities_pub.put(wire.encode(update, self.shell.run))
        if self.core.version != version_before:
            self._unpublished = True
        interval = self.shell.cfg.learner.publish_interval_s
        if self._unpublished and time.monotonic() - self._last_publish >= interval:
            self.publish_weights()

    def _checkpoint_due(self) -> bool:
        """After the first update, then every N updates or T seconds of updating."""
        lc = self.shell.cfg.learner
        since = self.core.step - self._checkpointed_step
        if since <= 0:
            return False
        first = self._checkpointed_step == 0
        timed = time.monotonic() - self._last_checkpoint >= lc.checkpoint_every_s
        return first or timed or since >= lc.checkpoint_every_updates

    def checkpoint(self) -> None:
        if self._no_checkpoint or not self.shell.may_write():
            return
        self.core.checkpoint(self.checkpoint_file)
        self._last_checkpoint = time.monotonic()
        self._checkpointed_step = self.core.step
        self.shell.log.info("checkpoint at step %d, version %d", self.core.step, self.core.version)

    def _stats(self) -> LearnerStats:
        now = time.monotonic()
        t0, step0, cpu0 = self._rate
        cpu = usage.cpu_seconds()
        self._rate = (now, self.core.step, cpu)
        updates = self.core.step - step0
        lags, self._lags = self._lags, []
        scalars = {
            k: v for k, v in self._metrics.items() if isinstance(v, int | float) and k != "step"
        }
        return LearnerStats(
            **{
                **scalars,
                "step": self.core.step,
                "version": self.core.version,
                "updates_per_s": round(updates / max(now - t0, 1e-6), 2),
                "cpu_per_update_ms": round(1e3 * (cpu - cpu0) / updates, 2) if updates else None,
                **_lag_summary(lags),
                "queued_batches": self.prefetch.queue.qsize(),
                "not_ready": self.prefetch.not_ready,
                "not_ready_reason": self.prefetch.last_reason,
                "idle_s": round(self.idle_s, 2),
            }
        )


def _lag_summary(lags: list[int]) -> dict:
    """Policy lag (learner version - the version that acted) over the sampled transitions."""
    if not lags:
        return dict.fromkeys(("policy_lag", "policy_lag_p50", "policy_lag_p95", "policy_lag_max"))
    ordered = sorted(lags)
    return {
        "policy_lag": round(sum(ordered) / len(ordered), 2),
        "policy_lag_p50": ordered[len(ordered) // 2],
        "policy_lag_p95": ordered[min(int(0.95 * len(ordered)), len(ordered) - 1)],
        "policy_lag_max": ordered[-1],
    }


def main(run_dir: Path, endpoints: Endpoints, service_id: str = "0") -> None:
    """Run the learner of the run in `run_dir` until SIGTERM."""
    run_service("learner", service_id, run_dir, endpoints, LearnerService)
