"""Where a `Monitor` gets its numbers: a run's MCAP recordings, and live over Zenoh.

`load_recordings` replays the stats and evaluation results the services recorded
(`<run>/recordings/*.mcap`, unfinished files too), so a view opened late starts with the
history. `ZenohFeed` subscribes to stats, `metrics/eval` and liveliness of one run or of every
run on the network (`adfq/*/...`) and feeds them in from its own thread; subscribing before the
recordings are read, and dropping messages not newer than a service's last one, leaves neither
gaps nor duplicates where the two meet. `resolve_target` turns the command-line options
(`--connect`, `--run`, `--run-dir`) into an endpoint list and run name, as `status` does.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import zenoh

from services.plumbing import wire
from services.plumbing.rundir import RunDir
from services.plumbing.transport import ROOT, Keys, open_session, subscribe, watch_alive
from services.watchers.decode import EVAL_TOPIC, Record, decode_sample, read_recordings
from services.watchers.model import Monitor

__all__ = [
    "EVAL_TOPIC",
    "AliveChange",
    "StatsStream",
    "Target",
    "TargetError",
    "ZenohFeed",
    "load_recordings",
    "feed_monitor",
    "open_monitor",
    "resolve_target",
]
log = logging.getLogger("adfq.monitor")


class TargetError(ValueError):
    """The options do not name a reachable run (message: one line for the user)."""


@dataclass
class Target:
    """What to watch: Zenoh endpoints, a run name (None: every run) and its folder if known."""

    connect: list[str]
    run: str | None
    run_dir: Path | None


def resolve_target(connect: list[str] | None, run: str | None, run_dir: Path | None) -> Target:
    """Endpoints and run name from the options; `--run-dir` of a launch fills in the rest.

    Raises:
        TargetError: no endpoint known, or `--run-dir` is not a run folder.
    """
    if run_dir is not None:
        if not run_dir.is_dir():
            raise TargetError(f"--run-dir: {run_dir} is not a folder")
        state_path = RunDir(run_dir).launch_state
        if state_path.exists():
            try:
                state = json.loads(state_path.read_text())
            except json.JSONDecodeError as err:
                raise TargetError(f"--run-dir: {state_path} is not JSON ({err})") from err
            connect = connect or [state["endpoint"]]
            run = run or state["run"]
        elif not connect:
            raise TargetError(f"--run-dir: no launch.json in {run_dir}; give --connect too")
    if not connect:
        raise TargetError("give --connect ENDPOINT (the run's router) or --run-dir of a launch")
    if run is not None:
        try:
            Keys(run)
        except ValueError as err:
            raise TargetError(f"--run: {err}") from err
    return Target(list(connect), run, run_dir)


def load_recordings(monitor: Monitor, run: str, run_dir: Path) -> int:
    """Feed the stats and evaluation results recorded in `run_dir/recordings` into `monitor`.

    Messages go in time order across files. Returns the number of messages taken.
    """
    records = read_recordings(run_dir)
    with monitor.lock:
        model = monitor.model(run)
        if model is None:
            return 0
        return sum(model.take(record) for record in records)


@dataclass(frozen=True)
class AliveChange:
    """A liveliness token of service `role/service_id` came (alive) or went, at `time_ns`."""

    role: str
    service_id: str
    alive: bool
    time_ns: int

    @property
    def name(self) -> str:
        return f"{self.role}/{self.service_id}"


class StatsStream:
    """The stats, evaluation results and liveliness changes of one run (or of every run) on an
    open Zenoh session, decoded (`services.watchers.decode`) as they are pulled.

    Args:
        session: the session to subscribe on (its owner closes it).
        run: the run name, or None for every run on the network (`adfq/*/...`).
        evals: also subscribe to `metrics/eval`.
        alive: also watch liveliness tokens (with the tokens already there).
    """

    def __init__(
        self, session: zenoh.Session, run: str | None, evals: bool = True, alive: bool = True
    ) -> None:
        prefix = Keys(run).prefix if run is not None else f"{ROOT}/*"
        self.stats_in = subscribe(session, f"{prefix}/stats/**", capacity=8192)
        self.eval_in = (
            subscribe(session, f"{prefix}/metrics/eval", capacity=1024) if evals else None
        )
        self.alive_in = watch_alive(session, f"{prefix}/alive/**", history=True) if alive else None
        self.rejects = wire.RejectCounter(log, what="stats message")
        """Stats and evaluation messages dropped because they did not decode, by kind."""

    def drain(self, limit: int = 4096) -> list[tuple[str, Record | AliveChange]]:
        """(run, message) of what has arrived, without blocking: stats, evaluation results,
        then liveliness changes; messages that fail to decode are left out (and counted in
        `rejects`)."""
        out: list[tuple[str, Record | AliveChange]] = []
        for inbox in (self.stats_in, self.eval_in, self.alive_in):
            for sample in inbox.drain(limit=limit) if inbox is not None else ():
                key = str(sample.key_expr)
                run = _run_of(key)
                alive = inbox is self.alive_in
                message = None
                if run is not None:
                    message = _decode(sample, key, run, alive, self.rejects)
                if message is not None:
                    out.append((run, message))
        return out

    def close(self) -> None:
        """Undeclare the subscribers (idempotent)."""
        for inbox in (self.stats_in, self.eval_in, self.alive_in):
            if inbox is not None:
                inbox.close()


class ZenohFeed:
    """Subscribes to one run (or all) and feeds the `monitor` from a thread until `close()`.

    Args:
        monitor: where the numbers go.
        connect: the run's router endpoints (the dashboard joins as a Zenoh client).
        run: the run name, or None for every run on the network.
    """

    def __init__(self, monitor: Monitor, connect: list[str], run: str | None) -> None:
        self.monitor = monitor
        self.session = open_session("client", None, connect, False)
        self.stream = StatsStream(self.session, run)
        self.received = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="zenoh-feed", daemon=True)

    def start(self) -> ZenohFeed:
        """Start pulling (after any `load_recordings`, so nothing is taken twice)."""
        self._thread.start()
        return self

    def pump(self) -> int:
        """Move what has arrived into the monitor now; returns the number of messages."""
        arrived = self.stream.drain()
        if not arrived:
            return 0
        with self.monitor.lock:
            for run, message in arrived:
                model = self.monitor.model(run)
                if model is None:
                    continue
                if isinstance(message, AliveChange):
                    change = message
                    model.set_alive(change.role, change.service_id, change.alive, change.time_ns)
                else:
                    model.take(message)
        self.received += len(arrived)
        return len(arrived)

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                if self.pump() == 0:
                    self._stop.wait(0.02)
            except Exception:  # a bad message must not end the feed of a long-running view
                log.exception("zenoh feed")
                self._stop.wait(0.5)

    def close(self) -> None:
        """Stop the thread, undeclare the subscribers and close the session (idempotent)."""
        if self._stop.is_set():
            return
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self.stream.close()
        self.session.close()


def _decode(
    sample: zenoh.Sample, key: str, run: str, alive: bool, rejects: wire.RejectCounter
) -> Record | AliveChange | None:
    """A sample of run `run`: a liveliness change (`alive`), or a stats or evaluation message."""
    if not alive:
        return decode_sample(key, sample.payload.to_bytes(), run, rejects)
    try:
        role, sid = Keys(run).last_chunks(key, "alive")[:2]
    except ValueError:
        return None
    return AliveChange(role, sid, sample.kind == zenoh.SampleKind.PUT, time.time_ns())


def _run_of(key: str) -> str | None:
    """The run chunk of `adfq/<run>/...`."""
    parts = key.split("/")
    return parts[1] if len(parts) > 2 and parts[0] == ROOT else None


def open_monitor(target: Target, window: int = 200_000) -> tuple[Monitor, ZenohFeed]:
    """A monitor with the run's recorded history (when its folder is known) and a live feed.

    Raises:
        TargetError: Zenoh cannot reach the endpoint.
    """
    monitor = Monitor(target.run, window)
    return monitor, feed_monitor(monitor, target)


def feed_monitor(monitor: Monitor, target: Target) -> ZenohFeed:
    """Fill `monitor` (the dashboard passes its ``SpreadMonitor``) with the target's recorded
    history, then start its live feed.

    Raises:
        TargetError: Zenoh cannot reach the endpoint.
    """
    try:
        feed = ZenohFeed(monitor, target.connect, target.run)
    except zenoh.ZError as err:
        raise TargetError(f"cannot reach {', '.join(target.connect)}: {err}") from err
    if target.run_dir is not None and target.run is not None:
        load_recordings(monitor, target.run, target.run_dir)
    return feed.start()
