"""``adfq-train sweep``: a hyperparameter sweep over the project's run configs, on Optuna.

Why: the thesis's settings were tuned by hand; a sweep runs many small inline trainings and
ranks parameter assignments by a metric measured on evaluation seeds of their own
(``SWEEP_BASE_SEED``), so choosing hyperparameters never sees the episodes of the final
tables (base seed 0) or of the later confirmation runs.

The search space is ``--set`` paths (``algo.noise_var``, ``env.kwargs.p_blocked``): repeated
``--grid key=v1,v2`` (TOML literals, as ``--set`` values) or ``--space FILE.toml`` with a
``[grid]`` table of lists and a ``[tpe]`` table of ``{low, high, log, step}`` ranges or
``{choices}``. ``--set`` overrides are fixed for every trial; a trial's config is
``load_config(None, [*sets, *params, seed, total_steps], base=preset)``. Every key and value
(and, for a grid, every combination) is validated before anything runs; a bad one is one line
naming the key and exit 2.

One Optuna trial is one (assignment, seed): an inline training run
(``services.runners.inline.train``) in ``trials/<number>/`` that reports the evaluator's
headline metric at each evaluation to a ``MedianPruner``, then an evaluation of its final
weights, the trial's value (maximised): for ``adfq/ATTN-v0`` the mean discovery rate of the
four navigation/discovery sets of ``protocol_sets(base_seed=SWEEP_BASE_SEED)`` (every set's
discovery rate, collisions and J-bar, also of ``in-sight/q=0.02``, kept as user attributes);
otherwise the mean return of ``--episodes`` episodes. ``--sampler grid`` runs every
combination x seed with ``GridSampler``; ``--sampler tpe`` draws ``--trials`` assignments with
TPE (draw k with ``TPESampler(seed=k)``, so the first is ``seed=0``; ``[grid]`` entries become
categoricals; integer bounds give an integer range, write ``0.0`` for a float one): each draw
is the seed-0 trial, and the assignment's other seeds are queued with its parameters at once.

Processes: the parent validates, saves ``sweep.toml``, creates ``study.db`` (SQLite) and shows
a live table read from it every second; ``--workers`` spawned processes claim trials one at a
time under a file lock (``study.ask`` with every parameter suggested, so a claimed point is
visible at once) and report with ``study.tell``. Not ``study.optimize``: its loop creates the
next trial before any callback can look, so two workers can both take the last grid point
(``GridSampler``'s documented caveat), and ``GridSampler``'s own stop counts a failed trial as
done; here the sweep decides that no work is left, under the lock.

Stopping: Ctrl-C terminates the workers, marks their trials FAIL and exits 130. A sweep killed
outright leaves trials RUNNING; ``--resume`` marks them FAIL and queues (``enqueue_trial``)
every point without a COMPLETE, PRUNED or queued trial, so finished trials are never rerun.
Workers exit when their parent dies (they watch its sentinel), and ``sweep.lock``, exclusive
for the parent while it repairs the study and shared with its workers afterwards, keeps a
second sweep out of a live folder.
"""

from __future__ import annotations

import contextlib
import fcntl
import itertools
import json
import math
import os
import re
import shlex
import signal
import sys
import time
import tomllib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

import tomli_w
import typer
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from adfq.config import RunConfig, _parse_value, derive_seed, format_validation_error, load_config
from services.runners.sweep_report import DISCOVERY_SETS, TrialRecord

if TYPE_CHECKING:
    import optuna

__all__ = [
    "SWEEP_BASE_SEED",
    "SweepError",
    "SweepSettings",
    "TpeParam",
    "build_settings",
    "command",
    "parse_grid_option",
    "read_space_file",
    "run_sweep",
    "validate",
]

SWEEP_BASE_SEED = 7
"""Root of the sweep's evaluation seeds (final tables: 0; the 3-seed confirmation: another)."""
EVAL_EPS = 0.05
"""Epsilon of the final evaluation (the evaluator's, thesis 5.4.1 and the author's test_eps)."""
TRACKING_ENV = "adfq/ATTN-v0"
INSIGHT_SET = "in-sight/q=0.02"
SEED = "seed"
RESERVED = {SEED: "--seeds", "learner.total_steps": "--steps"}
"""Config paths the sweep sets itself, and the option that sets them."""
DEFAULT_PRESET = "attn"
DEFAULT_EPISODES = 10
DEFAULT_TPE_TRIALS = 20
PRUNE_STARTUP_TRIALS = 5
"""Trials that finish before the median pruner stops any."""
LOCK_WAIT_S = 10.0
"""How long a starting sweep waits for the workers of a killed one to exit."""
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")
_RANGE_KEYS = {"low", "high", "log", "step", "choices"}


class SweepError(Exception):
    """Bad sweep input; its message is one line (the command exits 2)."""


