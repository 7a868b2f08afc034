"""The dashboard's panels: the run's charts grouped by the question they answer.

`RunModel` keeps one chart per raw metric name; this module says which of those series a
person reads together, under what title and unit: "Is it learning?" (the protocol's headline
rates per set, with ± SD bands and the thesis's figures as reference lines, or the evaluation
return for other families), "How is training going?" and "Is the system healthy?". The raw
charts stay on the page, folded away. `SpreadModel` also keeps each evaluation metric's SD
(`<key>_sd`, `<key>_std`) as points on a chart `sd/<key>`, which `RunModel` leaves out.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

from envs.protocols import registered
from services.watchers.model import Monitor, RunModel

GROUPS = (
    ("learning", "Is it learning?"),
    ("training", "How is training going?"),
    ("health", "Is the system healthy?"),
)
"""Panel groups in page order: (id, heading)."""
SD_PREFIX = "sd/"


@dataclass(frozen=True)
class Line:
    """One drawn series of a panel: a model chart's series, scaled, with its band and
    reference line if it has them.

    Attributes:
        chart: the model's chart id (`eval/<metric>`, `actor_rate`, ...).
        series: its series label; None draws every series of the chart.
        label: legend label (None: the series label).
        scale: factor on every value (100 for a rate in %).
        spread: the chart id of the line's SD points, drawn as a ± band.
        reference: a value drawn as a dashed horizontal line (already scaled).
        reference_label: the reference line's legend label.
    """

    chart: str
    series: str | None = None
    label: str | None = None
    scale: float = 1.0
    spread: str | None = None
    reference: float | None = None
    reference_label: str | None = None


@dataclass(frozen=True)
class Panel:
    """One chart of the page: group, title, y unit, x axis ("env_steps" or "time"), lines,
    and the y range always shown (a rate's 0-100 %; None: fitted to the data)."""

    id: str
    group: str
    title: str
    unit: str
    x: str
    lines: tuple[Line, ...]
    y_range: tuple[float, float] | None = None


TRACKING_SETS = (
    ("navigation", "navigation, training maps"),
    ("navigation_unseen", "navigation, unseen maps"),
    ("discovery", "discovery, training maps"),
    ("discovery_unseen", "discovery, unseen maps"),
)
"""The live tracking sets whose discovery rate is the learning signal: (label, legend)."""


def _eval(
    metric: str,
    label: str,
    scale: float = 1.0,
    reference: float | None = None,
    band: bool = True,
) -> Line:
    """The line of an evaluation metric, with its ± SD band unless `band` is False."""
    ref_label = None if reference is None else f"thesis ATTN {reference:g} %"
    spread = f"{SD_PREFIX}{metric}" if band else None
    return Line(f"eval/{metric}", metric, label, scale, spread, reference, ref_label)


def _percent(reference: Mapping[str, float], key: str) -> float | None:
    return None if key not in reference else round(100 * reference[key], 6)


def learning_panels(protocol: str | None) -> list[Panel]:
    """The "Is it learning?" panels of a protocol (None: not known yet, the return only)."""
    reference = next(
        (p.reference for p in registered().values() if p.name == protocol and p.reference), {}
    )
    returns = Panel(
        "eval_return",
        "learning",
        "Evaluation return (mean ± SD over its episodes)",
        "return",
        "env_steps",
        (_eval("return_mean", "return"),),
    )
    if protocol == "tracking":
        rates = tuple(
            _eval(f"{label}_discovery", legend, 100.0, _percent(reference, f"{label}_discovery"))
            for label, legend in TRACKING_SETS
        )
        return [
            Panel(
                "discovery",
                "learning",
                "Finds an occluded target: discovery rate per set",
                "% of episodes",
                "env_steps",
                rates,
                (0.0, 100.0),
            ),
            Panel(
                "in_sight",
                "learning",
                "Keeps the target in sight: J\u0305 (higher is better)",
                "J\u0305",
                "env_steps",
                (_eval("insight_J_bar", "in-sight set"), _eval("protocol_J_bar", "all sets")),
            ),
            Panel(
                "collisions",
                "learning",
                "Collision attempts per episode",
                "attempts",
                "env_steps",
                tuple(
                    _eval(f"{label}_collisions", legend, band=False)
                    for label, legend in TRACKING_SETS
                ),
            ),
            returns,
        ]
    if protocol == "standup":
        success = _eval("success_rate", "15 fallen poses", 100.0)
        return [
            Panel(
                "success",
                "learning",
                "Stands up: success rate",
                "% of poses",
                "env_steps",
                (success,),
                (0.0, 100.0),
            ),
            returns,
        ]
    return [returns]


def _over_time(panel_id: str, group: str, title: str, unit: str, *lines: Line) -> Panel:
    return Panel(panel_id, group, title, unit, "time", lines)


TRAINING_PANELS = (
    _over_time(
        "actor_return",
        "training",
        "Episode return per actor (mean of its last 100)",
        "return",
        Line("returns"),
    ),
    _over_time("loss", "training", "Learner loss", "loss", Line("loss", "loss")),
    _over_time(
        "q_mean",
        "training",
        "Q-belief mean \u03bc (batch mean)",
        "\u03bc",
        Line("beliefs", "mean \u03bc"),
    ),
    _over_time(
        "q_sigma",
        "training",
        "Q-belief \u03c3 (batch mean)",
        "\u03c3",
        Line("beliefs", "mean \u03c3"),
    ),
)
"""Return per actor, loss, and the Q-beliefs' mean and spread, over time."""
TRACKING_TRAINING_PANELS = (
    Panel(
        "training_found",
        "training",
        "Training episodes that found their target (each actor's last 100)",
        "% of episodes",
        "time",
        (Line("found", scale=100.0),),
        (0.0, 100.0),
    ),
)
"""What tracking runs add to "How is training going?": how often exploration finds a target."""


def training_panels(protocol: str | None) -> list[Panel]:
    """The "How is training going?" panels of a protocol."""
    extra = TRACKING_TRAINING_PANELS if protocol == "tracking" else ()
    return [*TRAINING_PANELS, *extra]


HEALTH_PANELS = (
    _over_time("steps", "health", "Env steps/s per actor", "steps/s", Line("actor_rate")),
    _over_time(
        "updates", "health", "Learner updates/s", "updates/s", Line("learner_rate", "updates/s")
    ),
    _over_time(
        "replay", "health", "Replay inserts and samples", "transitions/s", Line("replay_rate")
    ),
    _over_time("replay_size", "health", "Replay size", "transitions", Line("replay_size", "size")),
    _over_time("lag", "health", "Policy lag (weights versions behind)", "versions", Line("lag")),
)
"""Throughput, replay and policy lag over time (restarts are the page's tiles)."""


def protocol_of(model: RunModel) -> str | None:
    """The run's protocol name: from its evaluation results, else its evaluator's stats."""
    found = getattr(model, "protocol", None)
    if found:
        return found
    for service in model.services.values():
        if service.role == "evaluator" and isinstance(service.stats.get("protocol"), str):
            return service.stats["protocol"]
    return None


def panels_json(model: RunModel) -> dict[str, Any]:
    """The page's layout for a run: groups and their panels, JSON-ready."""
    protocol = protocol_of(model)
    panels = [*learning_panels(protocol), *training_panels(protocol), *HEALTH_PANELS]
    return {
        "protocol": protocol,
        "groups": [{"id": g, "title": t} for g, t in GROUPS],
        "panels": [asdict(p) for p in panels],
    }


def _spread_key(key: str, values: dict[str, Any]) -> str | None:
    """The metric whose SD `key` is (`x_sd` -> `x`, `return_std` -> `return_mean`), or None."""
    if key.endswith("_sd"):
        return key[: -len("_sd")]
    if key.endswith("_std"):
        base = key[: -len("_std")]
        return f"{base}_mean" if f"{base}_mean" in values else base
    return None


class SpreadModel(RunModel):
    """A `RunModel` that also keeps the SDs of evaluation metrics (`sd/<metric>` points) and
    the protocol's name (`protocol`)."""

    def __init__(self, run: str, window: int = 200_000) -> None:
        super().__init__(run, window)
        self.protocol: str | None = None

    def add_eval(self, time_ns: int, values: dict[str, Any]) -> bool:
        """`RunModel.add_eval`, then one `sd/<metric>` point per finite SD at the same x."""
        if not super().add_eval(time_ns, values):
            return False
        if isinstance(values.get("protocol"), str):
            self.protocol = values["protocol"]
        x = float(self.last_eval["env_steps"])
        for key, value in values.items():
            metric = _spread_key(key, values)
            number = isinstance(value, int | float) and not isinstance(value, bool)
            if metric is not None and number and math.isfinite(value):
                self._add(f"{SD_PREFIX}{metric}", metric, x, float(value), time_ns)
        return True


class SpreadMonitor(Monitor):
    """A `Monitor` whose runs are `SpreadModel`s."""

    def __init__(self, run: str | None = None, window: int = 200_000) -> None:
        super().__init__(run, window)
        if run is not None:
            self.runs[run] = SpreadModel(run, window)

    def model(self, run: str) -> RunModel | None:
        """The run's model, created on first use (None: a run this monitor does not keep)."""
        if self.only is not None and run != self.only:
            return None
        if run not in self.runs:
            self.runs[run] = SpreadModel(run, self.window)
        return self.runs[run]
