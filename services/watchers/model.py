"""The aggregated view of runs: service states and bounded time series of what they publish.

Pure bookkeeping, no I/O: `sources` feeds it the services' stats, the evaluator's results and
liveliness changes (live over Zenoh, or replayed from MCAP); the dashboard, `watch` and `plot`
only read it. Every plotted number becomes a `Point` with a sequence number, so a view that
already holds points up to `seq` asks for the rest with `since(seq)`.

Series come from a fixed table (`STAT_SERIES`: which stats key of which role goes on which
chart) plus one chart per scalar key of the evaluation results, whatever the env's protocol
reports (return for CartPole/Atari, J-bar/eta/discovery/collisions for tracking, success for
stand-up). Evaluation curves are over environment steps (the result's `env_steps` when it
carries one, else the transitions replay had inserted when it arrived); the rest over time.
Messages come decoded (`services.watchers.decode`); each service keeps its latest stats as
published and as its role's typed model, which the console views read. Every series also has
its TensorBoard tag (`tensorboard_tag`), so the event files and the charts share one naming.
"""

from __future__ import annotations

import math
import re
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from functools import partial
from typing import Any, NamedTuple, TypeVar

from services.plumbing.stats import (
    ActorStats,
    LearnerStats,
    ReplayStats,
    RouterStats,
    ServiceStats,
)
from services.watchers.decode import Record, stats_record

StatsT = TypeVar("StatsT", bound=ServiceStats)
RESTART_MATCH_NS = 60 * 10**9
"""A token's return and an uptime reset within this long are one restart, not two."""
EVAL_X_KEYS = ("env_steps", "step")
"""Keys of an evaluation result that give its environment step (first found wins)."""
EVAL_SKIP = {
    "version",
    "learner_step",
    "time_ns",
    "evaluations",
    "episodes",
    "eps",
    "cpu_s",
    *EVAL_X_KEYS,
}
"""Evaluation keys that are bookkeeping (where, with what, at what cost), not a metric."""


@dataclass(frozen=True)
class Chart:
    """One chart: id, title, x axis ("time": Unix seconds, "env_steps") and y label."""

    id: str
    title: str
    x: str
    y: str


STAT_CHARTS = (
    Chart("returns", "episode return per actor (mean of its last 100)", "time", "return"),
    Chart("found", "training targets found per actor (mean of its last 100)", "time", "fraction"),
    Chart("actor_rate", "env steps/s per actor", "time", "steps/s"),
    Chart("replay_rate", "replay inserts and samples per s", "time", "transitions/s"),
    Chart("learner_rate", "learner updates/s", "time", "updates/s"),
    Chart("replay_size", "replay size", "time", "transitions"),
    Chart("lag", "policy lag", "time", "versions"),
    Chart("loss", "learner loss", "time", "loss"),
    Chart("beliefs", "Q-beliefs: mean \u03bc and mean \u03c3 of the batch", "time", "value"),
    Chart("learner_cpu", "learner CPU time per update", "time", "ms"),
    Chart("memory", "resident memory per service", "time", "MiB"),
)
"""The charts of service stats, in page order (evaluation charts come first, `eval/<key>`)."""

STAT_SERIES = (
    ("actor", "return_mean_100", "returns", "actor {id}"),
    ("actor", "found_mean_100", "found", "actor {id}"),
    ("actor", "steps_per_s", "actor_rate", "actor {id}"),
    ("replay", "insert_per_s", "replay_rate", "inserts/s"),
    ("replay", "sample_per_s", "replay_rate", "samples/s"),
    ("learner", "updates_per_s", "learner_rate", "updates/s"),
    ("replay", "size", "replay_size", "size"),
    ("learner", "policy_lag", "lag", "mean"),
    ("learner", "policy_lag_max", "lag", "max"),
    ("learner", "loss", "loss", "loss"),
    ("learner", "q_mean", "beliefs", "mean \u03bc"),
    ("learner", "sigma_mean", "beliefs", "mean \u03c3"),
    ("learner", "cpu_per_update_ms", "learner_cpu", "ms/update"),
    ("actor", "rss_mb", "memory", "actor {id}"),
    ("replay", "rss_mb", "memory", "replay"),
    ("learner", "rss_mb", "memory", "learner"),
    ("evaluator", "rss_mb", "memory", "evaluator"),
)
"""(role, stats key, chart id, series label with `{id}` for the service id); every key is a
field of the role's stats model (`services.plumbing.stats`)."""

_UNSEEN = re.compile(r"(?P<set>.+)_unseen_(?P<metric>.+)")


