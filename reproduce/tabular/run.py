"""The `reproduce tabular` run: learn every figure's curves, save them, draw them, report them.

`run` resolves the settings, and `_run` learns the curves of Fig 4.5 (sum of Q in the simple
MDP), Fig 4.7 (RMSE on fixed random trajectories) and Fig 4.8 (online learning and semi-greedy
evaluation; with Fast ADFQ in Maze, Fig 4.9) with the loops of `adfq.tabular.loops`, then
writes `curves.npz`, the figures (`figures.py`) and `results.md` (`report.py`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from reproduce.tabular.settings import (
    FIG45_ALGOS,
    FIG47_ALGOS,
    FIG48_ALGOS,
    FIG49_ALGOS,
    Curves,
    TabularSettings,
    resolve_settings,
)

if TYPE_CHECKING:
    import numpy as np

    from adfq.tabular.agents import TabularAgent
    from adfq.tabular.loops import Domain

__all__ = ["run"]


def run(
    *,
    quick: bool = False,
    seeds: int | None = None,
    run_dir: Path | str | None = None,
    settings: TabularSettings | None = None,
    show_progress: bool = True,
    **overrides: Any,
) -> Path:
    """Run the chapter-4 tabular experiments and write plots, curves and results.md.

    Args:
        quick: use `TabularSettings.quick()` instead of the thesis's sizes.
        seeds: number of trials (default 10, or 2 with quick).
        run_dir: output folder (default runs/tabular-<timestamp>/).
        settings: explicit sizes; overrides quick and seeds.
        show_progress: draw a rich progress bar.
        overrides: `TabularSettings` fields replacing those of the quick / full sizes.

    Returns:
        The run folder.

    Raises:
        ValueError: if seeds < 1 or an override is out of range.
    """
    import torch

    if settings is None:
        settings = resolve_settings(quick, seeds, overrides)
    elif overrides:
        settings = settings.replace(**overrides)
    out = (
        Path(run_dir)
        if run_dir is not None
        else Path("runs") / time.strftime("tabular-%Y%m%d-%H%M%S")
    )
    out.mkdir(parents=True, exist_ok=True)
    # One thread: the per-step tensors are tiny, and extra threads only contend.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return _run(settings, out, show_progress)
    finally:
        torch.set_num_threads(threads)


@dataclass
class _Bar:
    """The run's one progress bar: `describe` names the part running, `advance` counts steps."""

    progress: Any
    task: Any

    def describe(self, text: str) -> None:
        """Show `text` as what runs now."""
        self.progress.update(self.task, description=text)

    def advance(self, steps: int) -> None:
        """Count `steps` more learning steps."""
        self.progress.advance(self.task, steps)


def _run(settings: TabularSettings, out: Path, show_progress: bool) -> Path:
    """The body of `run` (settings resolved, output folder created)."""
    import numpy as np
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from adfq.tabular.loops import initial_means
    from reproduce.tabular import figures, report

    seeds = list(range(settings.seeds))
    domains = _domains(settings)
    started = time.perf_counter()
    with Progress(
        TextColumn("{task.description:<44}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} steps"),
        TimeElapsedColumn(),
        disable=not show_progress,
    ) as progress:
        bar = _Bar(progress, progress.add_task("tabular", total=settings.total_steps(domains)))
        fig45 = _fig45(settings, bar)
        # Initial means: one per seed and domain, shared by every algorithm of a figure.
        inits = {d.key: initial_means(d.model, seeds, settings.init_mean) for d in domains}
        offline = {
            d.key: initial_means(d.model, seeds, settings.offline_init_mean) for d in domains
        }
        fig47 = _fig47(settings, domains, offline, bar)
        fig48 = _fig48(settings, domains, inits, bar)
    elapsed = time.perf_counter() - started
    curves: dict[str, np.ndarray] = {}
    for group, data in (("fig45", fig45), ("fig47", fig47), ("fig48", fig48)):
        for dkey, per_algo in data.items():
            for algo, arrays in per_algo.items():
                for name, arr in arrays.items():
                    curves[f"{group}/{dkey}/{algo}/{name}"] = arr
    np.savez_compressed(out / "curves.npz", **curves)
    figures.draw(out, domains, fig45, fig47, fig48)
    text = report.report(settings, domains, fig45, fig47, fig48, elapsed, inits)
    (out / "results.md").write_text(text, encoding="utf-8")
    return out


