"""The `adfq-train dashboard` command's options (the server is imported only when it runs)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from services.watchers.options import ConnectOpt


def command(
    connect: ConnectOpt = None,
    run: Annotated[
        str | None, typer.Option("--run", help="run name (default: every run on the network)")
    ] = None,
    run_dir: Annotated[
        list[Path] | None,
        typer.Option(
            "--run-dir",
            help="a run folder: endpoint and name from launch.json, history from its MCAP "
            "files; repeat it to pick between several runs on the page",
        ),
    ] = None,
    port: Annotated[int, typer.Option("--port", min=1, max=65535, help="HTTP port")] = 8050,
    host: Annotated[
        str, typer.Option("--host", help="address to bind (default loopback only)")
    ] = "127.0.0.1",
) -> None:
    """Serve a live web page of a run's curves, throughput and services (Zenoh -> browser)."""
    from services.watchers.dashboard.server import dashboard_command

    raise typer.Exit(dashboard_command(connect, run, run_dir or [], port, host))
