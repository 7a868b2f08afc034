"""Benchmark: the distributed actor-learner service against its in-process parts and the inline
trainer, against the goals set for the service and its speed-up work (docs/benchmarks.md).

Measured side by side in one run, on this machine, over loopback Zenoh, with the services run
exactly as a user runs them (`python -m services.cli <role>` subprocesses joining a Zenoh router
that this process opens on a fresh loopback endpoint, as `adfq-train launch` does):

A. learner-bound system (CartPole preset: one update per env step, samples per insert 32):
   env steps/s into replay with replay + learner + one actor vs the inline trainer
   (`services.runners.inline.train`, after its warm-up; measured before and after the system,
   averaged)
   on the same config (goal >= 0.95);
B. actor-bound system (CartPole, `learner.train_freq=16`: one update per 16 env steps): the actor
   service's env steps/s with one actor vs `ActorCore.step` in-process (goal >= 0.85), and env
   steps/s into replay with two actors vs the inline trainer on the same config (goal >= 1.6);
C. learner updates/s fed over Zenoh (the learner service against a replay subprocess pre-filled
   by this process, no rate limiter) vs fed in-process (`LearnerCore.update` on
   `ReplayCore.sample`), same batch size, same network: CartPole MLP 64 and ATTN (goal >= 0.9);
   for CartPole also the transitions/s one publisher pushes into that replay;
D. weights propagation latency learner -> actor, p50/p95, for the CartPole MLP and the ATTN
   network: encode + put here, receive + decode + `load_state_dict` in a subprocess
   (`bench/_dist_sink.py`), same host clock (goal for ATTN p50 < 20 ms);
E. (`--lag` only) the policy-lag distribution of a short real `adfq-train launch --actors 2`.

Every window prints the CPU each process used and the whole machine's load: on a shared 2-core
machine wall-clock ratios are only comparable within one run, and per-CPU-second ratios say what
the code costs whatever else runs. The in-process baselines of B and C are also measured with a
matmul loop keeping the other core busy (`OtherCoreBusy`), as the services do: on this VM a
thread's rate per CPU second falls 13-22 % when the second vCPU works. Thesis ch. 5 (deep ADFQ,
Ape-X-style actors and replay); no equations. The targets come first, as one table.

Run: ``.venv/bin/python bench/distributed.py [--quick] [--lag] [--keep DIR]``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from _dist_topology import (
    REPO,
    Service,
    StatsWatcher,
    Window,
    child_io,
    measure_window,
    start_service,
    stop_services,
    write_config,
)
from rich.console import Console
from rich.progress import Progress
from rich.table import Table
from tensordict import TensorDict

from adfq.batches import transition_rows
from adfq.config import RunConfig, dump_toml, load_config
from adfq.nets import build_network
from envs import env_spaces
from services.actor.core import ActorCore
from services.learner.core import LearnerCore
from services.plumbing import wire
from services.plumbing.recording import read_messages, recording_files
from services.plumbing.transport import (
    TRANSITIONS,
    WEIGHTS,
    Keys,
    declare_publisher,
    local_endpoint,
    open_session,
    wait_for_subscribers,
)
from services.replay.core import ReplayCore

BATCH = 50
"""Transitions per message, as the actors send them (`actor.transitions_per_message`)."""
START_TIMEOUT_S = 240.0
"""Service start-up (imports of torch and torchrl) is slow on a loaded 2-core machine."""


@dataclass(frozen=True)
class Budget:
    """Durations of one benchmark run (`--quick` or the default)."""

    inproc_s: float
    window_s: float
    settle_s: float
    inline_steps: int
    weights_messages: int
    launch_steps: int


_BUDGETS = {  # field: (--quick, default)
    "inproc_s": (2.0, 4.0),
    "window_s": (5.0, 10.0),
    "settle_s": (1.0, 2.0),
    "inline_steps": (800, 2000),
    "weights_messages": (40, 80),
    "launch_steps": (5000, 10000),
}
QUICK = Budget(**{name: sizes[0] for name, sizes in _BUDGETS.items()})
DEFAULT = Budget(**{name: sizes[1] for name, sizes in _BUDGETS.items()})
WARMUP_MESSAGES = 5
"""Weights messages sent before the measured ones (link set-up, first-touch allocations)."""


@dataclass(frozen=True)
class Rate:
    """A loop's rate per wall second and per CPU second of the thread that ran it."""

    wall: float
    cpu: float


