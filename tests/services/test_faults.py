"""Fault probes on a real `launch`: what a `kill -9` or a forged message costs, in numbers.

Each probe prints its figure (transitions lost, versions adopted) so the CI log states what a
fault loses today.
"""

from __future__ import annotations

import os
import signal
import time

import pytest
import torch
import zenoh

from services.plumbing import wire
from services.plumbing.transport import (
    WEIGHTS,
    Keys,
    declare_publisher,
    get_one,
    open_session,
    watch_alive,
)
from services.watchers.status import collect_status
from tests.services.helpers import FAST, launch_cartpole, launch_state, stats_records, wait_for

pytestmark = pytest.mark.slow

BUDGET = 24000
"""Long enough that the run is still going when replay is killed and when the forged weights are
refused (a run does 400-1 600 steps/s here)."""


def _stats(state, role_id):
    """The service's latest stats (None also once the run has ended and its router is gone)."""
    try:
        _, stats = collect_status([state["endpoint"]], state["run"], 1.5)
    except zenoh.ZError:
        return None
    return stats.get(role_id)


def _forge_future_weights(state) -> int:
    """Publish all-zero weights with version 10^9 on the run's key; returns that version."""
    session = open_session("peer", [], [state["endpoint"]])
    try:
        keys = Keys(state["run"])
        latest = wait_for(
            lambda: get_one(session, keys.weights, timeout=2.0), 30, "the learner's weights"
        )
        real = wire.decode(latest, wire.Weights, state["run"])
        zeros = {k: torch.zeros_like(v) for k, v in real.state_dict.items()}
        forged = wire.Weights(10**9, real.learner_step, zeros)
        publisher = declare_publisher(session, keys.weights, WEIGHTS)
        for _ in range(10):  # spread out: an actor keeps only the latest weights message
            publisher.put(wire.encode(forged, state["run"]))
            time.sleep(0.1)
        publisher.undeclare()
        return forged.version
    finally:
        session.close()


def test_kill_9_of_replay_loses_nothing_and_future_weights_are_refused(tmp_path):
    """Replay killed before its first snapshot comes back with everything it acknowledged
    (append log), the budget goes on where it was, no sequence gap; forged weights from the
    future are refused by every actor."""
    run_dir, proc = launch_cartpole(
        tmp_path, 2, "--steps", str(BUDGET), *FAST, "--set", "replay.snapshot_every_s=3000"
    )
    try:
        state = wait_for(lambda: launch_state(run_dir), 60, "launch.json")
        before = wait_for(
            lambda: (s := _stats(state, "replay/0")) and s["inserted"] >= 1000 and s,
            120,
            "replay to hold 1000 transitions",
        )
        assert before["snapshots_written"] == 0
        observer = open_session("peer", [], [state["endpoint"]])
        tokens = watch_alive(observer, Keys(state["run"]).alive("replay", "0"), history=True)
        wait_for(  # the observer sees replay's token before the kill, so it will see it go
            lambda: (s := tokens.recv(timeout=0.1)) and s.kind == zenoh.SampleKind.PUT,
            30,
            "replay's liveliness token",
            interval=0,
        )
        killed_at = time.monotonic()
        os.kill(state["services"]["replay/0"]["pid"], signal.SIGKILL)
        gone = wait_for(
            lambda: (s := tokens.recv(timeout=0.1)) and s.kind == zenoh.SampleKind.DELETE,
            30,
            "replay's liveliness token to go",
            interval=0,
        )
        token_latency = time.monotonic() - killed_at
        assert gone
        tokens.close()
        observer.close()
        restarted = wait_for(
            lambda: (s := launch_state(run_dir)) and s["services"]["replay/0"]["restarts"] >= 1,
            40,
            "the replay restart",
        )
        assert restarted
        after = wait_for(lambda: _stats(state, "replay/0"), 60, "the restarted replay")
        assert after["restored_from"] is None and after["replayed_from_log"] > 0
        assert after["size"] >= before["size"]
        wait_for(
            lambda: ((_stats(state, "actor/0") or {}).get("version") or 0) > 5,
            120,
            "the actors to adopt weights",
        )
        forged = _forge_future_weights(state)
        refused = wait_for(
            lambda: all(
                ((_stats(state, f"actor/{i}") or {}).get("future_versions_refused") or 0) >= 1
                for i in (0, 1)
            ),
            30,
            "both actors to refuse the forged version",
        )
        assert refused
        for i in (0, 1):
            assert _stats(state, f"actor/{i}")["version"] < forged
        assert proc.wait(timeout=300) == 0
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            proc.wait(timeout=120)
    final = stats_records(run_dir, "replay")[-1]
    lost = BUDGET - final["inserted"]
    updates = stats_records(run_dir, "learner")[-1]["step"]
    print(
        f"\nkill -9 replay at {before['inserted']} of {BUDGET} transitions (no snapshot yet): "
        f"{after['replayed_from_log']} batches re-inserted from the log; at the end inserted "
        f"{final['inserted']}, lost {lost}, gaps {final['gaps']}, duplicates "
        f"{final['duplicates']}; forged version {forged} refused by both actors; liveliness "
        f"token gone {token_latency:.2f} s after the kill; learner updates {updates}"
    )
    assert final["inserted"] == BUDGET and final["gaps"] == 0
    # The rate limiter's position came back too (SAMPLED records in the log): the learner made
    # no more updates than the schedule allows for the budget (one per transition after the
    # warm-up, plus the error window of 200 updates).
    assert updates <= BUDGET - 200 + 200 + 16, f"{updates} updates for {BUDGET} transitions"
    assert final["dropped_over_window"] == 0
