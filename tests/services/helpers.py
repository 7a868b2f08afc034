"""Shared pieces of the service tests: run the real CLI, read a run folder, wait on stats."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from services.plumbing.recording import read_messages, recording_files
from services.plumbing.rundir import RunDir

FAST = [
    "--set",
    "replay.min_size=200",
    "--set",
    "learner.learning_starts=200",
    "--set",
    "evaluator.every_steps=50",
    "--set",
    "evaluator.episodes=1",
    "--set",
    "learner.checkpoint_every_s=2",
    "--set",
    "replay.snapshot_every_s=2",
]


def cli(*args: str) -> list[str]:
    """The argv of `adfq-train ARGS` run with this interpreter."""
    return [sys.executable, "-m", "services.cli", *args]


def stats_records(run_dir: Path, role: str) -> list[dict[str, Any]]:
    """Every stats message a role's services recorded, in time order."""
    found = []
    for path in recording_files(RunDir(run_dir).recordings):
        if not path.name.startswith(f"{role}-"):
            continue
        for topic, time_ns, values in read_messages(path):
            if topic.startswith(f"/stats/{role}/"):
                found.append((time_ns, values))
    return [v for _, v in sorted(found, key=lambda x: x[0])]


def wait_for(predicate, timeout: float, what: str, interval: float = 0.5, explain=None):
    """Poll `predicate()` until it returns a truthy value; fail the test after `timeout` s,
    with what `explain()` says (a log's tail, the last status) when it is given."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    detail = f"\n{explain()}" if explain is not None else ""
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}{detail}")


def log_tail(path: Path, lines: int = 60) -> str:
    """The last `lines` lines of a service log, for a failing test's message."""
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except FileNotFoundError:
        return f"(no log at {path})"


def launch_state(run_dir: Path) -> dict[str, Any] | None:
    path = RunDir(run_dir).launch_state
    try:
        return json.loads(path.read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def start_launch(run_dir: Path, *args: str) -> subprocess.Popen:
    """Start `adfq-train launch` in the background, its output in a log beside the run."""
    with open(run_dir.parent / f"{run_dir.name}-launch.log", "wb") as log:
        return subprocess.Popen(
            cli("launch", "--run-dir", str(run_dir), *args), stdout=log, stderr=subprocess.STDOUT
        )


def launch_cartpole(tmp_path: Path, actors: int, *args: str) -> tuple[Path, subprocess.Popen]:
    """`start_launch` of the cartpole preset with `actors` actors in tmp_path/run, then `args`.

    Returns:
        (the run folder, the launcher process).
    """
    run_dir = tmp_path / "run"
    run_dir.parent.mkdir(exist_ok=True)
    return run_dir, start_launch(run_dir, "--actors", str(actors), "--preset", "cartpole", *args)
