"""The soak bench's short version: a real launch for two minutes, bounded memory, no loss."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

SOAK = Path(__file__).resolve().parents[2] / "bench" / "soak.py"


def test_two_minute_soak_has_bounded_memory_and_no_uncounted_loss(tmp_path):
    out = tmp_path / "soak"
    argv = [sys.executable, str(SOAK), "--minutes", "2", "--preset", "cartpole"]
    argv += ["--capacity", "1000", "--interval", "2", "--out", str(out)]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=420)
    verdict = json.loads((out / "soak.json").read_text())
    print(done.stdout[-1500:])
    assert done.returncode == 0, (verdict, done.stdout[-2000:], done.stderr[-2000:])
    assert verdict["ok"] and verdict["launch_exit"] == 0
    assert set(verdict["rss"]) >= {"replay/0", "learner/0", "actor/0", "actor/1", "evaluator/0"}
    assert verdict["replay_full_at_s"] is not None, "replay never filled: growth not tested"
    assert verdict["inserted"] > 1000 and verdict["gaps"] == 0
    assert (out / "soak.png").stat().st_size > 0 and (out / "soak.csv").exists()