def tensorboard_tag(role: str, key: str, service_id: str, label: str) -> str:
    """The TensorBoard tag of one `STAT_SERIES` row: `<role>/<key>`, and `/<id>` when the
    chart has a series per service (`actor/steps_per_s/0`)."""
    return f"{role}/{key}/{service_id}" if "{id}" in label else f"{role}/{key}"


def eval_tags(metrics: list[str]) -> dict[str, str]:
    """{metric: TensorBoard tag} of one evaluation result's metrics, `eval/<metric>`, with a
    set played on training and unseen maps split readably: `navigation_unseen_discovery` is
    `eval/navigation_discovery/unseen` and its sibling `eval/navigation_discovery/train`."""
    tags = {m: f"eval/{m}" for m in metrics}
    for metric in metrics:
        found = _UNSEEN.fullmatch(metric)
        if found is not None:
            seen = f"{found['set']}_{found['metric']}"
            tags[metric] = f"eval/{seen}/unseen"
            if seen in tags:
                tags[seen] = f"eval/{seen}/train"
    return tags


SHOWN = {
    "actor": ("env_steps", "steps_per_s", "version", "return_mean_100", "episodes"),
    "replay": ("size", "inserted", "insert_per_s", "sample_per_s", "gaps"),
    "learner": ("step", "version", "updates_per_s", "loss", "policy_lag"),
    "evaluator": ("evaluations", "last_version", "last_return_mean"),
}
"""The stats each view prints in a service's row, per role."""


class Point(NamedTuple):
    """One plotted value: sequence number, chart id, series label, x, y, source time (ns)."""

    seq: int
    chart: str
    series: str
    x: float
    y: float
    t_ns: int


@dataclass
class Service:
    """What is known of one service: liveliness, restarts seen, its latest scalar stats."""

    role: str
    service_id: str
    alive: bool | None = None
    """True/False from its liveliness token; None: never heard of it over Zenoh."""
    restarts: int = 0
    last_ns: int = 0
    uptime_s: float | None = None
    stats: dict[str, Any] = field(default_factory=dict)
    """Its latest scalar stats (what the views' rows print)."""
    values: dict[str, Any] = field(default_factory=dict)
    """Its latest stats message as published, nested objects included (`status --json`)."""
    model: ServiceStats | None = None
    """Its latest stats that fit its role's model (`services.plumbing.stats`)."""
    history: deque[tuple[int, dict[str, Any]]] = field(default_factory=lambda: deque(maxlen=0))
    """(time ns, values) of its last messages, as many as the run model keeps."""
    _token_back_ns: int = -RESTART_MATCH_NS
    _uptime_reset_ns: int = -RESTART_MATCH_NS

    @property
    def name(self) -> str:
        return f"{self.role}/{self.service_id}"

    def as_json(self, now_ns: int) -> dict[str, Any]:
        """The row the views show: alive, restarts, seconds since its last stats, stats."""
        age = (now_ns - self.last_ns) / 1e9 if self.last_ns else None
        return {
            "name": self.name,
            "role": self.role,
            "id": self.service_id,
            "alive": self.alive,
            "restarts": self.restarts,
            "age_s": None if age is None else round(age, 1),
            "uptime_s": self.uptime_s,
            "stats": self.stats,
        }


def eval_metrics(values: dict[str, Any], prefix: str = "") -> dict[str, float]:
    """The finite scalar metrics of an evaluation result, nested objects flattened with '/'.

    Standard deviations (`*_std`, `*_sd`) and bookkeeping keys are left out: one chart per metric.
    """
    out: dict[str, float] = {}
    for key, value in values.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(eval_metrics(value, f"{name}/"))
        elif (
            isinstance(value, int | float)
            and not isinstance(value, bool)
            and key not in EVAL_SKIP
            and not key.endswith(("_std", "_sd", "_episodes"))
            and math.isfinite(value)
        ):
            out[name] = float(value)
    return out


def _number(value: Any) -> float | None:
    if isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value):
        return float(value)
    return None


