"""Replay core: the experience replay of DQN / Deep ADFQ (thesis 5.2) with the bookkeeping a
distributed replay service needs, and no sockets or threads.

Storage and sampling are TorchRL's: a ``ReplayBuffer`` over a ``LazyTensorStorage`` (RAM) or,
with ``replay.storage = "memmap"``, a ``LazyMemmapStorage`` (files in ``memmap_dir``, so the
capacity may exceed RAM), with a ``RandomSampler`` (uniform, with replacement) or a
``PrioritizedSampler`` (proportional prioritised replay [111], alpha / beta, importance
weights). On top of it:

* a samples-per-insert rate limiter with an error window, Reverb's ``SampleToInsertRatio``:
  with ``spi`` the target ratio, ``m`` the minimum size and ``e`` the window,
  ``diff = inserted * spi - sampled`` must stay within ``[spi * m - e, spi * m + e]`` once ``m``
  items were inserted; ``can_sample(n)`` / ``can_insert(n)`` say whether an action keeps it so
  (the service delays the learner or the actors accordingly; ``spi = 0`` only enforces ``m``);
* per-actor sequence accounting: ``add(batch, actor_id, incarnation, seq)`` counts gaps
  (missing sequence numbers, i.e. lost messages; an incarnation numbers its messages from 0,
  so a first message numbered k counts k lost before it), duplicates (a sequence number
  already seen in the same incarnation; dropped) and restarts (a new incarnation of an actor);
* snapshots that hold the buffer only for a copy: ``snapshot_state()`` clones the filled part
  of the storage (and priorities, writer cursor, counters) and ``write_snapshot`` writes that
  copy to disk (safetensors + JSON metadata, atomic rename), so a service can sample and insert
  again while the file is written; ``restore`` replaces the contents with a snapshot. A memmap
  buffer is its own copy: its snapshot holds no rows, only the metadata (and priorities) of that
  moment, written after the memmap files are fsynced; ``restore`` reopens the files in place.
  That is exact together with an append log written *before* each insert (the service's order):
  every slot written after the snapshot is written again, with the same rows, when the log's
  batches since it are re-inserted, and the other slots still hold what the snapshot saw.

With ``replay.compact_next_obs`` the storage keeps ``next/observation`` only where it is not a
later row's observation (``services.replay.compact``); samples and snapshots are unchanged.

Thread-safety: none inside. A service that writes snapshots on another thread must hold its own
lock around every call into the core and release it before ``write_snapshot``.

A transition batch is a TensorDict [N] in the one layout of
``services.plumbing.wire.TRANSITION_COLUMNS``
(what ``ActorCore`` makes and the loss reads). It is trusted: the actors' batches were checked
once, when the wire decoded them (shapes, dtypes, finite values, the replay's obs shape), and
the inline trainer's come straight from its actor. ``sample`` returns the same layout plus
``priority_weight`` [B] and ``index`` [B] (TorchRL's sampled-batch keys).
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from safetensors import safe_open
from safetensors.torch import load_file, save_file
from tensordict import TensorDict
from torchrl.data import (
    LazyMemmapStorage,
    LazyTensorStorage,
    PrioritizedSampler,
    RandomSampler,
    ReplayBuffer,
    TensorStorage,
)

from adfq.config import ReplayConfig
from services.plumbing.atomic import write_durably
from services.replay.compact import OBS_REF, NextObsCompactor

# TorchRL announces every storage it allocates at INFO, in colour, on its own stdout handler;
# a service's console and log files keep only TorchRL's warnings.
logging.getLogger("torchrl").setLevel(logging.WARNING)

__all__ = ["ReplayCore", "ReplaySnapshot", "SNAPSHOT_SCHEMA"]

MAX_MISSING = 1024
"""Per actor, how many skipped sequence numbers are remembered so that a late one still counts."""
SNAPSHOT_SCHEMA = "adfq.replay.snapshot/2"
"""Version 2: the TensorDict layout (flattened keys, `data.next.observation`, ...); its
``storage`` entry ("memmap": no rows, they stay in the memmap files) is "memory" when absent."""


@dataclass
class _ActorTrack:
    incarnation: str
    last_seq: int
    messages: int = 0
    transitions: int = 0
    gaps: int = 0
    duplicates: int = 0
    restarts: int = 0
    missing: list[int] = field(default_factory=list)
    """Sequence numbers skipped so far (the newest MAX_MISSING): a late one still gets in."""

    def seen(self, incarnation: str, seq: int) -> bool:
        """Whether message `seq` of `incarnation` was inserted already."""
        return incarnation == self.incarnation and seq <= self.last_seq and seq not in self.missing


@dataclass
class ReplaySnapshot:
    """An in-memory copy of the replay, taken by ``snapshot_state`` and written outside a lock."""

    data: dict[str, torch.Tensor]
    priorities: torch.Tensor | None
    meta: dict[str, Any] = field(default_factory=dict)
    memmap_dir: Path | None = None
    """The memmap files to fsync before the snapshot is written (memmap storage only)."""


class ReplayCore:
    """TorchRL replay with rate limiting, per-actor sequence accounting and snapshots.

    Args:
        cfg: the ``replay`` section of the run config; a run passes
            ``RunConfig.replay_schedule()`` (the learner's schedule filled in). Fields left None
            here mean: ``min_size`` 1, ``samples_per_insert`` 0 (no limiter), ``error_window``
            ``2 max(1, spi)``.
        seed: seed of the sampler's generator (same seed and same calls -> same samples).
        memmap_dir: the folder of the memmap storage's files (reopened by ``restore``); None
            with ``storage = "memmap"`` uses a temporary folder, and such a replay cannot be
            snapshotted.

    Raises:
        ValueError: when the rate limiter's error window is too small to ever let both the
            learner and the actors proceed (Reverb requires e >= 2 max(1, spi)).
    """

    def __init__(self, cfg: ReplayConfig, *, seed: int = 0, memmap_dir: Path | None = None) -> None:
        spi = cfg.samples_per_insert or 0.0
        window = 2 * max(1.0, spi) if cfg.error_window is None else cfg.error_window
        if spi > 0 and window < 2 * max(1.0, spi):
            raise ValueError(
                f"replay.error_window: must be >= 2*max(1, samples_per_insert) = "
                f"{2 * max(1.0, spi)} (got {window})"
            )
        self.cfg = cfg
        self.min_size: int = cfg.min_size or 1
        self.samples_per_insert: float = spi
        self.error_window: float = window
        self._seed = seed
        self.memmap_dir = None if memmap_dir is None else Path(memmap_dir)
        self._reset()

    def _reset(self, storage: TensorStorage | None = None) -> None:
        """Empty the replay (or adopt `storage`, already filled) with a fresh sampler."""
        cfg = self.cfg
        sampler = (
            PrioritizedSampler(cfg.capacity, cfg.alpha, cfg.beta, eps=cfg.priority_eps)
            if cfg.prioritized
            else RandomSampler()
        )
        if storage is None and cfg.storage == "memmap":
            storage = LazyMemmapStorage(cfg.capacity, scratch_dir=self.memmap_dir, existsok=True)
        elif storage is None:
            storage = LazyTensorStorage(cfg.capacity)
        self._generator = torch.Generator().manual_seed(self._seed)
        self._buffer = ReplayBuffer(storage=storage, sampler=sampler, generator=self._generator)
        self._compact = NextObsCompactor(cfg.capacity) if cfg.compact_next_obs else None
        self._columns: list[tuple[tuple[str, ...], torch.Tensor]] = []
        self._columns_of: object = None
        self.obs_spec: tuple[tuple[int, ...], torch.dtype] | None = None
        """Shape and dtype of one stored observation, fixed by the first batch (for decode)."""
        self._actors: dict[str, _ActorTrack] = {}
        self.inserted = 0
        self.sampled = 0
        self.priority_updates = 0
        self.snapshots_written = 0
        self.restored_from: str | None = None
        self.restored_meta: dict[str, Any] = {}

    def __len__(self) -> int:
        return len(self._buffer)

    # ---- rate limiter ---------------------------------------------------------------------

    def can_sample(self, num_samples: int = 1) -> bool:
        """Whether ``num_samples`` items may be sampled now (min size, then the ratio window)."""
        if len(self) < self.min_size or self.inserted < self.min_size:
            return False
        spi = self.samples_per_insert
        if spi <= 0:
            return True
        min_diff = spi * self.min_size - self.error_window
        return self.inserted * spi - (self.sampled + num_samples) >= min_diff

    def can_insert(self, num_inserts: int = 1) -> bool:
        """Whether ``num_inserts`` items may be inserted now without running ahead of sampling."""
        spi = self.samples_per_insert
        if spi <= 0 or self.inserted + num_inserts <= self.min_size:
            return True
        max_diff = spi * self.min_size + self.error_window
        return (self.inserted + num_inserts) * spi - self.sampled <= max_diff

    # ---- insert ---------------------------------------------------------------------------

    def add(
        self,
        batch: TensorDict,
        actor_id: str | int = "local",
        incarnation: str | int = 0,
        seq: int | None = None,
    ) -> bool:
        """Insert a batch of N transitions from one actor message.

        Args:
            batch: TensorDict [N] (layout in the module docstring), already validated.
            actor_id: the sending actor.
            incarnation: changes whenever the actor restarts.
            seq: the actor's per-incarnation message number (0, 1, 2, ...); None skips the
                sequence accounting (inline use).

        Returns:
            True if inserted; False if dropped as a duplicate.
        """
        n = int(batch.batch_size[0])
        if seq is not None and not self._track(str(actor_id), str(incarnation), int(seq), n):
            return False
        if self.obs_spec is None:
            obs = batch["observation"]
            self.obs_spec = (tuple(obs.shape[1:]), obs.dtype)
        if self._compact is None:
            self._buffer.extend(batch)
        else:  # in chunks of at most the capacity, so that no chunk overwrites itself
            for start in range(0, n, self.cfg.capacity):
                self._buffer.extend(self._pack(batch[start : start + self.cfg.capacity]))
        self.inserted += n
        return True

    def _pack(self, batch: TensorDict) -> TensorDict:
        """`batch` [N <= C] compacted for the N slots the writer fills next."""
        assert self._compact is not None
        cursor = int(self._buffer.writer.state_dict()["_cursor"])
        slots = (cursor + torch.arange(len(batch))) % self.cfg.capacity
        old_refs = None
        if len(self):
            refs = dict(self._stored_columns())[OBS_REF]
            old_refs = refs.index_select(0, slots[slots < len(self)])
        return self._compact.pack(batch, slots, old_refs)

    def already_has(self, actor_id: str | int, incarnation: str | int, seq: int) -> bool:
        """Whether message `seq` of this actor incarnation was inserted already (a resend)."""
        track = self._actors.get(str(actor_id))
        return track is not None and track.seen(str(incarnation), seq)

    def acked_through(self, actor_id: str | int, incarnation: str | int, seq: int) -> int:
        """The highest sequence number of this actor incarnation below which none is missing,
        given that message `seq` was just taken: what an acknowledgement may promise.

        A message that never arrived (sent before the route to replay existed) leaves a gap;
        acknowledging past it would let the actor drop it from its outbox unsent, so the ack
        stops short of it until the actor resends it. For an incarnation that is not the
        actor's latest, `seq` itself.
        """
        track = self._actors.get(str(actor_id))
        if track is None or track.incarnation != str(incarnation):
            return seq
        return min(track.missing) - 1 if track.missing else track.last_seq

    def count_duplicate(self, actor_id: str | int) -> None:
        """Count a resent message the caller dropped before `add` (see `already_has`)."""
        track = self._actors.get(str(actor_id))
        if track is not None:
            track.duplicates += 1

    def _track(self, actor: str, incarnation: str, seq: int, n: int) -> bool:
        track = self._actors.get(actor)
        if track is None:
            track = self._actors[actor] = _ActorTrack(incarnation, -1)
        elif incarnation != track.incarnation:
            track.restarts += 1
            track.incarnation = incarnation
            track.last_seq = -1
        if track.seen(incarnation, seq):
            track.duplicates += 1
            return False
        if seq < track.last_seq:  # a late message of a gap (e.g. resent): no longer missing
            track.missing.remove(seq)
            track.gaps -= 1
        else:
            skipped = range(track.last_seq + 1, seq)
            track.gaps += len(skipped)
            track.missing = [*track.missing, *skipped][-MAX_MISSING:]
            track.last_seq = seq
        track.messages += 1
        track.transitions += n
        return True

    # ---- sample / priorities ----------------------------------------------------------------

    def sample(self, batch_size: int) -> tuple[TensorDict, torch.Tensor]:
        """Draw a minibatch (with replacement).

        Args:
            batch_size: B >= 1.

        Returns:
            (TensorDict [B] in the stored layout plus ``priority_weight`` [B] float32 importance
            weights (ones for uniform replay) and ``index`` [B] int64; the same indices [B],
            for ``update_priorities``).

        Raises:
            ValueError: B < 1 or an empty replay.
        """
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        if len(self) == 0:
            raise ValueError("cannot sample from an empty replay")
        # TorchRL's sampler draws the indices; the rows are gathered column by column, a few
        # microseconds each, instead of through ReplayBuffer.sample's TensorDict indexing.
        storage = self._buffer.storage
        raw, info = self._buffer.sampler.sample(storage, batch_size)
        index = torch.as_tensor(raw).long()
        weight = info.get("priority_weight")
        td = self._rows(index)
        td["priority_weight"] = (
            torch.ones(batch_size) if weight is None else torch.as_tensor(weight).float()
        )
        td["index"] = index
        self.sampled += batch_size
        return td, index

    def _rows(self, index: torch.Tensor) -> TensorDict:
        """Stored rows `index` [B] in the wire layout (``next/observation`` rebuilt if compact)."""
        td = _gather(self._stored_columns(), index)
        if self._compact is not None:
            self._compact.unpack(td, index, dict(self._stored_columns())[("observation",)])
        return td

    def _stored_columns(self) -> list[tuple[tuple[str, ...], torch.Tensor]]:
        """The storage's column tensors [capacity, ...] by key path (looked up again only when
        the storage's TensorDict was replaced)."""
        stored = self._buffer.storage._storage
        if self._columns_of is not stored:
            self._columns = [
                (key if isinstance(key, tuple) else (key,), column)
                for key, column in stored.items(include_nested=True, leaves_only=True)
            ]
            self._columns_of = stored
        return self._columns

    def update_priorities(self, indices: torch.Tensor, priorities: torch.Tensor) -> None:
        """Set new priorities [B] for sampled indices [B]; no-op when uniform.

        The priorities are trusted (finite, >= 0, as many as indices: the learner's own, or a
        decoded `wire.PriorityUpdate`); only what the wire cannot know is checked here.

        Raises:
            ValueError: indices outside the replay (e.g. sampled before a restore).
        """
        indices = torch.as_tensor(indices).long().reshape(-1)
        if indices.numel() and (int(indices.min()) < 0 or int(indices.max()) >= len(self)):
            raise ValueError(f"priority indices must lie in [0, {len(self)})")
        self.priority_updates += 1
        if self.cfg.prioritized:
            self._buffer.update_priority(indices, torch.as_tensor(priorities).float().reshape(-1))

    def _priorities(self, n: int) -> tuple[torch.Tensor | None, float | None]:
        """The raw priorities [n] of the stored rows and the sampler's max priority."""
        if not self.cfg.prioritized:
            return None, None
        tree, max_priority = _priority_state(self._buffer.sampler, n)
        if self.cfg.alpha == 0:
            return torch.ones(n), max_priority
        # The sum tree holds (p + eps)^alpha; invert it to get the raw priorities back.
        raw = tree.double().pow(1.0 / self.cfg.alpha) - self.cfg.priority_eps
        return raw.clamp_min(0.0).float(), max_priority

    # ---- snapshots ----------------------------------------------------------------------------

    def snapshot_state(self) -> ReplaySnapshot:
        """Copy the replay's contents (the only part that needs exclusive access); of a memmap
        buffer, only its metadata and priorities.

        Raises:
            ValueError: a memmap buffer in a temporary folder (no ``memmap_dir``).
        """
        n = len(self)
        memmap = self.cfg.storage == "memmap"
        if memmap and self.memmap_dir is None:
            raise ValueError("a memmap replay without memmap_dir cannot be snapshotted")
        data: dict[str, torch.Tensor] = {}
        if n and not memmap:
            stored = self._rows(torch.arange(n)).flatten_keys(".")
            data = {k: v.clone() for k, v in stored.items()}
        priorities, max_priority = self._priorities(n)
        meta = {
            "schema": SNAPSHOT_SCHEMA,
            "storage": self.cfg.storage,
            "size": n,
            "capacity": self.cfg.capacity,
            "prioritized": self.cfg.prioritized,
            "writer": {k: int(v) for k, v in self._buffer.writer.state_dict().items()},
            "max_priority": max_priority,
            "counters": {
                "inserted": self.inserted,
                "sampled": self.sampled,
                "priority_updates": self.priority_updates,
            },
            "actors": {a: {**vars(t), "missing": list(t.missing)} for a, t in self._actors.items()},
        }
        return ReplaySnapshot(
            data=data,
            priorities=priorities,
            meta=meta,
            memmap_dir=self.memmap_dir if memmap else None,
        )

    @staticmethod
    def write_snapshot(snap: ReplaySnapshot, path: str | Path) -> Path:
        """Write a snapshot durably (fsynced temp file renamed into place; the previous
        snapshot is kept beside it, ``services.plumbing.atomic``).

        Returns:
            The final path.
        """
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        if snap.memmap_dir is not None:
            _fsync_tree(snap.memmap_dir)
        tensors = {f"data.{k}": v.contiguous() for k, v in snap.data.items()}
        if snap.priorities is not None:
            tensors["priorities"] = snap.priorities.contiguous()
        metadata = {"meta": json.dumps(snap.meta)}
        write_durably(path, lambda tmp: save_file(tensors, str(tmp), metadata=metadata))
        return path

    def snapshot(self, path: str | Path) -> Path:
        """``snapshot_state`` then ``write_snapshot`` in one call (single-threaded use)."""
        path = self.write_snapshot(self.snapshot_state(), path)
        self.snapshots_written += 1
        return path

    def restore(self, path: str | Path) -> None:
        """Replace the replay's contents, priorities, cursor and counters with a snapshot.

        Restoring the same file twice leaves the same contents (it never appends).

        Raises:
            FileNotFoundError: no such file.
            ValueError: not a replay snapshot, or one made with another capacity / sampler /
                storage, or a memmap snapshot whose files are missing or of another capacity.
        """
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(path)

        with safe_open(str(path), framework="pt") as f:
            raw_meta = (f.metadata() or {}).get("meta")
        if raw_meta is None:
            raise ValueError(f"{path}: not a replay snapshot (no metadata)")
        meta = json.loads(raw_meta)
        if meta.get("schema") != SNAPSHOT_SCHEMA:
            raise ValueError(f"{path}: snapshot schema {meta.get('schema')!r} != {SNAPSHOT_SCHEMA}")
        if meta["capacity"] != self.cfg.capacity or meta["prioritized"] != self.cfg.prioritized:
            raise ValueError(
                f"{path}: snapshot capacity/prioritized {meta['capacity']}/{meta['prioritized']} "
                f"!= config {self.cfg.capacity}/{self.cfg.prioritized}"
            )
        storage = meta.get("storage", "memory")
        if storage != self.cfg.storage:
            raise ValueError(f"{path}: snapshot storage {storage!r} != config {self.cfg.storage!r}")
        tensors = load_file(str(path))
        data = {k.removeprefix("data."): v for k, v in tensors.items() if k.startswith("data.")}
        n = int(meta["size"])
        if storage == "memmap" and n:
            self._reset(self._reopen_memmap(n))
            obs = self._buffer.storage.get(torch.arange(1))["observation"]
            self.obs_spec = (tuple(obs.shape[1:]), obs.dtype)
        else:
            self._reset()
        if n and storage == "memory":
            self.obs_spec = (tuple(data["observation"].shape[1:]), data["observation"].dtype)
            rows = TensorDict(data, batch_size=[n]).unflatten_keys(".")
            if self._compact is not None:  # offsets must point at slots overwritten no earlier
                cursor = int(meta["writer"]["_cursor"]) if n == self.cfg.capacity else 0
                rows = self._compact.pack_ring(rows, (cursor + torch.arange(n)) % n)
            self._buffer.extend(rows)
        if n and self.cfg.prioritized and "priorities" in tensors:
            self._buffer.update_priority(torch.arange(n), tensors["priorities"])
            _set_max_priority(self._buffer.sampler, meta["max_priority"])
        self._buffer.writer.load_state_dict(meta["writer"])
        counters = meta["counters"]
        self.inserted = int(counters["inserted"])
        self.sampled = int(counters["sampled"])
        self.priority_updates = int(counters["priority_updates"])
        self._actors = {a: _ActorTrack(**t) for a, t in meta["actors"].items()}
        self.restored_from = str(path)
        self.restored_meta = meta

    def _reopen_memmap(self, n: int) -> TensorStorage:
        """A storage over the memmap files in ``memmap_dir`` as they are, holding n rows."""
        if self.memmap_dir is None or not (self.memmap_dir / "meta.json").exists():
            raise ValueError(f"memmap snapshot: no memmap files in {self.memmap_dir}")
        columns = TensorDict.load_memmap(self.memmap_dir)
        if columns.batch_size[0] != self.cfg.capacity:
            raise ValueError(
                f"{self.memmap_dir}: memmap capacity {columns.batch_size[0]} != config "
                f"{self.cfg.capacity}"
            )
        storage = TensorStorage(columns, max_size=self.cfg.capacity)
        storage.load_state_dict({"_storage": {}, "initialized": True, "_len": n})
        return storage

    # ---- stats --------------------------------------------------------------------------------

    def stats(self) -> dict[str, Any]:
        """Counters for the service's stats topic: sizes, rates' numerators, per-actor health."""
        return {
            "size": len(self),
            "capacity": self.cfg.capacity,
            "inserted": self.inserted,
            "sampled": self.sampled,
            "priority_updates": self.priority_updates,
            "snapshots_written": self.snapshots_written,
            "gaps": sum(t.gaps for t in self._actors.values()),
            "duplicates": sum(t.duplicates for t in self._actors.values()),
            "restarts": sum(t.restarts for t in self._actors.values()),
            "actors": {
                a: {k: v for k, v in vars(t).items() if k != "missing"}
                for a, t in self._actors.items()
            },
            "can_sample": self.can_sample(),
            "can_insert": self.can_insert(),
            "restored_from": self.restored_from,
        }


def _gather(columns: list[tuple[tuple[str, ...], torch.Tensor]], index: torch.Tensor) -> TensorDict:
    """Rows ``index`` [B] of the stored columns as a TensorDict [B] in the stored layout."""
    out: dict[str, Any] = {}
    for path, column in columns:
        node = out
        for part in path[:-1]:
            node = node.setdefault(part, {})
        node[path[-1]] = column.index_select(0, index)
    return TensorDict(out, batch_size=[index.shape[0]])


def _priority_state(sampler: PrioritizedSampler, n: int) -> tuple[torch.Tensor, float | None]:
    """The sum tree's leaves [n] ((p + eps)^alpha) and the raw max priority of `sampler`.

    The one place that reads TorchRL's priority internals, because its public API does not
    cover a snapshot: ``state_dict()`` hands back the private C++ segment trees and the
    ``_max_priority`` (value, index) tuple under those names (not tensors safetensors can
    store), and ``dumps`` writes a folder of its own in place (not atomic, not inside our
    fsynced snapshot file) with a Python loop over the whole capacity. So the public
    ``state_dict()`` is read here, by its private keys.
    """
    state = sampler.state_dict()
    value = state["_max_priority"][0]
    leaves = torch.as_tensor(state["_sum_tree"][torch.arange(n)])
    return leaves, None if value is None else float(value)


def _set_max_priority(sampler: PrioritizedSampler, value: float | None) -> None:
    """Give `sampler` a snapshot's max priority (new rows get it) through its public
    ``state_dict`` / ``load_state_dict``; the counterpart of ``_priority_state``, same reason."""
    state = sampler.state_dict()
    state["_max_priority"] = None if value is None else (torch.tensor(value), None)
    sampler.load_state_dict(state)


def _fsync_tree(folder: Path) -> None:
    """fsync every memmap file under `folder`: the rows written through the mapping reach the
    disk before a snapshot that counts them (Linux writes a shared mapping's dirty pages back
    on ``fsync`` of the file)."""
    for path in sorted(folder.rglob("*.memmap")):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
