"""`adfq-train watch`: the dashboard's numbers as a live `rich` view, for SSH sessions.

The same `Monitor` and Zenoh feed as the web dashboard (history from the run's MCAP files
with `--run-dir`), drawn as a table of services (alive, restarts, key stats) and sparklines
of the evaluation metrics and the throughput. `--once` collects for `--wait` seconds, prints
one snapshot and exits (0 when a service of the run was seen, 1 otherwise).
"""

from __future__ import annotations

import time
from typing import Annotated

import typer

from services.plumbing.stats import fmt
from services.watchers.model import SHOWN, RunModel, sparkline
from services.watchers.options import ConnectOpt, RunDirOpt

SPARK_WIDTH = 48
THROUGHPUT = (
    ("actor_rate", "env steps/s"),
    ("replay_rate", "replay"),
    ("learner_rate", "updates/s"),
)


def _spark_rows(model: RunModel) -> list[tuple[str, str, str]]:
    """(label, sparkline, latest value) for each eval metric and throughput series."""
    rows = []
    for chart in model.charts():
        if chart.id.startswith("eval/") or any(chart.id == c for c, _ in THROUGHPUT):
            for series, (_, ys) in sorted(model.series(chart.id).items()):
                label = series if chart.id.startswith("eval/") else f"{chart.id}: {series}"
                rows.append((label, sparkline(ys, SPARK_WIDTH), fmt(ys[-1], 4)))
    return rows


def render(model: RunModel, now_ns: int | None = None):
    """The rich renderable of one run: services table, then sparklines."""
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


def watch(target, once: bool, wait_s: float, every_s: float) -> int:
    """Show the target run (or the most recent on the network) until interrupted, or once."""
    from rich.console import Console
    from rich.live import Live

    from services.watchers.sources import open_monitor

    monitor, feed = open_monitor(target)
    console = Console()
    try:
        if once:
            time.sleep(wait_s)
            feed.pump()
            run = monitor.default_run()
            with monitor.lock:
                model = monitor.runs.get(run) if run else None
                if model is None or not model.services:
                    console.print(f"watch: nothing of run {run or '(any)'} seen in {wait_s:g} s")
                    return 1
                console.print(render(model))
            return 0
        with Live(console=console, refresh_per_second=1, transient=False) as live:
            while True:
                run = monitor.default_run()
                with monitor.lock:
                    model = monitor.runs.get(run) if run else None
                    if model is not None:
                        live.update(render(model))
                time.sleep(every_s)
    except KeyboardInterrupt:
        return 0
    finally:
        feed.close()


def command(
    connect: ConnectOpt = None,
    run: Annotated[
        str | None, typer.Option("--run", help="run name (default: the latest on the network)")
    ] = None,
    run_dir: RunDirOpt = None,
    once: Annotated[bool, typer.Option("--once", help="print one snapshot and exit")] = False,
    wait: Annotated[
        float, typer.Option("--wait", min=0.0, help="with --once: seconds to collect first")
    ] = 3.0,
) -> None:
    """Watch a run in the terminal: services, restarts, sparklines of eval and throughput."""
    from services.watchers.sources import TargetError, resolve_target

    try:
        target = resolve_target(connect, run, run_dir)
        code = watch(target, once, wait, 1.0)
    except TargetError as err:
        typer.echo(f"watch: {err}", err=True)
        raise typer.Exit(2) from err
    raise typer.Exit(code)
