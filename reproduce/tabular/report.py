"""results.md of `reproduce tabular`: settings, three tables and the thesis's claims as measured.

The tables are final RMSE (Fig 4.7 / 4.9), steps to an optimal greedy policy (Fig 4.8 / 4.9)
and the sum of Q in the simple MDP (Fig 4.5), each built by `md_table`. Each claim of chapter 4
is one `claim_*` function returning (held, lines).

Definitions used in the tables (not fixed by the thesis):
- RMSE is over reachable non-terminal state-action pairs.
- Steps-to-optimal: first evaluation step from which the greedy policy (ties to the lowest
  action) stays optimal at every later evaluation, judged exactly: its value at the start
  state, by policy evaluation on the model, is within 1e-6 of V*. Seeds that never get there
  count as not reached.
- Converged: final mean RMSE <= 10 % of the RMS of Q*.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from adfq.tabular.loops import steps_to_optimal
from reproduce.tabular.settings import FIG45_ALGOS, FIG47_ALGOS, FIG48_ALGOS, FIG49_ALGOS

if TYPE_CHECKING:
    from collections.abc import Callable

    from adfq.tabular.loops import Domain
    from reproduce.tabular.settings import Curves, TabularSettings

__all__ = [
    "report",
    "md_table",
    "claim_adfq_faster",
    "claim_double_q_underestimates",
    "claim_ktd_fails_when_stochastic",
]

_CONVERGED_FRACTION = 0.1


def md_table(rows: list[list[str]], columns: list[str]) -> list[str]:
    """The lines of a markdown table: the `columns` header, then one line per row of cells."""
    lines = ["| " + " | ".join(columns) + " |", "|---" * len(columns) + "|"]
    return lines + ["| " + " | ".join(row) + " |" for row in rows]


def _fmt(values: np.ndarray, digits: int = 3) -> str:
    """Mean ± std of the finite values, or n/a if there are none."""
    values = values[np.isfinite(values)]
    if values.size == 0:
        return "n/a"
    return f"{values.mean():.{digits}g} ± {values.std():.{digits}g}"


def _fmt_steps(first: np.ndarray) -> str:
    """Steps to optimal over the seeds that got there, with how many did."""
    ok = np.isfinite(first)
    if not ok.any():
        return f"not reached (0/{first.size})"
    return f"{first[ok].mean():.0f} ± {first[ok].std():.0f} ({ok.sum()}/{first.size})"


def _first_below(steps: np.ndarray, curve: np.ndarray, threshold: float) -> float:
    """First recorded step at which `curve` [N] is <= threshold; inf if never."""
    below = np.flatnonzero(curve <= threshold)
    return float(steps[below[0]]) if below.size else math.inf


def _rms_star(dom: Domain) -> float:
    """The RMS of Q* over the RMSE's support."""
    return float(np.sqrt((dom.q_star[dom.eval_mask] ** 2).mean()))


def _verdict(claim: str, oks: list[bool], criterion: str) -> str:
    """The summary line of one claim: held in every variant, or in how many."""
    held = "**held**" if all(oks) else f"**did not hold** ({sum(oks)}/{len(oks)} variants)"
    return f"- Claim '{claim}': {held} (criterion: {criterion})."


def claim_adfq_faster(domains: list[Domain], fig47: Curves) -> tuple[bool, list[str]]:
    """ADFQ reaches Q* faster than Q-learning in all four Loop / Maze variants."""
    faster, lines = [], []
    for dom in domains:
        threshold = _CONVERGED_FRACTION * _rms_star(dom)
        runs = fig47[dom.key]
        adfq, ql = runs["ADFQ"]["rmse"].mean(1), runs["Q-learning"]["rmse"].mean(1)
        hit_adfq = _first_below(runs["ADFQ"]["steps"], adfq, threshold)
        hit_ql = _first_below(runs["Q-learning"]["steps"], ql, threshold)
        if math.isfinite(hit_adfq) or math.isfinite(hit_ql):
            ok = hit_adfq < hit_ql
            how = f"steps to RMSE <= {threshold:.3g}: ADFQ {hit_adfq:g}, Q-learning {hit_ql:g}"
        else:
            ok = adfq.mean() < ql.mean() and adfq[-1] < ql[-1]
            how = f"neither reached RMSE <= {threshold:.3g}"
        faster.append(ok)
        lines.append(
            f"- {dom.key}: {how}; mean RMSE over the run ADFQ {adfq.mean():.3g} vs Q-learning "
            f"{ql.mean():.3g}; final {adfq[-1]:.3g} vs {ql[-1]:.3g} -> "
            + ("ADFQ faster" if ok else "ADFQ not faster")
        )
    lines.append(
        _verdict(
            "ADFQ reaches Q* faster than Q-learning in all four Loop/Maze variants",
            faster,
            "the seed-mean RMSE reaches 10 % of the RMS of Q* first; where neither does, lower "
            "mean RMSE over the run and lower final RMSE",
        )
    )
    return all(faster), lines


