"""The memmap replay storage (`replay.storage = "memmap"`): the learner samples the same bits as
from RAM, a snapshot reopens the files in place, and the log since it rewrites them exactly."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from adfq.config import ReplayConfig, load_config
from services.actor.core import ActorCore
from services.plumbing import wire
from services.plumbing.rundir import RunDir
from services.plumbing.transport import (
    TRANSITIONS,
    Keys,
    declare_publisher,
    local_endpoint,
    open_session,
    subscribe,
)
from services.replay.core import ReplayCore
from tests.services.helpers import cli, stats_records
from tests.services.test_cores import _transitions


def _attn_batches(steps: int) -> list[TensorDict]:
    """Real ATTN tracking transitions (3 133-float observations), one TensorDict per env step."""
    cfg = load_config(None, ["name=memmap", "env.num_envs=2"], base="attn")
    actor = ActorCore(cfg, 0, incarnation=0)
    return [actor.step_envs() for _ in range(steps)]


def _rows(replay: ReplayCore) -> TensorDict:
    """Every stored row, in slot order."""
    return replay._buffer.storage.get(torch.arange(len(replay)))


def _assert_same_bits(a: TensorDict, b: TensorDict) -> None:
    assert set(a.keys(True, True)) == set(b.keys(True, True))
    for key in a.keys(True, True):
        x, y = a[key], b[key]
        assert x.dtype == y.dtype and x.shape == y.shape, key
        assert torch.equal(x.contiguous().view(torch.uint8), y.contiguous().view(torch.uint8)), key


@pytest.mark.parametrize("prioritized", [False, True])
def test_memmap_samples_are_bit_identical_to_memory_on_tracking_observations(tmp_path, prioritized):
    """Same seed, same inserts: the memmap replay's sampled batches equal the RAM replay's bit
    for bit, through a ring wrap and priority updates."""
    cfg = dict(capacity=48, min_size=1, prioritized=prioritized)
    memory = ReplayCore(ReplayConfig(**cfg), seed=5)
    memmap = ReplayCore(ReplayConfig(**cfg, storage="memmap"), seed=5, memmap_dir=tmp_path / "mm")
    batches = _attn_batches(40)
    assert batches[0]["observation"].shape[1:] == (3133,)
    for step, batch in enumerate(batches):
        for replay in (memory, memmap):
            replay.add(batch)
        if step % 8 == 7:
            a, ia = memory.sample(32)
            b, ib = memmap.sample(32)
            _assert_same_bits(a, b)
            for replay, index in ((memory, ia), (memmap, ib)):
                replay.update_priorities(index, torch.linspace(0.1, 3.0, 32))
    assert len(memmap) == 48 and (tmp_path / "mm" / "observation.memmap").exists()


@pytest.mark.parametrize("prioritized", [False, True])
def test_a_memmap_snapshot_reopens_the_files_and_the_log_since_rewrites_them(tmp_path, prioritized):
    """After a snapshot the buffer keeps changing on disk (a wrap overwrites old slots); a new
    core restores the snapshot over those files and re-inserts the batches since it (what the
    append log holds): every row, the cursor and the priorities equal an uninterrupted RAM
    replay's, and the next insert lands in the same slot."""
    base = dict(capacity=10, min_size=1, prioritized=prioritized)
    cfg = ReplayConfig(**base, storage="memmap")
    folder = tmp_path / "mm"
    live = ReplayCore(cfg, seed=2, memmap_dir=folder)
    reference = ReplayCore(ReplayConfig(**base), seed=2)
    before = [_transitions(4, 0), _transitions(4, 4)]
    since = [_transitions(4, 8), _transitions(4, 12)]  # wraps: overwrites slots 0..5
    for seq, batch in enumerate(before):
        live.add(batch, "a", 0, seq)
        reference.add(batch, "a", 0, seq)
    for replay in (live, reference):
        replay.update_priorities(torch.tensor([1, 6]), torch.tensor([4.0, 0.25]))
        replay.update_priorities(torch.tensor([1]), torch.tensor([0.5]))  # the max stays 4
    path = live.snapshot(tmp_path / "replay.safetensors")
    assert "data.observation" not in live.snapshot_state().data
    for seq, batch in enumerate(since, start=len(before)):
        live.add(batch, "a", 0, seq)
        reference.add(batch, "a", 0, seq)
    del live  # the files stay, holding the rows written after the snapshot

    restored = ReplayCore(cfg, seed=2, memmap_dir=folder)
    restored.restore(path)
    assert len(restored) == 8 and restored.stats()["inserted"] == 8
    for seq, batch in enumerate(since, start=len(before)):
        assert restored.add(batch, "a", 0, seq)
    _assert_same_bits(_rows(restored), _rows(reference))
    assert restored.obs_spec == reference.obs_spec
    if prioritized:
        a, b = restored.snapshot_state(), reference.snapshot_state()
        assert torch.allclose(a.priorities, b.priorities)
        assert a.meta["max_priority"] == pytest.approx(b.meta["max_priority"])
    for replay in (restored, reference):
        replay.add(_transitions(1, 100))
    _assert_same_bits(_rows(restored), _rows(reference))
    with pytest.raises(ValueError, match="storage"):
        ReplayCore(ReplayConfig(**base)).restore(path)
    with pytest.raises(ValueError, match="no memmap files"):
        ReplayCore(cfg, memmap_dir=tmp_path / "elsewhere").restore(path)


