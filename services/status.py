"""`adfq-train status`: who is alive in a run (liveliness tokens) and their latest stats."""

from __future__ import annotations

import time

from adfq import wire
from adfq.transport import Keys, Security, list_alive, open_session, subscribe


def collect_status(
    connect: list[str], run: str, wait_s: float, security: Security | None = None
) -> tuple[list[str], dict[str, dict]]:
    """(alive services as 'role/id', latest stats per 'role/id') gathered for `wait_s` seconds."""
    keys = Keys(run)
    with open_session("client", None, connect, False, security=security) as session:
        inbox = subscribe(session, keys.stats_all, capacity=4096)
        deadline = time.monotonic() + wait_s
        stats: dict[str, dict] = {}
        while time.monotonic() < deadline:
            sample = inbox.recv(timeout=0.1)
            if sample is None:
                continue
            try:
                msg = wire.decode(sample.payload.to_bytes(), wire.Stats, run)
            except wire.WireError:
                continue
            stats[f"{msg.role}/{msg.service_id}"] = msg.values
        alive = ["/".join(key.split("/")[-2:]) for key in list_alive(session, keys.alive_all, 2.0)]
        inbox.close()
    return alive, stats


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
    from rich.table import Table

    try:
        alive, stats = collect_status(connect, run, wait_s, security)
    except Exception as err:  # zenoh.ZError: nothing listens at the endpoint (run stopped)
        print(f"status: cannot reach {', '.join(connect)} (is the run still going?): {err}")
        return 1
    if as_json:
        print(json.dumps({"alive": alive, "stats": stats}))
        return 0 if alive else 1
    table = Table(title=f"run {run}")
    table.add_column("service")
    table.add_column("alive")
    table.add_column("stats")
    for name in sorted(set(alive) | set(stats)):
        values = stats.get(name, {})
        shown = {k: v for k, v in values.items() if not isinstance(v, dict | list)}
        text = "  ".join(
            f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
            for k, v in list(shown.items())[:8]
        )
        table.add_row(name, "yes" if name in alive else "no", text)
    Console().print(table)
    return 0 if alive else 1
