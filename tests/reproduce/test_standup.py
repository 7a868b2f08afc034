"""`reproduce standup --quick` end to end (real pybullet, real learners) and the standup preset."""

from __future__ import annotations

import json

import pytest

from adfq.config import load_config, preset
from reproduce.standup import MANUAL, METHODS, compare, run
from services.runners.preflight import problems


@pytest.mark.slow
def test_quick_reproduce_writes_figure_results_and_gif(tmp_path):
    out = run(quick=True, run_dir=tmp_path, progress=False)
    text = (out / "results.md").read_text()
    for method in (*METHODS, MANUAL):
        assert f"| {method} |" in text
    assert "| LS | " in text and "| 2/15 |" in text and "| 7/15 |" in text
    assert "tau = 0.3, gamma = 0.9, c = 0.5, sigma = 0.2" in text
    runs = json.loads((out / "results.json").read_text())
    assert {r["method"] for r in runs} == {*METHODS, MANUAL}
    for r in runs:
        assert len(r["trials"]) == 3
        assert r["method"] == MANUAL or sum(e["steps"] for e in r["episodes"]) == 40
    manual = next(r for r in runs if r["method"] == MANUAL)
    assert all(t["success"] for t in manual["trials"])  # M_F / M_B stand up from every pose
    assert (out / "fig3_6_standup.png").stat().st_size > 10_000
    gif = (out / "standup.gif").read_bytes()
    assert gif[:6] == b"GIF89a" and len(gif) > 10_000


def test_compare_counts_only_trials_both_won():
    a = [{"success": True, "transitions": 5}, {"success": True, "transitions": 8}]
    b = [{"success": True, "transitions": 6}, {"success": False, "transitions": 20}]
    assert compare(a, b) == {"both": 1, "faster": 1, "equal": 0, "slower": 0}


def test_standup_preset_builds_and_passes_preflight(tmp_path):
    cfg = preset("standup")
    assert cfg.env.id == "adfq/StandupPose-v0" and cfg.algo.kind == "adfq"
    assert cfg.algo.policy == "thompson" and cfg.algo.gamma == 0.9
    assert cfg.env.kwargs == {}  # the env's own (120 Hz, 0.5 s settle) timing
    assert problems(cfg, tmp_path) == []
    bad = load_config(None, ["env.kwargs.settle_tim=0.5"], base="standup")
    assert any("settle_tim: not a StandupConfig field" in p for p in problems(bad, tmp_path))
