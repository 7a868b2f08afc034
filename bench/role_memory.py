"""Memory per role: the main job with torch or numpy actors and evaluator, side by side.

Runs `adfq-train launch` twice as a user does (a real subprocess, the default `attn` preset,
`--actors N`, a short `--steps` budget), once with `--set actor.network=torch --set
evaluator.network=torch` and once with the defaults (`numpy`), and samples every service's
`/proc/<pid>/smaps_rollup` each second (found through `launch.json`). Per role it reports the
peak RSS (what `top` shows; shared library pages count in every process), PSS (shared pages
split between the processes that map them) and USS (pages only this process holds: what one
more actor costs), then how many actors of each kind fit beside one learner, replay and
evaluator in `--memory-gb`.

Run: ``deploy/venv-run python bench/role_memory.py [--actors 2] [--steps 3000] [--memory-gb 24]``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rich.console import Console
from rich.table import Table

console = Console()
FIELDS = {"Rss": "rss", "Pss": "pss", "Private_Clean": "uss", "Private_Dirty": "uss"}


def memory_mb(pid: int) -> dict[str, float] | None:
    """RSS, PSS and USS of a process in MB from smaps_rollup (None once it is gone)."""
    try:
        text = Path(f"/proc/{pid}/smaps_rollup").read_text()
    except OSError:
        return None
    out = {"rss": 0.0, "pss": 0.0, "uss": 0.0}
    for line in text.splitlines():
        key, _, rest = line.partition(":")
        if key in FIELDS:
            out[FIELDS[key]] += int(rest.split()[0]) / 1024
    return out


def run(network: str, actors: int, steps: int) -> dict[str, dict[str, float]]:
    """Peak memory per service of one short main job whose actors and evaluator play the
    `network` kind."""
    run_dir = Path(tempfile.mkdtemp(prefix=f"role-memory-{network}-"))
    argv = [
        *(sys.executable, "-m", "services.cli", "launch", "--actors", str(actors)),
        *("--steps", str(steps), "--run-dir", str(run_dir)),
        *("--set", f"actor.network={network}", "--set", f"evaluator.network={network}"),
    ]
    log = run_dir / "launch.log"
    with log.open("w") as out:
        proc = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT)
        peaks = _watch(proc, run_dir)
    tail = log.read_text()[-2000:]
    shutil.rmtree(run_dir, ignore_errors=True)
    if proc.returncode != 0:
        raise SystemExit(f"launch with {network} actors and evaluator failed:\n{tail}")
    return peaks


def _watch(proc: subprocess.Popen, run_dir: Path) -> dict[str, dict[str, float]]:
    """Each service's peak memory, sampled every second until the launcher exits."""
    peaks: dict[str, dict[str, float]] = {}
    while proc.poll() is None:
        try:
            services = json.loads((run_dir / "launch.json").read_text())["services"]
        except (OSError, ValueError, KeyError):
            services = {}
        for name, info in services.items():
            sample = memory_mb(info["pid"]) if info.get("pid") else None
            if sample:
                peak = peaks.setdefault(name, dict.fromkeys(sample, 0.0))
                for key, value in sample.items():
                    peak[key] = max(peak[key], value)
        time.sleep(1.0)
    return peaks


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--actors", type=int, default=2)
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--memory-gb", type=float, default=24.0)
    args = parser.parse_args()
    results = {net: run(net, args.actors, args.steps) for net in ("torch", "numpy")}
    table = Table(title=f"peak memory per service, MB (attn preset, {args.actors} actors)")
    table.add_column("service")
    for net in results:
        for key in ("rss", "pss", "uss"):
            table.add_column(f"{net} {key.upper()}", justify="right")
    table.add_column("RSS numpy ÷ torch", justify="right")
    for name in sorted(results["torch"]):
        t, n = results["torch"][name], results["numpy"].get(name, {})
        cells = [f"{d.get(k, float('nan')):.0f}" for d in (t, n) for k in ("rss", "pss", "uss")]
        table.add_row(name, *cells, f"{n.get('rss', float('nan')) / t['rss']:.2f}")
    console.print(table)
    for net, peaks in results.items():
        others = sum(v["pss"] for k, v in peaks.items() if not k.startswith("actor/"))
        actor_uss = max(v["uss"] for k, v in peaks.items() if k.startswith("actor/"))
        fit = int((args.memory_gb * 1024 - others) // actor_uss)
        console.print(
            f"{net} actors: one more costs {actor_uss:.0f} MB (USS); beside the other services "
            f"({others:.0f} MB PSS) {fit} fit in {args.memory_gb:.0f} GB"
        )


if __name__ == "__main__":
    main()
