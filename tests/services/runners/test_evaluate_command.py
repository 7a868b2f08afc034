"""`adfq-train evaluate --run-dir`: the live protocol offline on a real run folder (made by the
inline trainer), the planner on the identical tracking episodes, and bad input."""

from __future__ import annotations

import json
import logging
import subprocess

import pytest
from typer.testing import CliRunner

from adfq.config import dump_toml, load_config
from envs.protocols import REPORT_BASE_SEED, SELECTION_BASE_SEED
from services.cli import app
from services.evaluator.best import BestCheckpoint
from services.evaluator.core import EvaluatorCore
from services.learner.core import LearnerCore
from services.plumbing.rundir import RunDir
from services.runners.inline import train
from tests.services.helpers import cli


def _run_folder(run_dir, cfg, weights=None):
    """A run folder as a run leaves it: config.toml and the learner checkpoint."""
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.toml").write_text(dump_toml(cfg))
    probe = EvaluatorCore(cfg)
    learner = LearnerCore(cfg, probe.env.observation_space, probe.num_actions)
    if weights is not None:
        learner.net.load_state_dict(weights)
        learner.step = learner.version = 200
    learner.checkpoint(RunDir(run_dir).checkpoint)
    return learner.state_dict()


@pytest.fixture(scope="module")
def cartpole_run(tmp_path_factory):
    """A few hundred inline CartPole steps; the best is the final weights' evaluation."""
    run_dir = tmp_path_factory.mktemp("runs") / "cartpole"
    cfg = load_config(
        None,
        [
            "name=evalcmd",
            "learner.total_steps=300",
            "learner.learning_starts=250",
            "evaluator.every_steps=100",
            "evaluator.episodes=2",
        ],
        base="cartpole-det",
    )
    history = train(cfg, progress=False)
    weights = _run_folder(run_dir, cfg, history.final_weights)
    result = EvaluatorCore(cfg).evaluate(weights, version=200, step=300)
    assert BestCheckpoint(RunDir(run_dir).best, logging.getLogger("test")).offer(result, weights)
    return run_dir, cfg, weights


