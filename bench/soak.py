"""Soak: a long run of the default topology, watched for memory growth and uncounted loss.

Starts `adfq-train launch` exactly as a user does (a real subprocess; default preset and two
actors unless told otherwise), and every `--interval` seconds records each service's resident
memory (`/proc/<pid>/status` VmRSS, found through `launch.json`, across restarts) and the
replay's and learner's counters from their stats. At the end it reads the services' final
stats from the run's MCAP files and checks:

* bounded memory: every service's RSS at the end is within `--rss-slack` (fraction, plus 40 MB)
  of its RSS once the replay is full or a third of the run has passed, whichever is later
  (replay's capacity is set small enough by default to fill early, so its buffer's growth is
  not mistaken for a leak);
* no uncounted loss: for each actor, every message of its last incarnation was inserted or is
  counted (`messages + gaps + duplicates` at replay covers `seq`), and nothing was dropped by
  replay's hold bound.

Writes `soak.csv`, `soak.png` (RSS per service, replay and learner rates over time) and
`soak.json` (the checks) into `--out`, prints a table, and exits 1 when a check fails.

Run: ``.venv/bin/python bench/soak.py [--minutes 30] [--preset attn] [--out DIR]``.
"""

from __future__ import annotations

import argparse
import csv
import json
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from services.plumbing.rundir import RunDir
from services.plumbing.stats import ActorStats, LearnerStats, ReplayStats
from services.plumbing.transport import open_session
from services.watchers.decode import read_recordings
from services.watchers.model import RunModel
from services.watchers.sources import StatsStream

console = Console()
EXTRA_RSS_MB = 40.0


def rss_mb(pid: int) -> float | None:
    """Resident memory of a process in MB (None if it is gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def final_stats(run_dir: Path, role: str) -> dict[str, Any]:
    """Each service of `role`'s last recorded stats, by 'role/id', as its stats model."""
    model = RunModel(run_dir.name, window=1)
    for record in read_recordings(run_dir):
        if record.kind == "stats" and record.role == role:
            model.take(record)
    return {name: s.model for name, s in model.services.items() if s.model is not None}


def uncounted_loss(actors: dict[str, ActorStats], replay: ReplayStats) -> dict[str, int]:
    """Per actor: messages of its last incarnation neither inserted nor counted at replay."""
    loss = {}
    for stats in actors.values():
        actor_id = str(stats.actor_id)
        track = replay.actors.get(actor_id, {})
        if str(track.get("incarnation")) != str(stats.incarnation):
            loss[actor_id] = stats.seq
            continue
        seen = track["last_seq"] + 1
        loss[actor_id] = max(stats.seq - seen, 0)
    return loss


