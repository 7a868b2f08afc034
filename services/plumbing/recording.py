"""MCAP recordings of a run: metrics, episodes and a sample of transitions, in the run folder.

Services keep a `Recorder` each: metrics and episode statistics go on JSON channels
(schema encoding "jsonschema", message encoding "json"), which Foxglove/Lichtblick plot
without extensions; every K-th `TransitionBatch` goes on a binary channel whose messages are
the `services.plumbing.wire` bytes (message encoding "safetensors"). Chunks are zstd-compressed.
Files roll
every N minutes and/or N messages, so a crash loses at most the open chunk of the newest file;
`close()` finishes the file (services call it when SIGTERM stops them).

`read_messages` reads finished files through the MCAP index and recovers unfinished ones
(writer killed before `finish()`) with the stream reader up to the last complete chunk.
`inspect` summarises a file per topic; `inspect_command` prints that summary for
`adfq-train record inspect FILE`. No thesis equations here; the recorded quantities are the
thesis's training curves and evaluation metrics (ch. 5-7).
"""

from __future__ import annotations

import json
import os
import re
import struct
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from services.plumbing import wire

JSON_ENCODING = "json"
"""Message encoding of metric and episode channels."""
TRANSITIONS_ENCODING = "safetensors"
"""Message encoding of the transitions channel: `services.plumbing.wire` bytes of a
`TransitionBatch`."""
EPISODES_TOPIC = "episodes"
TRANSITIONS_TOPIC = "transitions"

_MAGIC = b"\x89MCAP0\r\n"
_JSON_SCHEMA = json.dumps({"type": "object", "additionalProperties": True}).encode()
# A stream cut mid-record ends in one of these; everything before it was read.
_TORN_RECORD_ERRORS = (McapError, struct.error, ValueError, EOFError)


class _DirectFile:
    """A write-only file that hands every write to the OS at once.

    The MCAP writer emits whole records; writing them unbuffered means each completed chunk
    is on disk (in the page cache) the moment it is written, so it survives a SIGKILL.
    """

    def __init__(self, path: Path) -> None:
        self._file = open(path, "xb", buffering=0)

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        while view:
            written = self._file.write(view)
            view = view[written:]
        return len(data)

    def tell(self) -> int:
        return self._file.tell()

    def flush(self) -> None:
        """Nothing is buffered here."""

    def close(self) -> None:
        self._file.close()


