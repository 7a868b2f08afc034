"""Services in one process over real Zenoh on loopback: equivalence with inline, bad input."""

from __future__ import annotations

import subprocess
import threading
import time

import pytest
import torch

from adfq.config import load_config
from services.actor.core import ActorCore
from services.learner.core import LearnerCore
from services.learner.service import LearnerService, Prefetcher
from services.plumbing import wire
from services.plumbing.runtime import Endpoints, ServiceShell
from services.plumbing.stats import LearnerStats, ReplayStats
from services.plumbing.transport import (
    CONTROL,
    declare_publisher,
    get_one,
    local_endpoint,
    open_session,
)
from services.replay.core import ReplayCore
from services.replay.service import ReplayService
from tests.services.helpers import cli, stats_records


def _cfg(tmp_path, *extra: str):
    return load_config(
        None,
        [
            "env.id=adfq/StochasticCartPole-v0",
            "replay.min_size=64",
            "learner.batch_size=32",
            "name=unit",
            *extra,
        ],
    )


def _filled_replay(cfg, steps: int = 200) -> ReplayCore:
    actor = ActorCore(cfg, 0, incarnation=0)
    replay = ReplayCore(cfg.replay, seed=1)
    for _ in range(steps):
        replay.add(actor.step_envs())
    return replay


@pytest.mark.parametrize("kind", ["adfq", "dqn", "double_dqn"])
def test_distributed_learner_loss_equals_inline_on_a_fixed_batch(tmp_path, kind):
    """The batch goes through the wire and the learner service's update path; same loss."""
    cfg = _cfg(tmp_path, f"algo.kind={kind}")
    batch, _ = _filled_replay(cfg).sample(32)
    batch["weights_version"] = torch.zeros(32, dtype=torch.int64)
    inline = LearnerCore(cfg, *_spaces(cfg))
    inline_metrics, inline_priorities = inline.update(batch.clone())

    shell = ServiceShell("learner", "0", cfg, tmp_path, Endpoints(listen=[local_endpoint()]))
    try:
        service = LearnerService(shell)
        reply = wire.SampleReply(7, batch)
        decoded = wire.decode(wire.encode(reply, cfg.name), wire.SampleReply, cfg.name)
        service._learn(decoded.data)
        assert service._metrics["loss"] == inline_metrics["loss"]
        stats = service._stats()
        assert (stats.step, stats.loss) == (1, inline_metrics["loss"])
        shell.publish_stats(stats)
        for (name, a), b in zip(
            inline.net.state_dict().items(), service.core.net.state_dict().values(), strict=True
        ):
            assert torch.equal(a, b), name
    finally:
        shell.stop.set()
        shell.close()
    assert torch.isfinite(inline_priorities).all()
    published = LearnerStats.model_validate(stats_records(tmp_path, "learner")[-1])
    assert (published.step, published.version, published.loss) == (1, stats.version, stats.loss)


def _spaces(cfg):
    from envs import env_spaces

    return env_spaces(cfg.env.id, cfg.env.kwargs)