class TpeParam(BaseModel):
    """One ``[tpe]`` entry: a range ``{low, high, log?, step?}`` or ``{choices = [...]}``."""

    model_config = ConfigDict(extra="forbid")
    low: int | float | None = Field(default=None, description="lower bound (inclusive)")
    high: int | float | None = Field(default=None, description="upper bound (inclusive)")
    log: bool = Field(default=False, description="sample on a log scale (low > 0)")
    step: int | float | None = Field(default=None, gt=0, description="grid step of the range")
    choices: list[Any] | None = Field(default=None, min_length=1, description="categorical")

    @model_validator(mode="after")
    def _one_kind(self) -> TpeParam:
        ranged = self.low is not None or self.high is not None
        if self.choices is not None:
            if ranged or self.log or self.step is not None:
                raise ValueError("give either choices or low/high, not both")
            return self
        if self.low is None or self.high is None:
            raise ValueError("give low and high, or choices")
        if self.low >= self.high:
            raise ValueError(f"low must be < high (got {self.low} >= {self.high})")
        if self.log and (self.low <= 0 or self.step is not None):
            raise ValueError("log needs low > 0 and no step")
        return self

    def integer(self) -> bool:
        """Whether the range is of integers (int bounds and step)."""
        bounds = (self.low, self.high, 1 if self.step is None else self.step)
        return all(isinstance(v, int) and not isinstance(v, bool) for v in bounds)

    def probes(self) -> list[Any]:
        """Values that must all give a valid config: the choices, or both bounds."""
        return list(self.choices) if self.choices is not None else [self.low, self.high]


class SweepSettings(BaseModel):
    """The resolved sweep, saved as ``sweep.toml`` (``--resume`` reloads it)."""

    model_config = ConfigDict(extra="forbid")
    preset: str = Field(description="base run config: a preset name (adfq.config.preset)")
    sampler: Literal["grid", "tpe"] = Field(description="GridSampler, or TPE draws")
    grid: dict[str, list[Any]] = Field(default_factory=dict, description="key -> values")
    tpe: dict[str, TpeParam] = Field(default_factory=dict, description="key -> range")
    sets: list[str] = Field(default_factory=list, description="fixed --set overrides")
    seeds: int = Field(ge=1, description="seeds 0..N-1 of every assignment")
    steps: int = Field(ge=1, description="env steps of every trial (learner.total_steps)")
    episodes: int = Field(ge=1, description="final-evaluation episodes (per set for tracking)")
    trials: int | None = Field(default=None, ge=1, description="tpe: assignments to draw")
    command: str = Field(default="", description="the command line that made the sweep")

    def keys(self) -> list[str]:
        """The swept parameters in the order given."""
        return [*self.grid, *self.tpe]

    def combos(self) -> list[dict[str, Any]]:
        """Grid: every combination of the encoded values, in ``itertools.product`` order."""
        names = list(self.grid)
        values = [[encode(v) for v in self.grid[k]] for k in names]
        return [dict(zip(names, combo, strict=True)) for combo in itertools.product(*values)]

    def total(self) -> int:
        """Trials of the whole sweep: assignments x seeds."""
        if self.sampler == "grid":
            return math.prod(len(v) for v in self.grid.values()) * self.seeds
        return (self.trials or DEFAULT_TPE_TRIALS) * self.seeds

    def to_toml(self) -> str:
        """The settings as TOML."""
        return tomli_w.dumps(self.model_dump(exclude_none=True))


# ---- search space --------------------------------------------------------------------------


def encode(value: Any) -> Any:
    """A value as Optuna stores it: scalars as they are, lists and tables as JSON text."""
    if value is None or isinstance(value, str | int | float | bool):
        return value
    return json.dumps(value)


def decode(settings: SweepSettings, key: str, value: Any) -> Any:
    """A stored parameter value back to the config value it stands for."""
    choices = settings.grid.get(key)
    if choices is None and key in settings.tpe:
        choices = settings.tpe[key].choices
    for choice in choices or []:
        if encode(choice) == value:
            return choice
    return value


def _split_top_level(text: str) -> list[str]:
    """``a,[1,2],"x,y"`` -> ``["a", "[1,2]", '"x,y"']``: commas outside brackets and quotes."""
    items, depth, quote, start = [], 0, "", 0
    for i, ch in enumerate(text):
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            items.append(text[start:i])
            start = i + 1
    return [*items, text[start:]]


def parse_grid_option(text: str) -> tuple[str, list[Any]]:
    """``--grid key=v1,v2,...`` -> ``(key, [v1, v2, ...])``, values parsed as ``--set``'s.

    Raises:
        SweepError: no ``=``, no key, or an empty value.
    """
    key, sep, values = text.partition("=")
    key, values = key.strip(), values.strip()
    example = "expected KEY=V1,V2,..., e.g. learner.lr=1e-3,5e-4"
    if not sep or not key or not values:
        raise SweepError(f"--grid {text!r}: {example}")
    try:
        parsed = tomllib.loads(f"v = [{values}]")["v"]
    except tomllib.TOMLDecodeError:
        items = [item.strip() for item in _split_top_level(values)]
        if not all(items):
            raise SweepError(f"--grid {text!r}: an empty value; {example}") from None
        parsed = [_parse_value(item) for item in items]
    if not parsed:
        raise SweepError(f"--grid {text!r}: {example}")
    return key, parsed


def _flatten(
    table: dict[str, Any], leaf: Callable[[dict[str, Any]], bool], prefix: str = ""
) -> dict[str, Any]:
    """Dotted keys of a TOML table (``algo.noise_var = [...]`` unquoted nests as tables)."""
    out: dict[str, Any] = {}
    for key, value in table.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict) and not leaf(value):
            out.update(_flatten(value, leaf, f"{name}."))
        else:
            out[name] = value
    return out


