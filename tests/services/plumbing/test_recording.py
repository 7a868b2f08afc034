"""Tests for services/plumbing/recording.py on real MCAP files (and one real writer process killed
hard)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from adfq.batches import transition_rows
from services.plumbing import recording, wire
from services.plumbing.recording import Recorder

RUN = "rec-run"
REPO = Path(__file__).resolve().parents[3]


def batch(seq: int, n: int = 4) -> wire.TransitionBatch:
    rng = np.random.default_rng(seq)
    return wire.TransitionBatch(
        actor_id="actor-0",
        incarnation="inc",
        seq=seq,
        weights_version=seq // 2,
        env_id="adfq/Loop-v0",
        data=transition_rows(
            observation=rng.standard_normal((n, 3)).astype(np.float32),
            action=rng.integers(0, 2, n).astype(np.int64),
            reward=rng.standard_normal(n).astype(np.float32),
            next_observation=rng.standard_normal((n, 3)).astype(np.float32),
            terminated=rng.random(n) < 0.5,
            truncated=np.zeros(n, bool),
            weights_version=seq // 2,
        ),
    )


def same_batch(a: wire.TransitionBatch, b: wire.TransitionBatch) -> bool:
    same = (a.actor_id, a.seq, a.weights_version) == (b.actor_id, b.seq, b.weights_version)
    return same and (a.data == b.data).all()


def test_round_trip_of_metrics_episodes_and_sampled_transitions(tmp_path: Path) -> None:
    with Recorder(tmp_path, RUN, prefix="learner", transitions_sample_every=3) as rec:
        for step in range(5):
            rec.metric(
                "learner/loss", {"step": step, "loss": 1.0 / (step + 1)}, time_ns=1000 + step
            )
        rec.episode({"return": 12.5, "length": 30, "actor": "actor-0"}, time_ns=2000)
        recorded = [rec.transitions(batch(s), time_ns=3000 + s) for s in range(10)]
        rec.metric("eval", {"mean_return": -3.0, "nested": {"a": [1, 2]}}, time_ns=4000)
    assert recorded == [s % 3 == 0 for s in range(10)]
    [path] = rec.files
    assert path.name == "learner-00000.mcap" and recording.is_finished(path)
    got = list(recording.read_messages(path))
    assert [(t, ns) for t, ns, _ in got[:5]] == [("learner/loss", 1000 + s) for s in range(5)]
    assert [v["loss"] for _, _, v in got[:5]] == [1.0 / (s + 1) for s in range(5)]
    assert got[5] == ("episodes", 2000, {"return": 12.5, "length": 30, "actor": "actor-0"})
    batches = [v for t, _, v in got if t == "transitions"]
    assert [b.seq for b in batches] == [0, 3, 6, 9]
    assert all(same_batch(b, batch(b.seq)) for b in batches)
    assert got[-1] == ("eval", 4000, {"mean_return": -3.0, "nested": {"a": [1, 2]}})
    only = list(recording.read_messages(path, topics={"episodes"}))
    assert [t for t, _, _ in only] == ["episodes"]


def test_closed_file_is_a_standard_mcap_foxglove_can_plot(tmp_path: Path) -> None:
    rec = Recorder(tmp_path, RUN, prefix="actor-0", transitions_sample_every=1)
    rec.metric("actor/stats", {"steps_per_s": 100.0})
    rec.transitions(batch(0))
    rec.close()
    rec.close()
    with open(rec.files[0], "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == 2
        channels = {c.topic: c for c in summary.channels.values()}
        stats = channels["actor/stats"]
        assert stats.message_encoding == "json"
        assert summary.schemas[stats.schema_id].encoding == "jsonschema"
        assert channels["transitions"].message_encoding == "safetensors"
        assert channels["transitions"].metadata["run"] == RUN
        assert [m.name for m in reader.iter_metadata()] == ["adfq"]
        assert {c.compression for c in summary.chunk_indexes} == {"zstd"}


def test_rolling_by_message_count_makes_several_readable_files(tmp_path: Path) -> None:
    with Recorder(tmp_path, RUN, prefix="replay", roll_messages=5) as rec:
        for i in range(12):
            rec.metric("replay/size", {"i": i})
    assert [p.name for p in rec.files] == [f"replay-{k:05d}.mcap" for k in range(3)]
    assert recording.recording_files(tmp_path, "replay") == rec.files
    seen = []
    for path in rec.files:
        assert recording.is_finished(path)
        seen.append([v["i"] for _, _, v in recording.read_messages(path)])
    assert seen == [[0, 1, 2, 3, 4], [5, 6, 7, 8, 9], [10, 11]]


def test_rolling_by_time_and_numbering_continues_after_restart(tmp_path: Path) -> None:
    now = [0.0]
    with Recorder(tmp_path, RUN, prefix="eval", roll_minutes=1.0, clock=lambda: now[0]) as rec:
        rec.metric("eval", {"k": 0})
        now[0] = 59.0
        rec.metric("eval", {"k": 1})
        now[0] = 61.0
        rec.metric("eval", {"k": 2})
    assert len(rec.files) == 2
    with Recorder(tmp_path, RUN, prefix="eval") as again:
        again.metric("eval", {"k": 3})
    assert again.files[0].name == "eval-00002.mcap"
    values = [
        v["k"]
        for p in recording.recording_files(tmp_path)
        for _, _, v in recording.read_messages(p)
    ]
    assert values == [0, 1, 2, 3]


def test_every_truncation_of_a_file_reads_as_a_prefix(tmp_path: Path) -> None:
    with Recorder(tmp_path, RUN, prefix="t", chunk_size=300, transitions_sample_every=1) as rec:
        for i in range(40):
            rec.metric("m", {"i": i})
            if i % 10 == 0:
                rec.transitions(batch(i))
    full = [(t, ns) for t, ns, _ in recording.read_messages(rec.files[0])]
    data = rec.files[0].read_bytes()
    cut_file = tmp_path / "cut.mcap"
    lengths = set()
    for cut in range(8, len(data) - 1, 41):
        cut_file.write_bytes(data[:cut])
        got = [(t, ns) for t, ns, _ in recording.read_messages(cut_file)]
        assert got == full[: len(got)]
        lengths.add(len(got))
    # Cuts in the first chunk recover nothing, cuts in the summary recover everything.
    assert min(lengths) == 0 and max(lengths) == len(full) == 44
    assert len(lengths) > 5


def test_bad_input_is_refused(tmp_path: Path) -> None:
    rec = Recorder(tmp_path, RUN, prefix="x")
    with pytest.raises(ValueError, match="finite"):
        rec.metric("learner/loss", {"loss": float("nan")})
    with pytest.raises(ValueError, match="reserved"):
        rec.metric("episodes", {"a": 1})
    with pytest.raises(ValueError, match="prefix"):
        Recorder(tmp_path, RUN, prefix="a/b")
    with pytest.raises(ValueError, match="roll_minutes"):
        Recorder(tmp_path, RUN, roll_minutes=0)
    rec.close()
    with pytest.raises(RuntimeError, match="closed"):
        rec.episode({"return": 1.0})
    not_mcap = tmp_path / "junk.mcap"
    not_mcap.write_bytes(b"hello world, not an mcap file")
    with pytest.raises(ValueError, match="not an MCAP"):
        recording.inspect(not_mcap)


WRITER = textwrap.dedent(
    """
    import sys
    from services.plumbing.recording import Recorder
    rec = Recorder(sys.argv[1], "rec-run", prefix="victim", chunk_size=2000, flush_seconds=None)
    i = 0
    while True:
        rec.metric("actor/stats", {"i": i, "pad": "x" * 50})
        i += 1
        if i == 200:
            rec.flush()
            print("flushed", flush=True)
    """
)


def test_writer_killed_with_sigkill_leaves_a_recoverable_file(tmp_path: Path) -> None:
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(tmp_path)],
        cwd=REPO,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "flushed"
        path = tmp_path / "victim-00000.mcap"
        size = path.stat().st_size
        deadline = time.monotonic() + 30
        while path.stat().st_size < size + 20_000:  # a few more chunks, then kill mid-stream
            assert proc.poll() is None and time.monotonic() < deadline, "writer stopped writing"
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        assert proc.stdout is not None
        proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL
    assert not recording.is_finished(path)
    values = [v["i"] for _, _, v in recording.read_messages(path)]
    assert len(values) > 200
    assert values == list(range(len(values)))
    summary = recording.inspect(path)
    assert summary["finished"] is False
    assert summary["topics"]["actor/stats"]["count"] == len(values)


def test_inspect_command_prints_a_table(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    with Recorder(tmp_path, RUN, prefix="p", transitions_sample_every=1) as rec:
        rec.episode({"return": 3.0})
        rec.episode({"return": 4.0})
        rec.transitions(batch(7))
    recording.inspect_command(rec.files[0])
    out = capsys.readouterr().out
    assert "episodes" in out and "transitions" in out and "finished" in out
    assert "seq=7" in out
    with pytest.raises(SystemExit) as info:
        recording.inspect_command(tmp_path / "missing.mcap")
    assert info.value.code == 2


def test_inspect_command_registers_as_a_typer_command(tmp_path: Path) -> None:
    import typer
    from typer.testing import CliRunner

    with Recorder(tmp_path, RUN, prefix="cli") as rec:
        rec.metric("learner/loss", {"loss": 0.25})
    app = typer.Typer()
    app.command("inspect")(recording.inspect_command)
    app.command("other")(lambda: None)  # two commands, so "inspect" is a subcommand
    result = CliRunner().invoke(app, ["inspect", str(rec.files[0])])
    assert result.exit_code == 0, result.output
    assert "learner/loss" in result.output and "1 messages" in result.output
    missing = CliRunner().invoke(app, ["inspect", str(tmp_path / "nope.mcap")])
    assert missing.exit_code == 2
