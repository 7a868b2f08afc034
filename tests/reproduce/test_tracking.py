"""`reproduce tracking` smoke runs: real inline training for a few hundred steps, then the
protocol evaluation and the files of the run folder."""

from __future__ import annotations

import json

import pytest

from reproduce.tracking import chapter6_config, chapter7_config, run, thesis_ch7


@pytest.mark.slow
def test_chapter7_quick_run_writes_tables_and_figures(tmp_path):
    out = run(
        quick=True,
        seeds=1,
        total_steps=260,
        run_dir=tmp_path,
        show_progress=False,
        planner_budget=0.05,
    )
    text = (out / "results.md").read_text()
    assert "| ATTN (ADFQ-TS) | navigation/train |" in text and "| planner |" in text
    for name in (
        "tracking.csv",
        "tracking_episodes.csv",
        "fig7_5_in_sight.png",
        "fig7_8_navigation_discovery.png",
        "fig7_10_two_target.png",
    ):
        assert (out / name).stat().st_size > 100
    rec = json.loads((out / "training.json").read_text())
    assert rec[0]["env_steps"] >= 260 and rec[0]["updates"] > 0
    assert (out / "models" / "tracking-ch7-n1-s0" / "weights.safetensors").exists()


def test_configs_follow_the_thesis():
    cfg = chapter7_config(0)
    assert cfg.env.id == "adfq/ATTN-v0" and cfg.net.body == "attn"
    assert cfg.net.hidden == [512, 512, 512] and cfg.algo.gamma == 0.99
    assert cfg.algo.policy == "thompson" and cfg.learner.total_steps == 30_000
    assert thesis_ch7()["discovery/unseen"].startswith("ATTN 96 %, ")  # envs.protocols' figure
    c6 = chapter6_config("DQN", "two-targets", 1, 1000)
    assert c6.algo.kind == "dqn" and c6.net.hidden == [256] * 3
    assert c6.replay.capacity == 1000 and c6.learner.target_update_every == 50
    with pytest.raises(ValueError, match="chapter"):
        run(chapter=5, run_dir="unused")
