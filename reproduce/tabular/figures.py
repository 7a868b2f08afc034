"""The four figures of `reproduce tabular`: mean +- std bands over seeds, one PNG per figure.

Fig 4.5 (sum of Q in the simple MDP), Fig 4.7 (RMSE to Q* in Loop and Maze), Fig 4.8 (semi-greedy
evaluation return, smoothed over 4 evaluations) and Fig 4.9 (ADFQ against Fast ADFQ in Maze),
drawn from the curves `run.py` learns.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from reproduce.tabular.settings import FIG45_ALGOS, FIG47_ALGOS, FIG48_ALGOS, FIG49_ALGOS

if TYPE_CHECKING:
    from adfq.tabular.loops import Domain
    from reproduce.tabular.settings import Curves

__all__ = ["draw"]


def draw(out: Path, domains: list[Domain], fig45: Curves, fig47: Curves, fig48: Curves) -> None:
    """Write fig4_5_simple_mdp.png, fig4_7_rmse.png, fig4_8_eval.png and fig4_9_fast_adfq.png."""
    import matplotlib

    matplotlib.use("Agg")
    _simple_mdp(out / "fig4_5_simple_mdp.png", fig45)
    _grid(out / "fig4_7_rmse.png", domains, fig47, FIG47_ALGOS, "rmse")
    _grid(out / "fig4_8_eval.png", domains, fig48, FIG48_ALGOS, "eval_return")
    _fast_adfq(out / "fig4_9_fast_adfq.png", domains, fig47, fig48)


def _moving_average(x: np.ndarray, window: int = 4) -> np.ndarray:
    """x [N, ...] averaged over the last `window` records (the first one repeated before)."""
    if x.shape[0] < window:
        return x
    kernel = np.ones(window) / window
    pad = np.concatenate([np.repeat(x[:1], window - 1, 0), x], 0)
    return np.apply_along_axis(lambda c: np.convolve(c, kernel, mode="valid"), 0, pad)


def _band(ax: Any, steps: np.ndarray, values: np.ndarray, label: str, smooth: bool = False) -> None:
    """Plot the seed mean of values [N, B] with a +- std band."""
    mean, std = values.mean(1), values.std(1)
    if smooth:
        mean, std = _moving_average(mean), _moving_average(std)
    (line,) = ax.plot(steps, mean, label=label)
    ax.fill_between(steps, mean - std, mean + std, color=line.get_color(), alpha=0.2)


def _save(fig: Any, path: Path) -> None:
    """Lay out, write and close a figure."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _simple_mdp(path: Path, fig45: Curves) -> None:
    """Fig 4.5: sum of Q against sum Q*, one panel per action count."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, key in zip(axes, fig45, strict=True):
        for algo in FIG45_ALGOS:
            _band(ax, fig45[key][algo]["steps"], fig45[key][algo]["sum_q"], algo)
        ax.axhline(float(fig45[key]["q_star_sum"]["value"]), color="k", label="sum Q*")
        ax.set_title(f"Simple MDP, |A| = {key.split('-')[1]}")
        ax.set_xlabel("steps")
        ax.set_ylabel("sum of Q(s, a)")
        ax.legend(fontsize=8)
    _save(fig, path)


def _grid(
    path: Path, domains: list[Domain], data: Curves, algos: tuple[str, ...], metric: str
) -> None:
    """One panel per domain; the evaluation return is smoothed and drawn against the optimum."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    evaluation = metric == "eval_return"
    for ax, dom in zip(axes.ravel(), domains, strict=True):
        for algo in algos:
            if algo in data[dom.key]:
                arr = data[dom.key][algo]
                _band(ax, arr["steps"], arr[metric], algo, evaluation)
        if evaluation:
            ax.axhline(dom.optimal_return, color="k", lw=0.8, label="optimal")
            ax.set_ylabel(f"return (bound {dom.bound} steps)")
        else:
            ax.set_ylabel("RMSE to Q*")
        ax.set_title(dom.title)
        ax.set_xlabel("steps")
        ax.legend(fontsize=7)
    _save(fig, path)


def _fast_adfq(path: Path, domains: list[Domain], fig47: Curves, fig48: Curves) -> None:
    """Fig 4.9: ADFQ and Fast ADFQ in Maze, RMSE above and greedy evaluation below."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    for col, dom in enumerate(d for d in domains if d.key.startswith("maze")):
        for algo in ("ADFQ", "Fast ADFQ"):
            arr = fig47[dom.key][algo]
            _band(axes[0, col], arr["steps"], arr["rmse"], algo)
        for algo in ("ADFQ-TS", "ADFQ-eps") + FIG49_ALGOS:
            arr = fig48[dom.key][algo]
            _band(axes[1, col], arr["steps"], arr["eval_return"], algo, True)
        axes[1, col].axhline(dom.optimal_return, color="k", lw=0.8, label="optimal")
        axes[0, col].set_title(f"{dom.title}: RMSE to Q*")
        axes[1, col].set_title(f"{dom.title}: greedy evaluation")
        for ax in axes[:, col]:
            ax.set_xlabel("steps")
            ax.legend(fontsize=7)
    _save(fig, path)