def read_space_file(path: Path) -> tuple[dict[str, list[Any]], dict[str, TpeParam]]:
    """The ``[grid]`` and ``[tpe]`` tables of a space file.

    Raises:
        SweepError: a missing file, invalid TOML, an unknown section or a malformed entry.
    """
    where = f"--space {path}"
    try:
        data = tomllib.loads(path.read_text())
    except OSError as err:
        raise SweepError(f"{where}: cannot read it ({err.strerror or err})") from err
    except tomllib.TOMLDecodeError as err:
        raise SweepError(f"{where}: not valid TOML ({err})") from err
    unknown = sorted(set(data) - {"grid", "tpe"})
    if unknown:
        raise SweepError(f"{where}: unknown section [{unknown[0]}] (use [grid] and [tpe])")
    if not all(isinstance(data.get(s, {}), dict) for s in ("grid", "tpe")):
        raise SweepError(f"{where}: [grid] and [tpe] must be tables")
    grid = _flatten(data.get("grid", {}), lambda _: False)
    for key, values in grid.items():
        if not isinstance(values, list) or not values:
            raise SweepError(f"{where}: [grid] {key}: give a non-empty list of values")
    tpe: dict[str, TpeParam] = {}
    specs = _flatten(data.get("tpe", {}), lambda t: bool(set(t) & _RANGE_KEYS))
    for key, spec in specs.items():
        if not isinstance(spec, dict):
            raise SweepError(f"{where}: [tpe] {key}: give {{low, high}} or {{choices}}")
        try:
            tpe[key] = TpeParam.model_validate(spec)
        except ValidationError as err:
            first = format_validation_error(err).splitlines()[0].removeprefix("config: ")
            raise SweepError(f"{where}: [tpe] {key}: {first}") from err
    return grid, tpe


def build_settings(
    *,
    preset: str,
    sampler: str,
    grid_options: list[str],
    space_file: Path | None,
    sets: list[str],
    seeds: int,
    steps: int | None,
    episodes: int,
    trials: int | None,
    command: str = "",
) -> SweepSettings:
    """Resolve the sweep's arguments (``--grid`` entries replace the file's of the same key).

    Raises:
        SweepError: an unknown sampler, an empty space, a key in both tables or set by the
            sweep, ``--trials`` with a grid, or a preset/``--set`` that does not resolve.
    """
    if sampler not in ("grid", "tpe"):
        raise SweepError(f"--sampler: choose grid or tpe (got {sampler!r})")
    grid, tpe = read_space_file(space_file) if space_file is not None else ({}, {})
    for option in grid_options:
        key, values = parse_grid_option(option)
        grid[key] = values
    if sampler == "grid":
        tpe = {}
        if trials is not None:
            raise SweepError("--trials: only with --sampler tpe (a grid runs every point)")
    if not grid and not tpe:
        tables = "[grid]" if sampler == "grid" else "[grid] or [tpe]"
        raise SweepError(
            f"the search space is empty: give --grid KEY=V1,V2 or --space FILE.toml with {tables}"
        )
    both = sorted(set(grid) & set(tpe))
    if both:
        raise SweepError(f"{both[0]}: in both [grid] and [tpe]")
    for key in [*grid, *tpe, *(s.partition("=")[0].strip() for s in sets)]:
        if key in RESERVED:
            raise SweepError(f"{key}: set by the sweep (use {RESERVED[key]})")
    base = _config(preset, sets, where="--set")
    return SweepSettings(
        preset=preset,
        sampler=sampler,  # type: ignore[arg-type]
        grid=grid,
        tpe=tpe,
        sets=list(sets),
        seeds=seeds,
        steps=steps if steps is not None else base.learner.total_steps,
        episodes=episodes,
        trials=(trials or DEFAULT_TPE_TRIALS) if sampler == "tpe" else None,
        command=command,
    )


def _literal(value: Any) -> str:
    """A value as a TOML literal, what ``--set`` parses back to it."""
    return tomli_w.dumps({"v": value}).strip().removeprefix("v = ")


def _config(preset: str, overrides: list[str], where: str = "") -> RunConfig:
    """``load_config(None, overrides, base=preset)``, errors as a SweepError naming the field."""
    try:
        return load_config(None, overrides, base=preset)
    except ValidationError as err:
        lines = format_validation_error(err).splitlines()
        raise SweepError(f"{where + ': ' if where else ''}{lines[0]}") from err
    except ValueError as err:
        prefix = "--preset" if "unknown preset" in str(err) else where
        raise SweepError(f"{prefix}: {err}" if prefix else str(err)) from err


def trial_config(settings: SweepSettings, params: dict[str, Any], seed: int) -> RunConfig:
    """The run config of one trial: preset, ``--set``s, the assignment, its seed and steps."""
    overrides = [*settings.sets, *(f"{k}={_literal(v)}" for k, v in params.items())]
    overrides += [f"{SEED}={seed}", f"learner.total_steps={settings.steps}"]
    return _config(settings.preset, overrides)


def validate(settings: SweepSettings) -> None:
    """Every key and value, and every grid combination, gives a valid RunConfig.

    Raises:
        SweepError: naming the key (``algo.noise_vr: unknown field (got 1)``) or, for a
            problem only a combination has, the combination.
    """
    _config(settings.preset, settings.sets, where="--set")
    for key in settings.keys():
        probes = settings.grid[key] if key in settings.grid else settings.tpe[key].probes()
        for value in probes:
            trial_config(settings, {key: value}, 0)
    if settings.sampler != "grid":
        return
    for combo in settings.combos():
        params = {k: decode(settings, k, v) for k, v in combo.items()}
        try:
            trial_config(settings, params, 0)
        except SweepError as err:
            shown = ", ".join(f"{k}={_literal(v)}" for k, v in params.items())
            raise SweepError(f"with {shown}: {err}") from err


