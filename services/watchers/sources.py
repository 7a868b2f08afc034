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
import re
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import zenoh

from services.plumbing import wire
from services.plumbing.recording import read_messages, recording_files
from services.plumbing.rundir import RunDir
from services.plumbing.transport import ROOT, Keys, open_session, subscribe, watch_alive
from services.watchers.model import Monitor, RunModel

log = logging.getLogger("adfq.monitor")
EVAL_TOPIC = "/metrics/eval"
_FILE = re.compile(r"(?P<role>[A-Za-z]+)-(?P<id>[A-Za-z0-9._]+)-\d+\.mcap")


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
    found: list[tuple[int, str, str, dict]] = []
    for path in recording_files(RunDir(run_dir).recordings):
        match = _FILE.fullmatch(path.name)
        if match is None:
            continue
        role, sid = match["role"], match["id"]
        topics = {f"/stats/{role}/{sid}", EVAL_TOPIC}
        try:
            for topic, time_ns, values in read_messages(path, topics=topics):
                if isinstance(values, dict):
                    found.append((time_ns, topic, f"{role}/{sid}", values))
        except (ValueError, OSError) as err:
            log.warning("%s: skipped (%s)", path, err)
    found.sort(key=lambda item: item[0])
    taken = 0
    with monitor.lock:
        model = monitor.model(run)
        if model is None:
            return 0
        for time_ns, topic, name, values in found:
            role, sid = name.split("/")
            if topic == EVAL_TOPIC:
                taken += model.add_eval(time_ns, values)
            else:
                taken += model.add_stats(role, sid, time_ns, values)
    return taken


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
        prefix = Keys(run).prefix if run is not None else f"{ROOT}/*"
        self.stats_in = subscribe(self.session, f"{prefix}/stats/**", capacity=8192)
        self.eval_in = subscribe(self.session, f"{prefix}/metrics/eval", capacity=1024)
        self.alive_in = watch_alive(self.session, f"{prefix}/alive/**", history=True)
        self.received = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="zenoh-feed", daemon=True)

    def start(self) -> ZenohFeed:
        """Start pulling (after any `load_recordings`, so nothing is taken twice)."""
        self._thread.start()
        return self

    def pump(self) -> int:
        """Move what has arrived into the monitor now; returns the number of messages."""
        stats = self.stats_in.drain(limit=4096)
        evals = self.eval_in.drain(limit=256)
        alive = self.alive_in.drain(limit=1024)
        if not (stats or evals or alive):
            return 0
        with self.monitor.lock:
            for sample in stats:
                self._take(sample, "stats")
            for sample in evals:
                self._take(sample, "metrics")
            for sample in alive:
                self._take(sample, "alive")
        self.received += len(stats) + len(evals) + len(alive)
        return len(stats) + len(evals) + len(alive)

    def _take(self, sample: zenoh.Sample, section: str) -> None:
        """Add a stats, metrics or alive sample to the model of its run, if that run is shown."""
        key = str(sample.key_expr)
        run = _run_of(key)
        model = self.monitor.model(run) if run else None
        if model is None or run is None:
            return
        if section == "alive":
            self._take_alive(sample, key, run, model)
            return
        try:
            msg = wire.decode(sample.payload.to_bytes(), wire.Stats, run)
        except wire.WireError as err:
            log.debug("%s: rejected (%s)", key, err)
            return
        if section == "metrics":
            model.add_eval(msg.time_ns, msg.values)
        else:
            model.add_stats(msg.role, msg.service_id, msg.time_ns, msg.values)

    def _take_alive(self, sample: zenoh.Sample, key: str, run: str, model: RunModel) -> None:
        """A liveliness token came or went: the service is up or gone."""
        try:
            role, sid = Keys(run).last_chunks(key, "alive")[:2]
        except ValueError:
            return
        model.set_alive(role, sid, sample.kind == zenoh.SampleKind.PUT, time.time_ns())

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
        for inbox in (self.stats_in, self.eval_in, self.alive_in):
            inbox.close()
        self.session.close()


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
    try:
        feed = ZenohFeed(monitor, target.connect, target.run)
    except zenoh.ZError as err:
        raise TargetError(f"cannot reach {', '.join(target.connect)}: {err}") from err
    if target.run_dir is not None and target.run is not None:
        load_recordings(monitor, target.run, target.run_dir)
    return monitor, feed.start()
