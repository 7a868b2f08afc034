"""The command-line options every monitor view (`dashboard`, `watch`) takes to find its run."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

ConnectOpt = Annotated[
    list[str] | None, typer.Option("--connect", help="endpoint of the run's router")
]
RunDirOpt = Annotated[
    Path | None,
    typer.Option(
        "--run-dir",
        help="the run folder: endpoint and name from launch.json, history from its MCAP files",
    ),
]
