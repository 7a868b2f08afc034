"""The replay service: `ReplayCore` behind Zenoh (docs/design.md, "Services").

One thread owns the core, so it needs no locks: each turn of the loop drains the
transition batches waiting on `transitions/*` and inserts them while the samples-per-insert
rate limiter allows, answers the learner's sample queries on `replay/sample` (as many of the
batches asked for as the limiter allows, with their indices, in one reply; or `NotReady` with
the reason), and applies priority updates.

Flow control (Reverb's blocking insert): each inserted batch is acknowledged to its actor on
`replay/acks/<actor>` (an `InsertAck` with the highest sequence number taken); an actor keeps
at most `actor.max_in_flight` unacknowledged messages, so while the limiter holds batches back
the actors wait instead of their batches being dropped. Held batches queue here (at most
`HOLD_FACTOR x max_in_flight` per actor, a bound only a misbehaving actor reaches); every
`ACK_HEARTBEAT_S` the latest acks are repeated, so an actor tells a replay that holds its
batches from one that is gone (it resends after `actor.resend_after_s` of silence).

Nothing acknowledged is lost when replay dies: each inserted batch is appended to the
append log (`services.replay.log`) before it is inserted (a memmap storage is written in place
on disk, so the log must cover every slot the storage holds past the snapshot; see
`services.replay.core`) and so before its ack goes out, and a restart loads the latest
snapshot and re-inserts the log's batches since it (the budget and the per-actor sequence
accounting continue where they were; what was not acknowledged the actors resend). Snapshots
are copied in the loop and written by a background thread, so sampling pauses only for the
copy (`snapshot_stall_ms` in the stats); each starts a new log segment, and the segments the
previous snapshot covers are deleted once a newer one is durable. A final snapshot is written
on SIGTERM.
"""

from __future__ import annotations

import threading
import time
from collections import Counter, deque
from pathlib import Path

import numpy as np
import torch
import zenoh

from services.plumbing import wire
from services.plumbing.atomic import load_latest, previous_path
from services.plumbing.runtime import Endpoints, ServiceShell, run_service
from services.plumbing.stats import ReplayStats
from services.plumbing.transport import CONTROL, answer, declare_publisher, queryable, subscribe
from services.replay.core import ReplayCore
from services.replay.log import SAMPLED, ReplayLog, read_segments

HOLD_FACTOR = 4
"""Per actor, replay holds at most this many times `actor.max_in_flight` batches."""
MAX_BATCHES_PER_REPLY = 16
"""Most batches one sample reply carries, whatever a request asks for."""
ACK_HEARTBEAT_S = 0.5
"""Seconds between repeats of every actor's latest acknowledgement."""