def test_replay_drops_malformed_messages_and_keeps_serving(tmp_path):
    endpoint = local_endpoint()
    cfg = _cfg(tmp_path)
    shell = ServiceShell("replay", "0", cfg, tmp_path, Endpoints(listen=[endpoint]))
    service = ReplayService(shell)
    thread = threading.Thread(target=service.run)
    thread.start()
    client = open_session("peer", [local_endpoint()], [endpoint])
    try:
        pub = declare_publisher(client, shell.keys.transitions("9"), CONTROL)
        actor = ActorCore(cfg, 0, incarnation=0)
        actor.set_weights(actor.net.state_dict(), 0)
        merged = torch.cat([actor.step_envs() for _ in range(40)])

        def message(seq, data=merged, run=cfg.name):
            batch = wire.TransitionBatch("9", "1", seq, 0, cfg.env.id, data)
            return wire.encode(batch, run)

        good = [message(seq) for seq in range(3)]
        wider = merged.clone()
        wider["observation"] = torch.zeros(40, 5)
        wider["next", "observation"] = torch.zeros(40, 5)
        time.sleep(0.5)
        pub.put(b"\x00garbage")
        pub.put(good[0][: len(good[0]) // 2])
        pub.put(message(9, run="another-run"))
        for data in good:
            pub.put(data)
        pub.put(message(3, data=wider))  # not the obs shape replay holds: rejected at decode

        def held():
            reply = get_one(
                client,
                shell.keys.replay_sample,
                wire.encode(wire.SampleRequest(1, 16, 1), cfg.name),
                timeout=2.0,
            )
            return reply and wire.decode(reply, (wire.SampleReply, wire.NotReady), cfg.name)

        deadline = time.monotonic() + 20
        answer = held()
        while not isinstance(answer, wire.SampleReply) and time.monotonic() < deadline:
            time.sleep(0.2)
            answer = held()
        assert isinstance(answer, wire.SampleReply) and len(answer) == 16
        settle = time.monotonic() + 10
        while service.core.inserted < 120 and time.monotonic() < settle:
            time.sleep(0.05)
        assert service.core.inserted == 120
        deadline = time.monotonic() + 10
        while shell.rejects.total < 4 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert shell.rejects.total == 4
        assert set(shell.rejects.counts) >= {"malformed", "run", "shape"}
        pub.undeclare()
    finally:
        shell.stop.set()
        thread.join(timeout=30)
        shell.close()
        client.close()
    assert (tmp_path / "replay" / "replay.safetensors").exists()
    published = stats_records(tmp_path, "replay")[-1]
    assert set(published) <= set(ReplayStats.model_fields), "a replay stat the model lacks"
    final = ReplayStats.model_validate(published)
    assert (final.inserted, final.rejected, final.rejected_by_kind) == (
        120,
        4,
        shell.rejects.counts,
    )
    assert final.actors["9"]["last_seq"] == 2 and final.size == 120


def test_replay_grants_what_the_limiter_allows_and_the_prefetcher_splits_it(tmp_path):
    """Sample queries ask for several batches; replay sends as many as its rate limiter allows
    in one reply, and the learner's prefetcher hands them out one batch at a time."""
    endpoint = local_endpoint()
    extra = ("replay.samples_per_insert=1", "replay.error_window=64", "replay.min_size=64")
    cfg = _cfg(tmp_path, *extra)
    shell = ServiceShell("replay", "0", cfg, tmp_path, Endpoints(listen=[endpoint]))
    service = ReplayService(shell)
    actor = ActorCore(cfg, 0, incarnation=0)
    actor.set_weights(actor.net.state_dict(), 0)
    service.core.add(torch.cat([actor.step_envs() for _ in range(120)]))
    # 120 inserted x 1 - sampled - n >= 1 x 64 - 64: three batches of 32 now, none after them.
    assert service._grantable(32, 16) == 3
    thread = threading.Thread(target=service.run)
    thread.start()
    learner = ServiceShell("learner", "0", cfg, tmp_path, Endpoints(connect=[endpoint]))
    try:
        prefetch = Prefetcher(learner, 32, batches=2, in_flight=2)
        got = [prefetch.get(timeout=20.0) for _ in range(3)]
        assert all(b is not None and b.batch_size == (32,) for b in got)
        assert set(got[0].flatten_keys(".").keys()) == set(wire.SAMPLE_COLUMNS)
        deadline = time.monotonic() + 10
        while prefetch.not_ready == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert service.core.sampled == 96 and prefetch.get(timeout=0.2) is None
        assert "rate limiter" in prefetch.last_reason
    finally:
        learner.stop.set()
        learner.close()
        shell.stop.set()
        thread.join(timeout=30)
        shell.close()


@pytest.mark.parametrize(
    "override, message",
    [("learner.lr=-1", "learner.lr: must be > 0 (got -1)"), ("replay.bogus=1", "replay.bogus")],
)
def test_bad_config_exits_2_naming_the_field(tmp_path, override, message):
    done = subprocess.run(
        cli("launch", "--actors", "1", "--run-dir", str(tmp_path / "r"), "--set", override),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2
    assert message in done.stderr
    assert not (tmp_path / "r").exists()


@pytest.mark.slow
def test_a_service_names_the_set_values_its_run_folder_overrides(tmp_path):
    """A run folder's saved config wins over a later service command's --set: said, by field."""
    base = ["replay", "--run-dir", str(tmp_path / "r"), "--mode", "client"]
    base += ["--connect", local_endpoint(), "--set", "transport.connect_retry_s=0"]

    def run(*extra: str) -> subprocess.CompletedProcess:
        return subprocess.run(cli(*base, *extra), capture_output=True, text=True, timeout=120)

    first = run()
    assert first.returncode == 1 and "not used" not in first.stderr  # no router: exits 1
    same = run()
    assert "not used" not in same.stderr
    changed = run("--set", "replay.capacity=777")
    assert "these --set values differ from it and are not used: replay.capacity" in changed.stderr


@pytest.mark.parametrize(
    "args, message",
    [
        (["--env", "nosuch/Env-v0"], "env.id: 'nosuch/Env-v0' does not build"),
        pytest.param(
            ["--set", "learner.device=cuda"],
            "learner.device: 'cuda' is not available",
            marks=pytest.mark.skipif(torch.cuda.is_available(), reason="a GPU is here"),
        ),
        (
            ["--env", "adfq/StochasticCartPole-v0"],  # the default preset's tracking options
            "env.kwargs: collision_penalty, freeze_until_seen do not fit "
            "'adfq/StochasticCartPole-v0'",
        ),
        (
            # without them, the default preset's ATTN network
            ["--env", "adfq/StochasticCartPole-v0", "--set", "env.kwargs={}"],
            "net.body: 'attn' does not fit adfq/StochasticCartPole-v0 observations (4,)",
        ),
    ],
)
def test_preflight_refuses_a_run_that_cannot_start(tmp_path, args, message):
    """Checked before any process starts: one line naming the field, exit 2."""
    done = subprocess.run(
        cli("launch", "--actors", "1", "--run-dir", str(tmp_path / "r"), *args),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2, done.stderr[-2000:]
    assert message in done.stderr
    assert "Traceback" not in done.stderr
    assert not (tmp_path / "r" / "logs").exists()


def test_preflight_refuses_a_truncated_checkpoint_on_resume(tmp_path):
    from adfq.config import dump_toml
    from services.plumbing.rundir import RunDir

    run_dir = tmp_path / "r"
    cfg = load_config(None, ["learner.learning_starts=64"], base="cartpole")
    run_dir.mkdir()
    (run_dir / "config.toml").write_text(dump_toml(cfg))
    path = RunDir(run_dir).checkpoint
    path.parent.mkdir()
    env_cfg = ActorCore(cfg, 0)
    LearnerCore(cfg, env_cfg.observation_space, env_cfg.num_actions).checkpoint(path)
    path.write_bytes(path.read_bytes()[:500])
    done = subprocess.run(
        cli("launch", "--run-dir", str(run_dir), "--resume"),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2, done.stderr[-2000:]
    assert f"checkpoint {path}: does not load" in done.stderr


def test_cli_mistakes_get_one_line_not_a_traceback(tmp_path):
    """--config DIR, status of a stopped run, render-episode of a CartPole run."""
    from adfq.config import dump_toml
    from services.plumbing.transport import local_endpoint

    def run(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run(cli(*args), capture_output=True, text=True, timeout=120)

    done = run("launch", "--config", str(tmp_path), "--run-dir", str(tmp_path / "r"))
    assert done.returncode == 2 and "is not a TOML file" in done.stderr
    stopped = tmp_path / "stopped"
    stopped.mkdir()
    endpoint = local_endpoint()  # a free port nobody listens on any more
    (stopped / "launch.json").write_text(f'{{"run": "x", "endpoint": "{endpoint}"}}')
    done = run("status", "--run-dir", str(stopped), "--wait", "0.5")
    assert done.returncode == 1 and "cannot reach" in done.stderr and not done.stdout
    cartpole = tmp_path / "cartpole"
    cartpole.mkdir()
    (cartpole / "config.toml").write_text(dump_toml(load_config(None, base="cartpole")))
    done = run("render-episode", "--run-dir", str(cartpole), "--out", str(tmp_path / "o"))
    assert done.returncode == 2 and "draws tracking runs" in done.stdout
    for output in (done.stdout, done.stderr):
        assert "Traceback" not in output


def test_weights_broadcaster_sends_the_newest_and_flushes_on_close(tmp_path):
    """Versions submitted faster than they are sent are replaced by newer ones, never sent
    out of order; the last one submitted is sent and served to late joiners before close
    returns."""
    from services.learner.service import WeightsBroadcaster
    from services.plumbing.transport import WEIGHTS, subscribe, wait_for_subscribers

    cfg = _cfg(tmp_path)
    endpoint = local_endpoint()
    shell = ServiceShell("learner", "0", cfg, tmp_path, Endpoints(listen=[endpoint]))
    listener = open_session("peer", [], [endpoint], False)
    try:
        inbox = subscribe(listener, shell.keys.weights, capacity=256)
        publisher = declare_publisher(shell.session, shell.keys.weights, WEIGHTS)
        assert wait_for_subscribers(publisher, 10.0)
        broadcaster = WeightsBroadcaster(shell, publisher)
        state = {"w": torch.randn(256, 256)}
        for version in range(1, 41):
            broadcaster.submit(wire.Weights(version, version, state))
        broadcaster.close()
        latest = wire.decode(broadcaster.latest() or b"", wire.Weights, cfg.name)
        assert latest.version == 40
        seen: list[int] = []
        deadline = time.monotonic() + 5.0
        while (not seen or seen[-1] != 40) and time.monotonic() < deadline:
            sample = inbox.recv(timeout=0.2)
            if sample is not None:
                seen.append(wire.decode(sample.payload.to_bytes(), wire.Weights, cfg.name).version)
        assert seen and seen[-1] == 40
        assert seen == sorted(set(seen))  # increasing, no repeats
        assert len(seen) < 40  # versions that waited behind a send were replaced, not queued
    finally:
        listener.close()
        shell.stop.set()
        shell.close()
