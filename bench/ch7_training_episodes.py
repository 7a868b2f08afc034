"""Probe: how often a run's own training episodes find their target, by start and by time.

Reads the training episodes' summaries (the tracking env's ``episode_summary``, which the actors
record): from a launched run's recordings (``--run-dir``), or the ``*.episodes.json`` that
``bench/ch7_demos.py --out`` writes beside an inline run. Prints, per belief-to-target distance
band (b2t, m; far bands are discovery practice) and start (clear or blocked line of sight), the
fraction of episodes whose target was ever observed in each quarter of training, with the
episode counts; and for the far band the reach (m from the initial belief) of episodes that
found nothing against those that did. Writes a PNG of the found fraction over training per band.

Run: ``deploy/venv-run python bench/ch7_training_episodes.py (--run-dir runs/X | --episodes
F.episodes.json) [--png out.png] [--json out.json]``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from services.plumbing.recording import EPISODES_TOPIC, read_messages, recording_files

BANDS = ((0.0, 5.0), (5.0, 10.0), (10.0, 15.0), (15.0, 20.0))
"""b2t bands in metres; the training distribution draws b2t uniformly from [0, 20]."""
QUARTERS = 4


def run_episodes(run_dir: Path) -> list[dict]:
    """The summarised training episodes the actors recorded in ``run_dir/recordings``, each
    ``env_steps`` made the run's (its actor's steps times the number of actors, as an actor
    estimates the run's steps for its schedules)."""
    episodes = []
    for path in recording_files(run_dir / "recordings", "actor"):
        for _, _, record in read_messages(path, {EPISODES_TOPIC}):
            if "summary" in record:
                episodes.append(record)
    actors = len({e.get("actor") for e in episodes}) or 1
    return [{**e, "env_steps": e["env_steps"] * actors} for e in episodes]


def columns(episodes: list[dict]) -> dict[str, np.ndarray]:
    """Per-episode arrays: env_steps, and each summary field."""
    if not episodes:
        raise SystemExit("no summarised training episodes (recorded before the env had them?)")
    keys = episodes[0]["summary"].keys()
    out = {k: np.array([e["summary"][k] for e in episodes], dtype=float) for k in keys}
    out["env_steps"] = np.array([e["env_steps"] for e in episodes], dtype=float)
    return out


def quarter_of(steps: np.ndarray) -> np.ndarray:
    """[N] the training quarter (0..3) of each episode's end, by the last episode's env_steps."""
    edge = max(float(steps.max()), 1.0)
    return np.minimum((steps / edge * QUARTERS).astype(int), QUARTERS - 1)


def by_quarter(cols: dict[str, np.ndarray], keep: np.ndarray) -> list[tuple[float, int]]:
    """[(found fraction, episodes)] per quarter of training, of the episodes ``keep`` [N]."""
    quarter = quarter_of(cols["env_steps"])
    cells = []
    for q in range(QUARTERS):
        sel = keep & (quarter == q)
        n = int(sel.sum())
        cells.append((float(cols["found"][sel].mean()) if n else float("nan"), n))
    return cells


def in_band(cols: dict[str, np.ndarray], lo: float, hi: float) -> np.ndarray:
    """[N] whether each episode's b2t is in [lo, hi)."""
    return (cols["b2t"] >= lo) & (cols["b2t"] < hi)


def found_table(cols: dict[str, np.ndarray]) -> list[tuple[str, list[tuple[float, int]]]]:
    """Rows (label, [(found fraction, episodes) per quarter]) by b2t band and start."""
    rows = []
    for lo, hi in BANDS:
        for blocked in (0.0, 1.0):
            keep = in_band(cols, lo, hi) & (cols["blocked"] == blocked)
            start = "blocked" if blocked else "clear"
            rows.append((f"b2t {lo:.0f}-{hi:.0f} m, {start}", by_quarter(cols, keep)))
    return rows


def plot(cols: dict[str, np.ndarray], path: Path) -> None:
    """Found fraction per quarter of training, one line per b2t band (both starts)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    edge = cols["env_steps"].max()
    x = (np.arange(QUARTERS) + 0.5) * edge / QUARTERS
    fig, ax = plt.subplots(figsize=(6, 3.6))
    for lo, hi in BANDS:
        y = [f for f, _ in by_quarter(cols, in_band(cols, lo, hi))]
        ax.plot(x, y, marker="o", label=f"b2t {lo:.0f}-{hi:.0f} m")
    ax.set(xlabel="env steps", ylabel="training episodes that found the target", ylim=(0, 1))
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    """Load the summaries, print the tables, write the PNG."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--run-dir", type=Path, help="a launched run's folder")
    source.add_argument("--episodes", type=Path, help="a ch7_demos *.episodes.json")
    parser.add_argument("--png", type=Path, help="where the plot goes (default: beside)")
    parser.add_argument("--json", type=Path, help="also write the found table here")
    args = parser.parse_args()
    if args.run_dir is not None:
        if not (args.run_dir / "recordings").is_dir():
            raise SystemExit(f"--run-dir {args.run_dir}: no recordings/ folder (not a run folder?)")
        episodes = run_episodes(args.run_dir)
        png = args.png or args.run_dir / "training-episodes.png"
    else:
        try:
            episodes = json.loads(args.episodes.read_text())
        except (OSError, ValueError) as err:
            raise SystemExit(f"--episodes {args.episodes}: {err}") from None
        episodes = [e for e in episodes if "summary" in e]
        png = args.png or args.episodes.with_suffix(".png")
    cols = columns(episodes)
    console = Console(width=140)
    rows = found_table(cols)
    table = Table(title=f"training episodes that found the target ({len(episodes)} episodes)")
    table.add_column("start")
    edge = cols["env_steps"].max()
    for q in range(QUARTERS):
        table.add_column(f"steps {q * edge / QUARTERS:.0f}-{(q + 1) * edge / QUARTERS:.0f}")
    for label, cells in rows:
        table.add_row(label, *(f"{f:.2f} ({n})" if n else "-" for f, n in cells))
    console.print(table)
    far = cols["b2t"] >= BANDS[-1][0]
    reach = Table(title="far targets (b2t >= 15 m): reach from the initial belief")
    for name in ("episodes", "reach m (mean)", "first sight (median step)", "collisions"):
        reach.add_column(name)
    for label, sel in (
        ("found", far & (cols["found"] > 0)),
        ("not found", far & (cols["found"] == 0)),
    ):
        if not sel.any():
            continue
        sight = cols["first_sight"][sel]
        sight = sight[sight >= 0]
        reach.add_row(
            f"{label}: {int(sel.sum())}",
            f"{cols['reach'][sel].mean():.1f}",
            f"{np.median(sight):.0f}" if len(sight) else "-",
            f"{cols['collisions'][sel].mean():.1f}",
        )
    console.print(reach)
    if args.json is not None:
        found = {label: [{"found": f, "episodes": n} for f, n in cells] for label, cells in rows}
        quarters = [[q * edge / QUARTERS, (q + 1) * edge / QUARTERS] for q in range(QUARTERS)]
        verdict = {"episodes": len(episodes), "quarters": quarters, "found": found}
        args.json.write_text(json.dumps(verdict, indent=1))
    plot(cols, png)
    console.print(f"plot: {png}")


if __name__ == "__main__":
    main()