def test_evaluate_latest_prints_and_saves_the_live_protocol_numbers(cartpole_run):
    run_dir, cfg, weights = cartpole_run
    done = subprocess.run(
        cli("evaluate", "--run-dir", str(run_dir), "--checkpoint", "latest", "--episodes", "3"),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    assert "return_mean" in done.stdout and "cartpole protocol" in done.stdout
    record = json.loads((run_dir / "evaluation-latest.json").read_text())
    live = EvaluatorCore(cfg).evaluate(weights, version=200, episodes=3)
    offline = record["results"]["latest"]
    for key in ("return_mean", "return_std", "q_mean", "discounted_return_mean", "episodes"):
        assert offline[key] == live[key], key
    assert (record["version"], record["protocol"]) == (200, "cartpole")
    assert "| return_mean |" in (run_dir / "evaluation-latest.md").read_text()


def test_evaluate_best_reads_the_evaluator_best_checkpoint(cartpole_run):
    run_dir, _, _ = cartpole_run
    result = CliRunner().invoke(app, ["evaluate", "--run-dir", str(run_dir)])
    assert result.exit_code == 0, result.output
    record = json.loads((run_dir / "evaluation-best.json").read_text())
    assert (record["version"], record["step"]) == (200, 300)
    saved = json.loads(RunDir(run_dir).best.with_suffix(".json").read_text())
    assert record["results"]["best"]["return_mean"] == saved["score"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--run-dir", "{missing}"], "is not a folder"),
        (["--run-dir", "{empty}"], "has no config.toml"),
        (["--run-dir", "{run}", "--checkpoint", "{missing}/x.safetensors"], "no checkpoint at"),
        (["--run-dir", "{run}", "--checkpoint", "{run}/config.toml"], "does not load"),
        (["--run-dir", "{run}", "--against", "planner"], "tracking runs only"),
        (["--run-dir", "{run}", "--env-option", "noequals"], "expected KEY=VALUE"),
        (["--run-dir", "{run}", "--env-option", "bogus=1"], "does not build"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(cartpole_run, tmp_path, args, message):
    run_dir, _, _ = cartpole_run
    (tmp_path / "empty").mkdir()
    paths = {"missing": tmp_path / "nope", "empty": tmp_path / "empty", "run": run_dir}
    argv = ["evaluate", *(a.format(**paths) for a in args)]
    result = CliRunner().invoke(app, argv)
    assert result.exit_code == 2, result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("evaluate: ") and message in lines[0]


def test_against_planner_and_random_play_the_thesis_sets_on_the_reported_seeds(tmp_path):
    cfg = load_config(None, ["name=evaltrack"], base="attn")
    _run_folder(tmp_path / "attn", cfg)
    argv = ["evaluate", "--run-dir", str(tmp_path / "attn"), "--checkpoint", "latest"]
    argv += ["--episodes", "1", "--against", "planner", "--against", "random"]
    argv += ["--planner-budget", "0.01"]
    result = CliRunner().invoke(app, argv)
    assert result.exit_code == 0, result.output
    record = json.loads((tmp_path / "attn" / "evaluation-latest.json").read_text())
    columns = record["results"]
    assert set(columns) == {"latest", "planner", "random"}
    assert record["protocol"] == "tracking" and record["planner_budget_s"] == 0.01
    assert record["base_seed"] == REPORT_BASE_SEED != SELECTION_BASE_SEED
    # Every chapter-7 single-target set (5 + 5 in-sight, navigation and discovery on both
    # map libraries) and the overall mean, in every column.
    keys = [k for k in columns["latest"] if k.endswith("_J_bar")]
    assert len(keys) == 15 and "navigation/unseen_J_bar" in keys and "in-sight/q=0.02_J_bar" in keys
    assert all(set(keys) <= set(c) for c in columns.values())
    assert {c["protocol_episodes"] for c in columns.values()} == {1}
    text = (tmp_path / "attn" / "evaluation-latest.md").read_text()
    assert "planner" in text and "random" in text
    assert "1 episodes per set, seeds of protocol_sets(base_seed=0)" in text


def test_env_options_change_the_runs_env_for_the_evaluation_and_name_its_files(tmp_path):
    cfg = load_config(None, ["name=evalgrow"], base="attn")
    _run_folder(tmp_path / "attn", cfg)
    argv = ["evaluate", "--run-dir", str(tmp_path / "attn"), "--checkpoint", "latest"]
    argv += ["--episodes", "1", "--env-option", "obstacle_grow=4"]
    result = CliRunner().invoke(app, argv)
    assert result.exit_code == 0, result.output
    record = json.loads((tmp_path / "attn" / "evaluation-latest+obstacle_grow=4.json").read_text())
    assert record["env_options"] == ["obstacle_grow=4"]
    assert (
        "env options changed: obstacle_grow=4"
        in (tmp_path / "attn" / "evaluation-latest+obstacle_grow=4.md").read_text()
    )
    assert not (tmp_path / "attn" / "evaluation-latest.json").exists()
    other = CliRunner().invoke(app, [*argv, "--base-seed", "3"])
    assert other.exit_code == 0, other.output
    name = "evaluation-latest+obstacle_grow=4,base_seed=3.json"
    assert json.loads((tmp_path / "attn" / name).read_text())["base_seed"] == 3
    assert (
        json.loads((tmp_path / "attn" / "evaluation-latest+obstacle_grow=4.json").read_text())[
            "base_seed"
        ]
        == REPORT_BASE_SEED
    )  # the reported evaluation is left as it was
    argv[-1] = "obstacle_grow=9"
    bad = CliRunner().invoke(app, argv)
    assert bad.exit_code == 2 and "obstacle_grow: must be an integer in [0, 5]" in bad.output


def test_the_live_evaluator_selects_on_other_episodes_than_the_reported_tables():
    from envs.protocols import tracking_sets
    from envs.tracking.evaluation import protocol_sets

    live = {seed for s in tracking_sets(0.5, 3.5, 1, 10) for seed in s.seeds}
    reported = {seed for s in protocol_sets(10, REPORT_BASE_SEED) for seed in s.seeds}
    assert len(live) == 50 and not live & reported


def test_render_episode_draws_the_selected_model_and_says_when_there_is_none(tmp_path):
    cfg = load_config(None, ["name=rendertrack", "env.kwargs.episode_len=10"], base="attn")
    run_dir = tmp_path / "attn"
    weights = _run_folder(run_dir, cfg)
    argv = [
        "render-episode",
        "--run-dir",
        str(run_dir),
        "--every",
        "50",
        "--out",
        str(tmp_path / "a"),
    ]
    first = CliRunner().invoke(app, argv)
    assert first.exit_code == 0, first.output
    assert "no best checkpoint yet" in first.output
    result = {"version": 3, "step": 10, "headline": "protocol_J_bar", "protocol_J_bar": 0.5}
    assert BestCheckpoint(RunDir(run_dir).best, logging.getLogger("test")).offer(result, weights)
    argv[-1] = str(tmp_path / "b")
    second = CliRunner().invoke(app, argv)
    assert second.exit_code == 0 and "no best checkpoint" not in second.output, second.output
    assert (tmp_path / "b" / "episode.gif").stat().st_size > 0
    # Drawn in the run's env: its 10-step episodes, not the default 100.
    argv[argv.index("--every") + 1] = "1"
    argv[-1] = str(tmp_path / "c")
    third = CliRunner().invoke(app, argv)
    assert third.exit_code == 0, third.output
    assert len(list((tmp_path / "c").glob("*.png"))) <= 11, third.output
