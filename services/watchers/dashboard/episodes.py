"""The episode view's store: the evaluator's pictures (`metrics/frame`), a few per run.

`EpisodeFeed` subscribes to `adfq/<run>/metrics/frame` (or every run's) on the dashboard's
Zenoh session and hands each payload to `FrameStore.take`, which decodes it (`wire.EvalFrame`),
checks that it is a PNG no larger than `MAX_PNG_BYTES`, and keeps the newest `KEEP` per run.
A malformed picture is dropped and counted (`rejected`), logged once per kind of problem.
"""

from __future__ import annotations

import logging
import threading
from collections import deque
from dataclasses import dataclass
from typing import Any

import zenoh

from services.plumbing import wire
from services.plumbing.transport import ROOT, Keys, subscribe

log = logging.getLogger("adfq.dashboard")
KEEP = 24
"""Pictures kept per run (the slider's reach); at ~30 KB each a run holds under 1 MB."""
MAX_PNG_BYTES = 256 * 1024
"""Largest picture taken (the evaluator sends at most 200 000 bytes)."""
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@dataclass(frozen=True)
class Frame:
    """One kept picture: its number in the store, the evaluation it shows, the PNG."""

    seq: int
    version: int
    env_steps: int
    time_ns: int
    caption: str
    png: bytes

    def meta(self) -> dict[str, Any]:
        """What the page lists (the PNG itself is fetched by `seq`)."""
        return {
            "seq": self.seq,
            "version": self.version,
            "env_steps": self.env_steps,
            "time_ns": self.time_ns,
            "caption": self.caption,
            "bytes": len(self.png),
        }


class FrameStore:
    """The newest `keep` pictures of each run, thread-safe."""

    def __init__(self, keep: int = KEEP) -> None:
        self.keep = keep
        self.rejects = wire.RejectCounter(log, "episode picture")
        self._frames: dict[str, deque[Frame]] = {}
        self._seq = 0
        self._lock = threading.Lock()

    def take(self, run: str, payload: bytes, shown: str | None = None) -> Frame | None:
        """Decode and keep one picture of `run` (under the page's name `shown`, default
        `run`); None (counted in `rejects`) if malformed."""
        try:
            msg = wire.decode(payload, wire.EvalFrame, run, max_bytes=MAX_PNG_BYTES + 4096)
            png = msg.png.tobytes()
            if not png.startswith(PNG_SIGNATURE) or len(png) > MAX_PNG_BYTES:
                raise wire.WireError(wire.Problem.VALUE, f"not a PNG of <= {MAX_PNG_BYTES} bytes")
        except wire.WireError as err:
            self.rejects.reject(err, f"{ROOT}/{run}/metrics/frame")
            return None
        with self._lock:
            self._seq += 1
            frame = Frame(self._seq, msg.version, msg.env_steps, msg.time_ns, msg.caption, png)
            self._frames.setdefault(shown or run, deque(maxlen=self.keep)).append(frame)
        return frame

    def listing(self, run: str | None) -> list[dict[str, Any]]:
        """The run's kept pictures, oldest first, without their bytes."""
        with self._lock:
            return [f.meta() for f in self._frames.get(run or "", ())]

    def get(self, run: str, seq: int) -> Frame | None:
        """A kept picture by its number, or None (never had, or no longer kept)."""
        with self._lock:
            return next((f for f in self._frames.get(run, ()) if f.seq == seq), None)

    def latest_seq(self, run: str | None) -> int:
        """The number of the run's newest picture (0: none), to tell the page of a change."""
        with self._lock:
            frames = self._frames.get(run or "")
            return frames[-1].seq if frames else 0


class EpisodeFeed:
    """Moves pictures from Zenoh into a `FrameStore` from its own thread until `close()`.

    Args:
        session: the dashboard's open Zenoh session (the stats feed's).
        store: where pictures go.
        run: the run name, or None for every run on the network.
        shown: the page's name for `run`, under which its pictures are kept (None: `run`).
    """

    def __init__(
        self, session: zenoh.Session, store: FrameStore, run: str | None, shown: str | None = None
    ) -> None:
        self.store = store
        self.shown = shown
        key = Keys(run).metrics_frame if run is not None else f"{ROOT}/*/metrics/frame"
        self.inbox = subscribe(session, key, capacity=16)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="episode-feed", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while not self._stop.is_set():
            samples = self.inbox.drain(limit=16)
            for sample in samples:
                parts = str(sample.key_expr).split("/")
                if len(parts) > 2:
                    self.store.take(parts[1], sample.payload.to_bytes(), self.shown)
            if not samples:
                self._stop.wait(0.1)

    def close(self) -> None:
        """Stop the thread and undeclare the subscriber (idempotent)."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.inbox.close()