class _Clock:
    """Wall and thread-CPU time since construction (the CPU rate ignores other users' load)."""

    def __init__(self) -> None:
        self.wall0, self.cpu0 = time.perf_counter(), time.thread_time()

    def rate(self, count: float) -> Rate:
        wall = time.perf_counter() - self.wall0
        cpu = max(time.thread_time() - self.cpu0, 1e-9)
        return Rate(count / wall, count / cpu)

    def elapsed(self) -> tuple[float, float]:
        return time.perf_counter() - self.wall0, time.thread_time() - self.cpu0


UNLIMITED = (
    "replay.samples_per_insert=0",
    "replay.min_size=1000",
    "learner.total_steps=1000000000",
)
"""No rate limiter and no budget: replay takes and serves as fast as it can (part C)."""
NO_EVAL = ("evaluator.every_steps=1000000000",)
"""The inline trainer evaluates on a schedule; the distributed runs here have no evaluator."""
LEARNER_BOUND = NO_EVAL
"""The CartPole preset as it is: one update per env step, so the learner bounds both (A)."""
ENV_BOUND = (*NO_EVAL, "learner.train_freq=16")
"""One update per 16 env steps (samples per insert 2): the actors bound the system (B)."""


def preset_cfg(
    run: str, preset: str = "cartpole", num_actors: int = 1, extra: tuple[str, ...] = ()
) -> RunConfig:
    """A preset's config under run name `run` with `num_actors` actors and `extra` overrides."""
    overrides = [f"name={run}", f"actor.num_actors={num_actors}", *extra]
    return load_config(None, overrides, base=preset)


def cartpole_cfg(run: str, num_actors: int = 1, extra: tuple[str, ...] = ()) -> RunConfig:
    """The CartPole preset (MLP 64, batch 32, replay 50k, min size 1000) under run name `run`."""
    return preset_cfg(run, "cartpole", num_actors, extra)


def fmt(value: float | None, digits: int = 3) -> str:
    """A number with `digits` significant digits, '-' for None."""
    return "-" if value is None else f"{value:.{digits}g}" if abs(value) < 1e4 else f"{value:,.0f}"


def ratio(num: float | None, den: float | None) -> float | None:
    """num / den, None when either is missing or den is 0."""
    return None if num is None or not den else num / den


# ---- in-process baselines ------------------------------------------------------------------


class OtherCoreBusy:
    """A one-thread matmul loop in a subprocess while the block runs: the in-process baseline
    measured as the services run, with the second core working too. On this VM one thread
    loses 13-22 % of its rate per CPU second when the other vCPU is busy (shared core
    resources), which an in-process baseline on an idle machine never pays."""

    def __enter__(self) -> OtherCoreBusy:
        loop = "import torch\ntorch.set_num_threads(1)\na = torch.randn(256, 256)\n"
        loop += "while True: a @ a"
        self.proc = subprocess.Popen([sys.executable, "-c", loop])
        time.sleep(1.0)
        return self

    def __exit__(self, *exc: object) -> None:
        self.proc.kill()
        self.proc.wait()


def actor_core_rate(cfg: RunConfig, actor_id: int, seconds: float) -> Rate:
    """Env steps/s of `ActorCore.step` in-process (inference and batching, no transport)."""
    core = ActorCore(cfg, actor_id, incarnation=1)
    core.set_weights(core.net.state_dict(), 0)
    for _ in range(200):
        core.step()
    steps0, clock = core.env_steps, _Clock()
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        core.step()
    return clock.rate(core.env_steps - steps0)


def inline_rate(cfg: RunConfig, steps: int) -> Rate:
    """Env steps/s of the inline trainer over `steps` env steps after its warm-up.

    Two runs of `services.runners.inline.train`, to `learning_starts` and to `learning_starts +
    steps`
    env steps; the difference of their times is the learning part alone.
    """
    from services.runners.inline import train

    def timed(total: int) -> tuple[float, float]:
        run_cfg = cfg.model_copy(
            update={"learner": cfg.learner.model_copy(update={"total_steps": total})}
        )
        clock = _Clock()
        train(run_cfg, progress=False)
        return clock.elapsed()

    start = cfg.learner.learning_starts
    warm_wall, warm_cpu = timed(start)
    wall, cpu = timed(start + steps)
    return Rate(steps / max(wall - warm_wall, 1e-9), steps / max(cpu - warm_cpu, 1e-9))