class Recorder:
    """Writes a run's metrics, episodes and sampled transitions to rolling MCAP files.

    Files are `<folder>/<prefix>-<NNNNN>.mcap`, numbered on from the highest number already
    in the folder (a restarted service never overwrites its earlier files). Thread-safe.

    Args:
        folder: directory of the recordings (created if missing), usually the run folder.
        run: run name, stored in the file metadata and used to decode transitions.
        prefix: file name prefix, one per service (e.g. "learner", "actor-0").
        roll_minutes: start a new file after this many minutes (None: never by time).
        roll_messages: start a new file after this many messages (None: never by count).
        transitions_sample_every: record every K-th batch given to `transitions` (the 1st,
            K+1-th, ...); 0 records none.
        chunk_size: uncompressed bytes per MCAP chunk (the unit that survives a crash).
        flush_seconds: also close the open chunk when it is this old (None: only by size),
            bounding what a crash can lose.
        clock: monotonic clock in seconds, for rolling and flushing.

    Raises:
        ValueError: an argument out of range.
    """

    def __init__(
        self,
        folder: str | Path,
        run: str,
        *,
        prefix: str = "recording",
        roll_minutes: float | None = 30.0,
        roll_messages: int | None = None,
        transitions_sample_every: int = 100,
        chunk_size: int = 1024 * 1024,
        flush_seconds: float | None = 10.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not run:
            raise ValueError("run: must be a non-empty string")
        if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._-]*", prefix):
            raise ValueError(f"prefix: must be letters, digits, '.', '_', '-' (got {prefix!r})")
        if roll_minutes is not None and roll_minutes <= 0:
            raise ValueError(f"roll_minutes: must be > 0 or None (got {roll_minutes})")
        if roll_messages is not None and roll_messages < 1:
            raise ValueError(f"roll_messages: must be >= 1 or None (got {roll_messages})")
        if transitions_sample_every < 0:
            raise ValueError(
                f"transitions_sample_every: must be >= 0 (got {transitions_sample_every})"
            )
        if chunk_size < 1:
            raise ValueError(f"chunk_size: must be >= 1 (got {chunk_size})")
        if flush_seconds is not None and flush_seconds <= 0:
            raise ValueError(f"flush_seconds: must be > 0 or None (got {flush_seconds})")
        self.folder = Path(folder)
        self.run = run
        self.prefix = prefix
        self._roll_seconds = None if roll_minutes is None else roll_minutes * 60.0
        self._roll_messages = roll_messages
        self._sample_every = transitions_sample_every
        self._chunk_size = chunk_size
        self._flush_seconds = flush_seconds
        self._clock = clock
        # Reentrant, so a close() from a signal handler cannot deadlock the thread it interrupts.
        self._lock = threading.RLock()
        self._batches_seen = 0
        self._files: list[Path] = []
        self._closed = False
        # Per-file state, (re)set by _open_file.
        self._file: _DirectFile
        self._writer: Writer
        self._channels: dict[str, int] = {}
        self._json_schema = 0
        self._count = 0
        self._opened_at = self._last_flush = 0.0
        self.folder.mkdir(parents=True, exist_ok=True)
        self._open_file()

    # -- public -----------------------------------------------------------------------------

    @property
    def files(self) -> list[Path]:
        """Every file this recorder has written, oldest first (the last may be open)."""
        with self._lock:
            return list(self._files)

    def metric(self, topic: str, values: Mapping[str, Any], time_ns: int | None = None) -> None:
        """Record a JSON object on channel `topic` (e.g. "learner/loss", "eval").

        Args:
            topic: channel name; "episodes" and "transitions" are reserved.
            values: JSON object with finite numbers, str, bool, None, lists and nested objects.
            time_ns: log time in ns since the Unix epoch (default: now).

        Raises:
            ValueError: reserved or empty topic, values not JSON-serialisable or not finite.
            RuntimeError: the recorder is closed.
        """
        if not topic or topic in (EPISODES_TOPIC, TRANSITIONS_TOPIC):
            raise ValueError(f"topic: {topic!r} is empty or reserved")
        self._write_json(topic, values, time_ns)

    def episode(self, values: Mapping[str, Any], time_ns: int | None = None) -> None:
        """Record one finished episode's statistics (return, length, actor, ...) on "episodes".

        Raises:
            ValueError: values not JSON-serialisable or not finite.
            RuntimeError: the recorder is closed.
        """
        self._write_json(EPISODES_TOPIC, values, time_ns)

    def transitions(
        self,
        batch: wire.TransitionBatch,
        time_ns: int | None = None,
        encoded: bytes | None = None,
    ) -> bool:
        """Offer a transition batch; every K-th offered batch is recorded.

        Args:
            batch: the batch (as sent on the wire).
            time_ns: log time in ns since the Unix epoch (default: now).
            encoded: the batch's wire bytes when the caller has them (replay does), so they
                are recorded as received instead of encoded again.

        Returns:
            True if this batch was recorded.

        Raises:
            WireError: the batch does not pass wire validation.
            RuntimeError: the recorder is closed.
        """
        with self._lock:
            self._check_open()
            offered = self._batches_seen
            self._batches_seen += 1
            if self._sample_every == 0 or offered % self._sample_every != 0:
                return False
            data = encoded if encoded is not None else wire.encode(batch, self.run)
            self._add(TRANSITIONS_TOPIC, data, time_ns)
            return True

    def flush(self) -> None:
        """Close the open chunk and write it out, so it survives a crash of this process."""
        with self._lock:
            if not self._closed:
                self._writer.flush()
                self._last_flush = self._clock()

    def close(self) -> None:
        """Finish the current file (index and summary written); idempotent.

        Call it on the service's shutdown path (after SIGTERM set the stop flag), not from
        inside the signal handler while another call may be writing.
        """
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._finish_file()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- internals --------------------------------------------------------------------------

    def _write_json(self, topic: str, values: Mapping[str, Any], time_ns: int | None) -> None:
        try:
            data = json.dumps(dict(values), allow_nan=False).encode()
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{topic}: values are not finite JSON ({exc})") from exc
        with self._lock:
            self._check_open()
            self._add(topic, data, time_ns)

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"recorder {self.prefix!r} is closed")

    def _add(self, topic: str, data: bytes, time_ns: int | None) -> None:
        now = self._clock()
        if (self._roll_seconds is not None and now - self._opened_at >= self._roll_seconds) or (
            self._roll_messages is not None and self._count >= self._roll_messages
        ):
            self._finish_file()
            self._open_file()
        channel = self._channels.get(topic)
        if channel is None:
            channel = self._register(topic)
        stamp = time.time_ns() if time_ns is None else time_ns
        self._writer.add_message(channel, log_time=stamp, data=data, publish_time=stamp)
        self._count += 1
        if self._flush_seconds is not None and now - self._last_flush >= self._flush_seconds:
            self._writer.flush()
            self._last_flush = now

    def _register(self, topic: str) -> int:
        if topic == TRANSITIONS_TOPIC:
            meta = {"run": self.run, "wire_schema": str(wire.SCHEMA_VERSION)}
            channel = self._writer.register_channel(topic, TRANSITIONS_ENCODING, 0, meta)
        else:
            if self._json_schema == 0:
                self._json_schema = self._writer.register_schema(
                    "adfq.JsonObject", "jsonschema", _JSON_SCHEMA
                )
            channel = self._writer.register_channel(topic, JSON_ENCODING, self._json_schema)
        self._channels[topic] = channel
        return channel

    def _open_file(self) -> None:
        index = _next_index(self.folder, self.prefix)
        while True:
            path = self.folder / f"{self.prefix}-{index:05d}.mcap"
            try:
                self._file = _DirectFile(path)
                break
            except FileExistsError:
                index += 1
        self._writer = Writer(
            self._file,  # type: ignore[arg-type]
            chunk_size=self._chunk_size,
            compression=CompressionType.ZSTD,
        )
        self._writer.start(profile="", library="adfq-train")
        self._writer.add_metadata(
            "adfq", {"run": self.run, "prefix": self.prefix, "index": str(index)}
        )
        self._files.append(path)
        self._channels = {}
        self._json_schema = 0
        self._count = 0
        self._opened_at = self._last_flush = self._clock()

    def _finish_file(self) -> None:
        self._writer.finish()
        self._file.close()


