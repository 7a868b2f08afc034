"""`adfq-train launch` end to end: real subprocesses, real Zenoh on loopback, real files."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time

import pytest

from services.plumbing import wire
from services.plumbing.recording import read_messages, recording_files
from services.plumbing.versions import VERSION_BLOCK
from services.watchers.status import collect_status
from tests.services.helpers import FAST, cli, launch_cartpole, launch_state, stats_records, wait_for
from tests.services.runners.test_tensorboard import SERIES, read_scalars

pytestmark = pytest.mark.slow


def _launch(run_dir, preset: str, env: str, steps: int, *extra: str):
    args = ["--actors", "2", "--preset", preset, "--env", env, "--steps", str(steps), *extra]
    return subprocess.run(
        cli("launch", *args, "--run-dir", str(run_dir), *FAST),
        capture_output=True,
        text=True,
        timeout=300,
    )


STANDUP_SHORT = [
    f"--set=env.kwargs.{k}={v}" for k, v in (("motion_time", 0.3), ("settle_time", 0.2))
]
"""Short stand-up actions, so the launch test's 300 steps stay cheap."""


@pytest.mark.parametrize(
    "preset, env, steps",
    [
        ("attn", "adfq/ATTN-v0", 1000),
        ("tracking", "adfq/TargetTracking-v1", 1000),
        ("standup", "adfq/StandupPose-v0", 300),
    ],
)
def test_every_env_family_runs_distributed(tmp_path, preset, env, steps):
    run_dir = tmp_path / "run"
    done = _launch(run_dir, preset, env, steps, *(STANDUP_SHORT if preset == "standup" else []))
    assert done.returncode == 0, done.stderr[-3000:]
    assert f'id = "{env}"' in (run_dir / "config.toml").read_text()
    assert stats_records(run_dir, "replay")[-1]["inserted"] >= steps
    assert stats_records(run_dir, "learner")[-1]["version"] >= 1
    assert max(s["version"] for s in stats_records(run_dir, "actor")) >= 1
    if preset == "standup":  # no render-episode (tracking only); the family's protocol runs
        evaluator = stats_records(run_dir, "evaluator")
        # Its log line names the headline metric (robust to a loaded machine, where the short
        # run may end before the evaluator's first stats chunk reaches its MCAP file).
        log = (run_dir / "logs" / "evaluator-0.log").read_text()
        assert "success_rate" in log, "the stand-up protocol never ran"
        assert {s.get("protocol") for s in evaluator} <= {"standup"}
        rates = [s["success_rate"] for s in evaluator if s.get("success_rate") is not None]
        assert all(0.0 <= r <= 1.0 for r in rates)
        return
    out = tmp_path / "episode"
    shown = subprocess.run(
        cli("render-episode", "--run-dir", str(run_dir), "--out", str(out), "--every", "10"),
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert shown.returncode == 0, shown.stderr[-2000:]
    assert (out / "episode.gif").stat().st_size > 0 and len(list(out.glob("*.png"))) >= 5


def test_launch_two_actors_runs_to_its_budget(tmp_path):
    run_dir = tmp_path / "run"
    done = _launch(
        run_dir,
        "cartpole",
        "adfq/StochasticCartPole-v0",
        2500,
        "--set",
        "replay.record_transitions_every=5",
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert "step budget reached" in done.stderr
    assert (run_dir / "config.toml").read_text().count('id = "adfq/StochasticCartPole-v0"') == 1
    assert (run_dir / "checkpoints" / "learner.safetensors").stat().st_size > 0
    assert (run_dir / "replay" / "replay.safetensors").stat().st_size > 0
    for private in ("launch.json", "run.lock"):
        assert (run_dir / private).stat().st_mode & 0o077 == 0, f"{private} is not owner-only"

    replay = stats_records(run_dir, "replay")
    assert replay[-1]["inserted"] >= 2500 and replay[-1]["rejected"] == 0
    learner = stats_records(run_dir, "learner")
    assert learner[-1]["version"] > 1 and learner[-1]["step"] > 0
    # What each service cost: its process's CPU seconds (never falling) and resident memory.
    for role in ("actor", "replay", "learner", "evaluator"):
        last = stats_records(run_dir, role)[-1]
        assert 0 < last["cpu_s"] and 20 < last["rss_mb"] < 8000, (role, last)
    # Actors and evaluator play the numpy network (actor.network, evaluator.network): no
    # torch in their processes.
    learner_rss = stats_records(run_dir, "learner")[-1]["rss_mb"]
    for role in ("actor", "evaluator"):
        peak = max(s["rss_mb"] for s in stats_records(run_dir, role))
        assert peak < 0.5 * learner_rss, (role, peak, learner_rss)
    cpu = [s["cpu_s"] for s in learner]
    assert cpu == sorted(cpu)
    per_update = [s["cpu_per_update_ms"] for s in learner if s.get("cpu_per_update_ms")]
    assert per_update and all(0 < ms < 1000 for ms in per_update), per_update
    for actor_id in ("0", "1"):
        actor = [s for s in stats_records(run_dir, "actor") if str(s["actor_id"]) == actor_id]
        assert actor[-1]["swaps"] >= 2, "the actor never switched weights versions"
        assert actor[-1]["version"] > 0
    files = recording_files(run_dir / "recordings")
    assert {f.name.split("-")[0] for f in files} == {"actor", "replay", "learner", "evaluator"}
    episodes = [
        m
        for f in files
        if f.name.startswith("actor")
        for m in read_messages(f, topics={"episodes"})
    ]
    assert episodes, "no episode was recorded"
    sampled = [
        batch
        for f in files
        if f.name.startswith("replay")
        for _, _, batch in read_messages(f, topics={"transitions"})
    ]
    inserted = replay[-1]["inserted"]
    assert len(sampled) >= inserted // 50 // 5 - 2, "transition batches were not sampled"
    assert all(isinstance(b, wire.TransitionBatch) for b in sampled)
    sizes = [len(b) for b in sampled]
    # Full batches of 50, except an actor's last one, flushed partial when it stops.
    assert all(1 <= n <= 50 for n in sizes) and sizes.count(50) >= len(sizes) - 2

    live = read_scalars(run_dir / "tensorboard")
    assert SERIES | {"actor/steps_per_s/1"} <= set(live), "launch wrote no TensorBoard series"
    exported = subprocess.run(
        cli("record", "export-tensorboard", str(run_dir), "--out", str(tmp_path / "export")),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert exported.returncode == 0, exported.stderr[-2000:]
    assert set(read_scalars(tmp_path / "export")) == set(live), "export and launch differ"

    again = subprocess.run(
        cli("launch", "--run-dir", str(run_dir), "--resume"),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert again.returncode == 2 and "already finished its budget" in again.stderr
    assert "--steps N" in again.stderr


def _stats(state, role_id):
    _, stats = collect_status([state["endpoint"]], state["run"], 1.5)
    return stats.get(role_id)


def _kill_and_await_restart(run_dir, state, name: str, sig: int, timeout: float):
    """Send `sig` to service `name`; the launch state once the launcher has restarted it."""
    os.kill(state["services"][name]["pid"], sig)
    return wait_for(
        lambda: (s := launch_state(run_dir)) and s["services"][name]["restarts"] >= 1 and s,
        timeout,
        f"the {name} restart",
    )


def test_crashed_services_are_restarted_and_resume(tmp_path):
    """kill -9 an actor, SIGTERM the learner, kill -9 replay: each comes back where it was."""
    run_dir, proc = launch_cartpole(tmp_path, 2, "--minutes", "4", *FAST)
    try:
        state = wait_for(lambda: launch_state(run_dir), 60, "launch.json")
        wait_for(
            lambda: (_stats(state, "learner/0") or {}).get("step", 0) > 20,
            120,
            "the learner to update",
        )

        second = subprocess.run(
            cli("launch", "--run-dir", str(run_dir), "--resume"),
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert second.returncode == 2
        assert f"in use by launcher pid {proc.pid}" in second.stderr

        state = _kill_and_await_restart(run_dir, state, "actor/0", signal.SIGKILL, 30)
        replay = wait_for(
            lambda: (s := _stats(state, "replay/0")) and s["restarts"] >= 1 and s,
            60,
            "replay to see the actor's new incarnation",
        )
        assert replay["actors"]["0"]["restarts"] >= 1

        before = _stats(state, "learner/0")
        state = _kill_and_await_restart(run_dir, state, "learner/0", signal.SIGTERM, 40)
        after = wait_for(lambda: _stats(state, "learner/0"), 60, "the restarted learner")
        assert after["step"] >= before["step"] and after["version"] >= before["version"]
        assert "resumed at step" in (run_dir / "logs" / "learner-0.log").read_text()

        held = wait_for(
            lambda: (s := _stats(state, "replay/0")) and s["snapshots_written"] >= 1 and s,
            30,
            "a replay snapshot",
        )["size"]
        state = _kill_and_await_restart(run_dir, state, "replay/0", signal.SIGKILL, 40)
        restored = wait_for(lambda: _stats(state, "replay/0"), 60, "the restarted replay")
        assert restored["restored_from"] is not None
        assert restored["size"] >= min(held, 200)
        shown = subprocess.run(
            cli("status", "--run-dir", str(run_dir), "--json", "--wait", "1.5"),
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert shown.returncode == 0, shown.stderr
        assert {"replay/0", "learner/0", "actor/0", "actor/1"} <= set(
            json.loads(shown.stdout)["alive"]
        )
        learner_step = after["step"]
        wait_for(
            lambda: (_stats(state, "learner/0") or {}).get("step", 0) > learner_step + 10,
            90,
            "the learner to keep updating after the restarts",
        )
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=120) == 0


def test_flow_control_paces_actors_to_the_learner_and_drops_nothing(tmp_path):
    """The default schedule (batch 32 / train_freq 1): one update per inserted transition.

    The limiter holds the actors back (they wait on acknowledgements), nothing is dropped or
    lost, the run inserts exactly its budget and ends with the updates the schedule owes.
    """
    run_dir = tmp_path / "run"
    budget, min_size = 2500, 200
    done = _launch(run_dir, "cartpole", "adfq/StochasticCartPole-v0", budget)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "step budget reached" in done.stderr
    replay = stats_records(run_dir, "replay")[-1]
    assert budget <= replay["inserted"] < budget + 50
    assert replay["gaps"] == 0 and replay["dropped_over_window"] == 0
    assert replay["rejected"] == 0
    spi, window = 32, 32 * 50 * 2 * 2  # replay_schedule(): batch / train_freq, in-flight room
    ahead = replay["inserted"] * spi - replay["sampled"]
    assert spi * min_size - window - spi <= ahead <= spi * min_size + window + spi * 50
    owed = (replay["inserted"] - min_size) * spi // 32
    step = stats_records(run_dir, "learner")[-1]["step"]
    assert owed <= step <= owed + window // 32 + 2
    actors = stats_records(run_dir, "actor")
    assert max(a.get("waited_s", 0) for a in actors) > 0  # the limiter did hold the actors back
    assert max(a.get("in_flight", 0) for a in actors) <= 2


def test_a_killed_launcher_leaves_no_orphans(tmp_path):
    """kill -9 the launcher: every service gets SIGHUP (parent-death signal) and stops fast."""
    run_dir, proc = launch_cartpole(tmp_path, 1, "--minutes", "4", *FAST)
    state = wait_for(lambda: launch_state(run_dir), 60, "launch.json")
    pids = [s["pid"] for s in state["services"].values()]
    wait_for(lambda: _stats(state, "learner/0"), 90, "the services to come up")
    proc.kill()
    proc.wait(timeout=10)
    killed = time.monotonic()

    def all_gone() -> bool:
        alive = 0
        for pid in pids:
            try:
                os.kill(pid, 0)
                alive += 1
            except ProcessLookupError:
                pass
        return alive == 0

    wait_for(all_gone, 60, "every service to stop after the launcher was killed")
    print(f"every service gone {time.monotonic() - killed:.1f} s after the launcher's kill -9")
    # They stopped cleanly (SIGTERM): the learner wrote its final checkpoint; orphaned, replay
    # and the actors did not wait (the append log holds what a final snapshot would).
    assert "checkpoint at step" in (run_dir / "logs" / "learner-0.log").read_text()
    assert "no final snapshot" in (run_dir / "logs" / "replay-0.log").read_text()


def test_a_service_that_never_starts_stops_the_launch(tmp_path):
    """The learner dies before it is ready, twice: the launch stops with exit 1 and says so."""
    run_dir, proc = launch_cartpole(
        tmp_path, 1, "--minutes", "4", *FAST, "--set", "launch.max_start_failures=2"
    )
    killed: set[int] = set()

    def kill_the_learner_before_it_is_ready() -> bool:
        state = launch_state(run_dir)
        pid = state and state["services"]["learner/0"]["pid"]
        if pid and pid not in killed:
            killed.add(pid)
            os.kill(pid, signal.SIGKILL)
        return proc.poll() is not None

    wait_for(kill_the_learner_before_it_is_ready, 120, "the launch to give up", interval=0.05)
    assert proc.returncode == 1
    log = (run_dir.parent / f"{run_dir.name}-launch.log").read_text()
    assert "learner/0 failed 2 times before it was ready; last error:" in log
    assert "(log: " in log and len(killed) == 2


def test_a_learner_killed_early_comes_back_with_higher_versions(tmp_path):
    """kill -9 before any timed checkpoint: it resumes from its first-update checkpoint and its
    versions continue above everything it published, so the actors keep adopting them."""
    slow_checkpoints = ["--set", "learner.checkpoint_every_s=3000"]
    slow_checkpoints += ["--set", "learner.checkpoint_every_updates=1000000"]
    run_dir, proc = launch_cartpole(tmp_path, 1, "--minutes", "4", *FAST, *slow_checkpoints)
    try:
        state = wait_for(lambda: launch_state(run_dir), 60, "launch.json")
        seen = wait_for(
            lambda: (s := _stats(state, "actor/0")) and (s.get("version") or 0) > 50 and s,
            120,
            "the actor to adopt some versions",
        )["version"]
        before = _stats(state, "learner/0") or {}
        state = _kill_and_await_restart(run_dir, state, "learner/0", signal.SIGKILL, 40)
        log_path = run_dir / "logs" / "learner-0.log"
        wait_for(lambda: "versions continue above" in log_path.read_text(), 90, "the new learner")
        assert "resumed at step" in log_path.read_text()
        # Its versions start above the reservation, so the actor adopts them (>> seen).
        wait_for(
            lambda: (_stats(state, "actor/0") or {}).get("version", 0) >= VERSION_BLOCK,
            90,
            "the actor to adopt the restarted learner's weights",
        )
        assert seen < VERSION_BLOCK
        resumed = int(log_path.read_text().split("resumed at step ")[1].split(",")[0])
        print(
            f"\nkill -9 learner at step {before.get('step')} (version {before.get('version')}, "
            f"actor at {seen}): resumed at step {resumed} from the first-update checkpoint "
            f"(lost {before.get('step', 0) - resumed} updates), versions continue from "
            f"{VERSION_BLOCK + 1}; the actor adopted them"
        )
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=120) == 0


def test_a_run_whose_learner_was_killed_ends_its_budget_without_a_stall(tmp_path):
    """The restarted learner redoes updates whose samples went to the killed one, so it never
    reaches the count the inserts owe: the launch ends once replay has served every sample,
    not after the stall timeout with the learner stopped."""
    slow_checkpoints = ["--set", "learner.checkpoint_every_s=3000"]
    slow_checkpoints += ["--set", "learner.checkpoint_every_updates=1000000"]
    run_dir, proc = launch_cartpole(tmp_path, 1, "--steps", "5000", *FAST, *slow_checkpoints)
    try:
        state = wait_for(lambda: launch_state(run_dir), 60, "launch.json")
        wait_for(
            lambda: ((_stats(state, "learner/0") or {}).get("step") or 0) > 300,
            120,
            "the learner's first few hundred updates",
        )
        _kill_and_await_restart(run_dir, state, "learner/0", signal.SIGKILL, 40)
        assert proc.wait(timeout=300) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
    log = (run_dir.parent / f"{run_dir.name}-launch.log").read_text()
    assert "step budget reached" in log
    assert "stalled" not in log, log[-2000:]
    assert "learner done at step" in log and "went to a learner before its restart" in log
