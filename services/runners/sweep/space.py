"""The sweep's settings and search space: ``--grid`` / ``--space`` parsing, the saved
``sweep.toml`` model, and validation of every key and value before anything runs."""

from __future__ import annotations

import itertools
import json
import math
import re
import tomllib
from pathlib import Path
from typing import Any, Literal

import tomli_w
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from adfq.config import (
    RunConfig,
    dotted_fields,
    format_validation_error,
    load_config,
    parse_value,
)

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
        parsed = [parse_value(item) for item in items]
    if not parsed:
        raise SweepError(f"--grid {text!r}: {example}")
    return key, parsed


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
    grid = dotted_fields(data.get("grid", {}))
    for key, values in grid.items():
        if not isinstance(values, list) or not values:
            raise SweepError(f"{where}: [grid] {key}: give a non-empty list of values")
    tpe: dict[str, TpeParam] = {}
    specs = dotted_fields(data.get("tpe", {}), lambda t: bool(set(t) & _RANGE_KEYS))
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
