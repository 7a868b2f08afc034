"""The run folder's lock: one launcher at a time, and orphans of an older generation stop."""

from __future__ import annotations

import json
import os
import subprocess

import pytest

from services.plumbing.runlock import GENERATION_ENV, Generation, RunFolderBusy, RunLock
from tests.services.helpers import cli


def test_one_holder_at_a_time_and_each_launch_gets_a_new_generation(tmp_path):
    first = RunLock(tmp_path)
    assert first.acquire() == 1
    with pytest.raises(RunFolderBusy, match=f"pid {os.getpid()}"):
        RunLock(tmp_path).acquire()
    service = Generation(tmp_path, 1)
    assert not service.superseded()
    first.release()
    second = RunLock(tmp_path)
    assert second.acquire() == 2
    assert service.superseded() and service.current() == 2
    assert not Generation(tmp_path, None).superseded()  # started by hand: unchecked
    second.release()
    assert (tmp_path / "run.lock").stat().st_mode & 0o077 == 0


def test_an_orphan_of_an_older_generation_writes_nothing_and_exits(tmp_path):
    """A replay of generation 1 in a folder a generation-2 launcher holds stops, no snapshot."""
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "run.lock").write_text(json.dumps({"pid": 1, "generation": 2}))
    env = {**os.environ, GENERATION_ENV: "1"}
    done = subprocess.run(
        cli("replay", "--run-dir", str(run_dir)),
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
    )
    assert done.returncode == 3, done.stderr[-2000:]
    assert "taken over by launcher generation 2" in done.stderr
    assert not (run_dir / "replay" / "replay.safetensors").exists()
