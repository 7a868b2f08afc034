"""``bench/ch7_training_episodes.py`` on a real recording: training episodes' summaries, as an
actor records them, become the found-by-band table and its plot."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from services.plumbing.recording import Recorder

PROBE = Path(__file__).resolve().parents[2] / "bench" / "ch7_training_episodes.py"


def _summary(b2t: float, found: bool, blocked: bool = False) -> dict[str, float]:
    return {
        "a2b": 8.0,
        "b2t": b2t,
        "blocked": float(blocked),
        "found": float(found),
        "first_sight": 12.0 if found else -1.0,
        "reach": 30.0 if found else 14.0,
        "collisions": 0.0,
    }


def test_found_fractions_per_band_and_quarter_from_a_recording(tmp_path):
    """Two actors' recordings; the table's quarters are of the run's steps (each actor records
    its own, half of them)."""
    recorders = [Recorder(tmp_path / "recordings", "run-t", prefix=f"actor-{i}") for i in (0, 1)]
    rng = np.random.default_rng(0)
    # Near targets are always found; far ones only in the second half of training.
    for n in range(80):
        run_steps = (n + 1) * 100
        far = (n // 2) % 2 == 1
        found = (not far) or run_steps >= 4000
        record = {
            "actor": str(n % 2),
            "env": 0,
            "return": -1.0,
            "length": 100,
            "truncated": True,
            "env_steps": run_steps // 2,
            "version": n,
        }
        record["summary"] = _summary(rng.uniform(15, 20) if far else rng.uniform(0, 5), found)
        recorders[n % 2].episode(record)
    recorders[0].episode({"actor": "0", "env": 0, "return": 1.0, "length": 3, "env_steps": 9000})
    for recorder in recorders:
        recorder.close()
    png, table = tmp_path / "found.png", tmp_path / "found.json"
    argv = [sys.executable, str(PROBE), "--run-dir", str(tmp_path)]
    done = subprocess.run(
        [*argv, "--png", str(png), "--json", str(table)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    verdict = json.loads(table.read_text())
    assert verdict["episodes"] == 80  # the record without a summary is left out
    assert verdict["quarters"][-1] == [6000.0, 8000.0]  # the run's steps, not one actor's
    near, far = verdict["found"]["b2t 0-5 m, clear"], verdict["found"]["b2t 15-20 m, clear"]
    assert [c["found"] for c in near] == [1.0] * 4 and [c["episodes"] for c in near] == [10] * 4
    assert [c["found"] for c in far] == [0.0, 0.0, 1.0, 1.0]
    assert all(c["episodes"] == 0 for c in verdict["found"]["b2t 15-20 m, blocked"])
    assert "found: 21" in done.stdout and "not found: 19" in done.stdout
    assert png.stat().st_size > 10_000


def test_a_folder_without_recordings_or_a_missing_file_is_one_line(tmp_path):
    for option, path in (("--run-dir", tmp_path), ("--episodes", tmp_path / "none.json")):
        done = subprocess.run(
            [sys.executable, str(PROBE), option, str(path)], capture_output=True, text=True
        )
        assert done.returncode == 1 and "Traceback" not in done.stderr, done.stderr
        assert done.stderr.startswith(option) and len(done.stderr.strip().splitlines()) == 1