def random_batch(obs_shape: tuple[int, ...], seed: int = 0) -> TensorDict:
    """One pre-built message of `BATCH` transitions with float32 observations of `obs_shape`."""
    rng = np.random.default_rng(seed)
    return transition_rows(
        observation=rng.normal(size=(BATCH, *obs_shape)).astype(np.float32),
        action=rng.integers(0, 2, BATCH).astype(np.int64),
        reward=np.ones(BATCH, np.float32),
        next_observation=rng.normal(size=(BATCH, *obs_shape)).astype(np.float32),
        terminated=rng.random(BATCH) < 0.05,
        truncated=np.zeros(BATCH, bool),
        weights_version=np.zeros(BATCH, np.int64),
    )


def cartpole_batch(seed: int = 0) -> TensorDict:
    """One pre-built message of `BATCH` CartPole-shaped transitions ([50, 4] float32 obs)."""
    return random_batch((4,), seed)


def encode_batch(data: TensorDict, run: str, seq: int, env_id: str) -> bytes:
    """`data` as the actor service encodes it for `transitions/<actor>`."""
    return wire.encode(wire.TransitionBatch("bench", "1", seq, 0, env_id, data), run)


def replay_add_rate(cfg: RunConfig, seconds: float, through_wire: bool) -> Rate:
    """Transitions/s of `ReplayCore.add` in-process (optionally encode -> decode first)."""
    core = ReplayCore(cfg.replay_schedule(), seed=cfg.seed)
    data = cartpole_batch()
    seq, clock = 0, _Clock()
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        if through_wire:
            raw = encode_batch(data, cfg.name, seq, cfg.env.id)
            batch = wire.decode(raw, wire.TransitionBatch, cfg.name)
            core.add(batch.data, batch.actor_id, batch.incarnation, batch.seq)
        else:
            core.add(data, "bench", "1", seq)
        seq += 1
    return clock.rate(core.inserted)


