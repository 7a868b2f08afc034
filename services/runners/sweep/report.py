"""What a person reads of a sweep (``adfq-train sweep``): the live trial table, the ranked
``results.md`` and ``results.png`` (the metric against each swept parameter).

Everything here works on :class:`TrialRecord`, a plain copy of an Optuna trial, so the grouping
and ranking are tested without a study. Trials group by parameter assignment (the seed aside):
an assignment's score is the mean final metric of its finished (COMPLETE) seeds, its SD the
sample SD over those seeds; pruned seeds are counted, not scored. For tracking sweeps the
per-set discovery rates (means over the same seeds) stand beside the score.
"""

from __future__ import annotations

import json
import math
import statistics
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = [
    "DISCOVERY_SETS",
    "AssignmentRow",
    "TrialRecord",
    "best_line",
    "console",
    "live_view",
    "markdown",
    "plot",
    "progress_line",
    "rank",
    "rich_table",
]

DISCOVERY_SETS = ("navigation/train", "navigation/unseen", "discovery/train", "discovery/unseen")
"""The tracking sets whose mean discovery rate is a tracking sweep's objective."""
_LIVE_ROWS = 20


@dataclass(frozen=True)
class TrialRecord:
    """One trial as the reports need it.

    Attributes:
        number: Optuna's trial number (also its folder ``trials/<number>/``).
        state: ``COMPLETE``, ``PRUNED``, ``FAIL``, ``RUNNING`` or ``WAITING``.
        params: the swept parameters (no seed), as the study stores them.
        seed: the run config's seed, None while unknown.
        value: the final metric (COMPLETE trials only).
        last: (env step, value) of the last intermediate report, or None.
        attrs: the trial's user attributes (per-set results of a tracking trial).
    """

    number: int
    state: str
    params: dict[str, Any]
    seed: int | None
    value: float | None = None
    last: tuple[int, float] | None = None
    attrs: dict[str, Any] = field(default_factory=dict)


@dataclass
class AssignmentRow:
    """One parameter assignment over its seeds."""

    params: dict[str, Any]
    values: list[float] = field(default_factory=list)
    seeds: list[int] = field(default_factory=list)
    pruned: int = 0
    sets: dict[str, float | None] = field(default_factory=dict)

    @property
    def mean(self) -> float | None:
        """Mean final metric over the finished seeds (None before one finishes)."""
        return statistics.fmean(self.values) if self.values else None

    @property
    def sd(self) -> float | None:
        """Sample SD over the finished seeds (None below two)."""
        return statistics.stdev(self.values) if len(self.values) >= 2 else None


def _key(params: dict[str, Any]) -> str:
    return json.dumps(params, sort_keys=True)


def _mean(values: list[Any]) -> float | None:
    ok = [float(v) for v in values if isinstance(v, int | float) and math.isfinite(v)]
    return statistics.fmean(ok) if ok else None


def rank(records: Sequence[TrialRecord]) -> list[AssignmentRow]:
    """Group trials by assignment, best mean first (assignments without a result last).

    A seed counts once (its lowest-numbered COMPLETE trial); FAIL, RUNNING and WAITING trials
    only make their assignment appear.
    """
    rows: dict[str, AssignmentRow] = {}
    tracking: dict[str, list[TrialRecord]] = {}
    for rec in sorted(records, key=lambda r: r.number):
        if not rec.params:
            continue
        key = _key(rec.params)
        row = rows.setdefault(key, AssignmentRow(dict(rec.params)))
        if rec.state == "PRUNED":
            row.pruned += 1
        elif rec.state == "COMPLETE" and rec.value is not None and rec.seed not in row.seeds:
            row.values.append(float(rec.value))
            row.seeds.append(rec.seed if rec.seed is not None else -1)
            tracking.setdefault(key, []).append(rec)
    for key, row in rows.items():
        done = tracking.get(key, [])
        if any(f"{s}/discovery" in r.attrs for r in done for s in DISCOVERY_SETS):
            row.sets = {
                s: _mean([r.attrs.get(f"{s}/discovery") for r in done]) for s in DISCOVERY_SETS
            }
    scored = sorted((r for r in rows.values() if r.values), key=lambda r: -(r.mean or 0.0))
    return scored + [r for r in rows.values() if not r.values]


def _num(value: float | None, digits: int = 3) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def _score(row: AssignmentRow) -> str:
    if row.mean is None:
        return "-"
    return _num(row.mean) + ("" if row.sd is None else f" ± {_num(row.sd)}")


