"""`reproduce tabular`: the quick run writes its plots and tables; helpers and CLI behave."""

from __future__ import annotations

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from adfq.tabular.loops import (
    SeedStreams,
    evaluate_semi_greedy,
    make_agent,
    make_domain,
    steps_to_optimal,
)
from envs.classic.loop import loop_model
from reproduce.tabular import (
    FIG45_ALGOS,
    FIG47_ALGOS,
    FIG48_ALGOS,
    FIG49_ALGOS,
    TabularSettings,
    command,
    parse_assignments,
    run,
)


def test_quick_run_writes_plots_and_results(tmp_path) -> None:
    out = run(quick=True, seeds=2, run_dir=tmp_path / "tab", show_progress=False)
    assert out == tmp_path / "tab"
    for name in ("fig4_5_simple_mdp", "fig4_7_rmse", "fig4_8_eval", "fig4_9_fast_adfq"):
        png = (out / f"{name}.png").read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    text = (out / "results.md").read_text()
    for algo in set(FIG45_ALGOS + FIG47_ALGOS + FIG48_ALGOS + FIG49_ALGOS) | {"Fast ADFQ"}:
        assert f"| {algo} |" in text, algo
    assert "## Summary" in text
    assert text.count("Claim '") == 3 and "nan" not in text.lower()
    curves = np.load(out / "curves.npz")
    rmse = curves["fig47/loop-det/ADFQ/rmse"]
    assert rmse.shape[1] == 2 and np.isfinite(rmse).all() and rmse[-1].mean() < rmse[0].mean()
    assert curves["fig48/maze-det/KTD-Q-active/eval_return"].shape[1] == 2


def test_steps_to_optimal_needs_optimality_to_last() -> None:
    steps = np.array([0, 10, 20, 30])
    optimal = np.array(
        [[False, True, True], [True, False, True], [True, True, True], [True, False, True]]
    )
    first = steps_to_optimal(steps, optimal)
    assert first[0] == 10 and np.isnan(first[1]) and first[2] == 0


def test_settings_validate() -> None:
    assert (
        TabularSettings.full().maze_steps == 30_000 and TabularSettings.full().loop_steps == 10_000
    )
    with pytest.raises(ValueError, match="loop_steps"):
        TabularSettings(seeds=1, loop_steps=5, maze_steps=100, simple_steps=1, eval_points=10,
                        eval_episodes=1, ktd_maze_steps=1)  # fmt: skip
    with pytest.raises(ValueError, match="seeds"):
        run(quick=True, seeds=0)


def test_cli_options() -> None:
    app = typer.Typer()
    app.command()(command)
    runner = CliRunner()
    shown = runner.invoke(app, ["--help"])
    assert shown.exit_code == 0
    for option in ("--quick", "--seeds", "--run-dir", "--set"):
        assert option in shown.output, option
    for field in TabularSettings.model_fields:  # the help lists every field --set takes
        assert field in shown.output, field
    assert runner.invoke(app, ["--seeds", "0"]).exit_code == 2
    bad = runner.invoke(app, ["--quick", "--set", "var_floor=0"])
    assert bad.exit_code == 2 and "var_floor: must be > 0" in bad.output
    unknown = runner.invoke(app, ["--quick", "--set", "maze_step=10"])
    assert unknown.exit_code == 2 and "maze_step: unknown field" in unknown.output
    assert runner.invoke(app, ["--quick", "--set", "maze_steps"]).exit_code == 2


def test_hyperparameters_default_to_the_author_settings_and_validate() -> None:
    full = TabularSettings.full()
    assert (full.var_floor, full.td_noise, full.replay_size, full.replay_batch) == (
        1e-5, 0.001, 200, 20,
    )  # fmt: skip
    assert (full.epsilon, full.eval_epsilon, full.eval_episodes, full.init_mean) == (
        0.1, 0.05, 10, None,
    )  # fmt: skip
    assert full.n0(10_000) == 204 and full.n0(30_000) == 612
    assert TabularSettings.full(q_n0=7.0).n0(10_000) == 7.0
    for bad in ({"var_floor": 0.0}, {"eval_epsilon": 1.5}, {"replay_size": -1}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            TabularSettings.quick(**bad)
    # --set values arrive as text; the model converts and checks them.
    sets = parse_assignments(["maze_steps=600", "noise_decay=false", "init_mean=none"])
    parsed = TabularSettings.quick(**sets)
    assert (parsed.maze_steps, parsed.noise_decay, parsed.init_mean) == (600, False, None)


def test_noise_and_replay_only_in_stochastic_domains() -> None:
    settings = TabularSettings.full()
    model = loop_model(True)
    stoch = make_agent("ADFQ-TS", 2, model, **settings.agent_options(10_000, stochastic=True))
    det = make_agent("ADFQ-TS", 2, model, **settings.agent_options(10_000, stochastic=False))
    assert (stoch.noise_var, stoch.replay_size, stoch.var_floor) == (0.001, 200, 1e-5)
    assert (det.noise_var, det.replay_size) == (0.0, 0)
    ql = make_agent("Q-learning-eps", 2, model, **settings.agent_options(10_000, False))
    assert (ql.alpha0, ql.n0, ql.epsilon) == (0.5, 204.0, 0.1)


def test_semi_greedy_evaluation_is_bounded() -> None:
    model = loop_model(False)
    dom = make_domain("loop-det", "Loop", model, model, 100)
    assert dom.bound == 8 and dom.optimal_return == 2.0  # optimal loop: 5 steps
    q = np.repeat(dom.q_star[None], 2, 0)
    streams = SeedStreams([0, 1], 4, 10 * (model.num_actions + 2))
    np.testing.assert_array_equal(evaluate_semi_greedy(q, dom, streams, 10, 0.0), [2.0, 2.0])
    # A policy that stays in the a-loop earns 1 per 5 steps: one reward within the bound.
    q_bad = np.zeros_like(q)
    q_bad[:, 0, 0] = 1.0
    np.testing.assert_array_equal(evaluate_semi_greedy(q_bad, dom, streams, 10, 0.0), [1.0, 1.0])
    semi = evaluate_semi_greedy(q, dom, streams, 10, 0.05)
    assert ((semi <= 2.0) & (semi >= 0.0)).all()
