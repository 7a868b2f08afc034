"""Exact compaction of `next/observation` in the replay (`replay.compact_next_obs`).

Most transitions' next observation is bit for bit the observation of a later row of the same
message (the same env's next step), so replay stores it as an offset instead: column
``("next", "obs_ref")`` [N] int64 holds k >= 0 when the next observation is the
``observation`` of slot ``(i + k) % capacity``, and ``-(s + 1)`` when it sits in row s of a side
store (episode ends, a message's last row per env, anything without a bitwise match).

Why an offset stays valid: both rows were written by one ``extend``, in the ring's order, and
the ring overwrites in that order too, so slot i is overwritten no later than its target. A
side row is freed when the slot that owns it is overwritten; rows are handed out lowest index
first, so the side store's touched part stays as small as the unshared rows that are live
(``torch.empty`` of the full capacity is paged in only where written). Sampling rebuilds the
column from the same bits, so the learner's batches are identical to an uncompacted replay's,
and a snapshot holds the full layout (any replay restores it).
"""

from __future__ import annotations

import heapq

import torch
from tensordict import TensorDict

__all__ = ["NextObsCompactor", "NEXT_OBS", "OBS_REF"]

NEXT_OBS = ("next", "observation")
OBS_REF = ("next", "obs_ref")
"""The stored column that replaces `NEXT_OBS`: an offset to a slot, or a side-store row."""


def _row_hashes(rows: torch.Tensor) -> list[int]:
    """A hash per row [N, ...] of its bits (candidates only: a match is checked bitwise)."""
    raw = rows.reshape(rows.shape[0], -1).contiguous().view(torch.uint8).numpy()
    return [hash(row.tobytes()) for row in raw]


def _same_bits(a: torch.Tensor, b: torch.Tensor) -> bool:
    return torch.equal(a.contiguous().view(torch.uint8), b.contiguous().view(torch.uint8))


def _swap(td: TensorDict, old: str, new: str, value: torch.Tensor) -> None:
    """Replace ``td["next"][old]`` by `value` under the name `new`, at the same place among
    the keys (the wire writes columns in key order: the bytes stay today's)."""
    nested = td["next"]
    td["next"] = TensorDict(
        {new if key == old else key: value if key == old else nested[key] for key in nested.keys()},
        batch_size=nested.batch_size,
    )


class NextObsCompactor:
    """Packs transition batches for the storage and rebuilds `next/observation` from it.

    Args:
        capacity: the replay's capacity C (slots).
    """

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self.side: torch.Tensor | None = None
        """Next observations without a match [C, *obs] (allocated at the first batch)."""
        self._free: list[int] = []
        self._high = 0
        self.side_rows = 0
        """Side-store rows in use."""

    def pack(
        self, batch: TensorDict, slots: torch.Tensor, old_refs: torch.Tensor | None
    ) -> TensorDict:
        """The batch [N] in the stored layout, for slots [N] (the ring's next N, N <= C).

        Args:
            batch: transitions [N] in the wire layout.
            slots: where the storage will write each row.
            old_refs: the `OBS_REF` values [N] those slots hold now (None where empty).
        """
        obs, nxt = batch["observation"], batch[NEXT_OBS]
        if self.side is None:
            self.side = torch.empty((self.capacity, *obs.shape[1:]), dtype=obs.dtype)
        if old_refs is not None:
            self.release(old_refs)
        order = torch.arange(len(batch))
        refs = self._match(obs, nxt, order)
        return self._store(batch, refs, slots)

    def pack_ring(self, data: TensorDict, order: torch.Tensor) -> TensorDict:
        """All restored rows [n] (slot order) packed at once; `order` [n] lists their slots
        from the next to be overwritten to the last, so each offset points no earlier."""
        obs, nxt = data["observation"], data[NEXT_OBS]
        self.side = torch.empty((self.capacity, *obs.shape[1:]), dtype=obs.dtype)
        self._free, self._high, self.side_rows = [], 0, 0
        return self._store(data, self._match(obs, nxt, order), torch.arange(len(data)))

    def _match(self, obs: torch.Tensor, nxt: torch.Tensor, order: torch.Tensor) -> list[int]:
        """Per row (by position), the position of a row no earlier in `order` whose
        observation has the same bits as its next observation, or -1."""
        obs_hash, next_hash = _row_hashes(obs), _row_hashes(nxt)
        seen: dict[int, int] = {}
        target = [-1] * len(obs)
        for i in reversed(order.tolist()):
            seen[obs_hash[i]] = i
            j = seen.get(next_hash[i])
            if j is not None and _same_bits(obs[j], nxt[i]):
                target[i] = j
        return target

    def _store(self, batch: TensorDict, target: list[int], slots: torch.Tensor) -> TensorDict:
        assert self.side is not None
        refs = torch.empty(len(batch), dtype=torch.int64)
        nxt = batch[NEXT_OBS]
        slot_list = slots.tolist()
        for i, j in enumerate(target):
            if j >= 0:
                refs[i] = (slot_list[j] - slot_list[i]) % self.capacity
                continue
            row = heapq.heappop(self._free) if self._free else self._next_row()
            self.side[row] = nxt[i]
            self.side_rows += 1
            refs[i] = -(row + 1)
        packed = batch.copy()
        _swap(packed, NEXT_OBS[1], OBS_REF[1], refs)
        return packed

    def _next_row(self) -> int:
        self._high += 1
        return self._high - 1

    def release(self, refs: torch.Tensor) -> None:
        """Free the side rows that the overwritten slots' `OBS_REF` values [k] own."""
        for ref in refs[refs < 0].tolist():
            heapq.heappush(self._free, -ref - 1)
            self.side_rows -= 1

    def unpack(self, td: TensorDict, index: torch.Tensor, observation: torch.Tensor) -> None:
        """Replace `OBS_REF` in rows `td` [B] (slots `index` [B]) by `NEXT_OBS`, rebuilt
        from the stored `observation` column [C, ...] and the side store."""
        refs = td[OBS_REF]
        shared = refs >= 0
        rows = (index + refs.clamp_min(0)) % self.capacity
        nxt = observation.index_select(0, rows)
        if not bool(shared.all()):
            assert self.side is not None
            nxt[~shared] = self.side.index_select(0, -refs[~shared] - 1)
        _swap(td, OBS_REF[1], NEXT_OBS[1], nxt)
