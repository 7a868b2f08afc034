"""``adfq-train reproduce standup``: thesis 3.6.3, Fig 3.6 (learning stand-up in symmetric spaces).

Learns four tabular learners in the pybullet simulation — LS (Q-learning in symmetric spaces,
Algorithm 6), non-LS(28) (S and A only), non-LS(46) (S ∪ X and A ∪ B, no symmetry) and tabular
ADFQ on LS's spaces (``reproduce.standup_agents``) — then evaluates each, and the
manual motion (M_F / M_B), from the 15 seeded fallen poses of ``envs.standup.evaluation``:
successes and transitions to stand. The spaces come from the shipped 8 + 8 clustering
(``envs/standup/data/clusters_ls28.json``, written by ``adfq-train standup fit-clusters``) plus
the 12 key poses of M_F and M_B: |S| = |A| = 28 as in the thesis; |X| = |B| = 20 here (the
thesis: 18), so "non-LS(46)" has 48 states and actions.

Outputs in the run folder: ``fig3_6_standup.png`` (1 / transitions per trial, failures left
out, as Fig 3.6), ``results.md`` (every setting, our numbers beside the thesis's),
``results.json`` (every learning episode and trial) and ``standup.gif`` (one successful
stand-up, TinyRenderer frames). ``--quick`` is a smoke run: 40 learning steps, 3 trials, a
12-step limit.

Top-level imports stay light (stdlib, typer, ``reproduce.jobs``) so the CLI starts at once.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated, Any

import typer

from reproduce.jobs import report_run, run_folder, run_jobs

__all__ = ["METHODS", "command", "run"]

METHODS: dict[str, tuple[str, str]] = {
    "LS": ("q", "ls"),
    "non-LS(28)": ("q", "s"),
    "non-LS(46)": ("q", "all"),
    "ADFQ": ("adfq", "ls"),
}
"""Learner kind and ``SpaceView`` of each learned method."""
MANUAL = "manual"
COLORS = {"LS": "red", MANUAL: "green", "non-LS(28)": "blue", "non-LS(46)": "black"}
COLORS["ADFQ"] = "tab:purple"
THESIS_FAILURES = {"LS": 2, "non-LS(28)": 7}
"""Failures among 15 simulated trials reported in thesis 3.6.3."""
SIM = {"dt": 1.0 / 120.0, "control_substeps": 1, "settle_time": 0.5, "max_steps": 20}
"""Env settings of learning and evaluation: 120 Hz physics and commands, 1 s motion, 0.5 s
settle (M_F and M_B give the same outcomes as at 240 Hz with a 1 s settle, at 2.3x the speed),
20 actions per episode."""
QUICK = {"steps": 40, "trials": 3, "max_steps": 12}
GIF_EVERY = 6
"""Control ticks between GIF frames (20 frames per simulated second)."""


def clusters_path() -> Path:
    """The shipped 8 + 8 clustering."""
    from envs.standup.clusters import ARTIFACT
    from reproduce.standup_commands import LS28_ARTIFACT

    return ARTIFACT.with_name(LS28_ARTIFACT)


def _spaces(path: str):
    from envs.standup.clusters import load_cluster_poses
    from envs.standup.symmetric import build_spaces, standup_state_poses

    return build_spaces(standup_state_poses(load_cluster_poses(Path(path))))


def _env(spaces, sim: dict[str, Any], render: bool = False):
    from envs.standup.env import StandupPoseEnv

    return StandupPoseEnv(
        render_mode="rgb_array" if render else None, poses=spaces.action_poses, **sim
    )


def _job(job: tuple) -> dict[str, Any]:
    """Learn one (method, seed) and evaluate it; the manual motion is only evaluated."""
    import numpy as np
    import torch

    from envs.standup.evaluation import ManualMotion, evaluate
    from reproduce.standup_agents import ADFQLearner, QLearner, learn, pose_of

    method, seed, steps, starts, sim, path = job
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    spaces = _spaces(path)
    env = _env(spaces, sim)
    try:
        episodes: list[dict[str, float]] = []
        visited = 0
        if method == MANUAL:
            policy = ManualMotion(spaces.action_poses)
        else:
            kind, view = METHODS[method]
            cls = ADFQLearner if kind == "adfq" else QLearner
            learner = cls(spaces, view, seed=seed)
            episodes = learn(learner, env, steps, seed=seed)
            visited = int((learner.visits > 0).sum())

            def policy(obs: np.ndarray, _step: int) -> int:
                return learner.greedy(pose_of(obs))

        trials = evaluate(env, policy, starts)
    finally:
        env.close()
    return {
        "method": method,
        "seed": seed,
        "episodes": episodes,
        "trials": trials,
        "visited_pairs": visited,
        "wall_s": time.perf_counter() - t0,
    }


def compare(a: list[dict[str, Any]], b: list[dict[str, Any]]) -> dict[str, int]:
    """Over trials where both succeeded: how often ``a`` needed fewer, equal, more transitions."""
    both = [(x, y) for x, y in zip(a, b, strict=True) if x["success"] and y["success"]]
    return {
        "both": len(both),
        "faster": sum(x["transitions"] < y["transitions"] for x, y in both),
        "equal": sum(x["transitions"] == y["transitions"] for x, y in both),
        "slower": sum(x["transitions"] > y["transitions"] for x, y in both),
    }


def _figure(runs: list[dict[str, Any]], out: Path, seed: int) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    shown = [r for r in runs if r["seed"] == seed or r["method"] == MANUAL]
    offsets = {m: (i - 2) * 0.08 for i, m in enumerate([*METHODS, MANUAL])}
    for r in shown:
        wins = [(i + 1, 1.0 / t["transitions"]) for i, t in enumerate(r["trials"]) if t["success"]]
        n = len(r["trials"])
        label = f"{r['method']} ({len(wins)}/{n} stood up)"
        if wins:
            xs, ys = zip(*wins, strict=True)
            xs = [x + offsets[r["method"]] for x in xs]
        else:
            xs, ys = [], []
        ax.plot(xs, ys, "o", color=COLORS[r["method"]], label=label)
    ax.set_xlabel("trial (seeded fallen pose)")
    ax.set_ylabel("1 / transitions to stand (higher is faster)")
    ax.set_title(f"Speed of stand-up motions in simulation (learning seed {seed}; cf. Fig 3.6)")
    ax.set_xticks(range(1, len(shown[0]["trials"]) + 1))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    path = out / "fig3_6_standup.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _gif(runs: list[dict[str, Any]], out: Path, sim: dict[str, Any], path: str) -> str | None:
    """Film one successful trial (LS first) by replaying its actions; returns what it shows."""
    from PIL import Image

    order = ["LS", *[m for m in METHODS if m != "LS"], MANUAL]
    pick = next(
        (
            (r, t)
            for m in order
            for r in runs
            if r["method"] == m
            for t in r["trials"]
            if t["success"]
        ),
        None,
    )
    if pick is None:
        return None
    run, trial = pick
    env = _env(_spaces(path), sim, render=True)
    frames = []
    ticks = [0]

    def film() -> None:
        ticks[0] += 1
        if ticks[0] % GIF_EVERY == 0:
            frames.append(Image.fromarray(env.render()))

    try:
        env.reset(seed=trial["seed"], options={"side": trial["side"]})
        frames.append(Image.fromarray(env.render()))
        env.on_tick = film
        for a in trial["actions"]:
            env.step(a)
    finally:
        env.close()
    frames[0].save(
        out / "standup.gif", save_all=True, append_images=frames[1:], duration=50, loop=0
    )
    return (
        f"{run['method']} (seed {run['seed']}), trial seed {trial['seed']} ({trial['side']}), "
        f"{trial['transitions']} transitions, {len(frames)} frames"
    )


def _table(runs: list[dict[str, Any]], seeds: int) -> str:
    import numpy as np

    from envs.standup.evaluation import summarise

    lines = [
        "| method | failures (ours, per seed) | thesis failures / 15 | stood up, mean "
        "transitions | pairs visited in learning |",
        "|---|---|---|---|---|",
    ]
    for method in [*METHODS, MANUAL]:
        rs = [r for r in runs if r["method"] == method]
        s = [summarise(r["trials"]) for r in rs]
        n = int(s[0]["trials"])
        fails = ", ".join(f"{n - int(x['successes'])}/{n}" for x in s)
        means = [x["mean_transitions"] for x in s if x["successes"]]
        mean = f"{np.mean(means):.1f}" if means else "—"
        thesis = f"{THESIS_FAILURES[method]}/15" if method in THESIS_FAILURES else "—"
        visited = ", ".join(str(r["visited_pairs"]) for r in rs) if method != MANUAL else "—"
        lines.append(f"| {method} | {fails} | {thesis} | {mean} | {visited} |")
    return "\n".join(lines)


def _speed(runs: list[dict[str, Any]], seeds: int) -> str:
    by = {(r["method"], r["seed"]): r["trials"] for r in runs}
    manual = by[(MANUAL, 0)]
    rows = [
        "| seed | LS vs | both stood up | LS faster | equal | LS slower |",
        "|---|---|---|---|---|---|",
    ]
    for seed in range(seeds):
        for other in ("non-LS(28)", "non-LS(46)", MANUAL):
            trials = manual if other == MANUAL else by[(other, seed)]
            c = compare(by[("LS", seed)], trials)
            rows.append(
                f"| {seed} | {other} | {c['both']} | {c['faster']} | {c['equal']} | {c['slower']} |"
            )
    return "\n".join(rows)


def _settings(steps: int, starts, sim: dict[str, Any], path: str, seeds: int) -> str:
    from dataclasses import asdict

    from reproduce.standup_agents import LearnerSettings

    sp = _spaces(path)
    shown = Path(path).resolve()
    if shown.is_relative_to(Path.cwd()):
        shown = shown.relative_to(Path.cwd())
    learner = ", ".join(f"{k} = {v}" for k, v in asdict(LearnerSettings()).items())
    return "\n".join(
        [
            f"- spaces: {shown}: |S| = |A| = {sp.n_s} (clusters + the 12 key poses of M_F / "
            f"M_B), |X| = |B| = {sp.n_x} (mirrors of the non-symmetric ones); non-LS(28) "
            f"{sp.n_s} x {sp.n_s}, non-LS(46) {sp.n_s + sp.n_x} x {sp.n_s + sp.n_x}, LS and ADFQ "
            f"{sp.n_s} x {sp.n_s + sp.n_x}",
            f"- learning: {steps} env steps per learner and seed ({seeds} seed(s)), updates "
            "after every step, episodes from seeded random falls (prone or supine)",
            f"- learner settings: {learner}",
            "- ADFQ: adfq.core.adfq_update posterior, Thompson sampling while learning, greedy "
            "on the means in evaluation; Q-learners greedy (argmax Q) in evaluation",
            f"- env: {', '.join(f'{k} = {v:g}' for k, v in sim.items())} (motion 1 s); success "
            "= standing height with |roll| < 0.4, |pitch| < 0.5 rad",
            f"- evaluation: {len(starts)} fixed fallen poses (reset seed, side): "
            + ", ".join(f"{s} {side}" for s, side in starts),
            "- the manual motion: M_F from chest-down falls, M_B from back-down falls",
        ]
    )


def run(
    seeds: int = 1,
    steps: int = 850,
    quick: bool = False,
    run_dir: str | Path | None = None,
    workers: int = 1,
    clusters: str | Path | None = None,
    progress: bool = True,
) -> Path:
    """Learn, evaluate, and write the figure, results and GIF.

    Args:
        seeds: learning seeds per method (0 .. seeds - 1); the figure shows seed 0.
        steps: env steps of learning per (method, seed) (the thesis's Fig 3.5 is at t = 850).
        quick: smoke settings (``QUICK``).
        run_dir: output folder (default ``runs/reproduce-standup-<timestamp>/``).
        workers: (method, seed) jobs in parallel processes.
        clusters: the clustering artifact (default the shipped 8 + 8 one).
        progress: rich progress bar.

    Returns:
        The output folder.

    Raises:
        ValueError: on non-positive counts or a missing artifact.
    """
    from envs.standup.evaluation import EVAL_STARTS

    if seeds < 1 or steps < 1 or workers < 1:
        raise ValueError("seeds, steps and workers must be >= 1")
    path = Path(clusters) if clusters else clusters_path()
    if not path.is_file():
        raise ValueError(f"clusters: no artifact at {path}")
    sim = dict(SIM)
    starts = list(EVAL_STARTS)
    if quick:
        steps, starts, sim["max_steps"] = (
            QUICK["steps"],
            starts[: QUICK["trials"]],
            QUICK["max_steps"],
        )
    out = run_folder(run_dir, "standup")
    jobs = [(m, s, steps, starts, sim, str(path)) for m in METHODS for s in range(seeds)]
    jobs.append((MANUAL, 0, 0, starts, sim, str(path)))
    t0 = time.perf_counter()
    runs = run_jobs(_job, jobs, workers, "reproduce standup (learn + evaluate)", progress)
    (out / "results.json").write_text(json.dumps(runs, indent=1))
    _figure(runs, out, seed=0)
    gif = _gif(runs, out, sim, str(path))
    text = [
        "# Stand-up in symmetric spaces (thesis 3.6.3, Fig 3.6), in simulation",
        "",
        f"{len(starts)} seeded fallen poses; learned in our pybullet DarwIn-OP-like robot "
        "(the thesis learned in simulation and also tested on the real robot).",
        "",
        _table(runs, seeds),
        "",
        "Thesis (15 simulated trials): LS failed 2, non-LS(28) 7; in the 8 trials both "
        "succeeded, LS was faster in 5 and equal in 1.",
        "",
        "## Transitions to stand, LS against the others (trials where both stood up)",
        "",
        _speed(runs, seeds),
        "",
        "## Settings",
        "",
        _settings(steps, starts, sim, str(path), seeds),
        "",
        f"GIF: {gif or 'none (no trial stood up)'}.",
        f"Wall time: {time.perf_counter() - t0:.0f} s with {workers} worker(s).",
    ]
    (out / "results.md").write_text("\n".join(text) + "\n")
    return out


def command(
    seeds: Annotated[int, typer.Option("--seeds", min=1, help="learning seeds per method")] = 1,
    steps: Annotated[
        int, typer.Option("--steps", min=1, help="learning env steps per method and seed")
    ] = 850,
    quick: Annotated[
        bool, typer.Option("--quick", help="smoke run: 40 learning steps, 3 trials")
    ] = False,
    run_dir: Annotated[Path | None, typer.Option("--run-dir", help="output folder")] = None,
    workers: Annotated[int, typer.Option("--workers", min=1, help="parallel jobs")] = 1,
    clusters: Annotated[
        Path | None, typer.Option("--clusters", help="clustering artifact (fit-clusters)")
    ] = None,
) -> None:
    """Fig 3.6: LS, non-LS(28), non-LS(46), tabular ADFQ and the manual motion standing up
    from 15 fallen poses; writes a PNG, results.md and a GIF."""
    report_run(run, locals())
