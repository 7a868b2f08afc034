"""Run configuration: overrides, bounds, readable errors, TOML round trip, presets."""

from __future__ import annotations

import tomllib

import pytest
from pydantic import ValidationError

from adfq.config import (
    PRESETS,
    RunConfig,
    derive_seed,
    dump_toml,
    format_validation_error,
    load_config,
    preset,
)


def test_overrides_parse_toml_literals_and_fall_back_to_strings():
    cfg = load_config(
        None,
        [
            "learner.lr=1e-4",
            "net.hidden=[128, 128]",
            "replay.prioritized=true",
            "env.id=adfq/CartPole-v0",
        ],
    )
    assert cfg.learner.lr == 1e-4
    assert cfg.net.hidden == [128, 128]
    assert cfg.replay.prioritized is True
    assert cfg.env.id == "adfq/CartPole-v0"


def test_error_lines_name_field_bound_and_value():
    with pytest.raises(ValidationError) as info:
        load_config(None, ["learner.lr=-1", "algo.kind=sarsa", "net.hidden=[0]", "learner.bogus=1"])
    text = format_validation_error(info.value)
    assert "learner.lr: must be > 0 (got -1)" in text.splitlines()
    assert "algo.kind: must be one of" in text
    assert "net.hidden.0: must be >= 1 (got 0)" in text
    assert "learner.bogus: unknown field" in text


def test_cross_field_rules():
    with pytest.raises(ValidationError, match="thompson"):
        load_config(None, ["algo.kind=dqn", "algo.policy=thompson"])
    with pytest.raises(ValidationError, match="double_estimator is ADFQ's"):
        load_config(None, ["algo.kind=dqn", "algo.double_estimator=true"])
    with pytest.raises(ValueError, match="KEY=VALUE"):
        load_config(None, ["learner.lr"])


def test_toml_round_trip(tmp_path):
    cfg = load_config(None, ["seed=7", "replay.capacity=123"], base="cartpole")
    path = tmp_path / "run.toml"
    path.write_text(dump_toml(cfg))
    assert load_config(path) == cfg
    assert load_config(path, ["seed=8"]).seed == 8


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_presets_validate(name):
    assert isinstance(preset(name), RunConfig)


def test_cartpole_preset_is_the_thesis_setup():
    cfg = preset("cartpole")
    assert cfg.env.id == "adfq/StochasticCartPole-v0"
    assert (cfg.learner.lr, cfg.learner.batch_size, cfg.replay.capacity) == (1e-3, 32, 50_000)
    assert (cfg.learner.learning_starts, cfg.learner.target_update_every) == (1000, 500)
    assert (cfg.algo.sigma0, cfg.net.hidden, cfg.algo.eps_end) == (30.0, [64], 0.02)
    assert (cfg.algo.mu0, cfg.algo.var_floor) == (1.0, 1e-5)  # the author's run_mlp.py
    assert (cfg.evaluator.every_steps, cfg.evaluator.eps) == (2000, 0.05)
    with pytest.raises(ValueError, match="unknown preset"):
        preset("nope")


def test_attn_preset_is_the_authors_tracking_setup():
    cfg = preset("attn")
    assert (cfg.env.id, cfg.algo.policy, cfg.algo.gamma) == ("adfq/ATTN-v0", "thompson", 0.99)
    assert (cfg.learner.train_freq, cfg.learner.total_steps) == (1, 30_000)
    assert (cfg.replay.prioritized, cfg.replay.alpha, cfg.replay.capacity) == (True, 0.6, 5000)
    assert (cfg.learner.learning_starts, cfg.learner.target_update_every) == (500, 500)
    assert (cfg.learner.batch_size, cfg.learner.lr) == (32, 1e-3)
    assert (cfg.algo.mu0, cfg.algo.sigma0, cfg.algo.noise_var) == (1.0, 10.0, 1.0)
    assert cfg.algo.var_floor == 0.1  # measured: the author's 1e-10 lets sigma collapse


