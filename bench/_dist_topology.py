"""Process plumbing of `bench/distributed.py`: service subprocesses, their stats and CPU time.

`start_service` runs a service exactly as a user does (`python -m services.cli <role> --run-dir
D --connect <router>`, the launcher's `service_argv`), `stop_services` ends them with SIGTERM and
waits (so learner checkpoints and replay snapshots are written as in a real shutdown).
`StatsWatcher` keeps every stats message of a run (`stats/<role>/<id>`, decoded and kept by the
run model of `services.watchers`) with its wall-clock stamp, so a counter's rate over a
measurement window comes from the services' own counters (`env_steps`, `inserted`, `step`).
`measure_window` samples the CPU time of each process (`/proc/<pid>/stat`, user + system, all
threads) and of the whole machine (`/proc/stat`) at both ends of a window, which is how the
benchmark says which process limits throughput. Thesis ch. 5 (the distributed deep ADFQ
data flow); no equations.
"""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import zenoh

from adfq.config import RunConfig, dump_toml
from services.runners.launch import service_argv
from services.watchers.model import RunModel
from services.watchers.sources import StatsStream

REPO = Path(__file__).resolve().parents[1]
"""The repository root: services run from here."""
_TICK = os.sysconf("SC_CLK_TCK")
HISTORY = 100_000
"""Stats messages kept per service: hours of a benchmark at one message a second."""


def cpu_seconds(pid: int) -> float:
    """User + system CPU seconds used so far by process `pid` (all its threads).

    Raises:
        FileNotFoundError: the process is gone.
    """
    text = Path(f"/proc/{pid}/stat").read_text()
    fields = text[text.rindex(")") + 2 :].split()  # the command name may hold spaces
    return (int(fields[11]) + int(fields[12])) / _TICK


def machine_seconds() -> tuple[float, float]:
    """(busy CPU seconds, all CPU seconds) of the whole machine since boot, summed over cores."""
    values = [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:9]]
    idle = values[3] + values[4]  # idle + iowait
    return (sum(values) - idle) / _TICK, sum(values) / _TICK


def write_config(cfg: RunConfig, run_dir: Path) -> None:
    """Write the run's `config.toml`, which every service of the run then reads."""
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.toml").write_text(dump_toml(cfg))


def child_io(log: IO[bytes]) -> dict[str, Any]:
    """`subprocess` keywords of a benchmark child: run from the repository, output to `log`,
    one OpenMP thread."""
    return {
        "cwd": REPO,
        "stdout": log,
        "stderr": subprocess.STDOUT,
        "env": {**os.environ, "OMP_NUM_THREADS": "1"},
    }


@dataclass
class Service:
    """One service subprocess."""

    name: str
    proc: subprocess.Popen
    log_path: Path


def start_service(role: str, service_id: str, run_dir: Path, connect: str) -> Service:
    """Start `python -m services.cli <role>` for the run in `run_dir`, joining `connect`.

    The log goes to `run_dir/logs/<role>-<id>.log`.
    """
    argv = service_argv(role, service_id, run_dir, connect)
    log_path = run_dir / "logs" / f"{role}-{service_id}.log"
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with open(log_path, "ab") as log:
        proc = subprocess.Popen(argv, **child_io(log), start_new_session=True)
    return Service(f"{role}/{service_id}", proc, log_path)


def stop_services(services: list[Service], grace_s: float = 60.0) -> dict[str, int]:
    """SIGTERM every service still running, wait for it (SIGKILL after `grace_s`).

    Returns:
        Exit code per service name (-9 when it had to be killed).
    """
    for service in services:
        if service.proc.poll() is None:
            service.proc.send_signal(signal.SIGTERM)
    codes: dict[str, int] = {}
    deadline = time.monotonic() + grace_s
    for service in services:
        try:
            codes[service.name] = service.proc.wait(timeout=max(deadline - time.monotonic(), 0.1))
        except subprocess.TimeoutExpired:
            service.proc.kill()
            service.proc.wait()
            codes[service.name] = -9
    return codes


def check_running(services: list[Service]) -> None:
    """Raise if a service exited, naming its log.

    Raises:
        RuntimeError: a service is not running any more.
    """
    for service in services:
        code = service.proc.poll()
        if code is not None:
            tail = service.log_path.read_text(errors="replace")[-2000:]
            raise RuntimeError(f"{service.name} exited with {code}; log tail:\n{tail}")


