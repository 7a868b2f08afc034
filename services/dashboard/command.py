"""The `adfq-train dashboard` command's options (the server is imported only when it runs)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def command(
    connect: Annotated[
        list[str] | None, typer.Option("--connect", help="endpoint of the run's router")
    ] = None,
    run: Annotated[
        str | None, typer.Option("--run", help="run name (default: every run on the network)")
    ] = None,
    run_dir: Annotated[
        Path | None,
        typer.Option(
            "--run-dir",
            help="the run folder: endpoint and name from launch.json, history from its MCAP files",
        ),
    ] = None,
    port: Annotated[int, typer.Option("--port", min=1, max=65535, help="HTTP port")] = 8050,
    host: Annotated[
        str, typer.Option("--host", help="address to bind (default loopback only)")
    ] = "127.0.0.1",
) -> None:
    """Serve a live web page of a run's curves, throughput and services (Zenoh -> browser)."""
    from services.dashboard.server import dashboard_command

    raise typer.Exit(dashboard_command(connect, run, run_dir, port, host))
