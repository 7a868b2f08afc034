"""RunDir: the run folder's layout, config.toml written once and atomically, owner-only secrets."""

from __future__ import annotations

import os
import stat

import pytest

from adfq.config import dump_toml, load_config
from services.plumbing.rundir import ConfigMismatch, RunDir


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def test_layout_names_every_file_of_a_run_folder(tmp_path):
    run = RunDir(tmp_path / "r")
    root = tmp_path / "r"
    assert run.config == root / "config.toml"
    assert run.checkpoint == root / "checkpoints" / "learner.safetensors"
    assert run.best == root / "checkpoints" / "best.safetensors"
    assert run.high_water == root / "checkpoints" / "versions-reserved.json"
    assert run.snapshot == root / "replay" / "replay.safetensors"
    assert run.replay_log == root / "replay" / "log"
    assert run.recordings == root / "recordings"
    assert run.service_log("actor", "1") == root / "logs" / "actor-1.log"
    assert (run.launch_state, run.budget, run.lock) == (
        root / "launch.json",
        root / "budget.json",
        root / "run.lock",
    )
    assert run.summary == root / "launch-summary.txt" and run.secrets == root / "secrets"
    assert run.evaluation("best", ".md") == root / "evaluation-best.md"
    assert not root.exists(), "paths alone create nothing"


def test_config_is_written_once_atomically_and_a_different_one_only_on_resume(tmp_path):
    run = RunDir(tmp_path / "r")
    cfg = load_config(None, ["name=one"])
    assert run.write_config_once(cfg) is True
    assert run.config.read_text() == dump_toml(cfg)
    assert run.write_config_once(cfg) is False, "the same config is not rewritten"
    other = load_config(None, ["name=one", "learner.batch_size=64"])
    with pytest.raises(ConfigMismatch, match="different config"):
        run.write_config_once(other)
    assert load_config(run.config).learner.batch_size == cfg.learner.batch_size
    assert run.write_config_once(other, resume=True) is True
    assert load_config(run.config).learner.batch_size == 64
    assert sorted(p.name for p in run.root.iterdir()) == ["config.toml"], "no temporary left"


def test_launch_state_and_secrets_are_owner_only(tmp_path):
    run = RunDir(tmp_path / "r")
    run.write_launch_state('{"run": "one"}')
    assert _mode(run.launch_state) == 0o600
    run.write_launch_state('{"run": "two"}')
    assert run.launch_state.read_text() == '{"run": "two"}' and _mode(run.launch_state) == 0o600
    assert _mode(run.ensure_secrets()) == 0o700
    run.write_budget('{"steps": 5}')
    assert run.budget.read_text() == '{"steps": 5}'
