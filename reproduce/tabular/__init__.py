"""`adfq-train reproduce tabular`: the finite-MDP experiments of thesis chapter 4.

Reproduces, for B seeds run as one batch per algorithm:
- Fig 4.5: sum of Q over all state-action pairs while learning the simple MDP
  of Fig 4.3 (2 and 10 actions) from random exploration, with the optimal sum;
- Fig 4.7: RMSE ||Q - Q*|| (means for Bayesian agents) while learning from fixed
  random trajectories (one per seed, shared by all algorithms) in Loop and
  Maze, deterministic and stochastic (T_H = 10 000 / 30 000);
- Fig 4.8: online learning with each algorithm's own behaviour policy, the
  semi-greedy policy (epsilon = 0.05 around argmax mu) evaluated over 10
  episodes every T_H / 100 steps, each bounded by 1.5 x the optimal path length
  or ended at the goal; the plotted value is the mean episode reward;
- Fig 4.9: ADFQ against Fast ADFQ in Maze (RMSE and evaluation).

Q* comes from exact policy iteration on the same `TabularModel` that generates the
transitions. The run folder receives one PNG per figure (mean +- std bands over seeds),
`curves.npz` with every curve, and `results.md`: the final RMSE and steps-to-optimal table
and a summary of the thesis's claims as measured. Every random number comes from per-seed
streams, so a run is reproducible and a seed's numbers do not depend on how many seeds run
beside it.

Hyperparameters are the fields of `TabularSettings` (`--set field=value`) and default to the
author's tabular code (coco66/ADFQ `classic_adfq`, see docs/reproducing.md, "The author's
settings"): initial means of ADFQ, Q-learning and Double Q from the first nonzero reward of
random exploration in online learning (r / (1 - gamma) in Loop, r in Maze, 0 at terminal
states) and 0.001 on the fixed trajectories of Fig 4.7 (the author's script for that
experiment passes 0.001); ADFQ variance 100, floor 1e-5; in the stochastic domains only, TD
noise 0.001 / (1 + visits) and the per-(s, a) replay (200 stored, batches of 20 averaged);
epsilon 0.1; Q-learning alpha0 0.5 with n0 = 0.01 T_H / (alpha0 - 0.01). Fig 4.5 keeps
initial values 0 (it plots the sum of Q from the start).

The package: `settings` (what a run runs), `run` (learning the curves), `figures` and
`report`; the loops themselves are `adfq.tabular.loops`. `command`, here, is the CLI face:
`--quick`, `--seeds`, `--run-dir` and `--set field=value` for every setting. Importing the
package stays light (no torch, numpy or matplotlib), as `adfq-train --help` imports every
command.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer

from reproduce.tabular.run import run
from reproduce.tabular.settings import (
    FIG45_ALGOS,
    FIG47_ALGOS,
    FIG48_ALGOS,
    FIG49_ALGOS,
    QUICK_SIZES,
    TabularSettings,
    resolve_settings,
)

__all__ = [
    "command",
    "run",
    "TabularSettings",
    "FIG45_ALGOS",
    "FIG47_ALGOS",
    "FIG48_ALGOS",
    "FIG49_ALGOS",
    "parse_assignments",
]


def parse_assignments(items: list[str]) -> dict[str, Any]:
    """`["field=value", ...]` as a dict: numbers, true / false and none (or null) are read as
    such, anything else stays text for the model to convert or refuse.

    Raises:
        ValueError: an item without "=" or without a field name.
    """
    out: dict[str, Any] = {}
    for item in items:
        name, sep, text = item.partition("=")
        if not sep or not name.strip():
            raise ValueError(f"--set {item!r}: expected FIELD=VALUE, e.g. maze_steps=60000")
        text = text.strip()
        try:
            value = None if text.lower() == "none" else json.loads(text)
        except ValueError:
            value = text
        out[name.strip()] = value
    return out


def fields_help() -> str:
    """One line per field: its name, its default (and quick size) and what it is."""
    lines = []
    for name, field in TabularSettings.model_fields.items():
        quick = f" (quick {QUICK_SIZES[name]})" if name in QUICK_SIZES else ""
        default = "none" if field.default is None else str(field.default).lower()
        lines.append(f"{name} = {default}{quick}: {field.description}")
    return "\n".join(lines)


def command(
    quick: Annotated[
        bool, typer.Option("--quick", help="Small sizes: a first look in well under a minute.")
    ] = False,
    seeds: Annotated[
        int | None, typer.Option("--seeds", min=1, help="Number of trials (default 10; 2 quick).")
    ] = None,
    run_dir: Annotated[
        Path | None, typer.Option("--run-dir", help="Output folder (default runs/tabular-<time>).")
    ] = None,
    assignments: Annotated[
        list[str] | None,
        typer.Option(
            "--set", metavar="FIELD=VALUE", help="Set one setting (repeatable); fields above."
        ),
    ] = None,
) -> None:
    """Reproduce the chapter-4 tabular figures (4.5, 4.7, 4.8, 4.9) and results.md."""
    from pydantic import ValidationError

    from adfq.config import format_validation_error

    try:
        settings = resolve_settings(quick, seeds, parse_assignments(assignments or []))
    except ValidationError as err:
        typer.echo(format_validation_error(err), err=True)
        raise typer.Exit(2) from err
    except ValueError as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(2) from err
    out = run(run_dir=run_dir, settings=settings)
    typer.echo(f"results: {out / 'results.md'}")


_SET_HELP = (
    'Every setting is a field of TabularSettings, set with --set FIELD=VALUE (repeatable; "none" '
    "for no value), e.g. --set maze_steps=60000 --set offline_init_mean=none. These replace the "
    "one option per setting of earlier versions: --maze-steps N is now --set maze_steps=N, and "
    "--offline-rule is --set offline_init_mean=none. The fields and their defaults:"
)
command.__doc__ = f"{command.__doc__}\n\n{_SET_HELP}\n\n{fields_help()}\n"
