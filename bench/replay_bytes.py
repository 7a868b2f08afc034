"""Benchmark: bytes the replay keeps per transition, today and with `next/observation` stored
compactly, for the ATTN tracking observation (3 133 floats) and CartPole.

"Today" is measured on a real `ReplayCore` filled with a preset's `ActorCore` messages: the
bytes of every stored column per slot, in RAM (`replay.storage = "memory"`) and in the memmap
files (`"memmap"`, apparent size per slot), and the snapshot file per stored transition (the
memmap snapshot holds no rows). "Compact" is what exact compaction would keep: each
`next/observation` that is bit-for-bit the `observation` of the same env's next row in the
same message is replaced by a 4-byte row offset; the others (episode ends, a message's last
row per env) stay whole. The share that stays whole is counted on the same messages, by
comparing the bits, not assumed. Also the median wall time of one `sample(32)` from each
storage, the memmap files being in the page cache (a buffer larger than RAM reads from disk).

Run: ``deploy/venv-run python bench/replay_bytes.py [--messages K]``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch
from rich.console import Console
from rich.table import Table
from tensordict import TensorDict

from adfq.config import load_config
from services.actor.core import ActorCore
from services.replay.core import ReplayCore

OFFSET_BYTES = 4
"""An int32 offset to the row whose observation is this row's next observation."""


def messages(preset: str, count: int) -> tuple[list[TensorDict], int]:
    """`count` real actor messages of `preset` (50 transitions each) and the actor's env count."""
    cfg = load_config(None, ["name=bytes", "actor.transitions_per_message=50"], base=preset)
    actor = ActorCore(cfg, 0, incarnation=0)
    actor.set_weights(actor.net.state_dict(), 0)
    out = []
    while len(out) < count:
        batch = actor.step()
        if batch is not None:
            out.append(batch.data)
    actor.close()
    return out, actor.num_envs


def shared_rows(batch: TensorDict, num_envs: int) -> int:
    """Rows whose next observation is bit-for-bit the observation `num_envs` rows later."""
    obs, nxt = batch["observation"], batch["next", "observation"]
    later = obs[num_envs:].reshape(len(obs) - num_envs, -1).view(torch.uint8)
    same = (nxt[:-num_envs].reshape(len(obs) - num_envs, -1).view(torch.uint8) == later).all(1)
    return int(same.sum())


def sample_us(replay: ReplayCore, repeats: int = 200) -> float:
    """Median wall microseconds of one `sample(32)`."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        replay.sample(32)
        times.append(time.perf_counter() - t0)
    return sorted(times)[len(times) // 2] * 1e6


def measure(preset: str, count: int, folder: Path) -> dict[str, float]:
    """Bytes per stored transition of one preset: RAM, memmap files, snapshots, compact."""
    batches, num_envs = messages(preset, count)
    rows = sum(len(b) for b in batches)
    cfg = load_config(None, [f"replay.capacity={rows}"], base=preset).replay
    memory = ReplayCore(cfg, seed=0)
    memmap_dir = folder / preset / "memmap"
    memmap = ReplayCore(cfg.model_copy(update={"storage": "memmap"}), memmap_dir=memmap_dir)
    for batch in batches:
        memory.add(batch)
        memmap.add(batch)
    stored = memory.snapshot_state().data  # every stored column [rows, ...], flattened keys
    per_slot = sum(v.element_size() * v[0].numel() for v in stored.values())
    files = sum(p.stat().st_size for p in memmap_dir.rglob("*.memmap"))
    obs_bytes = stored["observation"].element_size() * stored["observation"][0].numel()
    shared = sum(shared_rows(b, num_envs) for b in batches)
    snap_memory = memory.snapshot(folder / preset / "memory.safetensors").stat().st_size
    snap_memmap = memmap.snapshot(folder / preset / "memmap.safetensors").stat().st_size
    return {
        "obs_floats": stored["observation"][0].numel(),
        "rows": rows,
        "memory": per_slot,
        "memmap": files / rows,
        "snap_memory": snap_memory / rows,
        "snap_memmap": snap_memmap / rows,
        "shared": shared / rows,
        "compact": per_slot - shared / rows * (obs_bytes - OFFSET_BYTES),
        "sample_memory": sample_us(memory),
        "sample_memmap": sample_us(memmap),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--messages", type=int, default=40, help="50-transition messages")
    args = parser.parse_args()
    torch.set_num_threads(1)
    table = Table(title="replay bytes per stored transition")
    columns = (
        "preset",
        "obs floats",
        "transitions",
        "RAM (memory)",
        "memmap files",
        "snapshot, memory",
        "snapshot, memmap",
        "next obs shared",
        "compact",
        "compact / today",
        "sample(32) µs, memory / memmap",
    )
    for col in columns:
        table.add_column(col, justify="right")
    with tempfile.TemporaryDirectory() as tmp:
        for preset in ("attn", "cartpole"):
            r = measure(preset, args.messages, Path(tmp))
            table.add_row(
                preset,
                f"{r['obs_floats']:,}",
                f"{r['rows']:,}",
                f"{r['memory']:,.0f}",
                f"{r['memmap']:,.0f}",
                f"{r['snap_memory']:,.0f}",
                f"{r['snap_memmap']:,.1f}",
                f"{r['shared']:.1%}",
                f"{r['compact']:,.0f}",
                f"{r['compact'] / r['memory']:.2f}",
                f"{r['sample_memory']:.0f} / {r['sample_memmap']:.0f}",
            )
    Console(width=180).print(table)


if __name__ == "__main__":
    main()