ROWS = 10
"""Transitions per message of the kill test's actor; message k holds ids 10k .. 10k + 9."""
CAPACITY = 200
RUN = "killmm"
SETTINGS = [
    f"name={RUN}",
    "env.id=adfq/CartPole-v0",
    "replay.storage=memmap",
    f"replay.capacity={CAPACITY}",
    "replay.min_size=1",
    "replay.samples_per_insert=0",
    "replay.record_transitions_every=0",
    "learner.total_steps=100000",
]


class _Actor:
    """The test's actor: sends numbered batches over Zenoh, at most two unacknowledged, and
    resends what replay has not acknowledged after a second of silence (an actor's outbox)."""

    def __init__(self, endpoint: str) -> None:
        self.session = open_session("peer", [endpoint], [])
        keys = Keys(RUN)
        self.pub = declare_publisher(self.session, keys.transitions("0"), TRANSITIONS)
        self.acks = subscribe(self.session, keys.replay_acks("0"), capacity=256)
        self.acked = -1

    def put(self, seq: int) -> None:
        batch = wire.TransitionBatch(
            "0", "1", seq, 0, "adfq/CartPole-v0", _transitions(ROWS, seq * ROWS)
        )
        self.pub.put(wire.encode(batch, RUN))

    def deliver(self, upto: int, timeout: float = 90.0) -> None:
        """Send messages acked+1 .. upto-1 until replay acknowledges them all."""
        deadline, last_put = time.monotonic() + timeout, 0.0
        while self.acked < upto - 1:
            assert time.monotonic() < deadline, f"acked through {self.acked}, wanted {upto - 1}"
            if time.monotonic() - last_put > 1.0:  # resend the window after silence
                for seq in range(self.acked + 1, min(self.acked + 3, upto)):
                    self.put(seq)
                last_put = time.monotonic()
            sample = self.acks.recv(timeout=0.05)
            if sample is not None:
                ack = wire.decode(sample.payload.to_bytes(), wire.InsertAck, RUN)
                if ack.seq > self.acked:
                    self.acked = ack.seq
                    for seq in range(ack.seq + 1, min(ack.seq + 3, upto)):
                        self.put(seq)
                    last_put = time.monotonic()

    def close(self) -> None:
        self.acks.close()
        self.session.close()


def _replay(run_dir: Path, endpoint: str, log: Path) -> subprocess.Popen:
    sets = [arg for setting in SETTINGS for arg in ("--set", setting)]
    with open(log, "ab") as out:
        return subprocess.Popen(
            cli("replay", "--run-dir", str(run_dir), "--connect", endpoint, *sets),
            stdout=out,
            stderr=subprocess.STDOUT,
        )


