"""The one place the stats stream is decoded: `stats/<role>/<id>` and `metrics/eval` messages,
from Zenoh samples or from a run's MCAP recordings, into `Record`s.

A `Record` carries the message as published (its JSON object, what `status --json` prints)
and, for service stats, the same values read as the role's typed model
(`services.plumbing.stats`; None when they do not fit it, an incompatible publisher). The run
model (`services.watchers.model`), and through it the launcher's table, `status`, `watch`, the
dashboard, `plot`, the TensorBoard writer and the benchmarks, take only `Record`s.
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from services.plumbing import wire
from services.plumbing.recording import read_messages, recording_files
from services.plumbing.rundir import RunDir
from services.plumbing.stats import ServiceStats, parse_stats

log = logging.getLogger("adfq.monitor")
EVAL_TOPIC = "/metrics/eval"
"""The evaluator's MCAP channel of evaluation results."""
_FILE = re.compile(r"(?P<role>[A-Za-z]+)-(?P<id>[A-Za-z0-9._]+)-\d+\.mcap")


@dataclass(frozen=True)
class Record:
    """One decoded message: "stats" of a service or an "eval" result of the evaluator."""

    kind: str
    role: str
    service_id: str
    time_ns: int
    values: dict[str, Any]
    stats: ServiceStats | None = None
    """The values as the role's stats model (stats only; None: they do not fit it)."""

    @property
    def name(self) -> str:
        return f"{self.role}/{self.service_id}"


def stats_record(role: str, service_id: str, time_ns: int, values: dict[str, Any]) -> Record:
    """A service's stats message as a `Record`, read through its role's model."""
    return Record("stats", role, service_id, time_ns, values, parse_stats(role, values))


def eval_record(role: str, service_id: str, time_ns: int, values: dict[str, Any]) -> Record:
    """An evaluation result as a `Record`."""
    return Record("eval", role, service_id, time_ns, values)


def decode_sample(key: str, payload: bytes, run: str, rejects: wire.RejectCounter) -> Record | None:
    """A Zenoh sample of run `run` on `.../stats/**` or `.../metrics/eval` (None: rejected,
    and counted in `rejects`, which logs the first of each kind)."""
    try:
        msg = wire.decode(payload, wire.Stats, run)
    except wire.WireError as err:
        rejects.reject(err, source=key)
        return None
    make = eval_record if key.endswith("/metrics/eval") else stats_record
    return make(msg.role, msg.service_id, msg.time_ns, msg.values)


def read_recordings(run_dir: Path) -> list[Record]:
    """The stats and evaluation results recorded in `run_dir/recordings`, in time order.

    Unfinished files (a killed writer) are read up to their last complete chunk; a file that
    cannot be read at all is skipped with a warning.
    """
    found: list[Record] = []
    for path in recording_files(RunDir(run_dir).recordings):
        match = _FILE.fullmatch(path.name)
        if match is None:
            continue
        role, sid = match["role"], match["id"]
        topics = {f"/stats/{role}/{sid}", EVAL_TOPIC}
        try:
            for topic, time_ns, values in read_messages(path, topics=topics):
                if isinstance(values, dict):
                    make = eval_record if topic == EVAL_TOPIC else stats_record
                    found.append(make(role, sid, time_ns, values))
        except (ValueError, OSError) as err:
            log.warning("%s: skipped (%s)", path, err)
    found.sort(key=lambda record: record.time_ns)
    return found
