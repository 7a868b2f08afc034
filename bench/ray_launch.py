"""Benchmark: the same CartPole launch on this machine and placed by Ray (`--backend ray`).

Ray starts a simulated two-node cluster on this machine (``ray.cluster_utils.Cluster``: a head
with ``adfq_storage``, a worker node with ``adfq_actor`` slots), whose start-up is timed. Then
the launches take turns, local and Ray, each to the same step budget in its own run folder.
For each it prints the wall time of the whole command, the time to the first inserted
transition, and the run's steady rate: replay's inserted transitions per second between its
first and last stats record (what the services do once started). The ratio Ray / local of the
steady rate is the figure issue 20 asks for (goal >= 0.9).

Run: ``deploy/venv-run python bench/ray_launch.py [--steps 20000] [--actors 2] [--rounds 2]``.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from services.plumbing.recording import read_messages, recording_files
from services.plumbing.rundir import RunDir
from services.runners.ray_sim import add_actor_node, storage_head


def replay_rate(run_dir: Path) -> tuple[float, float]:
    """(seconds from the first replay record to its first insert, inserted/s after that)."""
    points = []
    for path in recording_files(RunDir(run_dir).recordings):
        if path.name.startswith("replay-"):
            for topic, time_ns, values in read_messages(path):
                if topic.startswith("/stats/replay/"):
                    points.append((time_ns / 1e9, values["inserted"]))
    points.sort()
    started = [(t, n) for t, n in points if n > 0]
    (t0, n0), (t1, n1) = started[0], started[-1]
    return t0 - points[0][0], (n1 - n0) / max(t1 - t0, 1e-9)


def launch(run_dir: Path, steps: int, actors: int, ray_address: str | None) -> dict[str, float]:
    """One `adfq-train launch` to `steps`; its wall time and replay's rates."""
    argv = [sys.executable, "-m", "services.cli", "launch", "--run-dir", str(run_dir)]
    argv += ["--preset", "cartpole", "--actors", str(actors), "--steps", str(steps)]
    if ray_address:
        argv += ["--backend", "ray", "--address", ray_address]
    start = time.perf_counter()
    done = subprocess.run(argv, capture_output=True, text=True, timeout=1800)
    wall = time.perf_counter() - start
    if done.returncode != 0:
        raise SystemExit(f"launch failed ({done.returncode}):\n{done.stderr[-2000:]}")
    to_first, rate = replay_rate(run_dir)
    return {"wall_s": wall, "to_first_insert_s": to_first, "inserted_per_s": rate}


def main() -> None:
    """Start the cluster, alternate local and Ray launches, print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--actors", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    start = time.perf_counter()
    cluster = storage_head()
    add_actor_node(cluster, args.actors)
    cluster_s = time.perf_counter() - start
    results: dict[str, list[dict[str, float]]] = {"local": [], "ray": []}
    try:
        with tempfile.TemporaryDirectory(prefix="ray-launch-") as tmp:
            for i in range(args.rounds):
                for mode, address in (("local", None), ("ray", cluster.address)):
                    got = launch(Path(tmp) / f"{mode}-{i}", args.steps, args.actors, address)
                    results[mode].append(got)
                    print(f"round {i} {mode}: " + ", ".join(f"{k} {v:.1f}" for k, v in got.items()))
    finally:
        cluster.shutdown()
    print(f"\nRay cluster start-up (head + one worker node): {cluster_s:.1f} s")
    print(f"CartPole, {args.actors} actors, {args.steps} steps, median of {args.rounds} rounds\n")
    print("| backend | wall s | to first insert s | inserted/s |")
    print("|---|---:|---:|---:|")
    med = {
        mode: {k: statistics.median(r[k] for r in runs) for k in runs[0]}
        for mode, runs in results.items()
    }
    for mode, m in med.items():
        print(
            f"| {mode} | {m['wall_s']:.1f} | {m['to_first_insert_s']:.1f} | "
            f"{m['inserted_per_s']:.0f} |"
        )
    ratio = med["ray"]["inserted_per_s"] / med["local"]["inserted_per_s"]
    print(
        f"\nsteady rate Ray / local: {ratio:.2f} (goal >= 0.9); "
        f"wall Ray - local: {med['ray']['wall_s'] - med['local']['wall_s']:+.1f} s"
    )


if __name__ == "__main__":
    main()
