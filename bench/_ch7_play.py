"""What the chapter-7 probes (``ch7_clone``, ``ch7_demos``, ``ch7_sb3``) share: the sets they
play (navigation and discovery on training and unseen maps, in-sight at q = 0.02), the table
they print and the JSON they write."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from envs.tracking.evaluation import EvalSet, evaluate, protocol_sets, summarize


def ch7_sets(episodes: int, base_seed: int) -> list[EvalSet]:
    """The five sets of the probes' tables, ``episodes`` each, from ``protocol_sets``."""
    return [
        s
        for s in protocol_sets(episodes, base_seed)
        if s.protocol in ("navigation", "discovery") or s.label == "in-sight/q=0.02"
    ]


def play(
    methods: dict[str, Any],
    sets: list[EvalSet],
    title: str,
    console: Console,
    out: Path | None = None,
    args: Any = None,
    *,
    env_kwargs: dict[str, Any],
) -> list[dict[str, Any]]:
    """Play `methods` on `sets` of ``adfq/ATTN-v0`` built with the run's `env_kwargs` under each
    set's own, print one row per method and set, and write the rows (with `args`) as JSON to
    `out` when given; returns the summary rows."""
    rows = summarize(evaluate(methods, sets, "adfq/ATTN-v0", base_kwargs=env_kwargs))
    table = Table(title=title)
    for column in ("method", "set", "discovery", "collisions", "J_bar"):
        table.add_column(column, justify="right")
    for r in rows:
        table.add_row(
            r["method"],
            r["set"],
            f"{r['discovered']:.2f}",
            f"{r['collisions']:.1f}",
            f"{r['J_bar']:.2f} ± {r['J_bar_sd']:.2f}",
        )
    console.print(table)
    if out is not None:
        given = vars(args) if args is not None else {}
        record = {"args": {k: str(v) for k, v in given.items()}, "rows": rows}
        out.write_text(json.dumps(record, indent=1, default=float))
    return rows
