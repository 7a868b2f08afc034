"""Evaluation protocols and metrics of thesis section 7.4.3-7.4.6 (Fig 7.5, 7.8, 7.10).

Protocols (10 seeded episodes per set; the seeds depend only on the set, so every method
sees the same maps, initial poses and target noise): in-sight tracking over a grid of true
``q`` and ``v_max``; navigation (far, occluded target) and discovery (target far from its
belief), each on training-library and unseen-library maps; two targets over ``q``. Targets
stay frozen until first seen and the belief keeps ``q_b = 0.5``.

Metrics per episode (Eq 7.12 and section 7.4.4):

- ``J = sum_{t=1..T} -mean_i log det Sigma_{i,t+1|t}``; ``J_max = -T log det W(q_b)`` (observed
  every step in the limit Sigma_{t+1|t} = W); ``J_min`` is the prediction-only recursion
  ``X <- A X A^T + W`` from Sigma_0 summed over ``X_2 .. X_{T+1}`` (the env predicts once at
  reset, so an episode without observations reports exactly these covariances);
  ``J_bar = (J - J_min) / (J_max - J_min)``.
- resilience ``eta`` = re-discoveries / losses of the per-step observed flags (NaN for an
  episode without a loss; set means skip NaN), discovery (ever observed), collision attempts,
  and for two targets the SD of the per-target ``J_bar`` and the mean inter-target distance.

A policy is anything with ``act(obs) -> action``; if it also has ``reset(env)``, that is
called after every ``env.reset`` (the planner binds to the env's map and beliefs there).
Results come as rows (one per method x set x episode), aggregated into a markdown/CSV table
and the figures.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from envs.tracking.agent import TAU
from envs.tracking.belief import SIGMA0
from envs.tracking.targets import noise_cov, transition_matrix

EPISODES = 10
EPISODE_LEN = 100
Q_BELIEF = 0.5
IN_SIGHT_Q = (0.02, 0.1, 0.2, 1.0, 2.0)
IN_SIGHT_VMAX = (2.5, 2.75, 3.0, 3.25, 3.5)
TWO_TARGET_Q = (0.002, 0.02, 0.2)


@dataclass(frozen=True)
class EvalSet:
    """One evaluation set: env options and the episode seeds.

    Attributes:
        protocol: ``"in-sight-q"``, ``"in-sight-vmax"``, ``"navigation"``, ``"discovery"`` or
            ``"two-target"``.
        label: unique name, e.g. ``"navigation/unseen"``.
        env_kwargs: constructor options of the tracking env.
        seeds: reset seeds, one per episode.
        value: the varied parameter (q or v_max) for plots, else None.
    """

    protocol: str
    label: str
    env_kwargs: dict[str, Any]
    seeds: tuple[int, ...]
    value: float | None = None


def _seeds(label: str, episodes: int, base_seed: int) -> tuple[int, ...]:
    # A stable hash of the label (not Python's salted hash) keeps seeds fixed across runs.
    h = sum((i + 1) * ord(c) for i, c in enumerate(label)) % 100_000
    return tuple(base_seed * 1_000_000 + h * 100 + i for i in range(episodes))


def protocol_sets(
    episodes: int = EPISODES,
    base_seed: int = 0,
    protocols: Iterable[str] | None = None,
    q_belief: float = Q_BELIEF,
) -> list[EvalSet]:
    """The evaluation sets of section 7.4.3.

    Args:
        episodes: episodes per set (10 in the thesis).
        base_seed: shifts every set's seeds (a different but still fixed evaluation).
        protocols: subset of ``{"in-sight", "navigation", "discovery", "two-target"}``.
        q_belief: the belief's noise constant q_b.

    Returns:
        The sets, in table order.

    Raises:
        ValueError: for an unknown protocol or episodes < 1.
    """
    known = ("in-sight", "navigation", "discovery", "two-target")
    chosen = tuple(known if protocols is None else protocols)
    bad = set(chosen) - set(known)
    if bad:
        raise ValueError(f"protocols: unknown {sorted(bad)} (choose from {known})")
    if episodes < 1:
        raise ValueError(f"episodes: must be >= 1 (got {episodes})")
    common = {"q_b": q_belief, "freeze_until_seen": True, "episode_len": EPISODE_LEN}
    sets: list[EvalSet] = []

    def add(protocol: str, label: str, value: float | None, **kw: Any) -> None:
        seeds = _seeds(label, episodes, base_seed)
        sets.append(EvalSet(protocol, label, {**common, **kw}, seeds, value))

    insight = {"a2b": (3.0, 10.0), "b2t": (0.0, 3.0), "blocked": False, "map_name": "train"}
    if "in-sight" in chosen:
        for q in IN_SIGHT_Q:
            add("in-sight-q", f"in-sight/q={q:g}", q, q=q, v_max=3.0, **insight)
        for v in IN_SIGHT_VMAX:
            add("in-sight-vmax", f"in-sight/vmax={v:g}", v, q=0.2, v_max=v, **insight)
    for maps in ("train", "unseen"):
        if "navigation" in chosen:
            add(
                "navigation",
                f"navigation/{maps}",
                None,
                a2b=(15.0, 20.0),
                b2t=(0.0, 3.0),
                blocked=True,
                v_max=3.0,
                q=0.2,
                map_name=maps,
            )
        if "discovery" in chosen:
            add(
                "discovery",
                f"discovery/{maps}",
                None,
                a2b=(3.0, 10.0),
                b2t=(15.0, 20.0),
                p_blocked=None,  # no occlusion condition (section 7.4.3, Fig 7.4 C)
                v_max=3.0,
                q=0.2,
                map_name=maps,
            )
    if "two-target" in chosen:
        for q in TWO_TARGET_Q:
            add(
                "two-target",
                f"two-target/q={q:g}",
                q,
                num_targets=2,
                a2b=(3.0, 10.0),
                b2t=(0.0, 3.0),
                v_max=1.0,
                q=q,
                map_name="empty",
            )
    return sets


def j_bounds(
    q_belief: float, steps: int = EPISODE_LEN, sigma0: float = SIGMA0, tau: float = TAU
) -> tuple[float, float]:
    """``(J_min, J_max)`` of Eq 7.12 for one target.

    Args:
        q_belief: the belief's q_b.
        steps: episode length T.
        sigma0: initial covariance scale.
        tau: period.

    Returns:
        ``J_min = -sum_{k=2..T+1} log det X_k`` (X_k: k predictions from Sigma_0) and
        ``J_max = -T log det W(q_b)``.
    """
    a, w = transition_matrix(tau), noise_cov(q_belief, tau)
    x = sigma0 * np.eye(4)
    j_min = 0.0
    for k in range(1, steps + 2):
        x = a @ x @ a.T + w
        if k >= 2:
            j_min -= float(np.linalg.slogdet(x)[1])
    j_max = -steps * float(np.linalg.slogdet(w)[1])
    return j_min, j_max


def normalized_j(logdet_pred: np.ndarray, q_belief: float, sigma0: float = SIGMA0) -> float:
    """``J_bar`` of Eq 7.12 from the per-step predicted log dets.

    Args:
        logdet_pred: ``[T]`` or ``[T, N]`` log det Sigma_{t+1|t} for t = 1..T (mean over N).
        q_belief: the belief's q_b.
        sigma0: initial covariance scale.

    Returns:
        J_bar (1 when observed every step in the limit Sigma = W, 0 without observations).
    """
    ld = np.asarray(logdet_pred, dtype=np.float64)
    ld = ld.mean(axis=1) if ld.ndim == 2 else ld
    j_min, j_max = j_bounds(q_belief, ld.shape[0], sigma0)
    return (float(-ld.sum()) - j_min) / (j_max - j_min)


def resilience(observed: np.ndarray) -> float:
    """Re-discoveries / losses from ``[T]`` (or ``[T, N]``, pooled) observed flags.

    Returns:
        The ratio, or NaN when the target was never lost.
    """
    obs = np.asarray(observed, dtype=bool)
    obs = obs[:, None] if obs.ndim == 1 else obs
    prev, cur = obs[:-1], obs[1:]
    losses = int((prev & ~cur).sum())
    if losses == 0:
        return math.nan
    # A re-discovery is an unobserved -> observed switch after a loss of that target.
    lost_before = np.maximum.accumulate(prev & ~cur, axis=0)
    rediscoveries = int((~prev & cur & lost_before).sum())
    return rediscoveries / losses


@dataclass
class EpisodeResult:
    """Per-step records and metrics of one evaluation episode."""

    logdet_pred: np.ndarray
    observed: np.ndarray
    targets: np.ndarray
    collisions: int
    ret: float
    metrics: dict[str, float] = field(default_factory=dict)


def run_episode(env: Any, policy: Any, seed: int, q_belief: float) -> EpisodeResult:
    """Run one seeded episode and compute its metrics.

    Args:
        env: a tracking env built with the set's options.
        policy: ``act(obs) -> action`` (and optionally ``reset(env)``).
        seed: reset seed.
        q_belief: q_b for J_bar.

    Returns:
        The :class:`EpisodeResult`.
    """
    obs, _ = env.reset(seed=seed)
    if hasattr(policy, "reset"):
        policy.reset(env)
    lds, seen, tpos = [], [], []
    ret, done = 0.0, False
    while not done:
        obs, r, term, trunc, info = env.step(policy.act(obs))
        ret += float(r)
        lds.append(info["logdet_pred"])
        seen.append(info["observed"])
        tpos.append(info["targets"])
        done = term or trunc
    ld, ob, tp = np.array(lds), np.array(seen), np.array(tpos)
    res = EpisodeResult(ld, ob, tp, int(env.unwrapped.num_collisions), ret)
    per_target = [normalized_j(ld[:, i], q_belief) for i in range(ld.shape[1])]
    m = {
        "J_bar": normalized_j(ld, q_belief),
        "eta": resilience(ob),
        "discovered": float(ob.any()),
        "collisions": float(res.collisions),
        "return": ret,
    }
    if ld.shape[1] > 1:
        m["sd_J_bar"] = float(np.std(per_target))
        m["target_distance"] = float(np.linalg.norm(tp[:, 0] - tp[:, 1], axis=1).mean())
    res.metrics = m
    return res


def evaluate(
    methods: Mapping[str, Any],
    sets: list[EvalSet] | None = None,
    env_id: str = "adfq/ATTN-v0",
    make_env: Callable[..., Any] | None = None,
    progress: bool = True,
    base_kwargs: Mapping[str, Any] | None = None,
) -> list[dict[str, Any]]:
    """Evaluate every method on every set.

    Args:
        methods: name -> policy (``act(obs)``, optional ``reset(env)``).
        sets: the sets (default: :func:`protocol_sets`).
        env_id: gymnasium id of the env variant the policies observe.
        make_env: optional ``make_env(**env_kwargs)`` (default: ``gymnasium.make``).
        progress: show a rich progress bar.
        base_kwargs: the trained run's env options (``cfg.env.kwargs``), under each set's own:
            a policy trained on another observation (``side_patch_ahead``) or other obstacles
            must be played on them, as the evaluator service plays it.

    Returns:
        One row per (method, set, episode): method, protocol, set, value, seed and metrics.
    """
    import gymnasium as gym

    import envs  # noqa: F401  (registers the ids)

    sets = protocol_sets() if sets is None else sets
    build = make_env or (lambda **kw: gym.make(f"envs:{env_id}", **kw))
    total = len(methods) * sum(len(s.seeds) for s in sets)
    rows: list[dict[str, Any]] = []
    bar = _Progress(total, progress)
    with bar:
        for name, policy in methods.items():
            for es in sets:
                env = build(**{**(base_kwargs or {}), **es.env_kwargs})
                for seed in es.seeds:
                    res = run_episode(env, policy, seed, es.env_kwargs["q_b"])
                    rows.append(
                        {
                            "method": name,
                            "protocol": es.protocol,
                            "set": es.label,
                            "value": es.value,
                            "seed": seed,
                            **res.metrics,
                        }
                    )
                    bar.advance(f"{name} {es.label}")
                env.close()
    return rows


class _Progress:
    def __init__(self, total: int, enabled: bool) -> None:
        self.total, self.enabled = total, enabled
        self._p: Any = None

    def __enter__(self) -> _Progress:
        if self.enabled:
            from rich.progress import Progress

            self._p = Progress(transient=True)
            self._p.__enter__()
            self._task = self._p.add_task("evaluating", total=self.total)
        return self

    def advance(self, desc: str) -> None:
        if self._p is not None:
            self._p.update(self._task, advance=1, description=desc)

    def __exit__(self, *exc: Any) -> None:
        if self._p is not None:
            self._p.__exit__(*exc)


METRICS = ("J_bar", "eta", "discovered", "collisions", "sd_J_bar", "target_distance")


def summarize(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Aggregate rows per (method, set): mean and SD of each metric (NaN-skipping).

    Returns:
        One row per (method, set) with ``<metric>`` (mean) and ``<metric>_sd`` columns;
        ``discovered`` becomes the discovery rate.
    """
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["method"], r["set"]), []).append(r)
    out = []
    for (method, label), rs in groups.items():
        row: dict[str, Any] = {
            "method": method,
            "protocol": rs[0]["protocol"],
            "set": label,
            "value": rs[0]["value"],
            "episodes": len(rs),
        }
        for k in METRICS:
            vals = np.array([r.get(k, math.nan) for r in rs], dtype=float)
            ok = vals[~np.isnan(vals)]
            row[k] = float(ok.mean()) if ok.size else math.nan
            row[f"{k}_sd"] = float(ok.std()) if ok.size else math.nan
        out.append(row)
    return out