# ---- the study -----------------------------------------------------------------------------


def distributions(settings: SweepSettings) -> dict[str, Any]:
    """Optuna distributions of every parameter and the seed (what ``study.ask`` suggests)."""
    from optuna.distributions import (
        CategoricalDistribution,
        FloatDistribution,
        IntDistribution,
    )

    out: dict[str, Any] = {
        k: CategoricalDistribution([encode(v) for v in vs]) for k, vs in settings.grid.items()
    }
    for key, p in settings.tpe.items():
        if p.choices is not None:
            out[key] = CategoricalDistribution([encode(v) for v in p.choices])
        elif p.integer():
            out[key] = IntDistribution(int(p.low), int(p.high), log=p.log, step=int(p.step or 1))
        else:
            out[key] = FloatDistribution(float(p.low), float(p.high), log=p.log, step=p.step)
    out[SEED] = CategoricalDistribution(list(range(settings.seeds)))
    return out


def _sampler(settings: SweepSettings) -> optuna.samplers.BaseSampler:
    """``GridSampler`` over params x seeds that leaves stopping to the sweep, or TPE."""
    from optuna.samplers import GridSampler, TPESampler

    if settings.sampler == "tpe":
        return TPESampler(seed=0)

    class SweepGridSampler(GridSampler):
        """Stops nothing after a trial: a failed trial is no finished point to the sweep."""

        def after_trial(self, study: Any, trial: Any, state: Any, values: Any) -> None:
            """Leave the decision that the grid is done to ``_claim``."""

    space = {k: [encode(v) for v in vs] for k, vs in settings.grid.items()}
    return SweepGridSampler({**space, SEED: list(range(settings.seeds))}, seed=0)


def open_study(folder: Path, name: str, settings: SweepSettings, *, create: bool) -> Any:
    """The sweep's study in ``folder/study.db`` (created when ``create``, else loaded)."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = optuna.storages.RDBStorage(
        f"sqlite:///{(folder / 'study.db').resolve()}",
        engine_kwargs={"connect_args": {"timeout": 60}},
    )
    pruner = optuna.pruners.MedianPruner(
        n_startup_trials=PRUNE_STARTUP_TRIALS, n_warmup_steps=settings.steps // 2
    )
    if create:
        return optuna.create_study(
            storage=storage,
            study_name=name,
            direction="maximize",
            sampler=_sampler(settings),
            pruner=pruner,
            load_if_exists=True,
        )
    return optuna.load_study(
        study_name=name, storage=storage, sampler=_sampler(settings), pruner=pruner
    )


def _attrs(assignment: int, seed: int, params: dict[str, Any]) -> dict[str, Any]:
    """The user attributes that name a trial's point: assignment number, ``"<number>/<seed>"``
    and the stored parameters (JSON, what a queued trial does not show yet)."""
    return {
        "assignment": assignment,
        "point": f"{assignment}/{seed}",
        "params": json.dumps(params, sort_keys=True),
    }


def _points(trials: list[Any]) -> set[str]:
    """The points (``"<assignment>/<seed>"``) these trials stand for."""
    return {t.user_attrs["point"] for t in trials if "point" in t.user_attrs}


def _claim(study: Any, settings: SweepSettings, dists: dict[str, Any]) -> Any:
    """The next trial to run, or None when no work is left; call under the claim lock.

    Queued trials first; then a new grid point while some point has no trial, or a new TPE
    draw (seed 0, its other seeds queued with it) while fewer than ``trials`` were drawn.
    Draw k samples with ``TPESampler(seed=k)`` on the study's history, so whichever process
    makes it, the same history gives the same draw (one sampler seeded 0 in every process
    would repeat the same random start-up draws in each).
    """
    from optuna.samplers import TPESampler
    from optuna.trial import TrialState

    trials = study.get_trials(deepcopy=False)
    drawn = {t.user_attrs["assignment"] for t in trials if "assignment" in t.user_attrs}
    if not any(t.state == TrialState.WAITING for t in trials):
        if settings.sampler == "grid" and len(_points(trials)) >= settings.total():
            return None
        if settings.sampler == "tpe":
            if len(drawn) >= (settings.trials or DEFAULT_TPE_TRIALS):
                return None
            study.sampler = TPESampler(seed=max(drawn, default=-1) + 1)
            study.enqueue_trial({SEED: 0})
    trial = study.ask(dists)
    if "point" not in trial.user_attrs:
        params = {k: v for k, v in trial.params.items() if k != SEED}
        if settings.sampler == "grid":
            number = settings.combos().index(params)
        else:
            number = max(drawn, default=-1) + 1
        for key, value in _attrs(number, int(trial.params[SEED]), params).items():
            trial.set_user_attr(key, value)
        for seed in range(1, settings.seeds) if settings.sampler == "tpe" else ():
            study.enqueue_trial({**params, SEED: seed}, user_attrs=_attrs(number, seed, params))
    return trial


def fail_running(study: Any) -> int:
    """Mark every RUNNING trial FAIL (its process is gone); returns how many."""
    from optuna.trial import TrialState

    running = study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))
    for t in running:
        study.tell(t.number, state=TrialState.FAIL, skip_if_finished=True)
    return len(running)


def repair(study: Any, settings: SweepSettings) -> int:
    """Resume: fail RUNNING trials, queue every point without a finished or queued trial.

    The points are the grid's, or each drawn TPE assignment x seed. Returns how many were
    queued.
    """
    from optuna.trial import TrialState

    fail_running(study)
    trials = study.get_trials(deepcopy=False)
    kept = (TrialState.COMPLETE, TrialState.PRUNED, TrialState.WAITING)
    settled = _points([t for t in trials if t.state in kept])
    if settings.sampler == "grid":
        assignments = dict(enumerate(settings.combos()))
    else:
        assignments = {
            t.user_attrs["assignment"]: json.loads(t.user_attrs["params"])
            for t in trials
            if "params" in t.user_attrs
        }
    queued = 0
    for number, params in sorted(assignments.items()):
        for seed in range(settings.seeds):
            if f"{number}/{seed}" not in settled:
                study.enqueue_trial({**params, SEED: seed}, user_attrs=_attrs(number, seed, params))
                queued += 1
    return queued


def records(trials: list[Any]) -> list[TrialRecord]:
    """The trials as the reports read them."""
    out = []
    for t in trials:
        params = dict(t.params) or json.loads(t.user_attrs.get("params", "{}"))
        seed = params.pop(SEED, None)
        if seed is None and "point" in t.user_attrs:
            seed = int(t.user_attrs["point"].split("/")[1])
        steps = sorted(t.intermediate_values)
        last = (steps[-1], t.intermediate_values[steps[-1]]) if steps else None
        value = t.value if t.state.name == "COMPLETE" else None
        out.append(TrialRecord(t.number, t.state.name, params, seed, value, last, t.user_attrs))
    return out


# ---- one trial -----------------------------------------------------------------------------


def headline(result: dict[str, Any]) -> float | None:
    """An evaluation's headline metric (``return_mean`` when it has none), None if undefined."""
    key = result.get("headline")
    value = result.get(key) if isinstance(key, str) else None
    if value is None:
        value = result.get("return_mean")
    if isinstance(value, int | float) and math.isfinite(value):
        return float(value)
    return None


