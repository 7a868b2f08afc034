"""The ``adfq-train sweep`` Typer command: options, resume checks, exit codes."""

from __future__ import annotations

import shlex
import sys
import tomllib
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from pydantic import ValidationError

from services.runners.sweep.space import (
    _NAME,
    DEFAULT_EPISODES,
    DEFAULT_PRESET,
    SweepError,
    SweepSettings,
    build_settings,
    validate,
)
from services.runners.sweep.workers import run_sweep

if TYPE_CHECKING:
    pass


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
