"""`adfq-train launch --backend ray` on a simulated two-node Ray cluster (real Ray, real Zenoh).

The head offers `adfq_storage` (the run folder's node), the second node two `adfq_actor` slots,
so placement is visible: actors on the second node, replay, learner and evaluator on the head.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

pytest.importorskip("ray")

from services.plumbing.rundir import RunDir  # noqa: E402
from services.runners.ray_sim import add_actor_node, storage_head  # noqa: E402
from services.watchers.status import collect_status  # noqa: E402
from tests.services.helpers import FAST, cli, launch_state, start_launch, stats_records, wait_for  # noqa: E402

pytestmark = pytest.mark.slow

STORAGE_ROLES = ("replay/0", "learner/0", "evaluator/0")
LIGHT = ["--set", "learner.train_freq=4", "--set", "evaluator.every_steps=500"]
"""Fewer updates and evaluations per step than FAST: the run is about placement and faults."""


@pytest.fixture(scope="module")
def cluster():
    """A head with `adfq_storage` and a worker node with 2 `adfq_actor` slots; their node ids."""
    made = storage_head()
    try:
        worker = add_actor_node(made, 2)
        yield made.address, made.head_node.node_id, worker.node_id
    finally:
        made.shutdown()


def _ray_args(address: str, actors: int, *extra: str) -> list[str]:
    return [
        "--backend",
        "ray",
        "--address",
        address,
        "--actors",
        str(actors),
        "--preset",
        "cartpole",
        "--env",
        "adfq/StochasticCartPole-v0",
        *FAST,
        *LIGHT,
        *extra,
    ]


def test_a_ray_launch_places_the_services_and_runs_to_its_budget(tmp_path, cluster):
    address, head, worker = cluster
    run_dir, budget = tmp_path / "run", 1500
    done = subprocess.run(
        cli("launch", "--run-dir", str(run_dir), *_ray_args(address, 2, "--steps", str(budget))),
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert "step budget reached" in done.stderr
    placed = {name: s["node"] for name, s in launch_state(run_dir)["services"].items()}
    assert placed["actor/0"] == placed["actor/1"] == worker
    assert all(placed[name] == head for name in STORAGE_ROLES), placed
    replay = stats_records(run_dir, "replay")[-1]
    assert budget <= replay["inserted"] < budget + 50
    assert replay["gaps"] == 0 and replay["rejected"] == 0 and replay["dropped_over_window"] == 0
    assert stats_records(run_dir, "learner")[-1]["version"] >= 1


def _parent(pid: int) -> int:
    """The parent pid of `pid` (a service's parent is the Ray worker hosting it)."""
    stat = Path(f"/proc/{pid}/stat").read_text()
    return int(stat.rsplit(")", 1)[1].split()[1])


@pytest.mark.parametrize("victim", ["service", "host"])
def test_a_killed_actor_under_ray_is_restarted_on_its_node_and_counted(tmp_path, cluster, victim):
    """kill -9 of an actor's process, or of the Ray worker hosting it (the service then gets
    its parent-death signal): the launcher starts it again on a node with a slot."""
    address, _, worker = cluster
    run_dir = tmp_path / "run"
    run_dir.parent.mkdir(exist_ok=True)
    proc = start_launch(run_dir, *_ray_args(address, 1, "--minutes", "4"))
    try:
        state = wait_for(lambda: launch_state(run_dir), 90, "launch.json")

        def replay_stats():
            return collect_status([state["endpoint"]], state["run"], 1.0)[1].get("replay/0")

        wait_for(lambda: "0" in (replay_stats() or {}).get("actors", {}), 120, "actor 0's inserts")
        killed = state["services"]["actor/0"]["pid"]
        target = killed if victim == "service" else _parent(killed)
        if victim == "host":
            assert "ServiceHost" in Path(f"/proc/{target}/cmdline").read_text(errors="replace")
        os.kill(target, signal.SIGKILL)
        replay = wait_for(
            lambda: (s := replay_stats()) and s["actors"]["0"]["restarts"] >= 1 and s,
            90,
            "replay to see the killed actor's new incarnation",
        )
        assert replay["gaps"] == 0
        state = launch_state(run_dir)["services"]["actor/0"]
        assert state["restarts"] >= 1 and state["pid"] != killed and state["node"] == worker
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=120) == 0
    log = (run_dir.parent / f"{run_dir.name}-launch.log").read_text()
    assert "actor/0 exited with -9; restart in 1 s" in log, log[-2000:]