def test_replay_schedule_follows_the_learner():
    """Distributed default: min_size = learning_starts, spi = batch / train_freq."""
    cfg = load_config(None, ["learner.train_freq=4", "learner.batch_size=64"], base="cartpole")
    schedule = cfg.replay_schedule()
    assert (schedule.min_size, schedule.samples_per_insert) == (1000, 16.0)
    in_flight = cfg.actor.transitions_per_message * cfg.actor.max_in_flight
    assert schedule.error_window == 16.0 * in_flight * cfg.actor.num_actors
    ratio = ["learner.train_freq=4", "learner.batch_size=64", "learner.updates_per_step=2"]
    assert load_config(None, ratio).replay_schedule().samples_per_insert == 32.0
    warm = load_config(None, ["learner.learning_starts=0"], base="cartpole").replay_schedule()
    assert warm.min_size == 32  # never sample before one batch is in
    explicit = load_config(
        None, ["replay.samples_per_insert=0", "replay.min_size=7", "replay.error_window=99"]
    ).replay_schedule()
    assert (explicit.samples_per_insert, explicit.min_size, explicit.error_window) == (0, 7, 99)


def test_derive_seed_separates_streams():
    seeds = {derive_seed(0, "env", a, i) for a in range(4) for i in range(4)}
    assert len(seeds) == 16
    assert derive_seed(1, "env", 0, 0) != derive_seed(0, "env", 0, 0)
    assert derive_seed(3, "x") == derive_seed(3, "x")


def test_config_show_prints_what_launch_runs():
    """`config show` defaults to launch's preset and actors and folds in --steps / --env."""
    from typer.testing import CliRunner

    from services.cli import app

    runner = CliRunner()
    shown = runner.invoke(app, ["config", "show"])
    assert shown.exit_code == 0, shown.output
    resolved = load_config(None, ["actor.num_actors=2"], base="attn")
    assert dump_toml(resolved) in shown.output
    # The preset's file comes first, provenance comments included, as TOML comments, so the
    # whole output still loads as the resolved config.
    assert "# preset attn (presets/attn.toml):" in shown.output
    assert "# | # One deviation, measured: a variance floor of 0.1" in shown.output
    assert RunConfig.model_validate(tomllib.loads(shown.output.split("# replay schedule")[0]))
    assert tomllib.loads(shown.output.split("# replay schedule")[0]) == resolved.model_dump(
        mode="json", exclude_none=True
    )
    assert "min_size = 500, samples_per_insert = 32, error_window = 6400" in shown.output
    cartpole = runner.invoke(
        app, ["config", "show", "--preset", "cartpole", "--steps", "1234", "--actors", "3"]
    )
    assert cartpole.exit_code == 0, cartpole.output
    cfg = load_config(None, ["learner.total_steps=1234", "actor.num_actors=3"], base="cartpole")
    assert dump_toml(cfg) in cartpole.output and "# preset cartpole" in cartpole.output
    bad = runner.invoke(app, ["config", "show", "--set", "learner.lr=-1"])
    assert bad.exit_code == 2 and "learner.lr: must be > 0 (got -1)" in bad.output


def test_presets_are_files_with_their_provenance():
    from adfq.config import PRESET_DIR, preset_text

    assert sorted(p.stem for p in PRESET_DIR.glob("*.toml")) == sorted(PRESETS)
    for name in PRESETS:
        text = preset_text(name)
        assert text.lstrip().startswith("#"), f"{name}: no provenance comment"
        assert tomllib.loads(text) == PRESETS[name]
    with pytest.raises(ValueError, match="unknown preset"):
        preset_text("nope")


def test_a_warm_start_teacher_must_play_the_runs_env():
    assert load_config(None, ["warm_start.teacher=guided"], base="attn").warm_start.episodes == 300
    with pytest.raises(ValidationError) as info:
        load_config(None, ["warm_start.teacher=guided"], base="cartpole")
    assert "warm_start.teacher: 'guided' plays adfq/ATTN-v0, not" in format_validation_error(
        info.value
    )
    with pytest.raises(ValidationError, match="warm_start.teacher"):
        load_config(None, ["warm_start.teacher=sweep"], base="attn")


def test_n_step_is_one_by_default_and_refuses_one_step_teacher_episodes():
    assert load_config(None, [], base="attn").algo.n_step == 1
    assert load_config(None, ["algo.n_step=3"], base="attn").algo.n_step == 3
    with pytest.raises(ValidationError, match="algo.n_step"):
        load_config(None, ["algo.n_step=0"], base="attn")
    with pytest.raises(ValidationError) as info:
        load_config(None, ["warm_start.teacher=guided", "algo.n_step=3"], base="attn")
    assert "set algo.n_step = 1 (got 3)" in format_validation_error(info.value)