def _domains(settings: TabularSettings) -> list[Domain]:
    """Loop and Maze, each deterministic and stochastic, with the settings' T_H."""
    from adfq.tabular.loops import make_domain
    from envs.classic.loop import loop_model
    from envs.classic.maze import maze_model

    out = []
    for name, factory, steps in (
        ("loop", loop_model, settings.loop_steps),
        ("maze", maze_model, settings.maze_steps),
    ):
        det = factory(False)
        out.append(make_domain(f"{name}-det", f"{name.title()} (deterministic)", det, det, steps))
        out.append(
            make_domain(f"{name}-stoch", f"{name.title()} (stochastic)", factory(True), det, steps)
        )
    return out


def _agent(
    settings: TabularSettings, algo: str, dom: Domain, init: float | np.ndarray
) -> TabularAgent:
    """The agent of `algo` in `dom`, with the settings' hyperparameters."""
    from adfq.tabular.loops import make_agent

    options = settings.agent_options(dom.steps, dom.stochastic)
    return make_agent(algo, settings.seeds, dom.model, init=init, **options)


def _fig45(settings: TabularSettings, bar: _Bar) -> Curves:
    """Fig 4.5: sum of Q in the simple MDP (2 and 10 actions) under random exploration."""
    import numpy as np

    from adfq.tabular.loops import learn_on_trajectory, make_domain, random_trajectory
    from envs.classic.simple_mdp import simple_mdp_model

    seeds = list(range(settings.seeds))
    curves: Curves = {}
    for model in (simple_mdp_model(2), simple_mdp_model(10)):
        key = f"simple-{model.num_actions}"
        dom = make_domain(key, key, model, model, settings.simple_steps)
        traj = random_trajectory(model, seeds, settings.simple_steps)
        mask = np.repeat((~model.terminal)[:, None], model.num_actions, 1)
        curves[key] = {}
        for algo in FIG45_ALGOS:
            bar.describe(f"Fig 4.5 {key} {algo}")
            agent = _agent(settings, algo, dom, 0.0)
            curves[key][algo] = learn_on_trajectory(
                agent, traj, seeds, 1, dom.q_star, mask, bar.advance
            )
        curves[key]["q_star_sum"] = {"value": np.array(dom.q_star[mask].sum())}
    return curves


def _fig47(
    settings: TabularSettings, domains: list[Domain], inits: dict[str, np.ndarray], bar: _Bar
) -> Curves:
    """Fig 4.7 (and Fast ADFQ of Fig 4.9): RMSE to Q* on fixed random trajectories."""
    from adfq.tabular.loops import learn_on_trajectory, random_trajectory

    seeds = list(range(settings.seeds))
    curves: Curves = {}
    for dom in domains:
        traj = random_trajectory(dom.model, seeds, dom.steps)
        record_every = max(1, dom.steps // settings.eval_points)
        curves[dom.key] = {}
        for algo in FIG47_ALGOS + (("Fast ADFQ",) if dom.key.startswith("maze") else ()):
            bar.describe(f"Fig 4.7 {dom.key} {algo}")
            part = {k: v[: settings.steps_of(dom, algo)] for k, v in traj.items()}
            curves[dom.key][algo] = learn_on_trajectory(
                _agent(settings, algo, dom, inits[dom.key]),
                part,
                seeds,
                record_every,
                dom.q_star,
                dom.eval_mask,
                bar.advance,
            )
    return curves


def _fig48(
    settings: TabularSettings, domains: list[Domain], inits: dict[str, np.ndarray], bar: _Bar
) -> Curves:
    """Fig 4.8 (and Fast ADFQ of Fig 4.9): online learning and semi-greedy evaluation."""
    from adfq.tabular.loops import learn_online

    curves: Curves = {}
    for dom in domains:
        eval_every = max(1, dom.steps // settings.eval_points)
        curves[dom.key] = {}
        for algo in FIG48_ALGOS + (FIG49_ALGOS if dom.key.startswith("maze") else ()):
            bar.describe(f"Fig 4.8 {dom.key} {algo}")
            curves[dom.key][algo] = learn_online(
                _agent(settings, algo, dom, inits[dom.key]),
                dom,
                list(range(settings.seeds)),
                settings.steps_of(dom, algo),
                eval_every,
                settings.eval_episodes,
                bar.advance,
                settings.eval_epsilon,
            )
    return curves