def _policy(cfg: RunConfig, weights: dict[str, Any], env: Any) -> Any:
    """The evaluator's policy of these weights (epsilon ``EVAL_EPS``, draws from the seed)."""
    from adfq.policies import NetworkPolicy, build_eval_network

    net = build_eval_network(cfg, env.observation_space, int(env.action_space.n))
    net.load_state_dict(weights)
    return NetworkPolicy(net, eps=EVAL_EPS, seed=cfg.seed)


def tracking_sets(episodes: int) -> list[Any]:
    """The sweep's tracking sets: navigation and discovery (both maps), in-sight at q 0.02."""
    from envs.tracking.evaluation import protocol_sets

    chosen = protocol_sets(
        episodes=episodes,
        base_seed=SWEEP_BASE_SEED,
        protocols=("in-sight", "navigation", "discovery"),
    )
    return [s for s in chosen if s.label in DISCOVERY_SETS or s.label == INSIGHT_SET]


def return_seeds(episodes: int) -> list[int]:
    """Reset seeds of the final evaluation of a non-tracking trial."""
    return [derive_seed(SWEEP_BASE_SEED, "sweep-eval", i) for i in range(episodes)]


def final_metric(
    cfg: RunConfig, weights: dict[str, Any], episodes: int
) -> tuple[float, dict[str, float | None]]:
    """(objective, user attributes) of trained weights on the sweep's evaluation seeds."""
    from envs import env_factory

    env = env_factory(cfg.env.id, cfg.env.kwargs)()
    try:
        policy = _policy(cfg, weights, env)
        if cfg.env.id == TRACKING_ENV:
            return _tracking_metric(policy, episodes)
        returns = []
        for seed in return_seeds(episodes):
            obs, _ = env.reset(seed=seed)
            total, done = 0.0, False
            while not done:
                obs, reward, terminated, truncated, _ = env.step(policy.act(obs))
                total += float(reward)
                done = terminated or truncated
            returns.append(total)
    finally:
        env.close()
    mean = sum(returns) / len(returns)
    sd = math.sqrt(sum((r - mean) ** 2 for r in returns) / len(returns))
    return mean, {"return_mean": mean, "return_sd": sd}


def _tracking_metric(policy: Any, episodes: int) -> tuple[float, dict[str, float | None]]:
    """Mean discovery rate of the four navigation/discovery sets; per-set scores as attrs."""
    from envs.tracking.evaluation import evaluate, summarize

    rows = summarize(evaluate({"m": policy}, tracking_sets(episodes), TRACKING_ENV, progress=False))
    attrs: dict[str, float | None] = {}
    for row in rows:
        for metric, name in (("discovered", "discovery"), ("collisions", "collisions")):
            value = row[metric]
            attrs[f"{row['set']}/{name}"] = value if math.isfinite(value) else None
        attrs[f"{row['set']}/J_bar"] = row["J_bar"] if math.isfinite(row["J_bar"]) else None
    rates = [attrs[f"{s}/discovery"] for s in DISCOVERY_SETS]
    return sum(r or 0.0 for r in rates) / len(rates), attrs