class RunModel:
    """One run's services and series. Not thread-safe by itself: `Monitor` holds the lock.

    Args:
        run: the run name.
        window: points kept (oldest dropped first); at one stats message a second per service
            the default holds hours of a run.
        history: stats messages kept per service (`Service.history`; 0: only the latest).
    """

    def __init__(self, run: str, window: int = 200_000, history: int = 0) -> None:
        self.run = run
        self.history = history
        self.tags: dict[tuple[str, str], str] = {}
        """The TensorBoard tag of each (chart id, series label) seen."""
        self.points: deque[Point] = deque(maxlen=window)
        self.seq = 0
        self.services: dict[str, Service] = {}
        self.eval_charts: dict[str, Chart] = {}
        self.last_eval: dict[str, Any] = {}
        self.env_steps = 0
        """Transitions replay had inserted by the newest stats (environment steps)."""
        self.version = 0
        """Bumped on every change, so a view knows when to redraw."""
        self.headline: str | None = None
        """The metric the evaluator names as its protocol's headline (its chart comes first)."""
        self._last_eval_key: tuple[Any, ...] | None = None

    # -- feeding --------------------------------------------------------------------------

    def take(self, record: Record) -> bool:
        """Take one decoded message (stats or evaluation); False when it changed nothing."""
        if record.kind == "eval":
            return self.add_eval(record.time_ns, record.values)
        return self._add_stats(record)

    def add_stats(self, role: str, service_id: str, time_ns: int, values: dict[str, Any]) -> bool:
        """Take one stats message; False (and nothing changes) when it is not newer than the
        service's last one (the same message from MCAP and from Zenoh).

        The values are read through the role's stats model; values that do not fit it (an
        incompatible publisher) are read as they are.
        """
        return self._add_stats(stats_record(role, service_id, time_ns, values))

    def _add_stats(self, record: Record) -> bool:
        role, service_id, time_ns, values = (
            record.role,
            record.service_id,
            record.time_ns,
            record.values,
        )
        service = self._service(role, service_id)
        if time_ns <= service.last_ns:
            return False
        model = record.stats
        read = values.get if model is None else partial(getattr, model)
        uptime = _number(read("uptime_s", None))
        if uptime is not None and service.uptime_s is not None and uptime < service.uptime_s:
            if time_ns - service._token_back_ns > RESTART_MATCH_NS:
                service.restarts += 1
                service._uptime_reset_ns = time_ns
            service._token_back_ns = -RESTART_MATCH_NS
        service.uptime_s = uptime
        service.last_ns = time_ns
        service.stats = {k: v for k, v in values.items() if not isinstance(v, dict | list)}
        service.values = values
        service.model = model or service.model
        service.history.append((time_ns, values))
        if isinstance(model, ReplayStats):
            self.env_steps = model.inserted or self.env_steps
        x = time_ns / 1e9
        for s_role, key, chart, label in STAT_SERIES:
            if s_role == role:
                y = _number(read(key, None))
                if y is not None:
                    series = label.format(id=service_id)
                    self.tags[(chart, series)] = tensorboard_tag(role, key, service_id, label)
                    self._add(chart, series, x, y, time_ns)
        self.version += 1
        return True

    def add_eval(self, time_ns: int, values: dict[str, Any]) -> bool:
        """Take one evaluation result; False when it repeats the last one (same version and
        step) or is older."""
        key = (values.get("version"), values.get("step"), values.get("env_steps"))
        if key == self._last_eval_key or (
            self.last_eval and time_ns <= self.last_eval.get("time_ns", 0)
        ):
            return False
        self._last_eval_key = key
        x = next(
            (float(values[k]) for k in EVAL_X_KEYS if _number(values.get(k)) is not None),
            float(self.env_steps),
        )
        metrics = eval_metrics(values)
        if isinstance(values.get("headline"), str) and values["headline"] in metrics:
            self.headline = values["headline"]
        tags = eval_tags(list(metrics))
        for metric, y in metrics.items():
            chart = f"eval/{metric}"
            self.tags[(chart, metric)] = tags[metric]
            if chart not in self.eval_charts:
                self.eval_charts[chart] = Chart(chart, f"evaluation: {metric}", "env_steps", metric)
            self._add(chart, metric, x, y, time_ns)
        self.last_eval = {**metrics, "env_steps": x, "version": values.get("version")}
        self.last_eval["time_ns"] = time_ns
        self.version += 1
        return True

    def set_alive(self, role: str, service_id: str, alive: bool, time_ns: int) -> None:
        """A liveliness change: a token that comes back after it was gone is a restart."""
        service = self._service(role, service_id)
        if alive and service.alive is False:
            if time_ns - service._uptime_reset_ns > RESTART_MATCH_NS:
                service.restarts += 1
                service._token_back_ns = time_ns
            service._uptime_reset_ns = -RESTART_MATCH_NS
        service.alive = alive
        self.version += 1

    # -- reading ----------------------------------------------------------------------------

    def latest(self, name: str, kind: type[StatsT]) -> StatsT:
        """The latest stats of service `name` ('role/id') as model `kind` (empty before any)."""
        service = self.services.get(name)
        found = service.model if service is not None else None
        return found if isinstance(found, kind) else kind()

    def replay(self) -> ReplayStats:
        """The replay's latest stats (`replay/0`)."""
        return self.latest("replay/0", ReplayStats)

    def learner(self) -> LearnerStats:
        """The learner's latest stats (`learner/0`)."""
        return self.latest("learner/0", LearnerStats)

    def router(self) -> RouterStats | None:
        """The run router's latest stats (None: it publishes none, an open run)."""
        service = self.services.get("router/0")
        found = service.model if service is not None else None
        return found if isinstance(found, RouterStats) else None

    def actors(self) -> list[ActorStats]:
        """The latest stats of every actor heard from."""
        return [s.model for s in self.services.values() if isinstance(s.model, ActorStats)]

    def charts(self) -> list[Chart]:
        """Evaluation charts (the headline first, then by metric) then the stats charts."""
        first = f"eval/{self.headline}"
        ordered = sorted(self.eval_charts.values(), key=lambda c: (c.id != first, c.id))
        return [*ordered, *STAT_CHARTS]

    def since(self, seq: int) -> list[Point]:
        """The points after sequence number `seq`, oldest first."""
        newer: list[Point] = []
        for point in reversed(self.points):
            if point.seq <= seq:
                break
            newer.append(point)
        newer.reverse()
        return newer

    def series(self, chart: str) -> dict[str, tuple[list[float], list[float]]]:
        """{series label: (xs, ys)} of one chart, in arrival order."""
        out: dict[str, tuple[list[float], list[float]]] = {}
        for point in self.points:
            if point.chart == chart:
                xs, ys = out.setdefault(point.series, ([], []))
                xs.append(point.x)
                ys.append(point.y)
        return out

    def snapshot(self, now_ns: int | None = None) -> dict[str, Any]:
        """Everything a view needs, JSON-ready: charts, services, last evaluation, points."""
        now_ns = time.time_ns() if now_ns is None else now_ns
        return {
            "run": self.run,
            "charts": [vars(c) for c in self.charts()],
            "services": self.services_json(now_ns),
            "last_eval": self.last_eval,
            "env_steps": self.env_steps,
            "seq": self.seq,
            "shown": SHOWN,
            "points": [list(p) for p in self.points],
        }

    def services_json(self, now_ns: int) -> list[dict[str, Any]]:
        """The service rows, sorted by role then id."""
        order = {"replay": 0, "learner": 1, "evaluator": 2, "actor": 3}
        rows = sorted(
            self.services.values(),
            key=lambda s: (order.get(s.role, 9), s.role, _id_key(s.service_id)),
        )
        return [s.as_json(now_ns) for s in rows]

    def _service(self, role: str, service_id: str) -> Service:
        name = f"{role}/{service_id}"
        service = self.services.get(name)
        if service is None:
            service = Service(role, service_id, history=deque(maxlen=self.history))
            self.services[name] = service
        return service

    def _add(self, chart: str, series: str, x: float, y: float, t_ns: int) -> None:
        self.seq += 1
        self.points.append(Point(self.seq, chart, series, x, y, t_ns))