def claim_double_q_underestimates(fig45: Curves) -> tuple[bool, list[str]]:
    """Double Q-learning underestimates the sum of Q in the simple MDP."""
    under, lines = [], []
    for k in fig45:
        star = float(fig45[k]["q_star_sum"]["value"])
        dq = fig45[k]["Double Q"]["sum_q"]
        half = dq[dq.shape[0] // 2 :].mean()
        under.append(half < star and dq[-1].mean() < star)
        lines.append(
            f"- {k}: Double Q sum of Q, mean over the second half {half:.3g}, final "
            f"{dq[-1].mean():.3g}, vs sum Q* {star:.3g}; Q-learning final "
            f"{fig45[k]['Q-learning']['sum_q'][-1].mean():.3g}, ADFQ final "
            f"{fig45[k]['ADFQ']['sum_q'][-1].mean():.3g}"
        )
    lines.append(
        _verdict(
            "Double Q-learning underestimates in the simple MDP",
            under,
            "below sum Q* both at the end and on average over the second half",
        )
    )
    return all(under), lines


def claim_ktd_fails_when_stochastic(
    domains: list[Domain], fig47: Curves, fig45: Curves
) -> tuple[bool, list[str]]:
    """KTD-Q fails to converge in the stochastic domains."""
    fails, lines = [], []
    for dom in domains:
        limit = _CONVERGED_FRACTION * _rms_star(dom)
        final = fig47[dom.key]["KTD-Q"]["rmse"][-1].mean()
        converged = final <= limit
        if dom.key.endswith("stoch"):
            fails.append(not converged)
        lines.append(
            f"- {dom.key}: KTD-Q final RMSE {final:.3g} (converged if <= {limit:.3g}) -> "
            + ("converged" if converged else "not converged")
        )
    for k in fig45:
        star = float(fig45[k]["q_star_sum"]["value"])
        final = fig45[k]["KTD-Q"]["sum_q"][-1].mean()
        lines.append(f"- {k}: KTD-Q final sum of Q {final:.3g} vs sum Q* {star:.3g}")
    lines.append(
        _verdict(
            "KTD-Q fails to converge in the stochastic domains",
            fails,
            "final RMSE above 10 % of the RMS of Q* in stochastic Loop and Maze",
        )
    )
    return all(fails), lines


def _rows(
    algos: tuple[str, ...], domains: list[Domain], data: Curves, cell: Callable[..., str]
) -> list[list[str]]:
    """One row per algorithm: `cell(curves, domain)` per domain, "-" where it did not run."""
    return [
        [algo] + [cell(data[d.key][algo], d) if algo in data[d.key] else "-" for d in domains]
        for algo in algos
    ]


def _rmse_cell(arr: dict[str, np.ndarray], dom: Domain) -> str:
    """Fig 4.7 / 4.9: final RMSE, the mean RMSE over the run, and where a run was cut short."""
    short = f" (at {arr['steps'][-1]})" if arr["steps"][-1] < dom.steps else ""
    return f"{_fmt(arr['rmse'][-1])} [{arr['rmse'].mean():.3g}]{short}"


def _optimal_cell(arr: dict[str, np.ndarray], dom: Domain) -> str:
    """Fig 4.8 / 4.9: steps to an optimal greedy policy and the final evaluation return."""
    first = steps_to_optimal(arr["steps"], arr["optimal"])
    return f"{_fmt_steps(first)} [{arr['eval_return'][-1].mean():.3g}]"


def _sum_q_rows(fig45: Curves) -> list[list[str]]:
    """Fig 4.5: final sum of Q per algorithm, then sum Q*."""
    rows = [[algo] + [_fmt(fig45[k][algo]["sum_q"][-1]) for k in fig45] for algo in FIG45_ALGOS]
    star = [f"{float(fig45[k]['q_star_sum']['value']):.3g}" for k in fig45]
    return rows + [["sum Q*", *star]]


def report(
    settings: TabularSettings,
    domains: list[Domain],
    fig45: Curves,
    fig47: Curves,
    fig48: Curves,
    elapsed: float,
    inits: dict[str, np.ndarray],
) -> str:
    """The markdown of results.md: settings, tables, then the summary of the thesis's claims."""
    by_domain = ["algorithm", *(d.key for d in domains)]
    lines = [
        "# Tabular ADFQ experiments (thesis chapter 4)",
        "",
        *settings.describe(domains, elapsed, inits),
        "",
        "## Fig 4.7 / 4.9: RMSE to Q* on fixed random trajectories",
        "",
        "final RMSE (mean ± std over seeds); in brackets the mean RMSE over the run",
        "",
        *md_table(_rows((*FIG47_ALGOS, "Fast ADFQ"), domains, fig47, _rmse_cell), by_domain),
        "",
        "## Fig 4.8 / 4.9: steps to an optimal greedy policy (online learning)",
        "",
        "Exact check: first evaluation step from which the greedy policy stays optimal; "
        "mean ± std over the seeds that reached it (reached / seeds); in brackets the final "
        "semi-greedy evaluation return, the plotted value (return of the optimal path: "
        + ", ".join(f"{d.key} {d.optimal_return:g}" for d in domains)
        + "; the semi-greedy policy's mean is a little lower). Maze: the author's own code "
        "reaches the optimum only near the end of 30 000 steps; `--set maze_steps=N` runs longer.",
        "",
        *md_table(_rows(FIG48_ALGOS + FIG49_ALGOS, domains, fig48, _optimal_cell), by_domain),
        "",
        "## Fig 4.5: sum of Q in the simple MDP (random exploration)",
        "",
        *md_table(
            _sum_q_rows(fig45), ["algorithm", *(f"{k.split('-')[1]} actions" for k in fig45)]
        ),
        "",
        "## Summary",
        "",
    ]
    for _, claim in (
        claim_adfq_faster(domains, fig47),
        claim_double_q_underestimates(fig45),
        claim_ktd_fails_when_stochastic(domains, fig47, fig45),
    ):
        lines += claim
    return "\n".join(lines) + "\n"