def run_trial(trial: Any, settings: SweepSettings, folder: Path) -> float:
    """Train and evaluate one trial in ``folder/trials/<number>/``; returns its final metric.

    Raises:
        optuna.TrialPruned: from the evaluation callback, out of ``train``, when the median
            pruner says so.
    """
    import optuna
    from safetensors.torch import save_file

    from services.plumbing.rundir import RunDir
    from services.runners.inline import train

    params = {k: decode(settings, k, v) for k, v in trial.params.items() if k != SEED}
    cfg = trial_config(settings, params, int(trial.params[SEED]))
    run = RunDir(folder / "trials" / str(trial.number))
    run.write_config_once(cfg)

    def report(result: dict[str, Any]) -> None:
        value, step = headline(result), int(result["step"])
        if value is None:
            return
        trial.report(value, step)
        if trial.should_prune():
            raise optuna.TrialPruned(f"env step {step}: {value:.4g} is below the median")

    history = train(cfg, progress=False, eval_callback=report)
    metric, attrs = final_metric(cfg, history.final_weights, settings.episodes)
    for key, value in attrs.items():
        trial.set_user_attr(key, value)
    save_file(history.final_weights, str(run.root / "final.safetensors"))
    summary = {"metric": metric, "params": params, "seed": cfg.seed, "final": attrs}
    (run.root / "result.json").write_text(json.dumps({**summary, "evals": history.evals}))
    return metric


# ---- processes -----------------------------------------------------------------------------


@contextlib.contextmanager
def _flock(path: Path, mode: int) -> Iterator[int]:
    """Hold ``flock(mode)`` on ``path`` (blocking) for the block; yields the descriptor."""
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, mode)
        yield fd
    finally:
        os.close(fd)


def _die_with_parent() -> None:
    """Exit at once when the parent process dies (``kill -9`` of the sweep leaves no orphans)."""
    import multiprocessing
    import multiprocessing.connection
    import threading

    parent = multiprocessing.parent_process()
    if parent is None:
        return

    def watch() -> None:
        multiprocessing.connection.wait([parent.sentinel])
        os._exit(1)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def _worker(folder: Path, name: str, settings: SweepSettings, index: int) -> None:
    """One worker process: claim a trial, run it, tell its state; until no work is left."""
    import traceback

    import torch
    from optuna import TrialPruned
    from optuna.trial import TrialState

    _die_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides what Ctrl-C stops
    # The parent's terminate(): exit through Python, whose finalizers unregister the
    # semaphores torch made (a plain SIGTERM death leaves the resource tracker warning of leaks).
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    (folder / "logs").mkdir(exist_ok=True)
    with open(folder / "logs" / f"worker-{index}.log", "a") as log:
        os.dup2(log.fileno(), 1)
        os.dup2(log.fileno(), 2)
    torch.set_num_threads(1)
    print(f"worker {index} pid {os.getpid()}", flush=True)
    with _flock(folder / "sweep.lock", fcntl.LOCK_SH):
        study = open_study(folder, name, settings, create=False)
        dists = distributions(settings)
        while True:
            with _flock(folder / "claim.lock", fcntl.LOCK_EX):
                trial = _claim(study, settings, dists)
            if trial is None:
                return
            try:
                value = run_trial(trial, settings, folder)
            except TrialPruned:
                study.tell(trial, state=TrialState.PRUNED)
            except Exception:
                error = traceback.format_exc()
                print(f"trial {trial.number} failed:\n{error}", flush=True)
                trial_dir = folder / "trials" / str(trial.number)
                trial_dir.mkdir(parents=True, exist_ok=True)
                (trial_dir / "error.txt").write_text(error)
                study.tell(trial, state=TrialState.FAIL)
            else:
                study.tell(trial, value)


class _SweepLock:
    """``sweep.lock``: exclusive while the parent sets the study up, then shared with workers."""

    def __init__(self, folder: Path) -> None:
        self.path = folder / "sweep.lock"
        self.fd: int | None = None

    def exclusive(self, wait_s: float = LOCK_WAIT_S) -> None:
        """Take it exclusively, waiting ``wait_s`` for a killed sweep's workers to exit.

        Raises:
            SweepError: another sweep holds it.
        """
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        deadline = time.monotonic() + wait_s
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() > deadline:
                    holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
                    os.close(fd)
                    raise SweepError(
                        f"{self.path.parent} is in use by sweep pid {holder} (wait for it, or "
                        "stop it with Ctrl-C)"
                    ) from None
                time.sleep(0.2)
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode(), 0)
        self.fd = fd

    def share(self) -> None:
        """Downgrade to a shared hold, which the workers join."""
        assert self.fd is not None
        fcntl.flock(self.fd, fcntl.LOCK_SH)

    def release(self) -> None:
        """Let go of it."""
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None


def _stop_workers(procs: list[Any]) -> None:
    """Terminate the workers and wait for them (kill one that lingers)."""
    for p in procs:
        if p.is_alive():
            p.terminate()
    for p in procs:
        p.join(10)
        if p.is_alive():
            p.kill()
            p.join()


