"""`adfq-train watch`: the dashboard's numbers as a live `rich` view, for SSH sessions.

The same `Monitor` and Zenoh feed as the web dashboard (history from the run's MCAP files
with `--run-dir`), drawn by `services.watchers.console.watch_view` as a table of services
(alive, restarts, key stats) and sparklines of the evaluation metrics and the throughput.
`--once` collects for `--wait` seconds, prints one snapshot and exits (0 when a service of the
run was seen, 1 otherwise).
"""

from __future__ import annotations

import time
from typing import Annotated

import typer

from services.watchers.console import watch_view
from services.watchers.options import ConnectOpt, RunDirOpt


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
                console.print(watch_view(model))
            return 0
        with Live(console=console, refresh_per_second=1, transient=False) as live:
            while True:
                run = monitor.default_run()
                with monitor.lock:
                    model = monitor.runs.get(run) if run else None
                    if model is not None:
                        live.update(watch_view(model))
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