def learner_inproc_rate(cfg: RunConfig, seconds: float, fill: int) -> Rate:
    """Updates/s of `LearnerCore.update` on `ReplayCore.sample` batches in-process."""
    obs_space, num_actions = env_spaces(cfg.env.id, cfg.env.kwargs)
    replay = ReplayCore(cfg.replay_schedule(), seed=cfg.seed)
    for seq in range(fill // BATCH):
        replay.add(random_batch(obs_space.shape, seq), "bench", "1", seq)
    torch.manual_seed(cfg.seed)
    learner = LearnerCore(cfg, obs_space, num_actions)
    for _ in range(10):
        learner.update(replay.sample(cfg.learner.batch_size)[0])
    step0, clock = learner.step, _Clock()
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        learner.update(replay.sample(cfg.learner.batch_size)[0])
    return clock.rate(learner.step - step0)


# ---- distributed measurements --------------------------------------------------------------


class Bench:
    """One benchmark run: the router session, the temp folder, the results of each part."""

    def __init__(self, budget: Budget, root: Path, console: Console) -> None:
        self.budget = budget
        self.root = root
        self.console = console
        self.endpoint = local_endpoint()
        self.session = open_session("router", [self.endpoint], (), False)
        self.results: dict[str, Any] = {}

    def close(self) -> None:
        self.session.close()

    def log(self, text: str) -> None:
        self.console.log(text)

    def _services(self, run_dir: Path, roles: list[tuple[str, str]]) -> list[Service]:
        return [start_service(role, sid, run_dir, self.endpoint) for role, sid in roles]

    def system(self, cfg: RunConfig, windows: tuple[int, ...]) -> dict[int, dict[str, Any]]:
        """Replay + learner + actors of `cfg`; one measurement window per actor count."""
        b = self.budget
        run_dir = self.root / cfg.name
        write_config(cfg, run_dir)
        watcher = StatsWatcher(self.session, cfg.name)
        services = self._services(run_dir, [("replay", "0"), ("learner", "0")])
        out: dict[int, dict[str, Any]] = {}
        try:
            for n in windows:
                started = len([s for s in services if s.name.startswith("actor/")])
                services += self._services(run_dir, [("actor", str(i)) for i in range(started, n)])
                self.log(f"{cfg.name}: {n} actor(s) starting")
                for i in range(n):
                    watcher.wait_until(f"actor/{i}", "env_steps", 0, services, START_TIMEOUT_S)
                watcher.wait_until("learner/0", "step", 0, services, START_TIMEOUT_S)
                time.sleep(b.settle_s)
                w = measure_window(services, b.window_s)
                out[n] = {
                    "actors": [
                        watcher.rate(f"actor/{i}", "env_steps", w.t0_ns, w.t1_ns) for i in range(n)
                    ],
                    "inserted": watcher.rate("replay/0", "inserted", w.t0_ns, w.t1_ns),
                    "learner": watcher.rate("learner/0", "step", w.t0_ns, w.t1_ns),
                    "window": w,
                }
                self.log(f"{cfg.name}: {n} actor(s), replay inserts {fmt(out[n]['inserted'])}/s")
        finally:
            out_codes = stop_services(services)
            watcher.close()
        self.results.setdefault("exit_codes", {})[cfg.name] = out_codes
        return out

    # (A)
    def learner_bound(self) -> None:
        """Replay + learner + one actor at one update per env step vs the inline trainer."""
        cfg = cartpole_cfg("bench-lb", extra=LEARNER_BOUND)
        half = self.budget.inline_steps // 2
        self.log("inline trainer (learner-bound config), first half")
        before = inline_rate(cfg, half)
        system = self.system(cfg, (1,))
        self.log("inline trainer (learner-bound config), second half")
        after = inline_rate(cfg, half)
        inline = Rate((before.wall + after.wall) / 2, (before.cpu + after.cpu) / 2)
        self.results["learner_bound"] = {"inline": inline, "system": system[1]}

    # (B)
    def env_bound(self) -> None:
        """Actor service vs ActorCore (one actor), two actors vs the inline trainer."""
        b = self.budget
        cfg = cartpole_cfg("bench-eb", num_actors=2, extra=ENV_BOUND)
        inline_cfg = cartpole_cfg("bench-eb-inline", extra=ENV_BOUND)
        self.log("in-process: ActorCore.step, inline trainer (actor-bound config)")
        core = actor_core_rate(cfg, 0, b.inproc_s)
        with OtherCoreBusy():
            core_busy = actor_core_rate(cfg, 0, b.inproc_s)
        inline = inline_rate(inline_cfg, b.inline_steps)
        system = self.system(cfg, (1, 2))
        self.results["env_bound"] = {
            "core": core,
            "core_busy": core_busy,
            "inline": inline,
            "system": system,
        }

    # (C)
    def learner_fed(self, preset: str) -> None:
        """A replay subprocess filled from here, then a learner subprocess trains on it."""
        b = self.budget
        cfg = preset_cfg(f"bench-fed-{preset}", preset, extra=UNLIMITED)
        fill = 2 * (cfg.replay.min_size or 1000)
        self.log(f"{preset}: in-process LearnerCore.update on ReplayCore.sample")
        base = learner_inproc_rate(cfg, b.inproc_s, fill)
        with OtherCoreBusy():
            base_busy = learner_inproc_rate(cfg, b.inproc_s, fill)
        obs_shape = env_spaces(cfg.env.id, cfg.env.kwargs)[0].shape
        run_dir = self.root / cfg.name
        write_config(cfg, run_dir)
        watcher = StatsWatcher(self.session, cfg.name)
        services = self._services(run_dir, [("replay", "0")])
        publisher = declare_publisher(
            self.session, Keys(cfg.name).transitions("bench"), TRANSITIONS
        )
        data = random_batch(obs_shape)
        sent = [0]

        def publish(seconds: float, pause: float = 0.0) -> None:
            end = time.perf_counter() + seconds
            while time.perf_counter() < end:
                publisher.put(encode_batch(data, cfg.name, sent[0], cfg.env.id))
                sent[0] += 1
                time.sleep(pause)

        result: dict[str, Any] = {"base": base, "base_busy": base_busy}
        try:
            self.log(f"{preset}: replay subprocess starting")
            watcher.wait_until("replay/0", "uptime_s", 0, services, START_TIMEOUT_S)
            if not wait_for_subscribers(publisher, 30.0):
                raise TimeoutError("replay did not subscribe to transitions")
            if preset == "cartpole":  # the transport part: push as fast as one publisher can
                publish(b.settle_s)
                put_t0, sent0 = time.perf_counter(), sent[0]
                wx = measure_window(services, b.window_s, work=publish)
                result["transport"] = {
                    "put_rate": (sent[0] - sent0) * BATCH / (time.perf_counter() - put_t0),
                    "inserted_rate": watcher.rate("replay/0", "inserted", wx.t0_ns, wx.t1_ns),
                    "add": replay_add_rate(cfg, b.inproc_s, through_wire=False),
                    "wire_add": replay_add_rate(cfg, b.inproc_s, through_wire=True),
                    "window": wx,
                }
            deadline = time.monotonic() + 120.0
            while int(watcher.latest("replay/0").get("inserted", 0)) < fill:
                if time.monotonic() > deadline:
                    raise TimeoutError(f"replay holds fewer than {fill} transitions")
                publish(0.2, pause=0.005)
            self.log(f"{preset}: learner subprocess starting")
            services += self._services(run_dir, [("learner", "0")])
            watcher.wait_until("learner/0", "step", 0, services, START_TIMEOUT_S)
            time.sleep(b.settle_s)
            wl = measure_window(services, b.window_s)
            result |= {
                "zenoh": watcher.rate("learner/0", "step", wl.t0_ns, wl.t1_ns),
                "idle_s": watcher.latest("learner/0").get("idle_s"),
                "window": wl,
            }
        finally:
            publisher.undeclare()
            codes = stop_services(services)
            watcher.close()
        self.results.setdefault("exit_codes", {})[cfg.name] = codes
        self.results.setdefault("learner_fed", {})[preset] = result

    # (D)
    def weights(self) -> None:
        """Weights latency learner -> actor for the MLP and the ATTN network."""
        b = self.budget
        count = b.weights_messages + WARMUP_MESSAGES
        nets = {"bench-w-mlp": "cartpole", "bench-w-attn": "attn"}
        argv = [sys.executable, str(REPO / "bench" / "_dist_sink.py"), "--connect", self.endpoint]
        for run, name in nets.items():
            argv += ["--run", f"{run}:{name}"]
        argv += ["--count", str(count)]
        self.log("weights sink subprocess starting")
        proc = subprocess.Popen(
            argv,
            cwd=REPO,
            stdout=subprocess.PIPE,
            text=True,
            env={**os.environ, "OMP_NUM_THREADS": "1"},
        )
        results: dict[str, Any] = {}
        try:
            line = proc.stdout.readline() if proc.stdout else ""
            if line.strip() != "READY":
                raise RuntimeError(f"weights sink did not start (said {line!r})")
            sends: dict[str, dict[int, tuple[int, int, int]]] = {}
            for run, name in nets.items():
                cfg = load_config(None, [f"name={run}"], base=name)
                obs_space, num_actions = env_spaces(cfg.env.id, cfg.env.kwargs)
                state = build_network(cfg, obs_space, num_actions).state_dict()
                publisher = declare_publisher(self.session, Keys(run).weights, WEIGHTS)
                if not wait_for_subscribers(publisher, 30.0):
                    raise TimeoutError(f"the sink did not subscribe to {run}")
                pause = 0.02 if name == "cartpole" else 0.1
                sends[run] = {}
                for version in range(count):
                    t_send = time.time_ns()
                    data = wire.encode(wire.Weights(version, version, state), run)
                    t_put = time.time_ns()
                    publisher.put(data)
                    sends[run][version] = (t_send, t_put, len(data))
                    time.sleep(pause)
                publisher.undeclare()
            out, _ = proc.communicate(timeout=120)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        received = json.loads(out.strip().splitlines()[-1])
        for run, name in nets.items():
            rows = [r for r in received[run] if r[0] >= WARMUP_MESSAGES]
            total, encode, transit, decode, load = [], [], [], [], []
            for version, recv_ns, decoded_ns, loaded_ns in rows:
                t_send, t_put, _ = sends[run][version]
                total.append((loaded_ns - t_send) / 1e6)
                encode.append((t_put - t_send) / 1e6)
                transit.append((recv_ns - t_put) / 1e6)
                decode.append((decoded_ns - recv_ns) / 1e6)
                load.append((loaded_ns - decoded_ns) / 1e6)
            results[name] = {
                "bytes": sends[run][0][2],
                "received": len(rows),
                "sent": b.weights_messages,
                "total": total,
                "encode": encode,
                "transit": transit,
                "decode": decode,
                "load": load,
            }
        self.results["weights"] = results

    # (E)
    def policy_lag(self) -> None:
        """A real `adfq-train launch --actors 2 --steps N`; the learner's recorded lag stats."""
        b = self.budget
        cfg = cartpole_cfg("bench-lag", num_actors=2)
        config_file = self.root / "bench-lag.toml"
        config_file.write_text(dump_toml(cfg))
        run_dir = self.root / "bench-lag"
        argv = [sys.executable, "-m", "services.cli", "launch", "--actors", "2"]
        argv += ["--steps", str(b.launch_steps), "--run-dir", str(run_dir)]
        argv += ["--config", str(config_file)]
        self.log(f"adfq-train launch --actors 2 --steps {b.launch_steps}")
        log_path = self.root / "bench-lag-launch.log"
        t0 = time.monotonic()
        with open(log_path, "wb") as log:
            code = subprocess.run(argv, **child_io(log), timeout=570, check=False).returncode
        wall = time.monotonic() - t0
        if code != 0:
            raise RuntimeError(f"launch exited {code}; log: {log_path.read_text()[-2000:]}")
        windows = []
        for path in recording_files(run_dir / "recordings", prefix="learner-0"):
            for _, _, values in read_messages(path, topics={"/stats/learner/0"}):
                if values.get("policy_lag") is not None:
                    windows.append(values)
        if not windows:
            raise RuntimeError("the learner recorded no policy-lag stats")
        summary = (run_dir / "launch-summary.txt").read_text().strip()
        self.results["lag"] = {
            "windows": windows,
            "wall_s": wall,
            "summary": summary,
            "last_step": windows[-1].get("step"),
        }


# ---- tables --------------------------------------------------------------------------------


def cpu_table(title: str, w: Window) -> Table:
    """CPU cores used by each process over a window, and by the whole machine."""
    table = Table(title=title)
    table.add_column("process")
    table.add_column("CPU (cores)", justify="right")
    table.add_column("share of 2 cores", justify="right")
    for name, cores in sorted(w.cpu_cores.items(), key=lambda kv: -kv[1]):
        table.add_row(name, f"{cores:.2f}", f"{100 * cores / w.machine_cores:.0f}%")
    ours = sum(w.cpu_cores.values())
    table.add_row("[b]all of this benchmark[/b]", f"{ours:.2f}", "")
    table.add_row(
        "[b]whole machine (other users too)[/b]",
        f"{w.machine_busy_cores:.2f} of {w.machine_cores:.0f}",
        f"{100 * w.machine_busy_cores / w.machine_cores:.0f}%",
    )
    return table


def limiting_process(w: Window) -> str:
    """A one-line verdict: saturated machine or not, and the biggest consumer."""
    name, cores = max(w.cpu_cores.items(), key=lambda kv: kv[1])
    busy = w.machine_busy_cores / w.machine_cores
    state = "saturated" if busy > 0.9 else f"{100 * busy:.0f}% busy"
    return f"machine {state}; biggest consumer {name} at {cores:.2f} cores"


def percentile(values: list[float], q: float) -> float:
    """The q-quantile (0..1) of `values`, nearest rank."""
    ordered = sorted(values)
    return ordered[min(int(q * len(ordered)), len(ordered) - 1)]


def per_cpu(rate: float | None, cores: float) -> float | None:
    """A service's rate per CPU second of its process (None when unknown or idle)."""
    return None if rate is None or cores <= 0 else rate / cores


def _goal(q: float | None, goal: float) -> str:
    return "-" if q is None else ("yes" if q >= goal else "no")


def system_rate(system: dict[str, Any]) -> Rate:
    """Env steps/s into replay of one system window, and per CPU second of its services."""
    w = system["window"]
    cores = sum(w.cpu_cores[k] for k in w.cpu_cores if k.split("/")[0] in SYSTEM_ROLES)
    return Rate(system["inserted"], per_cpu(system["inserted"], cores))


def print_targets(bench: Bench) -> None:
    """The speed-up targets: figure, baseline, ratio (wall and per CPU second), goal."""
    r = bench.results
    t = Table(title="speed-up targets, measured side by side in this run")
    for col in (
        "target",
        "distributed",
        "in-process / inline",
        "ratio",
        "ratio per CPU-s",
        "per CPU-s, other core busy",
        "goal",
        "met",
    ):
        t.add_column(col, justify="left" if col == "target" else "right")

    def row(
        name: str, dist: Rate | None, base: Rate | None, goal: float, busy: Rate | None = None
    ) -> None:
        if dist is None or base is None:
            t.add_row(name, "-", "-", "-", "-", "-", f">= {goal}", "-")
            return
        q = ratio(dist.wall, base.wall)
        t.add_row(
            name,
            fmt(dist.wall),
            fmt(base.wall),
            fmt(q),
            fmt(ratio(dist.cpu, base.cpu)),
            fmt(ratio(dist.cpu, busy.cpu)) if busy is not None else "-",
            f">= {goal}",
            _goal(q, goal),
        )

    for preset, label in (("cartpole", "CartPole MLP 64"), ("attn", "ATTN")):
        fed = r.get("learner_fed", {}).get(preset)
        svc = None
        if fed and "zenoh" in fed:
            svc = Rate(fed["zenoh"], per_cpu(fed["zenoh"], fed["window"].cpu_cores["learner/0"]))
        row(
            f"learner updates/s over Zenoh vs in-process ({label})",
            svc,
            fed["base"] if fed else None,
            0.9,
            fed.get("base_busy") if fed else None,
        )
    lb = r.get("learner_bound")
    if lb:
        row(
            "env steps/s, learner-bound (CartPole, 1 update/step, 1 actor) vs inline",
            system_rate(lb["system"]),
            lb["inline"],
            0.95,
        )
    eb = r.get("env_bound")
    if eb:
        one, two = eb["system"][1], eb["system"][2]
        row(
            "actor service env steps/s (1 actor, actor-bound) vs ActorCore.step",
            Rate(one["actors"][0], per_cpu(one["actors"][0], one["window"].cpu_cores["actor/0"])),
            eb["core"],
            0.85,
            eb.get("core_busy"),
        )
        row(
            "env steps/s, 2 actors, actor-bound (CartPole, train_freq 16) vs inline",
            system_rate(two),
            eb["inline"],
            1.6,
        )
    weights = r.get("weights", {}).get("attn")
    if weights and weights["total"]:
        p50 = percentile(weights["total"], 0.5)
        t.add_row(
            "weights learner -> actor p50 (ATTN), ms",
            fmt(p50),
            "",
            "",
            "",
            "",
            "< 20",
            "yes" if p50 < 20 else "no",
        )
    t.caption = (
        "ratio: wall-clock rates; ratio per CPU-s: the rates per CPU second of the processes "
        "doing the work (the learner process, the actor process, or replay + learner + actors "
        "for the system rows; the in-process loop's thread), what the ratio would be with a "
        "core each; other core busy: the same, against the in-process loop measured while a "
        "matmul loop keeps the second core busy, as the services keep it. Inline: "
        "services.runners.inline.train after its warm-up, evaluations off."
    )
    bench.console.print(t)


SYSTEM_ROLES = ("replay", "learner", "actor")


def print_results(bench: Bench, failures: dict[str, str]) -> None:
    """Print the targets, then every detail table of the results gathered."""
    console, r = bench.console, bench.results
    print_targets(bench)
    for key, title in (("learner_bound", "(A) learner-bound"), ("env_bound", "(B) actor-bound")):
        if key not in r:
            continue
        systems = r[key]["system"]
        systems = {1: systems} if key == "learner_bound" else systems
        t = Table(title=f"{title} system: rates over each window (per second)")
        for col in (
            "actors",
            "env steps/s per actor",
            "replay inserts/s",
            "learner updates/s",
            "inline env steps/s (same config)",
        ):
            t.add_column(col, justify="right")
        for n, row in systems.items():
            t.add_row(
                str(n),
                " + ".join(fmt(a) for a in row["actors"]),
                fmt(row["inserted"]),
                fmt(row["learner"]),
                fmt(r[key]["inline"].wall),
            )
        console.print(t)
        for n, row in systems.items():
            console.print(cpu_table(f"{title}, {n} actor(s): CPU over the window", row["window"]))
            console.print(f"  -> {limiting_process(row['window'])}")
    for preset, fed in r.get("learner_fed", {}).items():
        if "transport" in fed:
            x = fed["transport"]
            wx = x["window"]
            t = Table(title="(C) transitions/s one publisher pushes into replay (50 per message)")
            for col in ("path", "transitions/s", "per CPU-s", "vs in-process add"):
                t.add_column(col, justify="right" if col != "path" else "left")
            add = x["add"]
            bench_name = next(k for k in wx.cpu_cores if k.startswith("bench"))
            for name, value in (
                ("ReplayCore.add in-process", add),
                ("encode -> decode -> ReplayCore.add in-process", x["wire_add"]),
                (
                    "publisher put rate (encode + Zenoh put)",
                    Rate(x["put_rate"], per_cpu(x["put_rate"], wx.cpu_cores[bench_name])),
                ),
                (
                    "replay service inserts (Zenoh, subprocess)",
                    Rate(x["inserted_rate"], per_cpu(x["inserted_rate"], wx.cpu_cores["replay/0"])),
                ),
            ):
                t.add_row(name, fmt(value.wall), fmt(value.cpu), fmt(ratio(value.wall, add.wall)))
            t.caption = "publisher without flow control: replay drops what exceeds its hold bound"
            console.print(t)
        if "window" in fed:
            console.print(cpu_table(f"(C) {preset}: CPU over the learner window", fed["window"]))
            console.print(
                f"  -> {limiting_process(fed['window'])}; learner prefetch wait {fed['idle_s']} s"
            )
    if "weights" in r:
        t = Table(title="(D) weights propagation learner -> actor (ms, same host clock)")
        for col in (
            "network",
            "bytes",
            "msgs",
            "p50",
            "p95",
            "max",
            "encode p50",
            "transit p50",
            "decode p50",
            "load_state_dict p50",
        ):
            t.add_column(col, justify="right")
        for name, w in r["weights"].items():
            if not w["total"]:
                t.add_row(name, str(w["bytes"]), f"0/{w['sent']}", *["-"] * 7)
                continue
            t.add_row(
                "MLP 64 (cartpole)" if name == "cartpole" else "ATTN (attn)",
                f"{w['bytes']:,}",
                f"{w['received']}/{w['sent']}",
                fmt(percentile(w["total"], 0.5)),
                fmt(percentile(w["total"], 0.95)),
                fmt(max(w["total"])),
                fmt(percentile(w["encode"], 0.5)),
                fmt(percentile(w["transit"], 0.5)),
                fmt(percentile(w["decode"], 0.5)),
                fmt(percentile(w["load"], 0.5)),
            )
        t.caption = "total = encode + put + transit + decode + load_state_dict in the subprocess"
        console.print(t)
    if "lag" in r:
        lag = r["lag"]
        ws = lag["windows"]
        means = [float(v["policy_lag"]) for v in ws]
        p50s = [float(v["policy_lag_p50"]) for v in ws]
        p95s = [float(v["policy_lag_p95"]) for v in ws]
        maxes = [float(v.get("policy_lag_max") or v["policy_lag_p95"]) for v in ws]
        t = Table(title="(E) policy lag (learner version - acting version), launch --actors 2")
        for col in ("statistic", "over all 1-s windows", "last window"):
            t.add_column(col, justify="right" if col != "statistic" else "left")
        t.add_row("mean", fmt(statistics.fmean(means)), fmt(means[-1]))
        t.add_row("p50 (median of window p50s)", fmt(statistics.median(p50s)), fmt(p50s[-1]))
        t.add_row("p95 (median of window p95s)", fmt(statistics.median(p95s)), fmt(p95s[-1]))
        t.add_row("p95 (max of window p95s)", fmt(max(p95s)), "")
        t.add_row("max", fmt(max(maxes)), fmt(maxes[-1]))
        t.caption = (
            f"{len(ws)} stats windows, learner step {lag['last_step']}, wall "
            f"{lag['wall_s']:.0f} s; lag counts learner versions (publish_every=1: updates) "
            "since the sampled transition was acted, so under uniform replay it grows with the "
            f"age of the replay's data. {lag['summary']}"
        )
        console.print(t)
    for part, error in failures.items():
        console.print(f"[red]{part} failed:[/red] {error}")


def main() -> None:
    """Parse `--quick` / `--keep`, run every part, print the tables."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="a 2-3 minute version")
    parser.add_argument("--lag", action="store_true", help="also a short launch's policy lag")
    parser.add_argument("--keep", type=Path, default=None, help="keep run folders in this folder")
    args = parser.parse_args()
    torch.set_num_threads(1)
    budget = QUICK if args.quick else DEFAULT
    console = Console(width=140)
    with tempfile.TemporaryDirectory(prefix="adfq-bench-") as tmp:
        root = args.keep or Path(tmp)
        root.mkdir(parents=True, exist_ok=True)
        bench = Bench(budget, root, console)
        parts: list[tuple[str, Callable[[], None]]] = [
            ("(C) learner fed, CartPole", lambda: bench.learner_fed("cartpole")),
            ("(A) learner-bound system", bench.learner_bound),
            ("(D) weights latency", bench.weights),
            ("(B) actor-bound system", bench.env_bound),
            ("(C) learner fed, ATTN", lambda: bench.learner_fed("attn")),
        ]
        if args.lag:
            parts.append(("(E) policy lag", bench.policy_lag))
        failures: dict[str, str] = {}
        started = time.monotonic()
        try:
            with Progress(console=console, transient=False) as progress:
                task = progress.add_task("benchmark", total=len(parts))
                for name, part in parts:
                    progress.update(task, description=name)
                    try:
                        part()
                    except Exception as exc:  # one broken part must not hide the others
                        failures[name] = f"{type(exc).__name__}: {exc}"
                        console.print(traceback.format_exc())
                    progress.advance(task)
        finally:
            bench.close()
        console.print(
            f"\nbench/distributed.py{' --quick' if args.quick else ''}: "
            f"{time.monotonic() - started:.0f} s, 2-core machine, load average "
            f"{os.getloadavg()[0]:.1f}, torch threads 1, endpoint {bench.endpoint}"
        )
        print_results(bench, failures)


if __name__ == "__main__":
    main()
