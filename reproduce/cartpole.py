"""``adfq-train reproduce cartpole``: thesis 5.4.1, Fig 5.3 (deterministic and stochastic
CartPole-v0, ADFQ-egreedy, ADFQ-TS, DQN, Double DQN) and the overestimation picture of Fig 5.6
(average predicted Q, mu for ADFQ, against the discounted return actually collected).

Protocol (thesis): 200 000 env steps, evaluation every 2000 steps for 5 episodes with
epsilon = 0.05 on the greedy policy, 5 seeds; OpenAI-baselines defaults (Adam lr 1e-3, batch 32,
replay 50 000, learning starts 1000, train every step, hard target update every 500, gamma 0.99,
Huber loss, gradient norm clip 10), one hidden layer of 64 ReLU units, ADFQ sigma0 = 30
(appendix E.2); where the thesis is silent, the author's run_mlp.py (the ``cartpole`` presets):
epsilon annealed 1.0 -> 0.02 over the first 10 % of steps, ADFQ mu0 = 1 and variance floor
(varth) 1e-5. ``--quick`` is a smoke
run (1 seed, 3000 steps, evaluation every 500 steps on 2 episodes).

Outputs in the run folder: ``fig5_3_cartpole.png`` (mean +- std over seeds, moving average of
window 6 as in the thesis), ``fig5_6_overestimation.png``, ``results.md`` (steps to first reach
200, fraction of evaluations at 200 after that, final mean +- std, and the hyperparameters),
``results.json`` (every evaluation) and one resolved ``config-<env>-<algo>.toml`` per setup.

Top-level imports stay light (stdlib, typer, ``reproduce.jobs``) so the CLI starts at once.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer

from reproduce.jobs import inline_run, report_run, run_folder, run_jobs

__all__ = ["ALGOS", "ENVS", "LABELS", "command", "curves", "mean_std", "run", "summarise"]

ALGOS: dict[str, dict[str, str]] = {
    "adfq-egreedy": {"algo.kind": "adfq", "algo.policy": "egreedy"},
    "adfq-ts": {"algo.kind": "adfq", "algo.policy": "thompson"},
    "dqn": {"algo.kind": "dqn", "algo.policy": "egreedy"},
    "double-dqn": {"algo.kind": "double_dqn", "algo.policy": "egreedy"},
}
ENVS: dict[str, str] = {"deterministic": "cartpole-det", "stochastic": "cartpole"}
LABELS = {
    "adfq-egreedy": "ADFQ-egreedy",
    "adfq-ts": "ADFQ-TS",
    "dqn": "DQN",
    "double-dqn": "Double DQN",
}
MAX_RETURN = 200.0


def _config(env: str, algo: str, seed: int, steps: int, quick: bool, eval_every: int | None):
    from adfq.config import load_config

    overrides = [f"{k}={v}" for k, v in ALGOS[algo].items()]
    overrides += [f"seed={seed}", f"learner.total_steps={steps}", f"name=cartpole-{env}-{algo}"]
    if quick:
        overrides += [
            "evaluator.every_steps=500",
            "evaluator.episodes=2",
            "learner.learning_starts=500",
        ]
    if eval_every is not None:
        overrides.append(f"evaluator.every_steps={eval_every}")
    return load_config(None, overrides, base=ENVS[env])


def _one(job: tuple, progress: Any = False) -> dict[str, Any]:
    env, algo, seed, steps, quick, eval_every, out = job
    cfg = _config(env, algo, seed, steps, quick, eval_every)
    record, history = inline_run(cfg, {"env": env, "algo": algo, "seed": seed}, progress, out)
    return {**record, "evals": [{k: v for k, v in e.items()} for e in history.evals]}


def summarise(runs: list[dict[str, Any]]) -> dict[tuple[str, str], dict[str, Any]]:
    """Per (env, algo): steps to first reach 200, fraction at 200 after it, final return.

    Args:
        runs: the ``results.json`` run records (env, algo, seed, evals).

    Returns:
        ``{(env, algo): {"first": [step or None per seed], "stay": [fraction or None],
        "final": [last eval mean per seed]}}``.
    """
    out: dict[tuple[str, str], dict[str, Any]] = {}
    for r in runs:
        s = out.setdefault((r["env"], r["algo"]), {"first": [], "stay": [], "final": []})
        means = [e["return_mean"] for e in r["evals"]]
        hits = [i for i, m in enumerate(means) if m >= MAX_RETURN]
        if hits:
            after = means[hits[0] :]
            s["first"].append(r["evals"][hits[0]]["step"])
            s["stay"].append(sum(m >= MAX_RETURN for m in after) / len(after))
        else:
            s["first"].append(None)
            s["stay"].append(None)
        s["final"].append(means[-1] if means else float("nan"))
    return out


def mean_std(values: list[float]) -> str:
    """Mean ± std to one decimal, or a dash for no values."""
    import numpy as np

    if not values:
        return "—"
    return f"{np.mean(values):.1f} ± {np.std(values):.1f}"


def _table(summary: dict[tuple[str, str], dict[str, Any]]) -> str:
    lines = [
        "| env | algorithm | steps to first 200 (reached/seeds) "
        "| fraction of evals at 200 after first | final return |",
        "|---|---|---|---|---|",
    ]
    for (env, algo), s in summary.items():
        firsts = [f for f in s["first"] if f is not None]
        stays = [f for f in s["stay"] if f is not None]
        first = f"{mean_std(firsts)} ({len(firsts)}/{len(s['first'])})"
        stay = f"{sum(stays) / len(stays):.2f}" if stays else "—"
        lines.append(f"| {env} | {LABELS[algo]} | {first} | {stay} | {mean_std(s['final'])} |")
    return "\n".join(lines)


def _smooth(y, window: int = 6):
    import numpy as np

    y = np.asarray(y, dtype=float)
    if y.size == 0:
        return y
    kernel = np.ones(min(window, y.size))
    # Trailing moving average that uses the points available at the start.
    return (
        np.convolve(y, kernel, mode="full")[: y.size]
        / np.convolve(np.ones_like(y), kernel, mode="full")[: y.size]
    )


def curves(runs, env, algo, key):
    """(steps, mean, std) of the smoothed `key` over the seeds of (env, algo); None if none ran."""
    import numpy as np

    rs = [r for r in runs if r["env"] == env and r["algo"] == algo and r["evals"]]
    if not rs:
        return None
    n = min(len(r["evals"]) for r in rs)
    steps = np.array([e["step"] for e in rs[0]["evals"][:n]])
    ys = np.stack([_smooth([e[key] for e in r["evals"][:n]]) for r in rs])
    return steps, ys.mean(0), ys.std(0)


def _plots(runs: list[dict[str, Any]], out: Path, envs: list[str], algos: list[str]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(envs), figsize=(6 * len(envs), 4.2), squeeze=False)
    for ax, env in zip(axes[0], envs, strict=True):
        for algo in algos:
            c = curves(runs, env, algo, "return_mean")
            if c is None:
                continue
            steps, mean, std = c
            ax.plot(steps, mean, marker=".", label=LABELS[algo])
            ax.fill_between(steps, mean - std, mean + std, alpha=0.2)
        ax.set_title(f"CartPole-v0 ({env})")
        ax.set_xlabel("environment steps")
        ax.set_ylabel("evaluation return (eps = 0.05)")
        ax.set_ylim(0, 210)
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(out / "fig5_3_cartpole.png", dpi=120)
    plt.close(fig)

    fig, axes = plt.subplots(1, len(envs), figsize=(6 * len(envs), 4.2), squeeze=False)
    for ax, env in zip(axes[0], envs, strict=True):
        for i, algo in enumerate(algos):
            q = curves(runs, env, algo, "q_mean")
            g = curves(runs, env, algo, "discounted_return_mean")
            if q is None or g is None:
                continue
            color = f"C{i}"
            ax.plot(q[0], q[1], color=color, label=f"{LABELS[algo]} predicted Q")
            ax.fill_between(q[0], q[1] - q[2], q[1] + q[2], color=color, alpha=0.15)
            ax.plot(g[0], g[1], color=color, linestyle="--", label=f"{LABELS[algo]} true return")
        ax.set_title(f"Average predicted Q vs discounted return ({env})")
        ax.set_xlabel("environment steps")
        ax.set_ylabel("value")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "fig5_6_overestimation.png", dpi=120)
    plt.close(fig)


def _hyperparameters(cfg) -> str:
    a, lc, r, ev = cfg.algo, cfg.learner, cfg.replay, cfg.evaluator
    return "\n".join(
        [
            f"- network: MLP {cfg.net.hidden} ReLU; Xavier weights, zero biases; ADFQ last layer "
            f"0 weights, biases mu0 = {a.mu0}, -log sigma0 (sigma0 = {a.sigma0})",
            f"- Adam lr {lc.lr}, batch {lc.batch_size}, replay {r.capacity} (uniform), learning "
            f"starts {lc.learning_starts}, train every {lc.train_freq} step(s), hard target "
            f"update every {lc.target_update_every} updates, gradient-norm clip {lc.grad_clip}",
            f"- gamma {a.gamma}; epsilon {a.eps_start} -> {a.eps_end} over the first "
            f"{a.eps_fraction:.0%} of steps; Huber delta {a.huber_delta}; ADFQ loss on "
            f"{'rho = -log sigma' if a.loss_on == 'rho' else 'sigma'}, noise_var {a.noise_var}, "
            f"variance floor {a.var_floor:g}",
            f"- evaluation every {ev.every_steps} steps, {ev.episodes} fixed-seed episodes, "
            f"epsilon {ev.eps} on the greedy policy (argmax mu for ADFQ)",
            "- 'reached 200' means the mean evaluation return is 200 (every episode hit the "
            "time limit)",
        ]
    )


def run(
    seeds: int = 5,
    steps: int = 200_000,
    quick: bool = False,
    run_dir: str | Path | None = None,
    algos: list[str] | None = None,
    envs: list[str] | None = None,
    eval_every: int | None = None,
    workers: int = 1,
    progress: bool = True,
) -> Path:
    """Run the chapter-5 CartPole experiment and write plots and tables.

    Args:
        seeds: seeds per (env, algorithm); seeds are 0 .. seeds - 1.
        steps: env steps per run.
        quick: smoke settings: 1 seed, at most 3000 steps, short evaluations.
        run_dir: output folder (default ``runs/reproduce-cartpole-<timestamp>/``).
        algos: subset of ``ALGOS`` (default all four).
        envs: subset of ``ENVS`` (default both).
        eval_every: evaluation period in env steps (default 2000, 500 with ``quick``).
        workers: runs in parallel processes (each single-threaded).
        progress: rich progress bars.

    Returns:
        The output folder.

    Raises:
        ValueError: an unknown algorithm or env name, or non-positive counts.
    """
    from adfq.config import dump_toml

    algos = algos or list(ALGOS)
    envs = envs or list(ENVS)
    unknown = [a for a in algos if a not in ALGOS] + [e for e in envs if e not in ENVS]
    if unknown:
        raise ValueError(
            f"unknown algorithm/env {unknown}; algos: {list(ALGOS)}, envs: {list(ENVS)}"
        )
    if quick:
        seeds, steps = 1, min(steps, 3000)
    if seeds < 1 or steps < 1 or workers < 1:
        raise ValueError("seeds, steps and workers must be >= 1")
    out = run_folder(run_dir, "cartpole")
    for env in envs:
        for algo in algos:
            (out / f"config-{env}-{algo}.toml").write_text(
                dump_toml(_config(env, algo, 0, steps, quick, eval_every))
            )
    jobs = [
        (e, a, s, steps, quick, eval_every, str(out))
        for e in envs
        for a in algos
        for s in range(seeds)
    ]
    runs = run_jobs(_one, jobs, workers, "reproduce cartpole (runs)", progress)
    (out / "results.json").write_text(json.dumps(runs, indent=1))
    _plots(runs, out, envs, algos)
    cfg = _config(envs[0], algos[0], 0, steps, quick, eval_every)
    text = [
        "# CartPole (thesis 5.4.1, Fig 5.3 / 5.6)",
        "",
        f"{seeds} seed(s) x {steps} env steps per (env, algorithm); inline trainer.",
        "",
        _table(summarise(runs)),
        "",
        "## Hyperparameters",
        "",
        _hyperparameters(cfg),
        "",
        f"Wall time per run (s): {mean_std([r['wall_s'] for r in runs])}.",
    ]
    (out / "results.md").write_text("\n".join(text) + "\n")
    return out


def command(
    seeds: Annotated[int, typer.Option("--seeds", min=1, help="seeds per (env, algorithm)")] = 5,
    steps: Annotated[int, typer.Option("--steps", min=1, help="env steps per run")] = 200_000,
    quick: Annotated[bool, typer.Option("--quick", help="smoke run: 1 seed, 3000 steps")] = False,
    run_dir: Annotated[Path | None, typer.Option("--run-dir", help="output folder")] = None,
    algos: Annotated[
        str, typer.Option("--algos", help="comma-separated subset of " + ", ".join(ALGOS))
    ] = ",".join(ALGOS),
    envs: Annotated[str, typer.Option("--envs", help="deterministic and/or stochastic")] = ",".join(
        ENVS
    ),
    eval_every: Annotated[
        int | None, typer.Option("--eval-every", min=1, help="evaluation period (env steps)")
    ] = None,
    workers: Annotated[int, typer.Option("--workers", min=1, help="parallel runs")] = 1,
) -> None:
    """Fig 5.3 / 5.6: ADFQ (egreedy, TS), DQN and Double DQN on deterministic and stochastic
    CartPole; writes PNGs and results.md."""
    options = dict(
        locals(),
        algos=[a.strip() for a in algos.split(",") if a.strip()],
        envs=[e.strip() for e in envs.split(",") if e.strip()],
    )
    report_run(run, options)
