"""``adfq-train reproduce atari``: the chapter-5 Atari protocol (thesis 5.4.2, Fig 5.5 / 5.6).

T_H = 10 M env steps (5 M for Pong), training every 4 steps, a greedy evaluation (epsilon 0.01)
every T_H / 100 steps for 3 episodes, 3 seeds, ADFQ-egreedy, ADFQ-TS, DQN and Double DQN with
the Nature CNN (appendix E.1: sigma0 = 50, Adam, batch 32, prioritised replay for all,
OpenAI-baselines Atari defaults) on a game through ale-py (``envs.atari``). The full protocol
needs a GPU (``--device cuda``) and days; ``--quick`` is a smoke run of a few hundred steps.

Outputs in the run folder: ``fig5_5_<game>.png`` (returns), ``fig5_6_<game>.png`` (average
predicted Q), ``results.md`` and ``results.json``. Top-level imports stay light (stdlib, typer,
``reproduce.jobs``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer

from reproduce.jobs import inline_run, report_run, run_folder

__all__ = ["command", "run"]

ALGOS: dict[str, dict[str, str]] = {
    "adfq-egreedy": {"algo.kind": "adfq", "algo.policy": "egreedy"},
    "adfq-ts": {"algo.kind": "adfq", "algo.policy": "thompson"},
    "dqn": {"algo.kind": "dqn", "algo.policy": "egreedy"},
    "double-dqn": {"algo.kind": "double_dqn", "algo.policy": "egreedy"},
}
QUICK_STEPS = 400


def _config(game: str, algo: str, seed: int, steps: int, quick: bool, device: str):
    from adfq.config import load_config

    overrides = [f"{k}={v}" for k, v in ALGOS[algo].items()]
    overrides += [
        f'env.id="ale:{game}"',
        f"seed={seed}",
        f"learner.total_steps={steps}",
        f"evaluator.every_steps={max(steps // 100, 1)}",
        f"learner.device={device}",
        f"name=atari-{game.lower()}-{algo}",
    ]
    if quick:
        overrides += [
            "replay.capacity=1000",
            "replay.min_size=100",
            "learner.learning_starts=100",
            f"evaluator.every_steps={steps // 2}",
            "evaluator.episodes=1",
            "env.kwargs={max_episode_steps = 300}",
        ]
    return load_config(None, overrides, base="atari")


def _one(job: tuple, progress: Any = False) -> dict[str, Any]:
    game, algo, seed, steps, quick, device, out = job
    cfg = _config(game, algo, seed, steps, quick, device)
    record, history = inline_run(cfg, {"game": game, "algo": algo, "seed": seed}, progress, out)
    return {**record, "updates": history.updates, "evals": history.evals}


def _plot(runs: list[dict[str, Any]], out: Path, game: str, algos: list[str]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from reproduce.cartpole import LABELS, curves

    rows = [{**r, "env": r["game"]} for r in runs]
    for key, fname, ylabel in (
        ("return_mean", f"fig5_5_{game}.png", "evaluation return (clipped rewards)"),
        ("q_mean", f"fig5_6_{game}.png", "average predicted Q (mu for ADFQ)"),
    ):
        fig, ax = plt.subplots(figsize=(6, 4.2))
        for algo in algos:
            c = curves(rows, game, algo, key)
            if c is None:
                continue
            steps, mean, std = c
            ax.plot(steps, mean, marker=".", label=LABELS[algo])
            ax.fill_between(steps, mean - std, mean + std, alpha=0.2)
        ax.set_title(game)
        ax.set_xlabel("environment steps")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend()
        fig.tight_layout()
        fig.savefig(out / fname, dpi=120)
        plt.close(fig)


def run(
    game: str = "Breakout",
    seeds: int = 3,
    steps: int = 10_000_000,
    quick: bool = False,
    run_dir: str | Path | None = None,
    algos: list[str] | None = None,
    device: str = "cpu",
    progress: bool = True,
) -> Path:
    """Run the Atari protocol on one game and write plots and a table.

    Args:
        game: ALE game name ("Breakout", "Pong", "Boxing", "Enduro", "Asterix", "KungFuMaster").
        seeds: seeds per algorithm.
        steps: env steps per run (T_H).
        quick: smoke run: 1 seed, 400 steps, tiny replay, 1 short evaluation episode.
        run_dir: output folder (default ``runs/reproduce-atari-<game>-<timestamp>/``).
        algos: subset of the four algorithms (default all).
        device: torch device of the learner ("cpu", "cuda").
        progress: rich progress bars.

    Returns:
        The output folder.

    Raises:
        RuntimeError: ale-py is not installed.
        ValueError: an unknown algorithm.
    """
    from envs.atari import ale_available

    if not ale_available():
        raise RuntimeError("reproduce atari needs ale-py (pip install ale-py)")
    algos = algos or list(ALGOS)
    unknown = [a for a in algos if a not in ALGOS]
    if unknown:
        raise ValueError(f"unknown algorithm {unknown}; choose from {list(ALGOS)}")
    if quick:
        seeds, steps = 1, min(steps, QUICK_STEPS)
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    from reproduce.cartpole import LABELS, mean_std

    out = run_folder(run_dir, f"atari-{game}")
    runs = []
    bar = Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[info]}"),
        disable=not progress,
    )
    with bar:
        task = bar.add_task(f"reproduce atari {game}", total=len(algos) * seeds, info="")
        for algo in algos:
            for seed in range(seeds):
                runs.append(
                    _one(
                        (game, algo, seed, steps, quick, device, str(out)),
                        bar if progress else False,
                    )
                )
                bar.advance(task)
    (out / "results.json").write_text(json.dumps(runs, indent=1))
    _plot(runs, out, game, algos)
    lines = [
        f"# Atari {game} (thesis 5.4.2)",
        "",
        f"{seeds} seed(s) x {steps} env steps, train every 4 steps, device {device}.",
        "",
        "| algorithm | final return | best return | final average Q |",
        "|---|---|---|---|",
    ]
    for algo in algos:
        rs = [r for r in runs if r["algo"] == algo and r["evals"]]
        final = [r["evals"][-1]["return_mean"] for r in rs]
        best = [max(e["return_mean"] for e in r["evals"]) for r in rs]
        q = [r["evals"][-1]["q_mean"] for r in rs]
        lines.append(f"| {LABELS[algo]} | {mean_std(final)} | {mean_std(best)} | {mean_std(q)} |")
    (out / "results.md").write_text("\n".join(lines) + "\n")
    return out


def command(
    game: Annotated[str, typer.Option("--game", help="ALE game name, e.g. Breakout")] = "Breakout",
    seeds: Annotated[int, typer.Option("--seeds", min=1, help="seeds per algorithm")] = 3,
    steps: Annotated[int, typer.Option("--steps", min=1, help="env steps per run")] = 10_000_000,
    quick: Annotated[
        bool, typer.Option("--quick", help="smoke run of a few hundred steps")
    ] = False,
    run_dir: Annotated[Path | None, typer.Option("--run-dir", help="output folder")] = None,
    algos: Annotated[str, typer.Option("--algos", help="comma-separated subset")] = ",".join(ALGOS),
    device: Annotated[str, typer.Option("--device", help="learner device: cpu, cuda")] = "cpu",
) -> None:
    """Chapter-5 Atari protocol (Fig 5.5 / 5.6) on one game; --quick for a smoke run."""
    options = dict(locals(), algos=[a.strip() for a in algos.split(",") if a.strip()])
    report_run(run, options, (RuntimeError, ValueError))
