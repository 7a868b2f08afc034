"""The replay's append log: every inserted transition batch, in order, since the last snapshot.

A snapshot is the whole buffer and costs a copy, so it is taken every few minutes; the log
covers the time between. Each inserted batch's wire bytes are appended (a `BATCH` record,
zstd-compressed, length and CRC32 framed) with one unbuffered `write` before replay
acknowledges the batch; each sample reply appends a `SAMPLED` record with the running count of
sampled items, so a restart restores the rate limiter's position too (otherwise the learner
could sample the whole log again). A replay killed by SIGKILL has every acknowledged batch in
the page cache (``fsync_every_s`` bounds what a power loss may take). Records are grouped in
numbered segments; a snapshot starts a new segment and remembers its number, so a restart
loads the snapshot and re-inserts the segments from that number on. A torn last record (a kill
mid-write) ends its segment; everything before it is read.
"""

from __future__ import annotations

import os
import struct
import time
import zlib
from collections.abc import Iterator
from pathlib import Path

import zstandard

__all__ = ["BATCH", "SAMPLED", "ReplayLog", "read_segments"]

BATCH = b"B"
"""Record tag: the wire bytes of one inserted `TransitionBatch`."""
SAMPLED = b"S"
"""Record tag: the replay's total of sampled items after a sample reply (8-byte little-endian)."""

_HEADER = struct.Struct("<II")
"""Per record: compressed length, CRC32 of the compressed bytes."""
_SUFFIX = ".log"
MAX_RECORD_BYTES = 1 << 30
"""A length field above this is a torn or foreign record, not a batch."""


def _segment_path(folder: Path, number: int) -> Path:
    return folder / f"{number:08d}{_SUFFIX}"


def segment_numbers(folder: Path) -> list[int]:
    """The numbers of the segments in `folder`, ascending."""
    if not folder.is_dir():
        return []
    return sorted(int(p.stem) for p in folder.glob(f"*{_SUFFIX}") if p.stem.isdigit())


def read_segments(folder: Path, first: int) -> Iterator[tuple[bytes, bytes]]:
    """(tag, body) of every record in the segments numbered `first` or above, in order (torn
    tails skipped)."""
    decompressor = zstandard.ZstdDecompressor()
    for number in segment_numbers(folder):
        if number < first:
            continue
        data = _segment_path(folder, number).read_bytes()
        offset = 0
        while offset + _HEADER.size <= len(data):
            length, crc = _HEADER.unpack_from(data, offset)
            start, end = offset + _HEADER.size, offset + _HEADER.size + length
            if length > MAX_RECORD_BYTES or end > len(data):
                break
            body = data[start:end]
            if zlib.crc32(body) != crc:
                break
            record = decompressor.decompress(body)
            yield record[:1], record[1:]
            offset = end


class ReplayLog:
    """Appends records to numbered segments in `folder`; `rotate()` starts the next segment.

    Args:
        folder: the log's folder (created).
        fsync_every_s: fsync the open segment when its last fsync is this old (None: never;
            the OS writes it out in its own time, enough to survive the process being killed).
    """

    def __init__(self, folder: Path, fsync_every_s: float | None = 1.0) -> None:
        self.folder = folder
        folder.mkdir(parents=True, exist_ok=True)
        self._fsync_every_s = fsync_every_s
        self._compressor = zstandard.ZstdCompressor(level=1)
        numbers = segment_numbers(folder)
        self.segment = (numbers[-1] + 1) if numbers else 0
        self._fd = self._open(self.segment)
        self._last_fsync = time.monotonic()
        self.records = 0
        self.bytes_written = 0

    def _open(self, number: int) -> int:
        flags = os.O_WRONLY | os.O_CREAT | os.O_APPEND
        return os.open(_segment_path(self.folder, number), flags, 0o600)

    def append(self, payload: bytes, tag: bytes = BATCH) -> None:
        """Write one record (a single `write`, so a kill leaves it whole or torn, never mixed)."""
        body = self._compressor.compress(tag + payload)
        record = _HEADER.pack(len(body), zlib.crc32(body)) + body
        os.write(self._fd, record)
        self.records += 1
        self.bytes_written += len(record)
        now = time.monotonic()
        if self._fsync_every_s is not None and now - self._last_fsync >= self._fsync_every_s:
            os.fsync(self._fd)
            self._last_fsync = now

    def append_sampled(self, total: int) -> None:
        """Record the replay's running count of sampled items (after a sample reply)."""
        self.append(total.to_bytes(8, "little"), SAMPLED)

    def rotate(self) -> int:
        """Close the open segment and start the next; returns the new segment's number."""
        os.fsync(self._fd)
        os.close(self._fd)
        self.segment += 1
        self._fd = self._open(self.segment)
        return self.segment

    def drop_before(self, number: int) -> int:
        """Delete the segments numbered below `number` (a durable snapshot covers them)."""
        dropped = 0
        for old in segment_numbers(self.folder):
            if old < number:
                _segment_path(self.folder, old).unlink(missing_ok=True)
                dropped += 1
        return dropped

    def size_bytes(self) -> int:
        """Bytes the log's segments take on disk now."""
        paths = (_segment_path(self.folder, n) for n in segment_numbers(self.folder))
        return sum(p.stat().st_size for p in paths)

    def close(self) -> None:
        os.fsync(self._fd)
        os.close(self._fd)