@pytest.mark.slow
def test_kill_9_of_a_memmap_replay_loses_nothing_it_acknowledged(tmp_path):
    """A memmap replay stopped cleanly (final snapshot), restarted over its files, then killed
    with SIGKILL after the ring wrapped past the snapshot: the next start reopens the same
    files and re-inserts the append log, and with the unacknowledged messages resent the buffer
    holds exactly the newest CAPACITY transitions, each once and intact."""
    run_dir, log = tmp_path / "run", tmp_path / "replay.log"
    endpoint = local_endpoint()
    actor = _Actor(endpoint)
    procs: list[subprocess.Popen] = []
    try:
        procs.append(_replay(run_dir, endpoint, log))
        actor.deliver(15)  # 150 rows
        procs[-1].send_signal(signal.SIGTERM)
        assert procs[-1].wait(timeout=60) == 0, log.read_text()
        assert RunDir(run_dir).snapshot.exists()

        procs.append(_replay(run_dir, endpoint, log))  # restores over the files from before
        actor.deliver(30)  # rows 150 .. 299: the ring wraps over slots 0 .. 99
        actor.put(30)
        actor.put(31)
        os.kill(procs[-1].pid, signal.SIGKILL)
        assert procs[-1].wait(timeout=30) == -signal.SIGKILL
        acked_at_kill = actor.acked

        procs.append(_replay(run_dir, endpoint, log))
        actor.deliver(34)
        procs[-1].send_signal(signal.SIGTERM)
        assert procs[-1].wait(timeout=60) == 0, log.read_text()
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        actor.close()
    final = stats_records(run_dir, "replay")[-1]
    replay = ReplayCore(
        ReplayConfig(capacity=CAPACITY, storage="memmap"), memmap_dir=RunDir(run_dir).replay_memmap
    )
    replay.restore(RunDir(run_dir).snapshot)
    rows = _rows(replay)
    ids = rows["observation"][:, 0]
    print(
        f"\nkill -9 of a memmap replay acknowledged through message {acked_at_kill}: "
        f"{final['replayed_from_log']} batches re-inserted from the log, inserted "
        f"{final['inserted']}, gaps {final['gaps']}, duplicates {final['duplicates']}"
    )
    assert acked_at_kill >= 29 and final["replayed_from_log"] >= 15
    assert torch.equal(ids.sort().values, torch.arange(340 - CAPACITY, 340).float())
    assert torch.equal(rows["next", "observation"], rows["observation"] + 0.5)
    assert torch.equal(rows["action"], ids.long() % 2)
    assert (final["inserted"], final["gaps"]) == (340, 0)
    assert replay.stats()["actors"]["0"]["last_seq"] == 33


def _cartpole_messages(sizes: list[int]) -> list[TensorDict]:
    """Real CartPole messages of 2 envs: ``sizes[i]`` env steps each, rows in step order (what
    ``ActorCore.take`` sends), with episode ends inside them."""
    cfg = load_config(None, ["name=compact", "env.num_envs=2"], base="cartpole")
    actor = ActorCore(cfg, 0, incarnation=0)
    try:
        return [torch.cat([actor.step_envs() for _ in range(n)]) for n in sizes]
    finally:
        actor.close()


@pytest.mark.parametrize("prioritized", [False, True])
def test_compact_next_obs_samples_and_snapshots_are_those_of_the_full_layout(tmp_path, prioritized):
    """With ``compact_next_obs`` the stored bytes shrink, and yet every sample, through ring wraps,
    episode ends and a message longer than the capacity, and the snapshot equal the full
    layout's bit for bit; the snapshot restores into a replay that does not compact."""
    cfg = dict(capacity=37, min_size=1, prioritized=prioritized)
    full = ReplayCore(ReplayConfig(**cfg), seed=3)
    compact = ReplayCore(ReplayConfig(**cfg, compact_next_obs=True), seed=3)
    messages = _cartpole_messages([5, 7, 1, 30, 4, 6, 9, 3, 8, 5] * 3)
    ends = sum(int((m["next", "done"]).sum()) for m in messages)
    assert ends >= 3, "the stream must hold episode ends"
    for i, message in enumerate(messages):
        for replay in (full, compact):
            replay.add(message)
        a, ia = full.sample(16)
        b, ib = compact.sample(16)
        assert torch.equal(ia, ib)
        _assert_same_bits(a, b)
        if prioritized and i % 3 == 0:
            for replay, index in ((full, ia), (compact, ib)):
                replay.update_priorities(index, torch.linspace(0.2, 2.0, 16))
    stored = _rows(compact)
    assert ("next", "observation") not in stored.keys(True, True)
    ReplayCore.write_snapshot(compact.snapshot_state(), tmp_path / "compact.safetensors")
    ReplayCore.write_snapshot(full.snapshot_state(), tmp_path / "full.safetensors")
    restored = ReplayCore(ReplayConfig(**cfg), seed=3)
    restored.restore(tmp_path / "compact.safetensors")
    _assert_same_bits(_rows(restored), _rows(full))