def test_a_cluster_without_enough_actor_slots_is_refused(tmp_path, cluster):
    """Checked before any service starts, in one line that names what is missing."""
    from adfq.config import load_config
    from services.runners.ray_backend import RaySpawner, RayUnavailable

    cfg = load_config(None, [], base="cartpole")
    with pytest.raises(
        RayUnavailable, match="3 actors need 3 adfq_actor slots; the cluster offers 2"
    ):
        RaySpawner(cfg, tmp_path, 3, cluster[0])


def _reached(run_dir: Path, seen: int) -> int:
    """The most transitions a killed run is known to have inserted (`seen` live, its budget file,
    its replay's recorded stats): a resume budget above it has work left, however fast the host."""
    budget_file = RunDir(run_dir).budget
    saved = json.loads(budget_file.read_text()).get("inserted", 0) if budget_file.exists() else 0
    recorded = [r["inserted"] for r in stats_records(run_dir, "replay")]
    return max([seen, saved, *recorded])


def test_a_killed_ray_launcher_leaves_no_service_and_resume_finishes_the_budget(tmp_path, cluster):
    """kill -9 of the launcher: Ray ends the dead driver's hosts, each host's service gets its
    parent-death signal, and nothing of the run survives; ``--resume --steps N`` then runs to N.

    The first launch has a time budget only: a step budget could be spent before the kill lands."""
    address, _, _ = cluster
    run_dir = tmp_path / "run"
    run_dir.parent.mkdir(exist_ok=True)
    proc = start_launch(run_dir, *_ray_args(address, 2, "--minutes", "4"))
    state = wait_for(lambda: launch_state(run_dir), 90, "launch.json")

    def inserted() -> int:
        replay = collect_status([state["endpoint"]], state["run"], 1.0)[1].get("replay/0")
        return (replay or {}).get("inserted", 0)

    wait_for(lambda: inserted() > 0, 120, "the first inserts")
    seen = inserted()
    pids = [s["pid"] for s in launch_state(run_dir)["services"].values()]
    assert len(pids) == 5 and all(pids)
    proc.kill()
    proc.wait(timeout=10)
    killed = time.monotonic()

    def alive() -> list[int]:
        found = []
        for pid in pids:
            try:
                os.kill(pid, 0)
                found.append(pid)
            except ProcessLookupError:
                pass
        return found

    wait_for(lambda: not alive(), 60, "every service of the run to stop")
    print(f"every service gone {time.monotonic() - killed:.1f} s after the launcher's kill -9")
    budget = 2 * _reached(run_dir, seen) + 5000  # room for inserts after the last sighting
    done = subprocess.run(
        cli(
            "launch",
            "--run-dir",
            str(run_dir),
            "--resume",
            *_ray_args(address, 2, "--steps", str(budget)),
        ),
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert "step budget reached" in done.stderr
    replay = stats_records(run_dir, "replay")[-1]
    assert budget <= replay["inserted"] < budget + 100 and replay["gaps"] == 0


def test_a_killed_node_s_actors_come_back_on_another_node_with_slots(tmp_path):
    """kill -9 of a worker node (its raylet and workers, so its hosts and their services): the
    launcher restarts its actors, and Ray places them on a node that still offers slots."""
    made = storage_head()
    try:
        doomed = add_actor_node(made, 1)
        run_dir = tmp_path / "run"
        run_dir.parent.mkdir(exist_ok=True)
        proc = start_launch(run_dir, *_ray_args(made.address, 1, "--minutes", "4"))
        try:
            state = wait_for(lambda: launch_state(run_dir), 90, "launch.json")

            def replay_stats():
                return collect_status([state["endpoint"]], state["run"], 1.0)[1].get("replay/0")

            wait_for(lambda: "0" in (replay_stats() or {}).get("actors", {}), 120, "inserts")
            assert launch_state(run_dir)["services"]["actor/0"]["node"] == doomed.node_id
            spare = add_actor_node(made, 1)
            made.remove_node(doomed, allow_graceful=False)

            def moved():
                actor = launch_state(run_dir)["services"]["actor/0"]
                stats = replay_stats() or {}
                restarted = stats.get("actors", {}).get("0", {}).get("restarts", 0) >= 1
                return actor["node"] == spare.node_id and restarted and actor

            actor = wait_for(moved, 180, "actor 0 to come back on the spare node")
            assert actor["restarts"] >= 1
            assert (replay_stats() or {})["gaps"] == 0
        finally:
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(timeout=120) == 0
    finally:
        made.shutdown()
