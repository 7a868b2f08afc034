"""`adfq-train reproduce tracking`: the active target tracking experiments of chapters 6-7.

Chapter 7 (default): Deep ADFQ with Thompson sampling on ``adfq/ATTN-v0`` (the ATTN network:
two convolutions over the 5 x 25 x 25 egocentric maps + 3 x 512 units, gamma = 0.99, 30 000
steps = 300 episodes, 3 seeds), trained with the inline trainer; then each trained model and
the search-based planner baseline are evaluated on every protocol of section 7.4.3 (in-sight
grid, navigation and discovery on training and unseen obstacles, two targets), writing the
table and Fig 7.5 / 7.8 / 7.10-style plots. The two-target sets need a two-target policy, so
they are evaluated for the planner only unless ``two_target=True`` trains extra N = 2 models
(q = q_b = 0.2, v_max = 1, as section 7.4.2).

Chapter 6 (``--chapter 6``): ADFQ-TS, ADFQ-egreedy, DQN and Double DQN on
``adfq/TargetTracking-v0`` (empty 100 m map, obstacles, 2 targets in 27 m) with the section 6.5
hyperparameters (3 x 128, lr 1e-3, batch 64, replay 1000, target every 50 updates); Fig 6.2's
curve is the cumulative -log det per evaluation trajectory, measured here for each final model
and the planner (the inline evaluator records returns while learning, plotted alongside).

Chapter-7 hyperparameters the thesis does not state come from the ``attn`` preset
(``adfq.config``; the author's tracking-script defaults). The evaluation policy is epsilon-greedy on
the Q-belief means with epsilon = 0.05, the author's ``test_eps`` (``deep_adfq/run_tracking.py``):
a purely greedy policy repeats the same action from the same observation, and a collision
leaves the observation almost unchanged (position kept, no visit-map decay while the belief
speed is 0), so one bad greedy choice against a wall repeats for the rest of the episode.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated, Any

import typer

from reproduce.jobs import report_run, run_jobs

__all__ = ["chapter6_config", "chapter7_config", "command", "run"]

EVAL_EPS = 0.05
"""Epsilon of the evaluation policy (the author's ``test_eps``), chapters 6 and 7."""


def thesis_ch7() -> dict[str, str]:
    """What the thesis reports per chapter-7 set; the ATTN rates come from
    ``envs.protocols.THESIS_ATTN`` (imported here, so the CLI starts without it)."""
    from envs.protocols import THESIS_ATTN

    def attn(key: str) -> str:
        return f"ATTN {round(100 * THESIS_ATTN[key])} %"

    return {
        "navigation/train": f"{attn('navigation_discovery')} discovery, "
        "0.4 collision attempts; ARVI 40 %",
        "discovery/train": f"{attn('discovery_discovery')}, no collision attempts; ARVI 0 %",
        "navigation/unseen": f"{attn('navigation_unseen_discovery')}, "
        "0.4 collision attempts; ARVI 60 %",
        "discovery/unseen": f"{attn('discovery_unseen_discovery')}, "
        "0.0 collision attempts; ARVI 0 %",
    }


def chapter7_config(
    seed: int,
    total_steps: int = 30_000,
    num_targets: int = 1,
    quick: bool = False,
    train_freq: int = 1,
) -> Any:
    """The RunConfig of one chapter-7 ATTN training run: the ``attn`` preset plus the run's
    name, seed, env and length.

    Args:
        seed: run seed.
        total_steps: env steps (30 000 = 300 episodes in the thesis).
        num_targets: 1 (training defaults of section 7.4.2) or 2.
        quick: small warm-up for smoke runs.
        train_freq: env steps per learner update (1; 4 makes a CPU-only run ~4x cheaper).

    Returns:
        ``adfq.config.RunConfig``.
    """
    from adfq.config import RunConfig, preset

    data = preset("attn").model_dump(mode="json")
    data["name"] = f"tracking-ch7-n{num_targets}-s{seed}"
    data["seed"] = seed
    data["env"]["kwargs"] = {**data["env"]["kwargs"], "num_targets": num_targets}
    data["learner"].update(total_steps=total_steps, train_freq=train_freq)
    if quick:
        data["learner"]["learning_starts"] = 200
        data["replay"]["min_size"] = 200
    data["evaluator"].update(every_steps=max(total_steps // 6, 100), episodes=2)
    return RunConfig.model_validate(data)


CH6_ALGOS = {
    "ADFQ-TS": {"kind": "adfq", "policy": "thompson"},
    "ADFQ-egreedy": {"kind": "adfq", "policy": "egreedy"},
    "DQN": {"kind": "dqn", "policy": "egreedy"},
    "Double DQN": {"kind": "double_dqn", "policy": "egreedy"},
}
CH6_DOMAINS = {
    "empty": {"num_targets": 1, "map_name": "empty"},
    "obstacles": {"num_targets": 1, "map_name": "train"},
    "two-targets": {"num_targets": 2, "map_name": "empty"},
}


def chapter6_config(algo: str, domain: str, seed: int, total_steps: int) -> Any:
    """The RunConfig of one chapter-6 run (section 6.5 hyperparameters).

    Raises:
        KeyError: for an unknown algorithm or domain.
    """
    from adfq.config import RunConfig

    wide = CH6_DOMAINS[domain]["num_targets"] > 1
    return RunConfig.model_validate(
        {
            "name": f"tracking-ch6-{domain}-{algo.replace(' ', '').lower()}-s{seed}",
            "seed": seed,
            "env": {"id": "adfq/TargetTracking-v0", "kwargs": CH6_DOMAINS[domain]},
            "algo": {**CH6_ALGOS[algo], "gamma": 0.99, "eps_start": 1.0, "eps_end": 0.01},
            "net": {"body": "mlp", "hidden": [256] * 3 if wide else [128] * 3},
            "replay": {"capacity": 1000, "min_size": 64},
            "learner": {
                "lr": 5e-4 if wide else 1e-3,
                "batch_size": 64,
                "learning_starts": 64,
                "target_update_every": 50,
                "total_steps": total_steps,
            },
            "evaluator": {"every_steps": max(total_steps // 10, 100), "episodes": 5, "eps": 0.05},
        }
    )


def _train(cfg: Any, out: Path, progress: bool) -> tuple[dict[str, Any], dict[str, Any]]:
    import torch
    from safetensors.torch import save_file

    from adfq.config import dump_toml
    from services.runners.inline import train

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    history = train(cfg, progress=progress, tensorboard_dir=out / cfg.name / "tensorboard")
    folder = out / cfg.name
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "config.toml").write_text(dump_toml(cfg))
    weights = {k: v.detach().cpu().contiguous() for k, v in history.final_weights.items()}
    save_file(weights, str(folder / "weights.safetensors"))
    record = {
        "name": cfg.name,
        "wall_s": time.perf_counter() - t0,
        "env_steps": history.env_steps,
        "updates": history.updates,
        "evals": [{k: e[k] for k in ("step", "return_mean", "return_std")} for e in history.evals],
        "episodes": len(history.episodes),
    }
    return weights, record


def _train_saved(job: tuple[str, str]) -> tuple[str, dict[str, Any]]:
    """`_train` of one (config TOML, output folder) job: takes and returns only text (the
    weights go to disk), so it runs the same in a spawned worker."""
    import tomllib

    from adfq.config import RunConfig

    cfg_toml, out = job
    cfg = RunConfig.model_validate(tomllib.loads(cfg_toml))
    _, record = _train(cfg, Path(out), progress=False)
    return str(Path(out) / cfg.name / "weights.safetensors"), record


def _train_all(
    configs: list[Any], out: Path, progress: bool, workers: int
) -> list[tuple[dict[str, Any], dict[str, Any]]]:
    """(weights, record) per config, trained here or in `workers` spawned processes."""
    from safetensors.torch import load_file

    from adfq.config import dump_toml

    jobs = [(dump_toml(c), str(out)) for c in configs]
    done = run_jobs(_train_saved, jobs, workers, "reproduce tracking (train)", progress)
    return [(load_file(path), record) for path, record in done]


def run(
    *,
    chapter: int = 7,
    seeds: int = 3,
    total_steps: int | None = None,
    episodes: int = 10,
    quick: bool = False,
    two_target: bool = False,
    planner_budget: float = 0.5,
    train_freq: int = 1,
    run_dir: Path | str | None = None,
    show_progress: bool = True,
    workers: int = 1,
) -> Path:
    """Train, evaluate and write the tracking tables and plots.

    Args:
        chapter: 7 (ATTN, protocols of section 7.4.3) or 6 (v0 domains, Fig 6.2).
        seeds: models per configuration.
        total_steps: env steps per model (default 30 000 for chapter 7, 10 000 for chapter 6).
        episodes: episodes per evaluation set (10 in the thesis).
        quick: tiny sizes for a smoke run (500 steps, 2 episodes, one set per protocol).
        two_target: chapter 7: also train N = 2 models for the two-target sets.
        planner_budget: planner time budget per plan in seconds (T_ARVI); 0 leaves the
            planner out.
        train_freq: chapter 7: env steps per learner update.
        workers: chapter 7: models trained in parallel processes (each single-threaded).
        run_dir: output folder (default runs/tracking-ch<chapter>-<timestamp>/).
        show_progress: rich progress bars.

    Returns:
        The run folder (``results.md``, ``tracking.md``/``.csv``, figures, models).

    Raises:
        ValueError: for a chapter other than 6 or 7, or seeds < 1.
    """
    if chapter not in (6, 7):
        raise ValueError(f"chapter: must be 6 or 7 (got {chapter})")
    if seeds < 1:
        raise ValueError(f"seeds: must be >= 1 (got {seeds})")
    if train_freq < 1:
        raise ValueError(f"train_freq: must be >= 1 (got {train_freq})")
    if workers < 1 or planner_budget < 0:
        raise ValueError(f"workers >= 1 and planner_budget >= 0 (got {workers}, {planner_budget})")
    stamp = time.strftime("%Y%m%d-%H%M%S")
    out = Path(run_dir) if run_dir is not None else Path("runs") / f"tracking-ch{chapter}-{stamp}"
    out.mkdir(parents=True, exist_ok=True)
    if quick:
        total_steps = total_steps or 500
        episodes = min(episodes, 2)
    if chapter == 7:
        _run_ch7(
            out,
            seeds,
            total_steps or 30_000,
            episodes,
            quick,
            two_target,
            planner_budget,
            train_freq,
            show_progress,
            workers,
        )
    else:
        _run_ch6(out, seeds, total_steps or 10_000, episodes, quick, planner_budget, show_progress)
    return out


def _quick_sets(sets: list[Any]) -> list[Any]:
    seen, keep = set(), []
    for s in sets:
        if s.protocol not in seen:
            seen.add(s.protocol)
            keep.append(s)
    for s in keep:
        s.env_kwargs["episode_len"] = 20
    return keep


def _run_ch7(
    out: Path,
    seeds: int,
    steps: int,
    episodes: int,
    quick: bool,
    two_target: bool,
    budget: float,
    train_freq: int,
    progress: bool,
    workers: int = 1,
) -> None:
    from adfq.policies import NetworkPolicy
    from envs import env_spaces
    from envs.tracking.evaluation import (
        evaluate,
        markdown_table,
        protocol_sets,
        summarize,
        write_results,
    )
    from envs.tracking.planner import SearchPlanner

    sets = protocol_sets(episodes=episodes)
    if quick:
        sets = _quick_sets(sets)
    single = [s for s in sets if s.protocol != "two-target"]
    double = [s for s in sets if s.protocol == "two-target"]
    records, rows = [], []
    for n, group in ((1, single), (2, double if two_target else [])):
        if not group:
            continue
        space, actions = env_spaces("adfq/ATTN-v0", {"num_targets": n})
        configs = [chapter7_config(seed, steps, n, quick, train_freq) for seed in range(seeds)]
        trained = _train_all(configs, out / "models", progress, workers)
        for seed, (cfg, (weights, rec)) in enumerate(zip(configs, trained, strict=True)):
            records.append(rec)
            policy = NetworkPolicy.from_weights(cfg, weights, space, actions, EVAL_EPS, seed)
            played = evaluate(
                {"ATTN (ADFQ-TS)": policy},
                group,
                "adfq/ATTN-v0",
                progress=progress,
                base_kwargs=cfg.env.kwargs,
            )
            for r in played:
                rows.append({**r, "model_seed": seed})
    if budget > 0:
        rows += evaluate(
            {"planner": SearchPlanner(time_budget=budget)}, sets, "adfq/ATTN-v0", progress=progress
        )
    paths = write_results(rows, out)
    (out / "training.json").write_text(json.dumps(records, indent=1))
    summary = summarize(rows)
    lines = [
        "# Target tracking, chapter 7 (ATTN with Deep ADFQ-TS vs the search planner)",
        "",
        f"{seeds} model seed(s) x {steps} env steps (one update per {train_freq} steps); "
        f"{episodes} episodes per set; "
        "the same seeded episodes for every method. Metrics: J_bar (Eq 7.12), eta "
        "(re-discoveries / losses), discovery rate, collision attempts per episode.",
        "",
        markdown_table(summary),
        "## Thesis (Fig 7.8 and section 7.4.4-7.4.5) for comparison",
        "",
    ]
    lines += [f"- {k}: {v}" for k, v in thesis_ch7().items()]
    lines += [
        "",
        "What separates these settings from the thesis (every suspect screened, the planner-clone",
        'probe, the 3-seed confirmation): docs/reproducing.md, section "Chapter 7: what',
        'separates the main job from the thesis".',
    ]
    if budget <= 0:
        lines += ["", "The search planner was not run (`--planner-budget 0`)."]
    lines += ["", "Figures: " + ", ".join(p.name for k, p in paths.items() if k.startswith("fig"))]
    (out / "results.md").write_text("\n".join(lines) + "\n")


def _run_ch6(
    out: Path, seeds: int, steps: int, episodes: int, quick: bool, budget: float, progress: bool
) -> None:
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from adfq.policies import NetworkPolicy
    from envs import env_spaces
    from envs.tracking.evaluation import EvalSet, evaluate, summarize
    from envs.tracking.planner import SearchPlanner

    rows, records = [], []
    curves: dict[tuple[str, str], list[list[tuple[int, float]]]] = {}
    for domain, kwargs in CH6_DOMAINS.items():
        es = EvalSet(
            "chapter6",
            domain,
            {**kwargs, "q_b": 0.01, "episode_len": 20 if quick else 100},
            tuple(1000 + i for i in range(episodes)),
        )
        space, actions = env_spaces("adfq/TargetTracking-v0", kwargs)
        for algo in CH6_ALGOS:
            for seed in range(seeds):
                cfg = chapter6_config(algo, domain, seed, steps)
                weights, rec = _train(cfg, out / "models", progress)
                records.append(rec)
                curves.setdefault((domain, algo), []).append(
                    [(e["step"], e["return_mean"]) for e in rec["evals"]]
                )
                pol = NetworkPolicy.from_weights(cfg, weights, space, actions, EVAL_EPS, seed)
                rows += [
                    {**r, "model_seed": seed}
                    for r in evaluate({algo: pol}, [es], "adfq/TargetTracking-v0", progress=False)
                ]
        rows += evaluate(
            {"planner": SearchPlanner(time_budget=budget)},
            [es],
            "adfq/TargetTracking-v0",
            progress=False,
        )
    # Cumulative -log det per trajectory: J_bar undoes the normalisation by J_min/J_max.
    from envs.tracking.evaluation import j_bounds

    lo, hi = j_bounds(0.01, 20 if quick else 100)
    summary = summarize(rows)
    lines = [
        "# Target tracking, chapter 6 (v0): cumulative -log det per trajectory",
        "",
        "| domain | method | cumulative -log det | J_bar | episodes |",
        "|---|---|---|---|---|",
    ]
    for r in summary:
        cum = lo + r["J_bar"] * (hi - lo)
        lines.append(
            f"| {r['set']} | {r['method']} | {cum:.1f} | {r['J_bar']:.3f} ± {r['J_bar_sd']:.3f}"
            f" | {r['episodes']} |"
        )
    (out / "results.md").write_text("\n".join(lines) + "\n")
    (out / "training.json").write_text(json.dumps(records, indent=1))
    fig = Figure(figsize=(12, 4))
    FigureCanvasAgg(fig)
    for k, domain in enumerate(CH6_DOMAINS):
        ax = fig.add_subplot(1, len(CH6_DOMAINS), k + 1)
        for mi, algo in enumerate(CH6_ALGOS):
            runs = curves.get((domain, algo), [])
            if not runs or not runs[0]:
                continue
            n = min(len(r) for r in runs)
            x = np.array([p[0] for p in runs[0][:n]])
            y = np.array([[p[1] for p in r[:n]] for r in runs])
            ax.plot(x, y.mean(0), color=f"C{mi}", label=algo)
            ax.fill_between(
                x, y.mean(0) - y.std(0), y.mean(0) + y.std(0), color=f"C{mi}", alpha=0.2
            )
        ax.set_title(domain)
        ax.set_xlabel("env steps")
        ax.set_ylabel("evaluation return")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "fig6_2_learning.png", dpi=100)


def command(
    chapter: Annotated[
        int, typer.Option("--chapter", min=6, max=7, help="7: ATTN protocols; 6: v0 domains.")
    ] = 7,
    seeds: Annotated[int, typer.Option("--seeds", min=1, help="Models per configuration.")] = 3,
    total_steps: Annotated[
        int | None, typer.Option("--steps", min=1, help="Env steps per model (30 000 / 10 000).")
    ] = None,
    episodes: Annotated[int, typer.Option("--episodes", min=1, help="Episodes per set.")] = 10,
    quick: Annotated[bool, typer.Option("--quick", help="Tiny smoke-run sizes.")] = False,
    two_target: Annotated[
        bool, typer.Option("--two-target", help="Chapter 7: also train N=2 models.")
    ] = False,
    train_freq: Annotated[
        int, typer.Option("--train-freq", min=1, help="Chapter 7: env steps per update.")
    ] = 1,
    run_dir: Annotated[
        Path | None, typer.Option("--run-dir", help="Output folder (default runs/tracking-...).")
    ] = None,
    workers: Annotated[
        int, typer.Option("--workers", min=1, help="Chapter 7: models trained in parallel.")
    ] = 1,
    planner_budget: Annotated[
        float,
        typer.Option("--planner-budget", min=0.0, help="Planner seconds per plan; 0: no planner."),
    ] = 0.5,
) -> None:
    """Reproduce the target tracking results (Fig 7.5, 7.8, 7.10 or Fig 6.2)."""
    report_run(run, locals(), errors=())
