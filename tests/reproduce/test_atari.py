"""Atari through ale-py: the DQN preprocessing pipeline and a few hundred training steps."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from envs.atari import ale_available

pytestmark = pytest.mark.skipif(
    not ale_available(), reason="ale-py is not installed (optional dependency: pip install ale-py)"
)


def test_breakout_pipeline():
    from envs.atari import make_atari

    env = make_atari("Breakout", seed=0, max_episode_steps=200)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (4, 84, 84) and obs.dtype == np.uint8
    rewards = set()
    for _ in range(200):
        obs, r, terminated, truncated, _ = env.step(env.action_space.sample())
        rewards.add(r)
        if terminated or truncated:
            break
    assert rewards <= {-1.0, 0.0, 1.0}


@pytest.mark.slow
def test_reproduce_atari_quick(tmp_path):
    from reproduce.atari import run

    out = run(quick=True, run_dir=tmp_path, algos=["adfq-ts", "dqn"], progress=False)
    assert (out / "results.md").exists() and (out / "fig5_5_Breakout.png").exists()
    runs = json.loads((out / "results.json").read_text())
    assert [r["algo"] for r in runs] == ["adfq-ts", "dqn"]
    for r in runs:
        # 400 steps, learning from step 100, one update every 4 steps.
        assert r["updates"] == 75
        assert r["evals"] and all(math.isfinite(e["q_mean"]) for e in r["evals"])