class StatsWatcher:
    """Collects every stats message of run `run` in a background thread, into a run model
    that keeps each service's history (`services.watchers.model`).

    Args:
        session: an open Zenoh session (the benchmark's router).
        run: the run name.
    """

    def __init__(self, session: zenoh.Session, run: str) -> None:
        self.run = run
        self.model = RunModel(run, window=1, history=HISTORY)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._stream = StatsStream(session, run, evals=False, alive=False)
        self._thread = threading.Thread(target=self._loop, name="stats-watcher", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while not self._stop.is_set():
            arrived = self._stream.drain()
            with self._lock:
                for _, record in arrived:
                    self.model.take(record)
            if not arrived:
                self._stop.wait(0.05)

    def _history(self, name: str) -> list[tuple[int, dict[str, Any]]]:
        with self._lock:
            service = self.model.services.get(name)
            return list(service.history) if service is not None else []

    def latest(self, name: str) -> dict[str, Any]:
        """The newest stats values of service `name` ({} before the first message)."""
        with self._lock:
            service = self.model.services.get(name)
            return dict(service.values) if service is not None else {}

    def wait_until(
        self, name: str, key: str, above: float, services: list[Service], timeout: float
    ) -> None:
        """Wait until the stats value `key` of `name` exceeds `above`.

        Raises:
            RuntimeError: a service exited meanwhile.
            TimeoutError: not reached within `timeout` seconds.
        """
        deadline = time.monotonic() + timeout
        while float(self.latest(name).get(key) or 0) <= above:
            check_running(services)
            if time.monotonic() > deadline:
                raise TimeoutError(f"{name} {key} did not exceed {above} in {timeout:.0f} s")
            time.sleep(0.2)

    def rate(self, name: str, key: str, t0_ns: int, t1_ns: int) -> float | None:
        """Growth per second of counter `key` of `name` between stats stamped in [t0, t1].

        Returns:
            The rate, or None with fewer than two stats messages in the window.
        """
        points = [(t, v[key]) for t, v in self._history(name) if t0_ns <= t <= t1_ns]
        if len(points) < 2 or points[-1][0] == points[0][0]:
            return None
        return (float(points[-1][1]) - float(points[0][1])) * 1e9 / (points[-1][0] - points[0][0])

    def values(self, name: str, key: str, t0_ns: int, t1_ns: int) -> list[Any]:
        """Every value of `key` of `name` stamped in [t0, t1] (messages without it skipped)."""
        return [
            v[key] for t, v in self._history(name) if t0_ns <= t <= t1_ns and v.get(key) is not None
        ]

    def close(self) -> None:
        """Stop the thread and undeclare the subscriber."""
        self._stop.set()
        self._thread.join()
        self._stream.close()


@dataclass
class Window:
    """A measurement window: its wall-clock ends and the CPU used in it."""

    t0_ns: int
    t1_ns: int
    cpu_cores: dict[str, float]
    """CPU seconds per wall second of each process (1.0 = one core busy all the time)."""
    machine_busy_cores: float
    """Busy cores of the whole machine (other users included)."""
    machine_cores: float


def measure_window(
    services: list[Service], seconds: float, work: Callable[[float], None] = time.sleep
) -> Window:
    """Run `work(seconds)` (default: sleep) while measuring the CPU use of `services` and of
    this process.

    Raises:
        RuntimeError: a service exited during the window.
    """
    pids = {s.name: s.proc.pid for s in services}
    pids["bench (router, stats, publisher)"] = os.getpid()
    cpu0 = {name: cpu_seconds(pid) for name, pid in pids.items()}
    busy0, total0 = machine_seconds()
    t0_ns, wall0 = time.time_ns(), time.monotonic()
    work(seconds)
    check_running(services)
    wall = time.monotonic() - wall0
    t1_ns = time.time_ns()
    busy1, total1 = machine_seconds()
    cpu = {name: (cpu_seconds(pid) - cpu0[name]) / wall for name, pid in pids.items()}
    return Window(t0_ns, t1_ns, cpu, (busy1 - busy0) / wall, (total1 - total0) / wall)