class ReplayService:
    """The replay loop. `run()` returns when the shell's stop event is set."""

    def __init__(self, shell: ServiceShell) -> None:
        self.shell = shell
        cfg = shell.cfg
        self.core = ReplayCore(
            cfg.replay_schedule(), seed=cfg.seed, memmap_dir=shell.folder.replay_memmap
        )
        self.snapshot_file = shell.folder.snapshot
        if self.snapshot_file.exists() or previous_path(self.snapshot_file).exists():
            _, used = load_latest(self.snapshot_file, self.core.restore, shell.log)
            shell.log.info("restored %d transitions from %s", len(self.core), used)
        self._obs: tuple[tuple[int, ...], np.dtype] | None = None
        if self.core.obs_spec is not None:
            shape, dtype = self.core.obs_spec
            self._obs = (shape, torch.empty(0, dtype=dtype).numpy().dtype)
        self._covered_segment = int(self.core.restored_meta.get("log_segment", 0))
        self.replayed_from_log = self._replay_log(shell.folder.replay_log)
        self.log = ReplayLog(shell.folder.replay_log, cfg.replay.log_fsync_every_s)
        self.snapshot_stall_ms = 0.0
        keys = shell.keys
        self.transitions = shell.own(subscribe(shell.session, keys.transitions_all, capacity=256))
        self.priorities = shell.own(subscribe(shell.session, keys.replay_priorities, capacity=256))
        self.queries = shell.own(queryable(shell.session, keys.replay_sample, capacity=16))
        self._pending: deque[tuple[wire.TransitionBatch, bytes]] = deque()
        self._held: Counter[str] = Counter()
        self._pending_ids: set[tuple[str, str, int]] = set()
        self._hold_limit = HOLD_FACTOR * cfg.actor.max_in_flight
        self.budget = cfg.learner.total_steps
        self.dropped_over_window = 0
        self._acks: dict[str, tuple[str, int]] = {}
        self._ack_due: set[str] = set()
        self._ack_pubs: dict[str, zenoh.Publisher] = {}
        self._last_heartbeat = 0.0
        self._writer: threading.Thread | None = None
        self._last_snapshot = time.monotonic()
        self._rates = _Rates()

    def _replay_log(self, folder: Path) -> int:
        """Re-insert the logged batches the restored snapshot does not hold; returns how many."""
        replayed = 0
        sampled = self.core.sampled
        for tag, payload in read_segments(folder, self._covered_segment):
            if tag == SAMPLED:
                sampled = max(sampled, int.from_bytes(payload, "little"))
                continue
            batch = self._decode_batch(payload, "replay log")
            if batch is not None:
                replayed += int(
                    self.core.add(batch.data, batch.actor_id, batch.incarnation, batch.seq)
                )
        self.core.sampled = sampled
        if replayed:
            self.shell.log.info(
                "re-inserted %d batches from the append log (%d transitions now)",
                replayed,
                len(self.core),
            )
        return replayed

    def _decode_batch(self, payload: bytes, source: str) -> wire.TransitionBatch | None:
        """A transition batch checked once, here; what passes is trusted from then on.

        Observations must match the first batch ever decoded (or the restored snapshot's),
        so a batch of another shape or dtype is rejected before it can reach the storage.
        """
        obs = self._obs
        batch = self.shell.decode(
            payload,
            wire.TransitionBatch,
            source,
            obs_shape=None if obs is None else obs[0],
            obs_dtype=None if obs is None else obs[1],
        )
        if batch is not None and obs is None:
            first = batch.data["observation"]
            self._obs = (tuple(first.shape[1:]), first.numpy().dtype)
        return batch

    def run(self) -> None:
        """Serve until stopped, then write a final snapshot (not when orphaned: the append
        log already holds every insert since the last one, and a restart replays it)."""
        shell = self.shell
        while not shell.stop.is_set():
            busy = self._insert() + self._answer() + self._prioritise()
            self._send_acks()
            if time.monotonic() - self._last_snapshot >= shell.cfg.replay.snapshot_every_s:
                self._snapshot(background=True)
            if shell.stats_due():
                self._publish_stats()
            if not busy:
                time.sleep(0.001)
        if shell.orphaned:
            shell.log.info("the launcher is gone: no final snapshot (the append log has it)")
        else:
            self._snapshot(background=False)
        self.log.close()
        self._publish_stats()

    def _publish_stats(self) -> None:
        stats = self.core.stats()
        self.shell.publish_stats(
            ReplayStats(
                **stats,
                **self._rates.update(stats),
                budget=self.budget,
                pending_batches=len(self._pending),
                dropped_over_window=self.dropped_over_window,
                replayed_from_log=self.replayed_from_log,
                log_bytes=self.log.bytes_written,
                snapshot_stall_ms=round(self.snapshot_stall_ms, 1),
            )
        )

    def _insert(self) -> int:
        """Drain the transitions channel always; insert while the rate limiter allows.

        Draining never waits on the limiter: a full channel would block Zenoh's receive
        threads, which also carry the learner's sample queries, and the limiter waits on those
        samples (a deadlock). Held batches wait in `_pending`, bounded per actor by flow
        control; a batch goes in when the limiter has room for its first transition, so a
        message larger than the limiter's window still gets in. Once the run's budget
        (`learner.total_steps` transitions) is inserted, nothing more is taken: the actors
        wait, and the run ends within one message of its budget. A batch is logged before it is
        inserted, and nothing is inserted once the run folder belongs to a newer generation.
        """
        count = 0
        for sample in self.transitions.drain(limit=64):
            count += 1
            payload = sample.payload.to_bytes()
            batch = self._decode_batch(payload, str(sample.key_expr))
            if batch is None:
                continue
            message_id = (batch.actor_id, batch.incarnation, batch.seq)
            if message_id in self._pending_ids:
                self.core.count_duplicate(batch.actor_id)  # a resend of a held message
                continue
            if self.core.already_has(*message_id):
                self.core.count_duplicate(batch.actor_id)  # a resend of a logged message
                self._taken(batch)
                continue
            if self._held[batch.actor_id] >= self._hold_limit:
                self.dropped_over_window += 1
                continue
            self._held[batch.actor_id] += 1
            self._pending_ids.add(message_id)
            self._pending.append((batch, payload))
        while self._pending and self.core.inserted < self.budget and self.core.can_insert(1):
            if not self.shell.may_write():
                break
            batch, payload = self._pending.popleft()
            message_id = (batch.actor_id, batch.incarnation, batch.seq)
            self._held[batch.actor_id] -= 1
            self._pending_ids.discard(message_id)
            if self.core.already_has(*message_id):
                self.core.count_duplicate(batch.actor_id)
            else:
                self.log.append(payload)
                self.core.add(batch.data, *message_id)
                self.shell.recorder.transitions(batch, encoded=payload)
            self._taken(batch)
        return count

    def _taken(self, batch: wire.TransitionBatch) -> None:
        """Note that `batch` left the queue (inserted, duplicate or rejected): ack it, or as
        much of its incarnation as arrived without a gap (`ReplayCore.acked_through`)."""
        seq = self.core.acked_through(batch.actor_id, batch.incarnation, batch.seq)
        acked = self._acks.get(batch.actor_id)
        if acked is None or acked[0] != batch.incarnation or seq > acked[1]:
            self._acks[batch.actor_id] = (batch.incarnation, seq)
        self._ack_due.add(batch.actor_id)

    def _send_acks(self) -> None:
        """Acknowledge what was taken this turn; repeat every ack on the heartbeat."""
        now = time.monotonic()
        if now - self._last_heartbeat >= ACK_HEARTBEAT_S:
            self._last_heartbeat = now
            self._ack_due.update(self._acks)
        for actor in self._ack_due:
            incarnation, seq = self._acks[actor]
            ack = wire.InsertAck(actor, incarnation, seq, max(self._held[actor], 0))
            publisher = self._ack_publisher(actor)
            if publisher is not None:
                publisher.put(wire.encode(ack, self.shell.run))
        self._ack_due.clear()

    def _ack_publisher(self, actor: str) -> zenoh.Publisher | None:
        publisher = self._ack_pubs.get(actor)
        if publisher is None:
            try:
                key = self.shell.keys.replay_acks(actor)
            except ValueError as err:  # an actor id that is no key chunk gets no acks
                self.shell.log.warning("no acks for actor %r: %s", actor, err)
                self._acks.pop(actor, None)
                return None
            publisher = self._ack_pubs[actor] = self.shell.own(
                declare_publisher(self.shell.session, key, CONTROL)
            )
        return publisher

    def _answer(self) -> int:
        count = 0
        for query in self.queries.drain(limit=8):
            count += 1
            key = self.shell.keys.replay_sample
            payload = query.payload.to_bytes() if query.payload is not None else b""
            request = self.shell.decode(payload, wire.SampleRequest, "sample query")
            if request is None:
                answer(query, key, None, error="malformed sample request")
                continue
            size, min_size = len(self.core), self.core.min_size
            granted = self._grantable(request.batch_size, request.batches)
            if not granted:
                reason = (
                    f"replay holds {size} < min_size {min_size}"
                    if size < min_size
                    else "rate limiter: the learner is ahead of the actors"
                )
                reply: wire.Message = wire.NotReady(request.request_id, reason)
            else:
                batch, _ = self.core.sample(granted * request.batch_size)
                if self.shell.may_write():
                    self.log.append_sampled(self.core.sampled)
                reply = wire.SampleReply(request.request_id, batch)
            answer(query, key, wire.encode(reply, self.shell.run))
        return count

    def _grantable(self, batch_size: int, batches: int) -> int:
        """How many of the `batches` batches asked for the rate limiter allows now (0 .. k)."""
        for granted in range(min(batches, MAX_BATCHES_PER_REPLY), 0, -1):
            if self.core.can_sample(granted * batch_size):
                return granted
        return 0

    def _prioritise(self) -> int:
        count = 0
        for sample in self.priorities.drain(limit=64):
            count += 1
            update = self.shell.decode(sample.payload.to_bytes(), wire.PriorityUpdate, "priorities")
            if update is None:
                continue
            try:
                self.core.update_priorities(update.index, update.priority)
            except ValueError as err:
                self.shell.rejects.reject(wire.WireError(wire.Problem.SHAPE, str(err)))
        return count

    def _snapshot(self, background: bool) -> None:
        """Copy the replay now; write the copy in a thread (or here, when stopping).

        The copy starts a new log segment: the snapshot holds everything logged before it.
        Once it is durable, the segments the previous snapshot (now the fallback) covers are
        no longer needed, since both snapshots hold them.
        """
        if self._writer is not None:
            self._writer.join()
        if not self.shell.may_write():
            return
        start = time.monotonic()
        self._last_snapshot = start
        state = self.core.snapshot_state()
        state.meta["log_segment"] = self.log.rotate()
        self.snapshot_stall_ms = (time.monotonic() - start) * 1e3
        fallback_segment, self._covered_segment = (
            self._covered_segment,
            state.meta["log_segment"],
        )

        def write() -> None:
            ReplayCore.write_snapshot(state, self.snapshot_file)
            self.core.snapshots_written += 1
            self.log.drop_before(fallback_segment)

        if background:
            self._writer = threading.Thread(target=write, name="replay-snapshot", daemon=True)
            self._writer.start()
        else:
            write()
            self.shell.log.info("snapshot of %d transitions written", len(self.core))


class _Rates:
    """Insert and sample rates (transitions/s) from successive stats counters."""

    def __init__(self) -> None:
        self._last: tuple[float, int, int] | None = None

    def update(self, stats: dict) -> dict[str, float]:
        now = time.monotonic()
        inserted, sampled = int(stats["inserted"]), int(stats["sampled"])
        rates = {"insert_per_s": 0.0, "sample_per_s": 0.0}
        if self._last is not None:
            dt = max(now - self._last[0], 1e-6)
            rates = {
                "insert_per_s": round((inserted - self._last[1]) / dt, 1),
                "sample_per_s": round((sampled - self._last[2]) / dt, 1),
            }
        self._last = (now, inserted, sampled)
        return rates


def main(run_dir: Path, endpoints: Endpoints, service_id: str = "0") -> None:
    """Run the replay of the run in `run_dir` until SIGTERM."""
    run_service("replay", service_id, run_dir, endpoints, ReplayService)
