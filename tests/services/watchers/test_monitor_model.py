"""The run monitor's bookkeeping: series, duplicates, restarts, evaluation metrics, sparklines,
decoded records, the console's lines and the TensorBoard tags."""

from __future__ import annotations

from services.watchers.console import service_cells, status_line
from services.watchers.decode import eval_record, stats_record
from services.watchers.model import RunModel, eval_metrics, eval_tags, sparkline
from services.watchers.plot import trailing_mean

S = 10**9


def _stats(model: RunModel, role: str, sid: str, t: int, **values) -> bool:
    return model.add_stats(role, sid, t * S, values)


def test_stats_become_series_and_repeats_are_dropped():
    model = RunModel("r")
    assert _stats(model, "actor", "0", 1, steps_per_s=10.0, return_mean_100=None, uptime_s=1.0)
    assert _stats(model, "replay", "0", 1, insert_per_s=5.0, sample_per_s=7.0, size=3, inserted=3)
    assert not _stats(model, "actor", "0", 1, steps_per_s=99.0)  # the same message from MCAP
    assert model.series("actor_rate") == {"actor 0": ([1.0], [10.0])}
    assert set(model.series("replay_rate")) == {"inserts/s", "samples/s"}
    assert "returns" not in {p.chart for p in model.points}  # None is no point
    assert [p.seq for p in model.since(1)] == [2, 3, 4]
    assert model.env_steps == 3


def test_a_returning_token_and_a_reset_uptime_are_one_restart():
    model = RunModel("r")
    model.set_alive("actor", "0", True, 0)  # seen at subscribe time: not a restart
    _stats(model, "actor", "0", 1, uptime_s=5.0)
    model.set_alive("actor", "0", False, 2 * S)
    model.set_alive("actor", "0", True, 3 * S)
    _stats(model, "actor", "0", 4, uptime_s=0.5)  # the same restart seen in the stats
    assert model.services["actor/0"].restarts == 1
    _stats(model, "actor", "0", 100, uptime_s=0.2)  # a restart seen only in the stats
    assert model.services["actor/0"].restarts == 2
    model.set_alive("actor", "0", False, 101 * S)
    model.set_alive("actor", "0", True, 102 * S)  # its token: the same restart
    assert model.services["actor/0"].restarts == 2
    model.set_alive("actor", "0", False, 200 * S)
    assert model.services_json(200 * S)[0]["alive"] is False


def test_evaluation_results_chart_their_metrics_over_env_steps():
    model = RunModel("r")
    _stats(model, "replay", "0", 1, inserted=700)
    result = {
        "version": 3,
        "step": 650,
        "learner_step": 40,
        "episodes": 5,
        "eps": 0.05,
        "return_mean": 20.0,
        "return_std": 3.0,
        "headline": "protocol_J_bar",
        "protocol_J_bar": 0.4,
        "protocol_J_bar_sd": 0.1,
        "protocol_episodes": 3,
        "navigation": {"discovery": 0.5},
        "best": True,
    }
    assert model.add_eval(2 * S, result)
    assert not model.add_eval(3 * S, result)  # the same version and step again
    assert model.series("eval/return_mean") == {"return_mean": ([650.0], [20.0])}
    assert model.charts()[0].id == "eval/protocol_J_bar"  # the headline first
    assert {c.id for c in model.charts() if c.id.startswith("eval/")} == {
        "eval/return_mean",
        "eval/protocol_J_bar",
        "eval/navigation/discovery",
    }
    assert model.add_eval(4 * S, {"version": 4, "return_mean": 30.0})  # no step: replay's count
    assert model.series("eval/return_mean")["return_mean"][0] == [650.0, 700.0]


def test_eval_metrics_keep_finite_numbers_only():
    assert eval_metrics({"a": 1, "b": float("nan"), "c": "x", "d": [1], "e": False}) == {"a": 1.0}


def test_sparkline_and_trailing_mean():
    assert sparkline([0.0, 1.0, 2.0, 3.0]) == "\u2581\u2583\u2586\u2588"
    assert sparkline([5.0, 5.0]) == "\u2584\u2584" and sparkline([]) == ""
    assert len(sparkline(list(map(float, range(100))), width=10)) == 10
    assert trailing_mean([1.0, 3.0, 5.0, 7.0], 2) == [1.0, 2.0, 4.0, 6.0]


def test_decoded_records_feed_the_typed_latest_stats_and_the_console():
    model = RunModel("r")
    assert model.take(stats_record("learner", "0", 1 * S, {"step": 7, "version": 4, "loss": 0.5}))
    assert model.take(stats_record("actor", "0", 1 * S, {"version": 1, "steps_per_s": 3.0}))
    assert model.take(stats_record("actor", "1", 1 * S, {"version": "not a number"}))
    assert model.take(eval_record("evaluator", "0", 2 * S, {"version": 4, "return_mean": 9.0}))
    assert model.learner().step == 7 and model.replay().inserted == 0
    assert service_cells(model, "actor/0")[1].startswith("version 1 (3 behind)")
    assert model.services["actor/1"].model is None  # kept as published, not as a model
    assert model.services["actor/1"].values == {"version": "not a number"}
    line = status_line(model, restarts=2)
    assert "learner step 7 version 4 loss 0.5" in line and "return 9 at version 4" in line
    assert line.endswith("restarts 2")


def test_every_series_has_one_tensorboard_tag():
    model = RunModel("r")
    _stats(model, "actor", "3", 1, steps_per_s=5.0)
    _stats(model, "learner", "0", 1, loss=0.1, q_mean=2.0, sigma_mean=0.3, policy_lag=1.5)
    model.add_eval(2 * S, {"version": 1, "step": 10, "return_mean": 1.0})
    assert model.tags[("actor_rate", "actor 3")] == "actor/steps_per_s/3"
    assert model.tags[("beliefs", "mean \u03c3")] == "learner/sigma_mean"
    assert model.tags[("eval/return_mean", "return_mean")] == "eval/return_mean"
    assert {(p.chart, p.series) for p in model.points} == set(model.tags)


def test_sets_on_training_and_unseen_maps_get_readable_eval_tags():
    tags = eval_tags(["insight_J_bar", "navigation_discovery", "navigation_unseen_discovery"])
    assert tags == {
        "insight_J_bar": "eval/insight_J_bar",
        "navigation_discovery": "eval/navigation_discovery/train",
        "navigation_unseen_discovery": "eval/navigation_discovery/unseen",
    }