def main(argv: list[str] | None = None) -> int:
    """Run the soak; returns the exit code (1: a check failed or the launch did)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=30.0, help="length of the run")
    parser.add_argument("--preset", default="attn", help="launch preset (attn: the default)")
    parser.add_argument("--actors", type=int, default=2, help="actor processes")
    parser.add_argument("--capacity", type=int, default=2000, help="replay capacity (fills early)")
    parser.add_argument("--interval", type=float, default=5.0, help="seconds between samples")
    parser.add_argument("--rss-slack", type=float, default=0.25, help="RSS growth allowed")
    parser.add_argument("--out", type=Path, default=Path("bench/out/soak"), help="output folder")
    args = parser.parse_args(argv)
    minutes, preset, actors, capacity = args.minutes, args.preset, args.actors, args.capacity
    interval, rss_slack, out = args.interval, args.rss_slack, args.out
    out.mkdir(parents=True, exist_ok=True)
    run_dir = out / "run"
    if run_dir.exists():
        console.print(f"[red]{run_dir} exists; pick another --out[/red]")
        return 2
    argv = [sys.executable, "-m", "services.cli", "launch", "--run-dir", str(run_dir)]
    argv += ["--preset", preset, "--actors", str(actors), "--minutes", str(minutes)]
    argv += ["--steps", str(10**9), "--set", f"replay.capacity={capacity}"]
    with open(out / "launch.log", "wb") as log:
        proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT)
    rows: list[dict] = []
    started = time.monotonic()
    try:
        while not RunDir(run_dir).launch_state.exists():
            if proc.poll() is not None:
                console.print(f"[red]launch exited {proc.returncode}; see {out}/launch.log")
                return 1
            time.sleep(0.5)
        state = json.loads(RunDir(run_dir).launch_state.read_text())
        rows = _watch(proc, run_dir, state, interval, started)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=180)
    verdict = _check(rows, run_dir, capacity, rss_slack)
    verdict["launch_exit"] = proc.returncode
    _write(out, rows, verdict)
    return 0 if proc.returncode == 0 and verdict["ok"] else 1


def _watch(proc, run_dir: Path, state: dict, interval: float, started: float) -> list[dict]:
    model = RunModel(state["run"], window=1)
    rows: list[dict] = []
    with open_session("peer", [], [state["endpoint"]]) as session:
        stream = StatsStream(session, state["run"], evals=False, alive=False)
        next_sample = time.monotonic()
        while proc.poll() is None:
            for _, record in stream.drain(limit=1000):
                model.take(record)
            if time.monotonic() >= next_sample:
                next_sample += interval
                latest = {name: sv.model for name, sv in model.services.items()}
                rows.append(_sample(run_dir, latest, time.monotonic() - started))
                _progress(rows[-1])
            time.sleep(0.2)
        stream.close()
    return rows


def _sample(run_dir: Path, latest: dict[str, Any], t: float) -> dict:
    try:
        services = json.loads(RunDir(run_dir).launch_state.read_text())["services"]
    except (OSError, ValueError):
        services = {}
    replay, learner = latest.get("replay/0"), latest.get("learner/0")
    row: dict[str, Any] = {"t_s": round(t, 1)}
    if isinstance(replay, ReplayStats):
        row |= {
            "replay_size": replay.size,
            "inserted": replay.inserted,
            "insert_per_s": replay.insert_per_s,
            "gaps": replay.gaps,
            "dropped": replay.dropped_over_window,
        }
    else:
        row |= dict.fromkeys(("replay_size", "inserted", "insert_per_s", "gaps", "dropped"))
    if isinstance(learner, LearnerStats):
        row |= {"updates_per_s": learner.updates_per_s, "learner_step": learner.step}
    else:
        row |= dict.fromkeys(("updates_per_s", "learner_step"))
    for name, info in services.items():
        row[f"rss_mb:{name}"] = rss_mb(info["pid"]) if info.get("pid") else None
        row[f"restarts:{name}"] = info.get("restarts")
    return row


def _progress(row: dict) -> None:
    rss = {k.split(":", 1)[1]: v for k, v in row.items() if k.startswith("rss_mb:") and v}
    worst = max(rss.items(), key=lambda kv: kv[1]) if rss else ("-", 0.0)
    console.print(
        f"t={row['t_s']:7.1f} s  inserted {row['inserted']}  size {row['replay_size']}  "
        f"gaps {row['gaps']}  dropped {row['dropped']}  updates/s {row['updates_per_s']}  "
        f"largest RSS {worst[0]} {worst[1]:.0f} MB"
    )


def _check(rows: list[dict], run_dir: Path, capacity: int, slack: float) -> dict:
    names = sorted({k.split(":", 1)[1] for r in rows for k in r if k.startswith("rss_mb:")})
    full_at = next((r["t_s"] for r in rows if (r["replay_size"] or 0) >= capacity), None)
    warm_t = max(full_at or 0.0, rows[-1]["t_s"] / 3 if rows else 0.0)
    growth = {}
    for name in names:
        series = [(r["t_s"], r.get(f"rss_mb:{name}")) for r in rows]
        series = [(t, v) for t, v in series if v is not None]
        warm = [v for t, v in series if t >= warm_t]
        if len(warm) < 2:
            continue
        growth[name] = {"warm_mb": round(warm[0], 1), "end_mb": round(warm[-1], 1)}
        growth[name]["ok"] = warm[-1] <= warm[0] * (1 + slack) + EXTRA_RSS_MB
    replay = final_stats(run_dir, "replay").get("replay/0") or ReplayStats()
    loss = uncounted_loss(final_stats(run_dir, "actor"), replay)
    verdict = {
        "samples": len(rows),
        "replay_full_at_s": full_at,
        "rss": growth,
        "uncounted_loss": loss,
        "gaps": replay.gaps,
        "dropped_over_window": replay.dropped_over_window,
        "inserted": replay.inserted,
    }
    verdict["ok"] = bool(
        growth
        and all(g["ok"] for g in growth.values())
        and loss
        and not any(loss.values())
        and replay.dropped_over_window == 0
    )
    return verdict


def _write(out: Path, rows: list[dict], verdict: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    columns = sorted({k for r in rows for k in r}, key=lambda k: (k != "t_s", k))
    with open(out / "soak.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)
    (out / "soak.json").write_text(json.dumps(verdict, indent=2))
    fig, (ax_rss, ax_rate) = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    t = [r["t_s"] / 60 for r in rows]
    for name in verdict["rss"]:
        ax_rss.plot(t, [r.get(f"rss_mb:{name}") for r in rows], label=name)
    ax_rss.set_ylabel("RSS (MB)")
    ax_rss.legend(fontsize=8)
    ax_rate.plot(t, [r["insert_per_s"] for r in rows], label="replay inserts/s")
    ax_rate.plot(t, [r["updates_per_s"] for r in rows], label="learner updates/s")
    ax_rate.set_xlabel("minutes")
    ax_rate.legend(fontsize=8)
    fig.suptitle("soak: memory and throughput")
    fig.tight_layout()
    fig.savefig(out / "soak.png", dpi=100)
    table = Table(title=f"soak ({'ok' if verdict['ok'] else 'FAILED'})")
    for column in ("service", "RSS after warm-up (MB)", "RSS at end (MB)", "bounded"):
        table.add_column(column)
    for name, g in verdict["rss"].items():
        table.add_row(name, str(g["warm_mb"]), str(g["end_mb"]), "yes" if g["ok"] else "NO")
    console.print(table)
    console.print(
        f"inserted {verdict['inserted']}, gaps {verdict['gaps']}, dropped "
        f"{verdict['dropped_over_window']}, uncounted loss per actor {verdict['uncounted_loss']}"
        f"; {out}/soak.png"
    )


if __name__ == "__main__":
    sys.exit(main())
