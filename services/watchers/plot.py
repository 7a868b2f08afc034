"""`adfq-train plot`: PNG curves of finished or running runs, from their MCAP recordings.

The run's recorded stats and evaluation results go through the same `RunModel` the dashboard
uses, so the panels are the dashboard's charts: evaluation metrics over environment steps, then
throughput, replay size, loss, policy lag and Q-beliefs over minutes since the run's first
record. The figure style is the `reproduce` commands' (6 x 4.2 in panels, dots on evaluation
curves, light grid, 120 dpi). `--compare` overlays more runs: one colour per run, one line
style per series.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from services.plumbing.rundir import RunDir
from services.watchers.model import Monitor, RunModel

STYLES = ("-", "--", ":", "-.")
COLUMNS = 3
SMOOTHED = {"actor_rate": 10, "replay_rate": 10, "learner_rate": 10}
"""Per-second rates are noisy (batched sends): drawn as a trailing mean over this many points."""


class PlotError(ValueError):
    """A run folder that cannot be plotted (message: one line for the user)."""


def load_run(run_dir: Path) -> RunModel:
    """The run's recorded stats and evaluation results as a `RunModel`.

    Raises:
        PlotError: not a folder, or no recording with stats in it.
    """
    from services.watchers.sources import load_recordings

    if not RunDir(run_dir).recordings.is_dir():
        raise PlotError(f"--run-dir: {run_dir} has no recordings/ folder (not a launch run?)")
    monitor = Monitor(run_dir.name)
    if load_recordings(monitor, run_dir.name, run_dir) == 0:
        raise PlotError(f"--run-dir: no stats or evaluation results recorded in {run_dir}")
    model = monitor.runs[run_dir.name]
    return model


def plot_runs(models: list[RunModel], out: Path) -> list[str]:
    """Draw the runs' charts into one PNG at `out`; returns the titles of the panels drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    charts, seen = [], set()
    for model in models:
        for chart in model.charts():
            if chart.id not in seen and model.series(chart.id):
                seen.add(chart.id)
                charts.append(chart)
    rows = -(-len(charts) // COLUMNS)
    cols = min(COLUMNS, len(charts))
    fig, axes = plt.subplots(rows, cols, figsize=(6 * cols, 4.2 * rows), squeeze=False)
    starts = [
        min((p.x for p in m.points if p.chart in _time_charts(m)), default=0.0) for m in models
    ]
    for ax, chart in zip(axes.flat, charts, strict=False):
        for i, (model, start) in enumerate(zip(models, starts, strict=True)):
            for j, (series, (xs, ys)) in enumerate(sorted(model.series(chart.id).items())):
                label = series if len(models) == 1 else f"{model.run}: {series}"
                if chart.x == "time":
                    xs = [(x - start) / 60.0 for x in xs]
                if chart.id in SMOOTHED:
                    ys = trailing_mean(ys, SMOOTHED[chart.id])
                ax.plot(
                    xs,
                    ys,
                    color=f"C{i if len(models) > 1 else j}",
                    linestyle=STYLES[j % len(STYLES)] if len(models) > 1 else "-",
                    marker="." if chart.x == "env_steps" else None,
                    label=label,
                )
        ax.set_title(
            chart.title + (f" ({SMOOTHED[chart.id]}-point mean)" if chart.id in SMOOTHED else "")
        )
        ax.set_xlabel("environment steps" if chart.x == "env_steps" else "minutes")
        ax.set_ylabel(chart.y)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    for ax in list(axes.flat)[len(charts) :]:
        ax.set_visible(False)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return [c.title for c in charts]


def trailing_mean(ys: list[float], window: int) -> list[float]:
    """Mean of each value and the up to `window - 1` values before it: [N] -> [N]."""
    out, total = [], 0.0
    for i, y in enumerate(ys):
        total += y
        if i >= window:
            total -= ys[i - window]
        out.append(total / min(i + 1, window))
    return out


def _time_charts(model: RunModel) -> set[str]:
    return {c.id for c in model.charts() if c.x == "time"}


def command(
    run_dir: Annotated[Path, typer.Option("--run-dir", help="the run folder")],
    compare: Annotated[
        list[Path] | None, typer.Option("--compare", help="another run folder to overlay")
    ] = None,
    out: Annotated[
        Path | None, typer.Option("--out", help="PNG file (default RUN/plots/curves.png)")
    ] = None,
) -> None:
    """PNG curves of a run from its MCAP files: eval metrics, throughput, loss, lag."""
    out = out or RunDir(run_dir).plots / "curves.png"
    if out.suffix.lower() != ".png":
        typer.echo(f"--out: {out} must end in .png", err=True)
        raise typer.Exit(2)
    try:
        models = [load_run(path) for path in [run_dir, *(compare or [])]]
    except PlotError as err:
        typer.echo(f"plot: {err}", err=True)
        raise typer.Exit(2) from err
    panels = plot_runs(models, out)
    typer.echo(f"wrote {out} ({len(panels)} panels, {len(models)} run(s))")