def _next_index(folder: Path, prefix: str) -> int:
    pattern = re.compile(rf"{re.escape(prefix)}-(\d+)\.mcap")
    found = [int(m.group(1)) for p in folder.iterdir() if (m := pattern.fullmatch(p.name))]
    return max(found, default=-1) + 1


# --- reading --------------------------------------------------------------------------------------


def is_finished(path: str | Path) -> bool:
    """Whether the file ends with the MCAP magic, i.e. its writer called `finish()`."""
    with open(path, "rb") as f:
        size = f.seek(0, os.SEEK_END)
        if size < 2 * len(_MAGIC):
            return False
        f.seek(size - len(_MAGIC))
        return f.read() == _MAGIC


def _iter_raw(path: str | Path) -> Iterator[tuple[Channel, Message]]:
    """(channel, message) in file order; an unfinished file is read up to its torn end."""
    with open(path, "rb") as f:
        if f.read(len(_MAGIC)) != _MAGIC:
            raise ValueError(f"{path}: not an MCAP file")
        f.seek(0)
        if is_finished(path):
            for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
                yield channel, message
            return
        channels: dict[int, Channel] = {}
        records = StreamReader(f, record_size_limit=1 << 30).records
        while True:
            try:
                record = next(records)
            except StopIteration:
                return
            except _TORN_RECORD_ERRORS:
                return
            if isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message) and record.channel_id in channels:
                yield channels[record.channel_id], record


def _decode(channel: Channel, data: bytes) -> Any:
    if channel.message_encoding == JSON_ENCODING:
        return json.loads(data)
    if channel.message_encoding == TRANSITIONS_ENCODING:
        return wire.decode(data, wire.TransitionBatch, channel.metadata.get("run", ""))
    return data


