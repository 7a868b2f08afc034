"""Evaluation: J_bar limits, resilience, protocol sets, end-to-end tables and plots."""

from __future__ import annotations

import math

import numpy as np
import pytest

from envs.tracking.envs import TargetTrackingV1Env
from envs.tracking.evaluation import (
    evaluate,
    j_bounds,
    markdown_table,
    normalized_j,
    protocol_sets,
    resilience,
    run_episode,
    summarize,
    write_results,
)
from envs.tracking.planner import RandomPolicy
from envs.tracking.targets import noise_cov


def test_j_bar_is_one_in_the_observed_limit():
    w_logdet = np.linalg.slogdet(noise_cov(0.5))[1]
    assert normalized_j(np.full(100, w_logdet), 0.5) == pytest.approx(1.0)
    j_min, j_max = j_bounds(0.5)
    assert j_min < j_max


class _Spin:
    def act(self, obs):
        return 11  # v = 0: turn in place


def test_j_bar_is_zero_without_observation():
    # The target starts 15-20 m from its belief, itself 15-20 m away: never seen while spinning.
    env = TargetTrackingV1Env(
        map_name="empty", a2b=(15, 20), b2t=(15, 20), q_b=0.5, freeze_until_seen=True
    )
    res = run_episode(env, _Spin(), seed=0, q_belief=0.5)
    assert not res.observed.any()
    assert res.metrics["J_bar"] == pytest.approx(0.0, abs=1e-9)
    assert res.metrics["discovered"] == 0.0 and math.isnan(res.metrics["eta"])


def test_resilience():
    obs = np.array([1, 1, 0, 0, 1, 0, 1, 1, 0], dtype=bool)  # 3 losses, 2 re-discoveries
    assert resilience(obs) == pytest.approx(2 / 3)
    assert resilience(np.array([0, 0, 1, 1], dtype=bool)) != resilience(obs)  # NaN: no loss
    assert math.isnan(resilience(np.array([0, 0, 1, 1], dtype=bool)))


def test_protocol_sets_match_the_spec():
    sets = protocol_sets()
    labels = [s.label for s in sets]
    assert len(sets) == 5 + 5 + 4 + 3 and len(set(labels)) == len(labels)
    assert all(len(s.seeds) == 10 and s.env_kwargs["q_b"] == 0.5 for s in sets)
    assert all(s.env_kwargs["freeze_until_seen"] for s in sets)
    nav = next(s for s in sets if s.label == "navigation/unseen").env_kwargs
    assert nav["a2b"] == (15.0, 20.0) and nav["blocked"] is True and nav["map_name"] == "unseen"
    disc = next(s for s in sets if s.label == "discovery/train").env_kwargs
    # Discovery keeps unconstrained placement (no draw of the training-time occlusion flag).
    assert disc["b2t"] == (15.0, 20.0) and disc["p_blocked"] is None and "blocked" not in disc
    two = [s for s in sets if s.protocol == "two-target"]
    assert [s.value for s in two] == [0.002, 0.02, 0.2]
    assert all(s.env_kwargs["num_targets"] == 2 and s.env_kwargs["v_max"] == 1.0 for s in two)
    assert protocol_sets()[3].seeds == sets[3].seeds  # identical across calls (methods)
    with pytest.raises(ValueError, match="protocols"):
        protocol_sets(protocols=["flying"])


def test_evaluate_end_to_end(tmp_path):
    sets = protocol_sets(episodes=2, protocols=["in-sight", "discovery", "two-target"])
    sets = [s for s in sets if s.value in (None, 0.2, 3.0, 0.02)]
    for s in sets:
        s.env_kwargs["episode_len"] = 20
    rows = evaluate(
        {"random": RandomPolicy(0), "spin": _Spin()},
        sets,
        env_id="adfq/TargetTracking-v1",
        progress=False,
    )
    assert len(rows) == 2 * 2 * len(sets)
    again = evaluate(
        {"random": RandomPolicy(0)}, sets[:1], "adfq/TargetTracking-v1", progress=False
    )
    assert [r["J_bar"] for r in again] == [r["J_bar"] for r in rows[:2]]
    summary = summarize(rows)
    assert {r["method"] for r in summary} == {"random", "spin"}
    two = [r for r in summary if r["protocol"] == "two-target"]
    assert two and all(r["target_distance"] > 0 for r in two)
    assert "| random |" in markdown_table(summary)
    paths = write_results(rows, tmp_path)
    for key in ("episodes_csv", "summary_csv", "table", "fig7_5", "fig7_8", "fig7_10"):
        assert paths[key].exists() and paths[key].stat().st_size > 100


class _Recorder:
    """Stands still and records the options of every env it is reset in."""

    def __init__(self) -> None:
        self.seen: list[tuple[tuple, bool]] = []

    def reset(self, env) -> None:
        inner = env.unwrapped
        self.seen.append((tuple(map(tuple, inner.patch_centres)), inner.freeze_until_seen))

    def act(self, obs) -> int:
        return 0


def test_the_runs_env_options_reach_every_set_under_the_sets_own():
    """A model trained on another observation is played on it: base_kwargs sit under the set."""
    from envs.tracking.visitmap import patch_centres

    sets = [s for s in protocol_sets(episodes=1) if s.label == "navigation/train"]
    sets[0].env_kwargs["episode_len"] = 5
    recorder = _Recorder()
    base = {"side_patch_ahead": 5.0, "freeze_until_seen": False}
    evaluate({"r": recorder}, sets, progress=False, base_kwargs=base)
    evaluate({"r": recorder}, sets, progress=False)
    ahead = tuple(map(tuple, patch_centres(5.0)))
    assert ahead != tuple(map(tuple, patch_centres(0.0)))
    assert recorder.seen == [(ahead, True), (tuple(map(tuple, patch_centres(0.0))), True)]
