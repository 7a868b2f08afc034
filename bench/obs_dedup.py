"""Benchmark: is sending each observation once (not as `observation` and again as the previous
transition's `next.observation`) worth it for the ATTN observation?

Per 50-transition batch of real ATTN (`attn` preset, 3 133 floats per observation) and CartPole
transitions from `ActorCore`, CPU time of every step a batch takes from the actor to replay
storage: `wire.encode`, the replay log's append (zstd + write, to a temp folder), `wire.decode`,
`ReplayCore.add`. "Obs once" is the best case of the alternative: the batch without its
`next.observation` column (the actor would send observations [N + 1] when no episode ends in
the batch), written and read with bare safetensors (none of the wire's checks, so its encode and
decode are a lower bound), plus rebuilding that column on the replay side (`torch.cat`), since
replay stores and samples both (TorchRL layout). Also the CPU time of `ActorCore.step` per
batch, to put the saving in proportion: the fraction of the actor's time it would save.

Run: ``.venv/bin/python bench/obs_dedup.py [--repeats K]``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import torch
from rich.console import Console
from rich.table import Table

from adfq.config import load_config
from services.actor.core import ActorCore
from services.plumbing import wire
from services.replay.core import ReplayCore
from services.replay.log import ReplayLog

BATCH = 50


def cpu_us(fn: Callable[[], object], repeats: int) -> float:
    """Median thread-CPU microseconds of `fn` over `repeats` calls (after one warm-up)."""
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.thread_time()
        fn()
        times.append(time.thread_time() - t0)
    return sorted(times)[len(times) // 2] * 1e6


def measure(preset: str, repeats: int, folder: Path) -> dict[str, float]:
    """Per-batch costs, full layout and deduplicated, for one preset's env and network."""
    cfg = load_config(None, ["name=dedup", f"actor.transitions_per_message={BATCH}"], base=preset)
    actor = ActorCore(cfg, 0, incarnation=1)
    actor.set_weights(actor.net.state_dict(), 0)
    batch = None
    t0, steps0 = time.thread_time(), actor.env_steps
    while batch is None or actor.env_steps - steps0 < 4 * BATCH:
        batch = actor.step() or batch
    step_us = (time.thread_time() - t0) / (actor.env_steps - steps0) * 1e6
    assert batch is not None
    deduped = batch.data.exclude(("next", "observation"))
    last = batch.data["next", "observation"][-1:]
    full = wire.encode(batch, cfg.name)
    log = ReplayLog(folder / preset, fsync_every_s=None)
    replay = ReplayCore(cfg.replay_schedule(), seed=0)
    decoded = wire.decode(full, wire.TransitionBatch, cfg.name)

    def rebuild() -> None:
        obs = deduped["observation"]
        deduped.set(("next", "observation"), torch.cat([obs[1:], last]))

    flat = {k: v.numpy() for k, v in deduped.flatten_keys(".").items()}
    flat["last_observation"] = last.numpy()
    from safetensors.numpy import load, save

    half = save(flat)
    row = {
        "step_us": step_us,
        "bytes": len(full),
        "bytes_dedup": len(half),
        "encode": cpu_us(lambda: wire.encode(batch, cfg.name), repeats),
        "encode_dedup": cpu_us(lambda: save(flat), repeats),
        "log": cpu_us(lambda: log.append(full), repeats),
        "log_dedup": cpu_us(lambda: log.append(half), repeats),
        "decode": cpu_us(lambda: wire.decode(full, wire.TransitionBatch, cfg.name), repeats),
        "decode_dedup": cpu_us(lambda: (load(half), rebuild()), repeats),
        "insert": cpu_us(lambda: replay.add(decoded.data), repeats),
    }
    log.close()
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=200)
    args = parser.parse_args()
    torch.set_num_threads(1)
    console = Console(width=140)
    table = Table(title=f"per {BATCH}-transition batch, CPU microseconds (median)")
    for col in (
        "preset",
        "layout",
        "bytes",
        "encode",
        "log append",
        "decode",
        "insert",
        "total",
        "actor env-step time per batch",
        "saving / actor time",
    ):
        table.add_column(col, justify="right")
    with tempfile.TemporaryDirectory() as tmp:
        for preset in ("cartpole", "attn"):
            r = measure(preset, args.repeats, Path(tmp))
            actor_us = r["step_us"] * BATCH
            full = r["encode"] + r["log"] + r["decode"] + r["insert"]
            dedup = r["encode_dedup"] + r["log_dedup"] + r["decode_dedup"] + r["insert"]
            for name, total, key in (("full", full, ""), ("obs once", dedup, "_dedup")):
                table.add_row(
                    preset,
                    name,
                    f"{r['bytes' + key]:,}",
                    f"{r['encode' + key]:.0f}",
                    f"{r['log' + key]:.0f}",
                    f"{r['decode' + key]:.0f}",
                    f"{r['insert']:.0f}",
                    f"{total:.0f}",
                    f"{actor_us:,.0f}",
                    "" if not key else f"{(full - dedup) / actor_us:.1%}",
                )
    console.print(table)


if __name__ == "__main__":
    main()
