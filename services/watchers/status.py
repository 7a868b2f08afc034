"""`adfq-train status`: who is alive in a run (liveliness tokens) and their latest stats.

The stats go through the one run model (`services.watchers.model`) and are drawn by
`services.watchers.console.status_table`, as the launcher's table draws them.
"""

from __future__ import annotations

import sys
import time

from services.plumbing.transport import Keys, Security, list_alive, open_session
from services.watchers.model import RunModel
from services.watchers.sources import StatsStream


def collect_run(
    connect: list[str], run: str, wait_s: float, security: Security | None = None
) -> tuple[list[str], RunModel]:
    """(alive services as 'role/id', the run's model) gathered for `wait_s` seconds."""
    model = RunModel(run, window=1)
    with open_session("client", None, connect, False, security=security) as session:
        stream = StatsStream(session, run, evals=False, alive=False)
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline:
            arrived = stream.drain()
            for _, record in arrived:
                model.take(record)
            if not arrived:
                time.sleep(0.05)
        alive = [
            "/".join(key.split("/")[-2:]) for key in list_alive(session, Keys(run).alive_all, 2.0)
        ]
        stream.close()
    return alive, model


def collect_status(
    connect: list[str], run: str, wait_s: float, security: Security | None = None
) -> tuple[list[str], dict[str, dict]]:
    """(alive services as 'role/id', latest stats per 'role/id') gathered for `wait_s` seconds.

    The stats are the JSON objects as published (what `--json` prints).
    """
    alive, model = collect_run(connect, run, wait_s, security)
    return alive, {name: service.values for name, service in model.services.items()}


def show_status(
    connect: list[str],
    run: str,
    wait_s: float,
    as_json: bool = False,
    security: Security | None = None,
) -> int:
    """Print the status table (or JSON); exit code 1 when nothing of the run is alive."""
    import json

    from rich.console import Console

    from services.watchers.console import status_table

    try:
        alive, model = collect_run(connect, run, wait_s, security)
    except Exception as err:  # zenoh.ZError: nothing listens at the endpoint (run stopped)
        reason = f"cannot reach {', '.join(connect)} (is the run still going?): {err}"
        print(f"status: {reason}", file=sys.stderr)
        return 1
    if as_json:
        stats = {name: service.values for name, service in model.services.items()}
        print(json.dumps({"alive": alive, "stats": stats}))
        return 0 if alive else 1
    Console().print(status_table(model, alive))
    return 0 if alive else 1
