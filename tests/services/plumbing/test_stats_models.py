"""The typed stats of each role: what a publisher sends parses back the same, and every reader
(launcher table, `status`, the monitor's series) reads fields the models declare."""

from __future__ import annotations

import pytest

from adfq.config import load_config
from services.actor.core import ActorCore
from services.plumbing.stats import (
    STATS_MODELS,
    ActorStats,
    LearnerStats,
    ReplayStats,
    parse_stats,
    publish_values,
)
from services.watchers.console import cells
from services.watchers.model import SHOWN, STAT_SERIES, RunModel


def test_an_actors_real_stats_round_trip_unchanged():
    cfg = load_config(None, ["env.id=adfq/StochasticCartPole-v0", "name=unit"])
    core = ActorCore(cfg, 3, incarnation=7)
    core.set_weights(core.net.state_dict(), 0)
    for _ in range(5):
        core.step_envs()
    stats = ActorStats(**core.stats(), swaps=1, in_flight=2)
    sent = publish_values(stats)
    assert set(sent) == set(core.stats()) | {"swaps", "in_flight"}, "only what was set goes out"
    back = parse_stats("actor", sent)
    assert back == stats and back.actor_id == 3 and back.env_steps == core.env_steps


def test_newer_fields_are_kept_and_an_incompatible_message_is_not_a_model():
    newer = parse_stats("replay", {"inserted": 5, "shiny_new_counter": 9})
    assert isinstance(newer, ReplayStats) and newer.inserted == 5
    assert newer.model_extra == {"shiny_new_counter": 9}
    assert publish_values(newer) == {"inserted": 5, "shiny_new_counter": 9}
    assert parse_stats("learner", {"step": "not a number"}) is None
    assert ReplayStats().inserted == 0 and LearnerStats().loss is None


@pytest.mark.parametrize(
    "table", [STAT_SERIES, tuple((r, k) for r, ks in SHOWN.items() for k in ks)]
)
def test_every_key_a_view_reads_is_a_field_of_its_roles_model(table):
    for role, key, *_ in table:
        assert key in STATS_MODELS[role].model_fields, f"{role}.{key}"


def test_rows_and_monitor_series_come_from_the_models():
    actor = parse_stats("actor", {"steps_per_s": 12.5, "version": 3, "in_flight": 1})
    assert cells(actor, learner_version=5) == (
        "12.5 steps/s",
        "version 3 (2 behind)  return(100) -  in flight 1  waited - s",
    )
    tracking = parse_stats("actor", {"version": 3, "found_mean_100": 0.25})
    assert "return(100) -  found(100) 0.25  in flight" in cells(tracking, 3)[1]
    model = RunModel("r", 100)
    assert model.add_stats("replay", "0", 1_000, {"inserted": 40, "insert_per_s": 8.0})
    assert model.env_steps == 40 and model.series("replay_rate")["inserts/s"][1] == [8.0]