def _value(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def _cells(rank_no: int, row: AssignmentRow, names: Sequence[str], sets: bool) -> list[str]:
    cells = [str(rank_no), *(_value(row.params.get(n, "-")) for n in names), _score(row)]
    cells += [str(len(row.values)), str(row.pruned)]
    if sets:
        cells += [_num(row.sets.get(s)) for s in DISCOVERY_SETS]
    return cells


def _head(names: Sequence[str], metric: str, sets: bool) -> list[str]:
    head = ["rank", *names, f"{metric} (mean ± SD)", "seeds", "pruned"]
    return head + [f"{s} discovery" for s in DISCOVERY_SETS] if sets else head


def best_line(rows: Sequence[AssignmentRow], metric: str) -> str:
    """One sentence naming the best assignment, or saying there is none yet."""
    if not rows or rows[0].mean is None:
        return "No assignment has a finished seed yet."
    best = rows[0]
    params = ", ".join(f"{k} = {_value(v)}" for k, v in best.params.items())
    return (
        f"Best: {params} ({metric} {_score(best)} over {len(best.values)} "
        f"seed{'s' if len(best.values) != 1 else ''})."
    )


def markdown(
    rows: Sequence[AssignmentRow],
    names: Sequence[str],
    *,
    title: str,
    metric: str,
    command: str,
    eval_seeds: str,
    progress: str,
) -> str:
    """``results.md``: the ranked table, the best assignment, the command, the eval seeds."""
    sets = any(r.sets for r in rows)
    head = _head(names, metric, sets)
    lines = [f"# {title}", "", progress, "", "| " + " | ".join(head) + " |"]
    lines.append("|" + "---|" * len(head))
    for i, row in enumerate(rows, 1):
        lines.append("| " + " | ".join(_cells(i, row, names, sets)) + " |")
    lines += ["", best_line(rows, metric), "", "Made by:", "", f"    {command}", ""]
    lines += [f"Evaluation seeds (final metric): {eval_seeds}", ""]
    return "\n".join(lines)


def rich_table(rows: Sequence[AssignmentRow], names: Sequence[str], title: str, metric: str):
    """The ranked table for the console (a ``rich.table.Table``)."""
    from rich.table import Table

    sets = any(r.sets for r in rows)
    table = Table(title=title)
    for i, col in enumerate(_head(names, metric, sets)):
        table.add_column(col, justify="left" if 0 < i <= len(names) else "right")
    for i, row in enumerate(rows, 1):
        table.add_row(*_cells(i, row, names, sets))
    return table


def progress_line(records: Sequence[TrialRecord], total: int) -> str:
    """``finished F / T (pruned P, running R, failed X)``: finished = COMPLETE or PRUNED."""
    count = {s: sum(r.state == s for r in records) for s in ("COMPLETE", "PRUNED", "RUNNING")}
    failed = sum(r.state == "FAIL" for r in records)
    done = count["COMPLETE"] + count["PRUNED"]
    return (
        f"finished {done} / {total} trials (pruned {count['PRUNED']}, running "
        f"{count['RUNNING']}, failed {failed})"
    )


def live_view(records: Sequence[TrialRecord], names: Sequence[str], total: int, title: str):
    """The live table: running trials and the latest others, then the progress line."""
    from rich.console import Group
    from rich.table import Table
    from rich.text import Text

    running = [r for r in records if r.state == "RUNNING"]
    others = [r for r in records if r.state != "RUNNING"][-max(0, _LIVE_ROWS - len(running)) :]
    shown = sorted({r.number: r for r in [*running, *others]}.values(), key=lambda r: r.number)
    table = Table(title=title)
    for col in ["trial", "state", *names, "seed", "last eval (step)", "final"]:
        table.add_column(col, justify="left" if col == "state" or col in names else "right")
    for r in shown:
        last = "-" if r.last is None else f"{r.last[1]:.3f} ({r.last[0]})"
        params = [_value(r.params.get(n, "-")) for n in names]
        seed = "-" if r.seed is None else str(r.seed)
        table.add_row(str(r.number), r.state, *params, seed, last, _num(r.value))
    return Group(table, Text(progress_line(records, total)))


def console():
    """A ``rich.console.Console`` for the tables: the terminal's width, 160 columns in a file."""
    from rich.console import Console

    out = Console()
    return out if out.is_terminal else Console(width=160)


def _numeric(values: Sequence[Any]) -> bool:
    return all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)


def plot(records: Sequence[TrialRecord], names: Sequence[str], path: Path, metric: str) -> Path:
    """``results.png``: per swept parameter, each finished seed's metric and the mean per value.

    Numeric parameters get a numeric axis (logarithmic when positive and spanning 20x or
    more); others one position per value.
    """
    from matplotlib.figure import Figure

    done = [r for r in records if r.state == "COMPLETE" and r.value is not None]
    fig = Figure(figsize=(4.2 * max(1, len(names)), 3.4), layout="constrained")
    axes = fig.subplots(1, max(1, len(names)), squeeze=False)[0]
    for ax, name in zip(axes, names, strict=False):
        values = sorted({r.params.get(name) for r in done if name in r.params}, key=str)
        numeric = bool(values) and _numeric(values)
        if numeric:
            values = sorted(values)
        position = {v: (v if numeric else i) for i, v in enumerate(values)}
        xs = [position[r.params[name]] for r in done if name in r.params]
        ys = [r.value for r in done if name in r.params]
        ax.scatter(xs, ys, s=14, alpha=0.5, color="tab:blue", label="one seed")
        means = [_mean([r.value for r in done if r.params.get(name) == v]) for v in values]
        ax.plot([position[v] for v in values], means, "o-", color="tab:red", label="mean")
        if numeric and values and min(values) > 0 and max(values) >= 20 * min(values):
            ax.set_xscale("log")
        if not numeric:
            ax.set_xticks(range(len(values)), [_value(v) for v in values])
        ax.set_xlabel(name)
        ax.set_ylabel(metric)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize="small")
    fig.savefig(path, dpi=100)
    return path
