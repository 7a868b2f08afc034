"""Benchmark: the distributed actor-learner service against its in-process parts (issue 5).

Measured side by side in one run, on this machine, over loopback Zenoh, with the services run
exactly as a user runs them (`python -m services.cli <role>` subprocesses joining a Zenoh router
that this process opens on a fresh loopback endpoint, as `adfq-train launch` does):

1. one actor's env steps/s inside the service (real replay and learner subprocesses; from the
   `env_steps` counter of its stats on `stats/actor/0`) vs the bare env loop (random actions,
   gymnasium only) vs `ActorCore.step` in-process (inference, no transport);
2. total steps/s into replay with 1 and with 2 actors (replay's `inserted` counter) vs the sum of
   standalone in-process `ActorCore` loops measured alone (goal >= 0.8), with the CPU time of
   every process over the window (`/proc/<pid>/stat`), to say which one limits throughput;
3. transitions/s pushed through Zenoh into a real replay subprocess by a loop publishing
   pre-built `TransitionBatch` messages (50 CartPole transitions, encoded each time) vs
   `ReplayCore.add` of the same dicts in-process (and encode -> decode -> add in-process);
4. weights propagation latency learner -> actor, p50/p95, for the CartPole MLP (64 hidden) and
   the ATTN network (`attn` preset): encode + put here, receive + decode + `load_state_dict` in a
   subprocess (`bench/_dist_sink.py`), same host clock (`time.time_ns`);
5. learner updates/s fed over Zenoh (the real learner service against the replay subprocess of
   3, pre-filled) vs fed in-process (`LearnerCore.update` on `ReplayCore.sample`) (goal >= 0.9);
6. the policy-lag distribution of a short real `adfq-train launch --actors 2 --steps N` run,
   from the learner's stats recorded in the run's MCAP files.

Thesis ch. 5 (deep ADFQ, Ape-X-style actors and replay); no equations. The machine's other load
is printed with every CPU table: on a shared 2-core machine the ratios are only comparable
within one run.

Run: ``.venv/bin/python bench/distributed.py [--quick] [--keep DIR]``.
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

import gymnasium as gym
import numpy as np
import torch
from _dist_topology import (
    REPO,
    Service,
    StatsWatcher,
    Window,
    measure_window,
    start_service,
    stop_services,
    write_config,
)
from rich.console import Console
from rich.progress import Progress
from rich.table import Table
from tensordict import TensorDict

from adfq import wire
from adfq.config import RunConfig, dump_toml, load_config
from adfq.nets import build_network
from adfq.recording import read_messages, recording_files
from adfq.transport import (
    TRANSITIONS,
    WEIGHTS,
    Keys,
    declare_publisher,
    local_endpoint,
    open_session,
    wait_for_subscribers,
)
from services.actor.core import ActorCore
from services.learner.core import LearnerCore
from services.learner.service import env_spaces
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
    weights_messages: int
    launch_steps: int


QUICK = Budget(inproc_s=2.0, window_s=5.0, settle_s=1.0, weights_messages=50, launch_steps=5000)
DEFAULT = Budget(
    inproc_s=5.0, window_s=12.0, settle_s=2.0, weights_messages=100, launch_steps=15000
)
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


UNLIMITED = ("replay.samples_per_insert=0", "learner.total_steps=1000000000")
"""No rate limiter and no budget: replay takes and serves as fast as it can (parts 3 and 5)."""
NO_EVAL = ("evaluator.every_steps=1000000000",)
"""The inline trainer evaluates on a schedule; the distributed runs here have no evaluator."""


def cartpole_cfg(run: str, num_actors: int = 1, extra: tuple[str, ...] = ()) -> RunConfig:
    """The CartPole preset (MLP 64, batch 32, replay 50k, min size 1000) under run name `run`."""
    overrides = [f"name={run}", f"actor.num_actors={num_actors}", *extra]
    return load_config(None, overrides, base="cartpole")


def fmt(value: float | None, digits: int = 3) -> str:
    """A number with `digits` significant digits, '-' for None."""
    return "-" if value is None else f"{value:.{digits}g}" if abs(value) < 1e4 else f"{value:,.0f}"


def ratio(num: float | None, den: float | None) -> float | None:
    """num / den, None when either is missing or den is 0."""
    return None if num is None or not den else num / den


# ---- in-process baselines ------------------------------------------------------------------


def bare_env_rate(env_id: str, seconds: float, seed: int = 0) -> Rate:
    """Env steps/s of a gymnasium-only loop with random actions (resets included)."""
    import envs  # noqa: F401  (registers the project's env ids)

    env = gym.make(env_id)
    env.action_space.seed(seed)
    env.reset(seed=seed)
    steps, end = 0, time.perf_counter() + seconds
    clock = _Clock()
    while time.perf_counter() < end:
        for _ in range(100):
            _, _, term, trunc, _ = env.step(env.action_space.sample())
            if term or trunc:
                env.reset()
        steps += 100
    rate = clock.rate(steps)
    env.close()
    return rate


def actor_core_rate(cfg: RunConfig, actor_id: int, seconds: float, encode: bool = False) -> Rate:
    """Env steps/s of `ActorCore.step` in-process (optionally also `wire.encode` per message)."""
    core = ActorCore(cfg, actor_id, incarnation=1)
    core.set_weights(core.net.state_dict(), 0)
    for _ in range(200):
        core.step()
    steps0, clock = core.env_steps, _Clock()
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        batch = core.step()
        if encode and batch is not None:
            wire.encode(batch, cfg.name)
    return clock.rate(core.env_steps - steps0)


def cartpole_batch(seed: int = 0) -> TensorDict:
    """One pre-built message of `BATCH` CartPole-shaped transitions ([50, 4] float32 obs)."""
    rng = np.random.default_rng(seed)
    return wire.transition_rows(
        observation=rng.normal(size=(BATCH, 4)).astype(np.float32),
        action=rng.integers(0, 2, BATCH).astype(np.int64),
        reward=np.ones(BATCH, np.float32),
        next_observation=rng.normal(size=(BATCH, 4)).astype(np.float32),
        terminated=rng.random(BATCH) < 0.05,
        truncated=np.zeros(BATCH, bool),
        weights_version=np.zeros(BATCH, np.int64),
    )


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
    obs_space, num_actions = env_spaces(cfg)
    replay = ReplayCore(cfg.replay_schedule(), seed=cfg.seed)
    for seq in range(fill // BATCH):
        replay.add(cartpole_batch(seq), "bench", "1", seq)
    torch.manual_seed(cfg.seed)
    learner = LearnerCore(cfg, obs_space, num_actions)
    for _ in range(20):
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

    # (1) + (2)
    def topology(self) -> None:
        """Replay + learner + 1 actor, then a second actor joins; rates and CPU per window."""
        b = self.budget
        cfg = cartpole_cfg("bench-topo", num_actors=2)
        self.log("in-process baselines: bare env, ActorCore (actor 0, actor 1), + encode")
        base = {
            "bare": bare_env_rate(cfg.env.id, b.inproc_s),
            "core0": actor_core_rate(cfg, 0, b.inproc_s),
            "core1": actor_core_rate(cfg, 1, b.inproc_s),
            "core0_encode": actor_core_rate(cfg, 0, b.inproc_s, encode=True),
        }
        self.results["actor_base"] = base
        run_dir = self.root / cfg.name
        write_config(cfg, run_dir)
        watcher = StatsWatcher(self.session, cfg.name)
        services = self._services(run_dir, [("replay", "0"), ("learner", "0"), ("actor", "0")])
        try:
            self.log("topology: replay + learner + actor 0 starting")
            watcher.wait_until("actor/0", "env_steps", 0, services, START_TIMEOUT_S)
            watcher.wait_until("learner/0", "step", 0, services, START_TIMEOUT_S)
            time.sleep(b.settle_s)
            w1 = measure_window(services, b.window_s)
            one = self._topology_rates(watcher, w1, 1)
            self.log(f"1 actor: {fmt(one['actors'][0])} steps/s; starting actor 1")
            services += self._services(run_dir, [("actor", "1")])
            watcher.wait_until("actor/1", "env_steps", 0, services, START_TIMEOUT_S)
            time.sleep(b.settle_s)
            w2 = measure_window(services, b.window_s)
            two = self._topology_rates(watcher, w2, 2)
            self.log(f"2 actors: replay inserts {fmt(two['inserted'])}/s")
        finally:
            codes = stop_services(services)
            watcher.close()
        self.results["topology"] = {1: one, 2: two, "exit_codes": codes}

    @staticmethod
    def _topology_rates(watcher: StatsWatcher, w: Window, actors: int) -> dict[str, Any]:
        return {
            "actors": [
                watcher.rate(f"actor/{i}", "env_steps", w.t0_ns, w.t1_ns) for i in range(actors)
            ],
            "actor_steps_per_s_stat": [
                statistics.fmean(watcher.values(f"actor/{i}", "steps_per_s", w.t0_ns, w.t1_ns))
                for i in range(actors)
            ],
            "swaps": [watcher.rate(f"actor/{i}", "swaps", w.t0_ns, w.t1_ns) for i in range(actors)],
            "inserted": watcher.rate("replay/0", "inserted", w.t0_ns, w.t1_ns),
            "learner": watcher.rate("learner/0", "step", w.t0_ns, w.t1_ns),
            "window": w,
        }

    # (3) + (5)
    def transport(self) -> None:
        """Push batches into a replay subprocess, then let a learner subprocess train on it."""
        b = self.budget
        cfg = cartpole_cfg("bench-xport", extra=UNLIMITED)
        self.log("in-process baselines: ReplayCore.add, encode->decode->add, LearnerCore.update")
        base = {
            "add": replay_add_rate(cfg, b.inproc_s, through_wire=False),
            "wire_add": replay_add_rate(cfg, b.inproc_s, through_wire=True),
            "learner": learner_inproc_rate(
                cfg, b.inproc_s, fill=10 * cfg.replay_schedule().min_size
            ),
        }
        run_dir = self.root / cfg.name
        write_config(cfg, run_dir)
        watcher = StatsWatcher(self.session, cfg.name)
        services = self._services(run_dir, [("replay", "0")])
        publisher = declare_publisher(
            self.session, Keys(cfg.name).transitions("bench"), TRANSITIONS
        )
        data = cartpole_batch()
        sent = [0]

        def publish(seconds: float) -> None:
            end = time.perf_counter() + seconds
            while time.perf_counter() < end:
                publisher.put(encode_batch(data, cfg.name, sent[0], cfg.env.id))
                sent[0] += 1

        try:
            self.log("replay subprocess starting")
            watcher.wait_until("replay/0", "uptime_s", 0, services, START_TIMEOUT_S)
            if not wait_for_subscribers(publisher, 30.0):
                raise TimeoutError("replay did not subscribe to transitions")
            publish(b.settle_s)
            put_t0 = time.perf_counter()
            sent0 = sent[0]
            wx = measure_window(services, b.window_s, work=publish)
            put_rate = (sent[0] - sent0) * BATCH / (time.perf_counter() - put_t0)
            inserted = watcher.rate("replay/0", "inserted", wx.t0_ns, wx.t1_ns)
            deadline = time.monotonic() + 30.0
            while (
                int(watcher.latest("replay/0").get("inserted", 0)) < sent[0] * BATCH
                and time.monotonic() < deadline
            ):
                time.sleep(0.2)
            time.sleep(1.5)  # one more stats period, for the final counters
            final = watcher.latest("replay/0")
            self.results["transport"] = {
                "base": base,
                "put_rate": put_rate,
                "inserted_rate": inserted,
                "sent": sent[0] * BATCH,
                "inserted": int(final.get("inserted", 0)),
                "gaps": int(final.get("gaps", 0)),
                "window": wx,
            }
            self.log(f"transport: {fmt(inserted)} transitions/s; learner subprocess starting")
            services += self._services(run_dir, [("learner", "0")])
            watcher.wait_until("learner/0", "step", 0, services, START_TIMEOUT_S)
            time.sleep(b.settle_s)
            wl = measure_window(services, b.window_s)
            self.results["learner"] = {
                "base": base["learner"],
                "zenoh": watcher.rate("learner/0", "step", wl.t0_ns, wl.t1_ns),
                "idle_s": watcher.latest("learner/0").get("idle_s"),
                "window": wl,
            }
        finally:
            publisher.undeclare()
            codes = stop_services(services)
            watcher.close()
        self.results["transport"]["exit_codes"] = codes

    # (4)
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
                obs_space, num_actions = env_spaces(cfg)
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

    # (6)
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
            code = subprocess.run(
                argv,
                cwd=REPO,
                stdout=log,
                stderr=subprocess.STDOUT,
                env={**os.environ, "OMP_NUM_THREADS": "1"},
                timeout=570,
                check=False,
            ).returncode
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


def print_results(bench: Bench, failures: dict[str, str]) -> None:
    """Print every table of the results gathered (failed parts are named)."""
    console, r = bench.console, bench.results
    if "actor_base" in r and "topology" in r:
        base, topo = r["actor_base"], r["topology"]
        w1 = topo[1]["window"]
        svc = Rate(topo[1]["actors"][0], per_cpu(topo[1]["actors"][0], w1.cpu_cores["actor/0"]))
        t = Table(title="(1) one actor: env steps/s (CartPole, MLP 64, epsilon-greedy)")
        for col in (
            "loop",
            "steps/s",
            "steps/CPU-s",
            "vs bare env",
            "vs ActorCore",
            "vs ActorCore per CPU-s",
        ):
            t.add_column(col, justify="right" if col != "loop" else "left")
        rows = [
            ("bare env loop (gymnasium, random actions)", base["bare"]),
            ("ActorCore.step in-process (inference)", base["core0"]),
            ("ActorCore.step + wire.encode in-process", base["core0_encode"]),
            ("actor service (replay + learner running)", svc),
        ]
        for name, value in rows:
            t.add_row(
                name,
                fmt(value.wall),
                fmt(value.cpu),
                fmt(ratio(value.wall, base["bare"].wall)),
                fmt(ratio(value.wall, base["core0"].wall)),
                fmt(ratio(value.cpu, base["core0"].cpu)),
            )
        t.caption = (
            "actor service: env_steps counter of stats/actor/0 over the window (its mean "
            f"reported steps_per_s {fmt(topo[1]['actor_steps_per_s_stat'][0])}, weights swaps "
            f"{fmt(topo[1]['swaps'][0])}/s); CPU-s: CPU time of the loop's thread (in-process) "
            "or of the whole actor process (service)"
        )
        console.print(t)
        t = Table(title="(2) steps/s into replay vs standalone ActorCore loops (goal >= 0.8)")
        for col in (
            "actors",
            "per actor (service)",
            "replay inserts/s",
            "sum standalone",
            "ratio",
            "goal met",
            "ratio per actor CPU-s",
            "learner updates/s",
            "weights swaps/s per actor",
        ):
            t.add_column(col, justify="right")
        standalone = {1: [base["core0"]], 2: [base["core0"], base["core1"]]}
        for n in (1, 2):
            row, w = topo[n], topo[n]["window"]
            alone = sum(x.wall for x in standalone[n])
            alone_cpu = statistics.fmean(x.cpu for x in standalone[n])
            actor_cores = sum(w.cpu_cores[f"actor/{i}"] for i in range(n))
            q = ratio(row["inserted"], alone)
            t.add_row(
                str(n),
                " + ".join(fmt(a) for a in row["actors"]),
                fmt(row["inserted"]),
                fmt(alone),
                fmt(q),
                _goal(q, 0.8),
                fmt(ratio(per_cpu(row["inserted"], actor_cores), alone_cpu)),
                fmt(row["learner"]),
                " + ".join(fmt(a) for a in row["swaps"]),
            )
        t.caption = (
            "ratio per actor CPU-s: replay inserts per CPU second of the actor processes, "
            "over standalone steps per CPU second (what the ratio would be with a core per actor)"
        )
        console.print(t)
        for n in (1, 2):
            w = topo[n]["window"]
            console.print(cpu_table(f"(2) CPU over the {n}-actor window", w))
            console.print(f"  -> {limiting_process(w)}")
    if "transport" in r:
        x = r["transport"]
        wx = x["window"]
        t = Table(title="(3) transitions/s one publisher pushes into replay (50 per message)")
        for col in ("path", "transitions/s", "per CPU-s", "vs in-process add"):
            t.add_column(col, justify="right" if col != "path" else "left")
        add = x["base"]["add"]
        bench_name = next(k for k in wx.cpu_cores if k.startswith("bench"))
        for name, value in (
            ("ReplayCore.add in-process", add),
            ("encode -> decode -> ReplayCore.add in-process", x["base"]["wire_add"]),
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
        t.caption = (
            f"delivered {x['inserted']}/{x['sent']} transitions after the window, gaps "
            f"{x['gaps']}; per CPU-s: of the loop's thread, the publishing process, or the "
            "replay process"
        )
        console.print(t)
        console.print(cpu_table("(3) CPU over the transport window", wx))
        console.print(f"  -> {limiting_process(wx)}")
    if "weights" in r:
        t = Table(title="(4) weights propagation learner -> actor (ms, same host clock)")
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
    if "learner" in r:
        lr = r["learner"]
        wl = lr["window"]
        t = Table(title="(5) learner updates/s (CartPole MLP 64, batch 32; goal >= 0.9)")
        for col in ("fed", "updates/s", "updates/CPU-s", "ratio", "goal met", "ratio per CPU-s"):
            t.add_column(col, justify="right" if col != "fed" else "left")
        base = lr["base"]
        svc = Rate(lr["zenoh"], per_cpu(lr["zenoh"], wl.cpu_cores["learner/0"]))
        q = ratio(svc.wall, base.wall)
        t.add_row(
            "in-process (LearnerCore.update on ReplayCore.sample)",
            fmt(base.wall),
            fmt(base.cpu),
            "1",
            "",
            "1",
        )
        t.add_row(
            "over Zenoh (learner service <- replay service)",
            fmt(svc.wall),
            fmt(svc.cpu),
            fmt(q),
            _goal(q, 0.9),
            fmt(ratio(svc.cpu, base.cpu)),
        )
        t.caption = f"learner service prefetch wait so far: {lr['idle_s']} s"
        console.print(t)
        console.print(cpu_table("(5) CPU over the learner window", wl))
        console.print(f"  -> {limiting_process(wl)}")
    if "lag" in r:
        lag = r["lag"]
        ws = lag["windows"]
        means = [float(v["policy_lag"]) for v in ws]
        p50s = [float(v["policy_lag_p50"]) for v in ws]
        p95s = [float(v["policy_lag_p95"]) for v in ws]
        maxes = [float(v.get("policy_lag_max") or v["policy_lag_p95"]) for v in ws]
        t = Table(title="(6) policy lag (learner version - acting version), launch --actors 2")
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
    parser.add_argument("--quick", action="store_true", help="a 1-2 minute version")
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
            ("(1)+(2) actors", bench.topology),
            ("(3)+(5) transport and learner", bench.transport),
            ("(4) weights latency", bench.weights),
            ("(6) policy lag", bench.policy_lag),
        ]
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
