"""``adfq-train evaluate``: the live evaluator's protocol, offline, on a run folder's checkpoint.

``--checkpoint best`` (``checkpoints/best.safetensors``, the evaluator's best version),
``latest`` (the learner's ``checkpoints/learner.safetensors``) or a path to either kind. The
protocol is the env family's full report (``envs.protocols``; for tracking every chapter-7 set,
10 episodes each, on the reported tables' seeds, not the live evaluator's, which pick the best
version). ``--against planner`` / ``--against random`` (repeatable) play the identical
episodes with the protocol's baselines, one column each (tracking only). The episodes are
played in the run's env (its ``env.kwargs`` under each set's own); ``--env-option KEY=VALUE``
(repeatable) changes one of those options, e.g. a model trained among larger obstacles played
on the usual ones (``obstacle_grow=0``).

Prints a table and writes ``evaluation-<checkpoint>.json`` and ``.md`` into the run folder
(``evaluation-<checkpoint>+<KEY=VALUE,...>`` with env options changed or other episodes than
the reported tables', ``base_seed=N``, so a side evaluation never overwrites the reported one).
Bad input (no run folder, no config, no checkpoint, a baseline the protocol lacks, an env
option that is not KEY=VALUE or that the env refuses) is one line on stderr and exit 2.
Top-level imports stay light so the CLI starts at once.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Annotated, Any

import typer

from services.plumbing.rundir import RunDir

__all__ = ["checkpoint_file", "command", "evaluate_run", "format_table", "load_weights"]

HIDDEN = {"protocol", "headline", "version", "step"}
"""Result fields shown in the header rather than as table rows."""


def _fail(message: str) -> typer.Exit:
    typer.echo(f"evaluate: {message}", err=True)
    return typer.Exit(2)


def checkpoint_file(run_dir: Path, checkpoint: str) -> tuple[Path, str]:
    """(file, label) of ``--checkpoint``."""
    if checkpoint == "best":
        return RunDir(run_dir).best, "best"
    if checkpoint == "latest":
        return RunDir(run_dir).checkpoint, "latest"
    path = Path(checkpoint)
    return path, path.stem


def load_weights(path: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """(network weights, checkpoint metadata) of a learner or best checkpoint (or the previous
    copy beside it when the latest does not load)."""
    import logging

    from safetensors import safe_open
    from safetensors.torch import load_file

    from adfq.policies import network_weights
    from services.plumbing.atomic import load_latest

    def load(p: Path) -> tuple[dict[str, Any], dict[str, Any]]:
        with safe_open(str(p), framework="pt") as f:
            raw = (f.metadata() or {}).get("meta")
        return network_weights(load_file(str(p))), json.loads(raw) if raw else {}

    return load_latest(path, load, logging.getLogger("adfq.evaluate"))[0]


def _cell(results: dict[str, Any], key: str) -> str:
    value = results.get(key)
    if value is None:
        return "-"
    if isinstance(value, float):
        sd = results.get("return_std" if key == "return_mean" else f"{key}_sd")
        text = f"{round(value, 3) + 0.0:.3f}"
        if isinstance(sd, float) and math.isfinite(sd):
            text += f" ± {sd:.3f}"
        return text
    return str(value)


def _rows(columns: dict[str, dict[str, Any]]) -> list[str]:
    keys: list[str] = []
    for results in columns.values():
        keys += [k for k in results if k not in keys and k not in HIDDEN]
    return [k for k in keys if not k.endswith("_sd") and k != "return_std"]


def format_table(columns: dict[str, dict[str, Any]]) -> str:
    """A markdown table: one row per metric (mean ± SD), one column per policy."""
    head = ["metric", *columns]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for key in _rows(columns):
        lines.append("| " + " | ".join([key, *(_cell(r, key) for r in columns.values())]) + " |")
    return "\n".join(lines) + "\n"


def _print_table(title: str, columns: dict[str, dict[str, Any]]) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    table.add_column("metric")
    for name in columns:
        table.add_column(name, justify="right")
    for key in _rows(columns):
        table.add_row(key, *(_cell(r, key) for r in columns.values()))
    Console().print(table)


def evaluate_run(
    run_dir: Path,
    checkpoint: str = "best",
    against: list[str] | None = None,
    episodes: int | None = None,
    planner_budget: float = 0.5,
    base_seed: int | None = None,
    env_options: list[str] | None = None,
) -> dict[str, Any]:
    """Evaluate a run folder's checkpoint with its protocol's full report (and baselines).

    Args:
        run_dir: the run folder (with ``config.toml``).
        checkpoint: ``best``, ``latest`` or a path.
        against: baselines of the protocol (``planner``, ``random``), each a column.
        episodes: episodes per set (default: the protocol's report count, 10 for tracking).
        planner_budget: the planner's seconds per plan.
        base_seed: the tracking sets' seeds (None: ``envs.protocols.REPORT_BASE_SEED``, the
            reported tables' episodes).
        env_options: ``KEY=VALUE`` changes to the run's env options for these episodes.

    Returns:
        The record written to ``evaluation-<checkpoint>.json``.

    Raises:
        typer.Exit: code 2 after one line on stderr for bad input.
    """
    import torch
    from pydantic import ValidationError

    from adfq.config import format_validation_error, load_config
    from envs.protocols import REPORT_BASE_SEED, EvalContext, lookup, run_protocol

    base_seed = REPORT_BASE_SEED if base_seed is None else base_seed

    saved = RunDir(run_dir).config
    if not run_dir.is_dir():
        raise _fail(f"--run-dir: {run_dir} is not a folder")
    if not saved.is_file():
        raise _fail(f"--run-dir: {run_dir} has no config.toml (not a run folder)")
    env_options = list(env_options or [])
    for option in env_options:
        key, sep, _ = option.partition("=")
        if not sep or not key.strip() or "." in key:
            raise _fail(f"--env-option {option!r}: expected KEY=VALUE, e.g. obstacle_grow=0")
    try:
        cfg = load_config(saved, [f"env.kwargs.{option.strip()}" for option in env_options])
    except ValidationError as err:
        raise _fail(f"{saved}: {format_validation_error(err)}") from err
    except ValueError as err:
        raise _fail(f"{saved}: {err}") from err
    protocol = lookup(cfg.env.id)
    against = list(dict.fromkeys(against or []))
    for name in against:
        if name not in protocol.baselines:
            have = ", ".join(protocol.baselines) or "none"
            raise _fail(
                f"--against {name}: the {protocol.name} protocol of {cfg.env.id} has no such "
                f"baseline (it has: {have}; planner and random play tracking runs only)"
            )
    episodes = episodes or protocol.report_episodes
    path, label = checkpoint_file(run_dir, checkpoint)
    changed = ",".join(option.strip() for option in env_options)
    try:
        weights, meta = load_weights(path)
    except FileNotFoundError as err:
        raise _fail(f"--checkpoint {checkpoint}: no checkpoint at {path}") from err
    except Exception as err:  # a damaged or foreign file: say which and why, in one line
        raise _fail(f"--checkpoint {checkpoint}: {path} does not load ({err})") from err

    from services.evaluator.best import BEST_SCHEMA
    from services.evaluator.core import EvaluatorCore

    # A best checkpoint's step is the env step of its evaluation; a learner's is its updates.
    step = meta.get("step") if meta.get("schema") == BEST_SCHEMA else None
    torch.set_num_threads(1)
    try:
        core = EvaluatorCore(cfg)
    except Exception as err:  # the env does not build here (a missing ROM, bad kwargs)
        raise _fail(f"env {cfg.env.id}: does not build ({type(err).__name__}: {err})") from err
    cpu = time.process_time()
    try:
        result = core.evaluate(
            weights, meta.get("version", -1), step, episodes, report=True, base_seed=base_seed
        )
    except RuntimeError as err:
        raise _fail(f"--checkpoint {checkpoint}: weights do not fit the run's network") from err
    cpu_s = time.process_time() - cpu
    columns = {label: result}
    for name in against:
        factory = protocol.baselines[name](planner_budget)
        ctx = EvalContext(cfg, factory, core.make_env, episodes, base_seed=base_seed)
        columns[name] = run_protocol(protocol, ctx, report=True)
    record = {
        "run_dir": str(run_dir),
        "env": cfg.env.id,
        "protocol": protocol.name,
        "headline": result["headline"],
        "checkpoint": str(path),
        "version": meta.get("version"),
        "step": step,
        "episodes": episodes,
        "base_seed": base_seed,
        "env_options": env_options,
        "cpu_s": round(cpu_s, 3),
        "results": columns,
    }
    if "planner" in against:
        record["planner_budget_s"] = planner_budget
    per_set = result.get("protocol_episodes", episodes)
    seeds = (
        f"; {per_set} episodes per set, seeds of protocol_sets(base_seed={base_seed})"
        if protocol.report is not None
        else ""
    )
    title = (
        f"{cfg.name}: {protocol.name} protocol, {label} checkpoint (version "
        f"{meta.get('version', '-')}, env step {step if step is not None else '-'}), headline "
        f"{result['headline']}{seeds}{f'; env options changed: {changed}' if changed else ''}"
    )
    tags = [changed.replace("/", "_")] if changed else []
    if base_seed != REPORT_BASE_SEED:
        tags.append(f"base_seed={base_seed}")
    name = "+".join([label, ",".join(tags)]) if tags else label
    out_json, out_md = RunDir(run_dir).evaluation(name), RunDir(run_dir).evaluation(name, ".md")
    out_json.write_text(json.dumps(record, indent=1))
    out_md.write_text(f"# {title}\n\n{format_table(columns)}")
    _print_table(title, columns)
    typer.echo(f"wrote {out_json} and {out_md}")
    return record


def command(
    run_dir: Annotated[Path, typer.Option("--run-dir", help="the run folder")],
    checkpoint: Annotated[
        str, typer.Option("--checkpoint", help="best, latest or a checkpoint file")
    ] = "best",
    against: Annotated[
        list[str] | None,
        typer.Option(
            "--against", help="also play the episodes with a baseline (planner, random); repeat"
        ),
    ] = None,
    episodes: Annotated[
        int | None,
        typer.Option(
            "--episodes", min=1, help="episodes per set (default: the thesis's 10 for tracking)"
        ),
    ] = None,
    planner_budget: Annotated[
        float, typer.Option("--planner-budget", min=0.001, help="planner seconds per plan")
    ] = 0.5,
    base_seed: Annotated[
        int | None,
        typer.Option(
            "--base-seed",
            min=0,
            help="tracking: episode sets of protocol_sets(base_seed) (default 0, the reported "
            "tables'; the live evaluator selects the best version on base_seed 1)",
        ),
    ] = None,
    env_option: Annotated[
        list[str] | None,
        typer.Option(
            "--env-option",
            help="play in the run's env with this option changed, KEY=VALUE (e.g. "
            "obstacle_grow=0); repeat",
        ),
    ] = None,
) -> None:
    """Run the thesis's protocol on a run's checkpoint; print and save the scores."""
    evaluate_run(run_dir, checkpoint, against, episodes, planner_budget, base_seed, env_option)