def read_messages(
    path: str | Path, topics: set[str] | None = None
) -> Iterator[tuple[str, int, Any]]:
    """Iterate over a recording's messages, recovering an unfinished file.

    Args:
        path: an MCAP file written by `Recorder` (finished or not).
        topics: only these topics (default: all).

    Yields:
        `(topic, log_time_ns, decoded)`: decoded is a dict for JSON channels, a
        `wire.TransitionBatch` for the transitions channel, raw bytes otherwise.

    Raises:
        ValueError: the file is not MCAP; WireError: a recorded batch fails validation.
    """
    for channel, message in _iter_raw(path):
        if topics is None or channel.topic in topics:
            yield channel.topic, message.log_time, _decode(channel, message.data)


def recording_files(folder: str | Path, prefix: str | None = None) -> list[Path]:
    """The `.mcap` files in `folder` (only `prefix-*.mcap` if given), sorted by name."""
    pattern = "*.mcap" if prefix is None else f"{prefix}-*.mcap"
    return sorted(Path(folder).glob(pattern))


def inspect(path: str | Path) -> dict[str, Any]:
    """Summarise a recording per topic (decoding only one sample message per topic).

    Returns:
        `{"path", "finished", "size_bytes", "messages", "topics": {topic: {"encoding",
        "count", "first_ns", "last_ns", "sample"}}}`; sample is a short string.

    Raises:
        FileNotFoundError: no such file; ValueError: not an MCAP file.
    """
    topics: dict[str, dict[str, Any]] = {}
    total = 0
    for channel, message in _iter_raw(path):
        total += 1
        entry = topics.get(channel.topic)
        if entry is None:
            topics[channel.topic] = {
                "encoding": channel.message_encoding,
                "count": 1,
                "first_ns": message.log_time,
                "last_ns": message.log_time,
                "sample": _describe(_decode(channel, message.data)),
            }
        else:
            entry["count"] += 1
            entry["first_ns"] = min(entry["first_ns"], message.log_time)
            entry["last_ns"] = max(entry["last_ns"], message.log_time)
    return {
        "path": str(path),
        "finished": is_finished(path),
        "size_bytes": Path(path).stat().st_size,
        "messages": total,
        "topics": topics,
    }


def _describe(value: Any, limit: int = 120) -> str:
    if isinstance(value, wire.TransitionBatch):
        text = (
            f"actor={value.actor_id} seq={value.seq} v={value.weights_version} N={len(value)} "
            f"obs{list(value.data['observation'].shape[1:])} {value.data['observation'].dtype}"
        )
    elif isinstance(value, bytes):
        text = f"{len(value)} bytes"
    else:
        text = json.dumps(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def inspect_command(path: Path) -> None:
    """Summarise an MCAP recording: per topic, message count, time span and a sample.

    Works on unfinished files too (it reads them up to the last complete chunk).
    """
    from datetime import UTC, datetime

    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    console = Console()
    try:
        summary = inspect(path)
    except (FileNotFoundError, ValueError) as exc:
        console.print(f"[red]error:[/red] {escape(str(exc))}")
        raise SystemExit(2) from exc

    def clock(ns: int) -> str:
        return datetime.fromtimestamp(ns / 1e9, tz=UTC).strftime("%H:%M:%S.%f")[:-3]

    topics = summary["topics"]
    state = "finished" if summary["finished"] else "unfinished, recovered up to the last chunk"
    console.print(f"[bold]{escape(summary['path'])}[/bold]", soft_wrap=True)
    console.print(f"{summary['messages']} messages, {summary['size_bytes']} bytes, {state}")
    if topics:
        first = min(entry["first_ns"] for entry in topics.values())
        last = max(entry["last_ns"] for entry in topics.values())
        day = datetime.fromtimestamp(first / 1e9, tz=UTC).strftime("%Y-%m-%d")
        console.print(f"from {day} {clock(first)} to {clock(last)} UTC")
    table = Table()
    table.add_column("topic", overflow="fold", min_width=8)
    table.add_column("encoding", no_wrap=True)
    table.add_column("count", justify="right", no_wrap=True)
    table.add_column("first", no_wrap=True)
    table.add_column("last", no_wrap=True)
    for topic, entry in sorted(topics.items()):
        table.add_row(
            topic,
            entry["encoding"],
            str(entry["count"]),
            clock(entry["first_ns"]),
            clock(entry["last_ns"]),
        )
    console.print(table)
    for topic, entry in sorted(topics.items()):
        console.print(f"[bold]{escape(topic)}[/bold]: {escape(entry['sample'])}", highlight=False)
