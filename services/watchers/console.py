"""What the terminal shows of a run: the launcher's status line and live table, the `status`
table and the `watch` view, all drawn from one `RunModel` (`services.watchers.model`).

Each service's row is two cells, throughput and details, read from its role's typed stats
(`services.plumbing.stats`), so the launcher, `status` and `watch` describe a service alike.
`rich` is imported inside the functions that draw, so the launcher's plain mode needs none of it.
"""

from __future__ import annotations

import time
from typing import Any

from services.plumbing.stats import (
    ActorStats,
    EvaluatorStats,
    LearnerStats,
    ReplayStats,
    RouterStats,
    ServiceStats,
    model_for,
)
from services.watchers.model import SHOWN, RunModel, sparkline

SPARK_WIDTH = 48
THROUGHPUT = (
    ("actor_rate", "env steps/s"),
    ("replay_rate", "replay"),
    ("learner_rate", "updates/s"),
)
"""The throughput charts `watch` draws as sparklines after the evaluation metrics."""


def fmt(value: Any, digits: int = 3) -> str:
    """A stats value for a table cell: "-" for missing, `digits` significant digits for floats."""
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return str(value)


def cells(stats: ServiceStats, learner_version: int | None = None) -> tuple[str, str]:
    """(throughput, details): the two cells of a service's row in a status table.

    `learner_version` (the learner's latest) lets an actor say how far behind it is.
    """
    if isinstance(stats, ActorStats):
        behind = (
            learner_version - stats.version
            if learner_version is not None and stats.version is not None
            else None
        )
        found = "" if stats.found_mean_100 is None else f"found(100) {fmt(stats.found_mean_100)}  "
        return (
            f"{fmt(stats.steps_per_s)} steps/s",
            f"version {fmt(stats.version)} ({fmt(behind)} behind)  "
            f"return(100) {fmt(stats.return_mean_100)}  {found}in flight "
            f"{fmt(stats.in_flight)}  waited {fmt(stats.waited_s)} s",
        )
    if isinstance(stats, ReplayStats):
        return (
            f"+{fmt(stats.insert_per_s)}/s  -{fmt(stats.sample_per_s)}/s",
            f"size {stats.size}  held {stats.pending_batches}  gaps {stats.gaps}  "
            f"rejected {stats.rejected}",
        )
    if isinstance(stats, LearnerStats):
        return (
            f"{fmt(stats.updates_per_s)} updates/s",
            f"step {stats.step}  version {stats.version}  loss {fmt(stats.loss)}  "
            f"lag {fmt(stats.policy_lag)}  cpu {fmt(stats.cpu_per_update_ms)} ms/update",
        )
    if isinstance(stats, EvaluatorStats):
        return f"{stats.evaluations} evals", f"last return {fmt(stats.last_return_mean)}"
    if isinstance(stats, RouterStats):
        return (
            "secured" if stats.secured else "open",
            f"refused {stats.denied} messages, {stats.refused_connections} connections",
        )
    return "", f"uptime {fmt(stats.uptime_s)} s  rejected {stats.rejected}"


def _stats_of(model: RunModel, name: str) -> ServiceStats | None:
    """Service `name`'s latest typed stats, None before its first message."""
    service = model.services.get(name)
    return service.model if service is not None else None


def service_cells(model: RunModel, name: str) -> tuple[str, str]:
    """The two cells of service `name` ('role/id'), empty stats before its first message."""
    stats = _stats_of(model, name)
    if stats is None:
        stats = model_for(name.split("/")[0])()
    learner = model.services.get("learner/0")
    version = learner.model.version if learner and isinstance(learner.model, LearnerStats) else None
    return cells(stats, version)


def usage_cell(model: RunModel, name: str) -> str:
    """What service `name` costs: its process's CPU seconds so far and resident memory."""
    stats = _stats_of(model, name)
    if stats is None or (stats.cpu_s is None and stats.rss_mb is None):
        return "-"
    return f"{fmt(stats.cpu_s, 4)} s  {fmt(stats.rss_mb, 4)} MiB"