def markdown_table(summary: list[dict[str, Any]]) -> str:
    """A markdown table of :func:`summarize` output (mean +- SD)."""
    cols = ("J_bar", "eta", "discovered", "collisions", "sd_J_bar", "target_distance")
    head = ["method", "set", "episodes", "J_bar", "eta", "discovery rate", "collisions"]
    head += ["SD(J_bar)", "target distance"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in summary:
        cells = [r["method"], r["set"], str(r["episodes"])]
        for k in cols:
            m, s = r[k], r[f"{k}_sd"]
            # round-then-add keeps tiny negatives from printing as -0.000
            cells.append("-" if math.isnan(m) else f"{round(m, 3) + 0.0:.3f} ± {s:.3f}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_results(rows: list[dict[str, Any]], out_dir: str | Path) -> dict[str, Path]:
    """Write per-episode CSV, summary CSV, markdown table and Fig 7.5/7.8/7.10-style plots.

    Args:
        rows: output of :func:`evaluate`.
        out_dir: folder (created).

    Returns:
        Name -> path of every file written.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"episodes_csv": out / "tracking_episodes.csv", "summary_csv": out / "tracking.csv"}
    _write_csv(rows, paths["episodes_csv"])
    summary = summarize(rows)
    _write_csv(summary, paths["summary_csv"])
    paths["table"] = out / "tracking.md"
    paths["table"].write_text(markdown_table(summary))
    paths.update(plot_results(summary, out))
    return paths


def _write_csv(rows: list[dict[str, Any]], path: Path) -> None:
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)


def plot_results(summary: list[dict[str, Any]], out_dir: Path) -> dict[str, Path]:
    """Plots in the style of Fig 7.5 (in-sight), 7.8 (navigation/discovery), 7.10 (two-target).

    Returns:
        Name -> PNG path for each figure whose protocol is present.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    methods = sorted({r["method"] for r in summary})
    paths: dict[str, Path] = {}

    def series(protocol: str, method: str, key: str) -> tuple[list, list, list]:
        rs = sorted(
            (r for r in summary if r["protocol"] == protocol and r["method"] == method),
            key=lambda r: r["value"],
        )
        return [r["value"] for r in rs], [r[key] for r in rs], [r[f"{key}_sd"] for r in rs]

    protos = {r["protocol"] for r in summary}
    if protos & {"in-sight-q", "in-sight-vmax"}:
        fig = Figure(figsize=(10, 4))
        FigureCanvasAgg(fig)
        for k, (proto, xlabel) in enumerate((("in-sight-q", "q"), ("in-sight-vmax", "v_max"))):
            ax = fig.add_subplot(1, 2, k + 1)
            for mi, m in enumerate(methods):
                x, y, e = series(proto, m, "J_bar")
                if not x:
                    continue
                ax.errorbar(x, y, yerr=e, fmt="-o", color=f"C{mi}", label=f"{m} J_bar")
                x, y, _ = series(proto, m, "eta")
                ax.plot(x, y, ":s", color=f"C{mi}", label=f"{m} eta")
            if proto == "in-sight-q":
                ax.set_xscale("log")
            ax.set_xlabel(xlabel)
            ax.set_ylim(-0.05, 1.05)
            ax.legend(fontsize=7)
        fig.tight_layout()
        paths["fig7_5"] = out_dir / "fig7_5_in_sight.png"
        fig.savefig(paths["fig7_5"], dpi=100)
    if protos & {"navigation", "discovery"}:
        fig = Figure(figsize=(10, 4))
        FigureCanvasAgg(fig)
        for k, maps in enumerate(("train", "unseen")):
            ax = fig.add_subplot(1, 2, k + 1)
            width = 0.8 / max(1, len(methods))
            for mi, m in enumerate(methods):
                vals = []
                for task in ("navigation", "discovery"):
                    r = [x for x in summary if x["set"] == f"{task}/{maps}" and x["method"] == m]
                    vals.append(r[0]["discovered"] if r else math.nan)
                ax.bar(np.arange(2) + mi * width, vals, width, label=m, color=f"C{mi}")
            ax.set_xticks(np.arange(2) + 0.4 - width / 2, ["navigation", "discovery"])
            ax.set_ylim(0, 1.05)
            ax.set_ylabel("discovery rate")
            ax.set_title(f"{maps} obstacles")
            ax.legend(fontsize=7)
        fig.tight_layout()
        paths["fig7_8"] = out_dir / "fig7_8_navigation_discovery.png"
        fig.savefig(paths["fig7_8"], dpi=100)
    if "two-target" in protos:
        fig = Figure(figsize=(10, 4))
        FigureCanvasAgg(fig)
        for k, key in enumerate(("J_bar", "sd_J_bar")):
            ax = fig.add_subplot(1, 2, k + 1)
            for mi, m in enumerate(methods):
                x, y, e = series("two-target", m, key)
                if not x:
                    continue
                ax.errorbar(x, y, yerr=e, fmt="-o", color=f"C{mi}", label=m)
            ax.set_xscale("log")
            ax.set_xlabel("q")
            ax.set_ylabel("J_bar" if key == "J_bar" else "SD(J_bar)")
            ax.legend(fontsize=7)
        fig.tight_layout()
        paths["fig7_10"] = out_dir / "fig7_10_two_target.png"
        fig.savefig(paths["fig7_10"], dpi=100)
    return paths