def _watch(study: Any, settings: SweepSettings, procs: list[Any], title: str) -> None:
    """The live table, read from the storage every second, until every worker has exited."""
    import multiprocessing.connection

    from rich.live import Live

    from services.runners.sweep_report import console, live_view

    def view() -> Any:
        trials = records(study.get_trials(deepcopy=False))
        return live_view(trials, settings.keys(), settings.total(), title)

    live = Live(view(), console=console(), auto_refresh=False, transient=False)
    try:
        with live:
            while any(p.is_alive() for p in procs):
                alive = [p.sentinel for p in procs if p.is_alive()]
                multiprocessing.connection.wait(alive, timeout=1.0)
                live.update(view(), refresh=True)
            live.update(view(), refresh=True)
    finally:
        if not live.console.is_terminal:  # a terminal's Live ends its last line, a file's not
            live.console.line()


def _finished(trials: list[Any]) -> int:
    """Points with a COMPLETE or PRUNED trial."""
    return len(_points([t for t in trials if t.state.name in ("COMPLETE", "PRUNED")]))


def evaluation_seeds(settings: SweepSettings) -> str:
    """The final evaluation's seeds, as results.md states them."""
    cfg = _config(settings.preset, settings.sets)
    if cfg.env.id == TRACKING_ENV:
        sets = tracking_sets(settings.episodes)
        spans = ", ".join(f"{s.label} {s.seeds[0]}-{s.seeds[-1]}" for s in sets)
        return (
            f"`protocol_sets(episodes={settings.episodes}, base_seed={SWEEP_BASE_SEED})` "
            f"of {TRACKING_ENV}, policy epsilon {EVAL_EPS}: {spans}"
        )
    seeds = ", ".join(str(s) for s in return_seeds(settings.episodes))
    return (
        f"{settings.episodes} episodes of {cfg.env.id} at epsilon {EVAL_EPS}, reset seeds "
        f"`derive_seed({SWEEP_BASE_SEED}, 'sweep-eval', i)`: {seeds}"
    )


def write_results(study: Any, settings: SweepSettings, folder: Path, name: str) -> list[Any]:
    """``results.md`` and ``results.png``; prints the ranked table; returns the trials."""
    from services.runners import sweep_report as report

    trials = study.get_trials(deepcopy=False)
    recs = records(trials)
    rows = report.rank(recs)
    cfg = _config(settings.preset, settings.sets)
    tracking = cfg.env.id == TRACKING_ENV
    metric = "discovery rate" if tracking else "return"
    title = f"Sweep {name}: {settings.preset} preset, {settings.sampler} sampler"
    progress = report.progress_line(recs, settings.total())
    text = report.markdown(
        rows,
        settings.keys(),
        title=title,
        metric=metric,
        command=settings.command,
        eval_seeds=evaluation_seeds(settings),
        progress=progress,
    )
    (folder / "results.md").write_text(text)
    report.plot(recs, settings.keys(), folder / "results.png", metric)
    out = report.console()
    out.print(report.rich_table(rows, settings.keys(), title, metric))
    out.print(report.best_line(rows, metric))
    out.print(f"{progress}; wrote {folder / 'results.md'} and {folder / 'results.png'}")
    return trials


def run_sweep(
    name: str, settings: SweepSettings, folder: Path, *, workers: int, resume: bool
) -> int:
    """Run (or resume) a validated sweep in ``folder``; returns the exit code.

    0: every point finished (COMPLETE or PRUNED); 1: some failed (``--resume`` retries them);
    130: stopped by Ctrl-C.

    Raises:
        SweepError: the folder is in use by another sweep.
    """
    import multiprocessing

    folder.mkdir(parents=True, exist_ok=True)
    lock = _SweepLock(folder)
    procs: list[Any] = []
    study = None
    try:
        lock.exclusive()
        saved = folder / "sweep.toml"
        if not saved.exists() or saved.read_text() != settings.to_toml():
            from services.plumbing.rundir import write_atomic

            write_atomic(saved, settings.to_toml())
        study = open_study(folder, name, settings, create=True)
        if resume:
            repair(study, settings)
        lock.share()
        ctx = multiprocessing.get_context("spawn")
        signal.signal(signal.SIGTERM, signal.default_int_handler)
        for i in range(workers):
            p = ctx.Process(target=_worker, args=(folder, name, settings, i), name=f"sweep-{i}")
            p.start()
            procs.append(p)
        _watch(study, settings, procs, f"sweep {name} ({folder})")
    except KeyboardInterrupt:
        _stop_workers(procs)
        if study is None:
            return 130
        fail_running(study)
        done = _finished(study.get_trials(deepcopy=False))
        typer.echo(
            f"sweep stopped: {done} of {settings.total()} trials finished; continue with "
            f"{_resume_hint(name, folder)}"
        )
        return 130
    finally:
        lock.release()
    for i, p in enumerate(procs):
        if p.exitcode:
            log = folder / "logs" / f"worker-{i}.log"
            typer.echo(f"sweep: worker {i} exited with code {p.exitcode} (see {log})", err=True)
    trials = write_results(study, settings, folder, name)
    failed = settings.total() - _finished(trials)
    if failed:
        typer.echo(
            f"sweep: {failed} trials did not finish (see {folder}/trials/<number>/error.txt); "
            f"{_resume_hint(name, folder)} retries them",
            err=True,
        )
        return 1
    return 0


def _resume_hint(name: str, folder: Path) -> str:
    """The command that continues this sweep."""
    again = f"adfq-train sweep {name} --resume"
    if folder != Path("runs") / "sweeps" / name:
        again += f" --run-dir {shlex.quote(str(folder))}"
    return again