def _id_key(service_id: str) -> tuple[int, str]:
    return (int(service_id), "") if service_id.isdigit() else (1 << 30, service_id)


class Monitor:
    """The runs seen so far, each a `RunModel`, behind one lock (a feed thread writes, views
    read). `run` set: only that run is kept."""

    def __init__(self, run: str | None = None, window: int = 200_000) -> None:
        self.only = run
        self.window = window
        self.lock = threading.Lock()
        self.runs: dict[str, RunModel] = {}
        if run is not None:
            self.runs[run] = RunModel(run, window)

    def model(self, run: str) -> RunModel | None:
        """The run's model, created on first use (None: a run this monitor does not keep)."""
        if self.only is not None and run != self.only:
            return None
        found = self.runs.get(run)
        if found is None:
            found = self.runs[run] = RunModel(run, self.window)
        return found

    def names(self) -> list[str]:
        """Run names, sorted."""
        with self.lock:
            return sorted(self.runs)

    def default_run(self) -> str | None:
        """The run shown when none is asked for: the one given, else the latest active."""
        with self.lock:
            if self.only is not None:
                return self.only
            if not self.runs:
                return None
            return max(self.runs.values(), key=_latest_ns).run


def _latest_ns(model: RunModel) -> int:
    return max((s.last_ns for s in model.services.values()), default=0)


def sparkline(values: list[float], width: int = 40) -> str:
    """The last `width` values as a line of block characters, lowest to highest (▁ to █)."""
    blocks = "\u2581\u2582\u2583\u2584\u2585\u2586\u2587\u2588"
    tail = [v for v in values if math.isfinite(v)][-width:]
    if not tail:
        return ""
    low, high = min(tail), max(tail)
    span = high - low
    if span <= 0:
        return blocks[3] * len(tail)
    return "".join(blocks[min(int((v - low) / span * len(blocks)), len(blocks) - 1)] for v in tail)
