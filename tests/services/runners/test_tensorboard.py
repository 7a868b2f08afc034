"""TensorBoard event files: an inline run writes its evaluation and service series, read back
with TensorBoard's own event reader; export refuses a folder it cannot convert."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from adfq.config import load_config
from services.cli import app
from services.plumbing.rundir import RunDir
from services.runners.inline import train

SERIES = {
    "eval/return_mean",
    "learner/loss",
    "learner/q_mean",
    "learner/sigma_mean",
    "learner/updates_per_s",
    "learner/policy_lag",
    "replay/size",
    "replay/insert_per_s",
    "replay/sample_per_s",
    "actor/steps_per_s/0",
    "actor/return_mean_100/0",
}
"""What every run's event files hold: evaluation, learner, replay and actor series."""


def read_scalars(logdir: Path) -> dict[str, list[tuple[int, float]]]:
    """{tag: [(step, value)]} of every scalar in the event files of `logdir`."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(logdir), size_guidance={"scalars": 0})
    events.Reload()
    return {
        tag: [(e.step, e.value) for e in events.Scalars(tag)] for tag in events.Tags()["scalars"]
    }


def test_an_inline_cartpole_run_writes_its_eval_and_learner_series(tmp_path: Path) -> None:
    cfg = load_config(
        None,
        [
            "name=tb-inline",
            "learner.total_steps=300",
            "learner.learning_starts=100",
            "evaluator.every_steps=150",
            "evaluator.episodes=1",
        ],
        base="cartpole",
    )
    logdir = RunDir(tmp_path).tensorboard
    history = train(cfg, progress=False, tensorboard_dir=logdir)
    scalars = read_scalars(logdir)
    assert SERIES <= set(scalars), SERIES - set(scalars)
    evals = [(e["step"], e["return_mean"]) for e in history.evals]
    assert scalars["eval/return_mean"] == [(s, pytest.approx(r)) for s, r in evals]
    logged = [m["loss"] for m in history.train]  # every 100 updates, as the board publishes
    assert [v for _, v in scalars["learner/loss"]][: len(logged)] == pytest.approx(logged)
    steps = [s for s, _ in scalars["replay/size"]]
    assert steps == sorted(steps) and scalars["replay/size"][-1][1] == history.env_steps


def test_export_refuses_a_folder_it_cannot_convert(tmp_path: Path) -> None:
    done = CliRunner().invoke(app, ["record", "export-tensorboard", str(tmp_path)])
    assert done.exit_code == 2 and "no recordings/ folder" in done.stderr
    RunDir(tmp_path).recordings.mkdir()
    done = CliRunner().invoke(app, ["record", "export-tensorboard", str(tmp_path)])
    assert done.exit_code == 2 and "no stats or evaluation results" in done.stderr