# ---- the command ---------------------------------------------------------------------------


def _fail(message: str) -> typer.Exit:
    typer.echo(f"sweep: {message}", err=True)
    return typer.Exit(2)


def _resume_settings(saved: SweepSettings, given: dict[str, Any]) -> SweepSettings:
    """The saved settings, once the arguments given again agree with them (``--trials`` may
    grow a TPE sweep).

    Raises:
        SweepError: naming the arguments that differ from the saved sweep.
    """
    flags = {"preset": "--preset", "sampler": "--sampler", "seeds": "--seeds"}
    flags |= {"steps": "--steps", "episodes": "--episodes"}
    differ = [f for k, f in flags.items() if given[k] is not None and given[k] != getattr(saved, k)]
    if given["sets"] and given["sets"] != saved.sets:
        differ.append("--set")
    if given["grid_options"] or given["space_file"] is not None:
        again = build_settings(
            **{k: getattr(saved, k) for k in ("preset", "sampler", "sets", "seeds", "steps")},
            grid_options=given["grid_options"],
            space_file=given["space_file"],
            episodes=saved.episodes,
            trials=saved.trials,
        )
        if (again.grid, again.tpe) != (saved.grid, saved.tpe):
            differ.append("--grid/--space")
    if differ:
        raise SweepError(
            f"--resume: {', '.join(differ)} differ from the saved sweep; leave them out (or "
            "start a new sweep under another NAME)"
        )
    trials = given["trials"]
    if trials is None:
        return saved
    if saved.sampler == "grid":
        raise SweepError("--trials: only with --sampler tpe (a grid runs every point)")
    return saved.model_copy(update={"trials": trials})


def command(
    name: Annotated[str, typer.Argument(help="the sweep's name: folder runs/sweeps/NAME, study")],
    preset: Annotated[
        str | None, typer.Option("--preset", help="base config: attn (default), cartpole, ...")
    ] = None,
    space: Annotated[
        Path | None,
        typer.Option(
            "--space", help="search space TOML: a grid table of lists, a tpe table of ranges"
        ),
    ] = None,
    grid: Annotated[
        list[str] | None, typer.Option("--grid", help="a grid dimension: key=v1,v2,...")
    ] = None,
    overrides: Annotated[
        list[str] | None, typer.Option("--set", help="fixed for every trial: section.field=value")
    ] = None,
    seeds: Annotated[
        int | None, typer.Option("--seeds", min=1, help="seeds 0..N-1 per assignment (default 1)")
    ] = None,
    steps: Annotated[
        int | None,
        typer.Option("--steps", min=1, help="env steps per trial (default: the config's)"),
    ] = None,
    trials: Annotated[
        int | None, typer.Option("--trials", min=1, help="tpe: assignments to draw (default 20)")
    ] = None,
    sampler: Annotated[str | None, typer.Option("--sampler", help="grid (default) or tpe")] = None,
    workers: Annotated[int, typer.Option("--workers", min=1, help="worker processes")] = 1,
    episodes: Annotated[
        int | None,
        typer.Option(
            "--episodes", min=1, help="final-evaluation episodes, per set for tracking (default 10)"
        ),
    ] = None,
    resume: Annotated[bool, typer.Option("--resume", help="continue the sweep NAME")] = False,
    run_dir: Annotated[
        Path | None, typer.Option("--run-dir", help="the sweep folder (default runs/sweeps/NAME)")
    ] = None,
) -> None:
    """Sweep a preset's hyperparameters with Optuna: grid or TPE, seeds, median pruning."""
    if not _NAME.fullmatch(name):
        raise _fail(f"NAME {name!r}: use letters, digits, '.', '_' and '-'")
    folder = run_dir if run_dir is not None else Path("runs") / "sweeps" / name
    saved = folder / "sweep.toml"
    exists = saved.exists() or (folder / "study.db").exists()
    given = {
        "preset": preset,
        "sampler": sampler,
        "grid_options": list(grid or []),
        "space_file": space,
        "sets": list(overrides or []),
        "seeds": seeds,
        "steps": steps,
        "episodes": episodes,
        "trials": trials,
    }
    try:
        if resume:
            if not saved.exists():
                raise SweepError(f"--resume: {folder} holds no sweep (no sweep.toml)")
            try:
                settings = SweepSettings.model_validate(tomllib.loads(saved.read_text()))
            except (tomllib.TOMLDecodeError, ValidationError) as err:
                raise SweepError(f"{saved}: does not load ({err})".splitlines()[0]) from err
            settings = _resume_settings(settings, given)
        else:
            if exists:
                raise SweepError(f"{folder} holds a sweep already; add --resume")
            settings = build_settings(
                preset=preset or DEFAULT_PRESET,
                sampler=sampler or "grid",
                grid_options=given["grid_options"],
                space_file=space,
                sets=given["sets"],
                seeds=seeds or 1,
                steps=steps,
                episodes=episodes or DEFAULT_EPISODES,
                trials=trials,
                command=shlex.join(["adfq-train", *sys.argv[1:]]),
            )
        validate(settings)
        code = run_sweep(name, settings, folder, workers=workers, resume=resume)
    except SweepError as err:
        raise _fail(str(err)) from err
    raise typer.Exit(code)