def eval_summary(model: RunModel) -> str:
    """The last evaluation in a line: return, and the chapter-7 metrics when present."""
    ev = model.last_eval
    text = f"return {fmt(ev.get('return_mean'))} at version {ev.get('version', '-')}"
    if "insight_J_bar" in ev:
        text += (
            f", in-sight J {fmt(ev.get('insight_J_bar'))}, navigation discovery "
            f"{fmt(ev.get('navigation_discovery'))} (collisions "
            f"{fmt(ev.get('navigation_collisions'))})"
        )
    return text


def refusals(model: RunModel) -> str:
    """The secured router's refusal counts (empty for an open run)."""
    router = model.router()
    if router is None:
        return ""
    return f" | router refused {router.denied} messages, {router.refused_connections} connections"


def status_line(model: RunModel, restarts: int) -> str:
    """The launcher's one-line summary (printed every few seconds, and into `summary.txt`)."""
    replay, learner = model.replay(), model.learner()
    steps_per_s = sum(a.steps_per_s or 0.0 for a in model.actors())
    return (
        f"replay {replay.size} (inserted {replay.inserted}, gaps "
        f"{replay.gaps}) | learner step {learner.step} version "
        f"{learner.version} loss {fmt(learner.loss)} | actors "
        f"{steps_per_s:.0f} steps/s | eval {eval_summary(model)} | "
        f"restarts {restarts}{refusals(model)}"
    )


def launch_table(model: RunModel, title: str, rows: list[tuple[str, str, int]], reason: str):
    """The launcher's live table: one row per (service name, state, restarts) it supervises."""
    from rich.table import Table

    table = Table(title=title, expand=False)
    for column in ("service", "state", "restarts", "throughput", "details", "cpu, memory"):
        table.add_column(column)
    for name, state, restarts in rows:
        table.add_row(
            name, state, str(restarts), *service_cells(model, name), usage_cell(model, name)
        )
    table.caption = f"last eval: {eval_summary(model)}{refusals(model)}   {reason}"
    return table


def status_table(model: RunModel, alive: list[str]):
    """`adfq-train status`: every service alive or heard from, with its throughput and details."""
    from rich.table import Table

    table = Table(title=f"run {model.run}")
    for column in ("service", "alive", "throughput", "details", "cpu, memory"):
        table.add_column(column)
    for name in sorted(set(alive) | set(model.services)):
        service = model.services.get(name)
        if service is not None and service.model is None:
            shown = ("", "stats do not fit this version's model")
        else:
            shown = service_cells(model, name)
        table.add_row(name, "yes" if name in alive else "no", *shown, usage_cell(model, name))
    return table


def _spark_rows(model: RunModel) -> list[tuple[str, str, str]]:
    """(label, sparkline, latest value) for each eval metric and throughput series."""
    rows = []
    for chart in model.charts():
        if chart.id.startswith("eval/") or any(chart.id == c for c, _ in THROUGHPUT):
            for series, (_, ys) in sorted(model.series(chart.id).items()):
                label = series if chart.id.startswith("eval/") else f"{chart.id}: {series}"
                rows.append((label, sparkline(ys, SPARK_WIDTH), fmt(ys[-1], 4)))
    return rows


def watch_view(model: RunModel, now_ns: int | None = None):
    """`adfq-train watch`: the services table (alive, restarts, key stats), then sparklines."""
    from rich.console import Group
    from rich.table import Table

    now_ns = time.time_ns() if now_ns is None else now_ns
    services = Table(title=f"run {model.run}  (env steps {model.env_steps})", expand=False)
    for column in ("service", "state", "restarts", "last stats", "numbers"):
        services.add_column(column)
    for row in model.services_json(now_ns):
        state = {True: "[green]alive[/]", False: "[red]dead[/]"}.get(row["alive"], "unknown")
        keys = SHOWN.get(row["role"], tuple(row["stats"])[:5])
        numbers = "  ".join(f"{k} {fmt(row['stats'].get(k), 4)}" for k in keys)
        age = "-" if row["age_s"] is None else f"{row['age_s']:.1f} s ago"
        services.add_row(row["name"], state, str(row["restarts"]), age, numbers)
    sparks = Table(title="evaluation and throughput", expand=False, show_header=True)
    for column in ("series", f"last {SPARK_WIDTH} points", "latest"):
        sparks.add_column(column)
    for label, line, latest in _spark_rows(model):
        sparks.add_row(label, line, latest)
    return Group(services, sparks)
