"""`adfq-train status`: who is alive in a run (liveliness tokens) and their latest stats."""

from __future__ import annotations

import time

from services.plumbing import wire
from services.plumbing.stats import LearnerStats, model_for, parse_stats
from services.plumbing.transport import Keys, Security, list_alive, open_session, subscribe


def collect_status(
    connect: list[str], run: str, wait_s: float, security: Security | None = None
) -> tuple[list[str], dict[str, dict]]:
    """(alive services as 'role/id', latest stats per 'role/id') gathered for `wait_s` seconds.

    The stats are the JSON objects as published (what `--json` prints); `parse_stats` reads
    them as their role's model (`services.plumbing.stats`).
    """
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
    parsed = {name: parse_stats(name.split("/")[0], values) for name, values in stats.items()}
    learner = parsed.get("learner/0")
    learner_version = learner.version if isinstance(learner, LearnerStats) else None
    table = Table(title=f"run {run}")
    for column in ("service", "alive", "throughput", "details"):
        table.add_column(column)
    for name in sorted(set(alive) | set(stats)):
        model = parsed.get(name)
        if name in stats and model is None:
            cells = ("", "stats do not fit this version's model")
        else:
            cells = (model or model_for(name.split("/")[0])()).row(learner_version)
        table.add_row(name, "yes" if name in alive else "no", *cells)
    Console().print(table)
    return 0 if alive else 1
