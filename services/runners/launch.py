"""`adfq-train launch`: the whole topology on one machine, supervised (docs/design.md, "Launch
supervision").

The launcher writes the resolved config into the run folder, opens an embedded Zenoh
router on a loopback port (explicit endpoint, multicast scouting off) that every service
joins as a peer (peers then link to each other directly, the router is only the meeting
point that outlives any service), and starts replay, learner, evaluator and N actors as
`adfq-train <role>` processes (which get SIGHUP if the launcher dies): subprocesses of this
machine, or with `--backend ray` on the nodes a Ray cluster picks (`services.runners.spawn`
is the seam, `services.runners.ray_backend` the Ray side). It restarts
any crashed service with exponential backoff (replay restores its snapshot, the learner its
checkpoint) and gives up with exit 1 on a service that keeps failing before it is ready,
shows a live status table from the services' stats (one run model, `services.watchers`,
which also writes the run's TensorBoard event files), ends the run when the `--steps` /
`--minutes` budget is spent (after the learner made the updates the schedule owes), and on
SIGINT/SIGTERM stops the services in order (actors and evaluator, then the learner, which
checkpoints, then replay, which snapshots) and exits 0.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from adfq.config import RunConfig
from services.plumbing import access
from services.plumbing.rundir import ConfigMismatch, RunDir
from services.plumbing.runlock import GENERATION_ENV, RunFolderBusy, RunLock
from services.plumbing.signals import StopEvent
from services.plumbing.transport import Keys, endpoint, free_port
from services.runners.router import Router
from services.runners.spawn import (
    LOOPBACK,
    BackendUnavailable,
    LocalSpawner,
    ServiceProcess,
    Spawner,
    last_line,
    make_spawner,
)
from services.watchers import console
from services.watchers.model import RunModel
from services.watchers.sources import AliveChange, StatsStream
from services.watchers.tensorboard import TensorBoardWriter

STOP_ORDER = (("actor", "evaluator"), ("learner",), ("replay",))
MODEL_WINDOW = 20_000
"""Points the launcher's run model keeps (its table reads only the latest stats)."""
BACKOFF_START_S = 1.0
BACKOFF_MAX_S = 30.0
DRAIN_STALL_S = 15.0
"""At the end of a budget, how long the learner may make no progress before it is stopped."""
DRAIN_SETTLE_S = 2.0
"""How long a learner that replay has served in full may stay put before it counts as done."""


@dataclass
class Child:
    """One supervised service process (started by `spawner`, here or on a Ray node)."""

    role: str
    service_id: str
    argv: list[str]
    log_path: Path
    spawner: Spawner = field(default_factory=LocalSpawner)
    proc: ServiceProcess | None = None
    restarts: int = 0
    start_failures: int = 0
    ready: bool = False
    backoff_s: float = BACKOFF_START_S
    restart_at: float | None = None
    started_at: float = 0.0

    @property
    def name(self) -> str:
        return f"{self.role}/{self.service_id}"

    def start(self) -> None:
        self.proc = self.spawner.spawn(self.role, self.service_id, self.argv, self.log_path)
        self.started_at = time.monotonic()
        self.restart_at = None
        self.ready = False

    def last_error(self) -> str:
        """The last non-empty line of the service's log (its traceback's final line)."""
        return self.proc.last_line() if self.proc else last_line(self.log_path)

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None


BUDGET_SAVE_S = 2.0
"""Seconds between saves of the budget's progress to the run folder."""


@dataclass
class Budget:
    """When a run ends on its own: transitions in replay and/or wall-clock minutes.

    Saved in the run folder (`budget.json`: the limits, minutes used, transitions inserted), so
    `--resume` continues the same budget and `--resume --steps N` / `--minutes M` extends it.
    """

    steps: int | None = None
    minutes: float | None = None
    started: float = field(default_factory=time.monotonic)
    inserted: int = 0

    def spent(self, replay_inserted: int) -> str | None:
        self.inserted = max(self.inserted, replay_inserted)
        if self.steps is not None and replay_inserted >= self.steps:
            return f"step budget reached ({replay_inserted} >= {self.steps} transitions)"
        if self.minutes is not None and time.monotonic() - self.started >= 60 * self.minutes:
            return f"time budget reached ({self.minutes} min)"
        return None

    def save(self, run_dir: Path) -> None:
        record = {
            "steps": self.steps,
            "minutes": self.minutes,
            "elapsed_s": round(time.monotonic() - self.started, 1),
            "inserted": self.inserted,
        }
        RunDir(run_dir).write_budget(json.dumps(record))

    @classmethod
    def resumed(cls, run_dir: Path, steps: int | None, minutes: float | None) -> Budget:
        """The saved budget of a run, with `steps` / `minutes` given on the command line
        replacing the saved limits (the minutes already used still count)."""
        try:
            saved = json.loads(RunDir(run_dir).budget.read_text())
        except (OSError, ValueError):
            saved = {}
        elapsed = float(saved.get("elapsed_s", 0.0))
        return cls(
            steps=steps if steps is not None else saved.get("steps"),
            minutes=minutes if minutes is not None else saved.get("minutes"),
            started=time.monotonic() - elapsed,
            inserted=int(saved.get("inserted", 0)),
        )

    def already_spent(self) -> str | None:
        """Why a resumed run has nothing left to do (None: it has)."""
        if self.steps is None and self.minutes is None:
            return None
        return self.spent(self.inserted)


def service_argv(
    role: str,
    service_id: str,
    run_dir: Path,
    connect: str,
    secured: bool = False,
    listen_host: str = LOOPBACK,
) -> list[str]:
    """The command line that runs one service of the run (the same one a person types).

    A secured run's services are clients of the router, so all traffic passes its
    access-control rules; otherwise they are peers that also link to each other directly,
    listening on `listen_host`.
    """
    argv = [sys.executable, "-m", "services.cli", role, "--run-dir", str(run_dir)]
    if secured:
        argv += ["--connect", connect, "--mode", "client"]
    else:
        argv += ["--connect", connect, "--listen", f"tcp/{listen_host}:0"]
    if role == "actor":
        argv += ["--actor-id", service_id]
    return argv


class Launcher:
    """Starts, watches, restarts and stops the services of one run.

    Args:
        cfg: the resolved run config.
        run_dir: the run folder (created; holds config, logs, checkpoints, snapshots, MCAP).
        num_actors: actor processes to start.
        budget: when to end the run by itself.
        live: draw the rich live table (else print a status line every few seconds).
        resume: a resume (a config saved in the folder may be replaced by `cfg`).
        spawner: where the services run (default: subprocesses of this machine).

    Raises:
        ConfigMismatch: the folder holds a different config and this is not a resume.
    """

    def __init__(
        self,
        cfg: RunConfig,
        run_dir: Path,
        num_actors: int,
        budget: Budget,
        live: bool,
        resume: bool = False,
        spawner: Spawner | None = None,
    ) -> None:
        self.cfg = cfg
        self.spawner = spawner or LocalSpawner()
        self.run_dir = run_dir
        self.folder = RunDir(run_dir)
        self.budget = budget
        self.live = live
        self.keys = Keys(cfg.name)
        self.stop = StopEvent()
        self.model = RunModel(cfg.name, window=MODEL_WINDOW)
        """The run as the services report it (`services.watchers.model`): each service's
        latest stats, in its role's model, and the last evaluation."""
        self.board = TensorBoardWriter(self.model, self.folder.tensorboard)
        self.reason = ""
        self.exit_code = 0
        self.budget_spent = False
        self._budget_saved = 0.0
        self.folder.write_config_once(cfg, resume=resume)
        secured = access.secured(cfg.transport)
        host = self.spawner.router_host
        protocol = "tls" if cfg.transport.tls.enabled else "tcp"
        self.endpoint = endpoint(free_port(host), host=host, protocol=protocol)
        self.router = Router(cfg, [self.endpoint])
        self.session = self.router.session
        self.stream = StatsStream(self.session, cfg.name)
        self.tokens: set[str] = set()
        self.seen_tokens: set[str] = set()
        roles = [("replay", "0"), ("learner", "0"), ("evaluator", "0")]
        roles += [("actor", str(i)) for i in range(num_actors)]
        self.children = [
            Child(
                role,
                sid,
                service_argv(role, sid, run_dir, self.endpoint, secured, self.spawner.listen_host),
                self.folder.service_log(role, sid),
                self.spawner,
            )
            for role, sid in roles
        ]
        self._by_name = {child.name: child for child in self.children}

    def _on_signal(self, signum: int, _frame: Any) -> None:
        self.reason = f"signal {signum}"
        self.stop.set()

    def write_state(self) -> None:
        """`launch.json` in the run folder: the router endpoint, the services' pids and nodes."""
        state = {
            "run": self.cfg.name,
            "endpoint": self.endpoint,
            "launcher_pid": os.getpid(),
            "services": {
                c.name: {
                    "pid": c.proc.pid if c.proc else None,
                    "node": c.proc.node if c.proc else None,
                    "restarts": c.restarts,
                }
                for c in self.children
            },
        }
        self.folder.write_launch_state(json.dumps(state, indent=2))

    def run(self) -> int:
        """Run until the budget is spent or a signal arrives; returns the exit code."""
        signal.signal(signal.SIGINT, self._on_signal)
        signal.signal(signal.SIGTERM, self._on_signal)
        for child in self.children:
            child.start()
        self.write_state()
        try:
            if self.live:
                self._watch_live()
            else:
                self._watch_plain()
        finally:
            self.shutdown()
        return self.exit_code

    def _tick(self) -> None:
        self._collect()
        self.board.write()
        self._supervise()
        spent = self.budget.spent(self.model.replay().inserted)
        if time.monotonic() - self._budget_saved >= BUDGET_SAVE_S:
            self._budget_saved = time.monotonic()
            self.budget.save(self.run_dir)
        if spent:
            self.reason = spent
            self.budget_spent = True
            self.stop.set()

    def _watch_plain(self) -> None:
        last_print = 0.0
        while not self.stop.is_set():
            self._tick()
            if time.monotonic() - last_print >= 5.0:
                last_print = time.monotonic()
                print(self.status_line(), flush=True)
            self.stop.wait(0.25)

    def _watch_live(self) -> None:
        from rich.live import Live

        with Live(self.table(), refresh_per_second=2, transient=False) as live:
            while not self.stop.is_set():
                self._tick()
                live.update(self.table())
                self.stop.wait(0.25)

    def _collect(self) -> None:
        for _, message in self.stream.drain(limit=1000):
            if isinstance(message, AliveChange):
                self._token(message)
                continue
            self.model.take(message)
            child = self._by_name.get(message.name) if message.kind == "stats" else None
            if child is not None and child.alive():
                child.ready, child.start_failures = True, 0

    def _token(self, change: AliveChange) -> None:
        """A liveliness token came or went; a token gone while the run goes on is printed."""
        if change.alive:
            self.tokens.add(change.name)
            self.seen_tokens.add(change.name)
        elif change.name in self.tokens:
            self.tokens.discard(change.name)
            if not self.stop.is_set():
                print(f"[launch] {change.name}: liveliness token gone", file=sys.stderr, flush=True)

    def _supervise(self) -> None:
        now = time.monotonic()
        for child in self.children:
            if child.alive() or self.stop.is_set():
                continue
            if child.restart_at is None:
                code = child.proc.returncode if child.proc else None
                if not child.ready:
                    child.start_failures += 1
                if child.start_failures >= self.cfg.launch.max_start_failures:
                    self.reason = (
                        f"{child.name} failed {child.start_failures} times before it was "
                        f"ready; last error: {child.last_error()} (log: {child.log_path})"
                    )
                    self.exit_code = 1
                    self.stop.set()
                    return
                if now - child.started_at > 60.0:
                    child.backoff_s = BACKOFF_START_S
                child.restart_at = now + child.backoff_s
                print(
                    f"[launch] {child.name} exited with {code}; restart in {child.backoff_s:.0f} s"
                    f" (log: {child.log_path})",
                    file=sys.stderr,
                    flush=True,
                )
                child.backoff_s = min(child.backoff_s * 2, BACKOFF_MAX_S)
            elif now >= child.restart_at:
                child.restarts += 1
                child.start()
                self.write_state()

    def shutdown(self) -> None:
        """Stop the services in order; SIGKILL one that does not stop within its grace time."""
        self.stop.set()
        print(f"[launch] stopping: {self.reason or 'done'}", file=sys.stderr, flush=True)
        for roles in STOP_ORDER:
            if roles == ("learner",) and self.budget_spent:
                self._drain_learner()
            group = [c for c in self.children if c.role in roles and c.alive()]
            for child in group:
                child.proc.send_signal(signal.SIGTERM)
            deadline = time.monotonic() + 30.0
            for child in group:
                try:
                    child.proc.wait(timeout=max(deadline - time.monotonic(), 0.1))
                except subprocess.TimeoutExpired:
                    print(f"[launch] {child.name} did not stop; killing", file=sys.stderr)
                    child.proc.kill()
                    child.proc.wait()
        self.spawner.close()
        self._collect()
        self.stream.close()
        self.board.close()
        self.router.close()
        self.budget.save(self.run_dir)
        self.folder.summary.write_text(self.status_line() + "\n")

    def expected_updates(self) -> int | None:
        """Learner updates the schedule owes for what replay inserted (None: no limiter)."""
        schedule = self.cfg.replay_schedule()
        spi = schedule.samples_per_insert or 0.0
        inserted = self.model.replay().inserted
        if spi <= 0:
            return None
        owed = (inserted - (schedule.min_size or 0)) * spi / self.cfg.learner.batch_size
        return max(int(owed), 0)

    def _drain_learner(self) -> None:
        """After the actors stopped on budget: let the learner make the updates it is owed.

        With the rate limiter on, the learner trails the actors by up to the limiter's window;
        waiting here makes a distributed run end with the inline trainer's update count. A
        learner restarted from a checkpoint redid updates whose samples replay had already
        served to the one killed; it is done when replay has served every sample the schedule
        allows and its step stays put for `DRAIN_SETTLE_S`.
        """
        learner = self._by_name["learner/0"]
        last_step, last_progress = -1, time.monotonic()
        while learner.alive():
            self._collect()
            step = self.model.learner().step
            owed = self.expected_updates()
            if owed is None or step >= owed:
                return
            if step > last_step:
                last_step, last_progress = step, time.monotonic()
            elif self._all_served(owed) and time.monotonic() - last_progress > DRAIN_SETTLE_S:
                print(
                    f"[launch] learner done at step {step}: replay served all {owed} updates' "
                    f"samples ({owed - step} went to a learner before its restart)",
                    file=sys.stderr,
                    flush=True,
                )
                return
            elif time.monotonic() - last_progress > DRAIN_STALL_S:
                print(
                    f"[launch] learner stalled at step {step} of {owed} owed; stopping it",
                    file=sys.stderr,
                    flush=True,
                )
                return
            time.sleep(0.2)

    def _all_served(self, owed: int) -> bool:
        """Replay has served the samples of `owed` updates (the limiter grants no more)."""
        return self.model.replay().sampled >= owed * self.cfg.learner.batch_size

    def status_line(self) -> str:
        """The run in one line (`services.watchers.console.status_line`)."""
        return console.status_line(self.model, sum(c.restarts for c in self.children))

    def table(self):
        """The live status table: one row per supervised service."""
        rows = []
        for child in self.children:
            state = "up" if child.alive() else "restarting" if child.restart_at else "down"
            if child.alive() and child.name in self.seen_tokens - self.tokens:
                state = "no token"
            rows.append((child.name, state, child.restarts))
        title = f"adfq-train run {self.cfg.name}  ({self.run_dir})"
        return console.launch_table(self.model, title, rows, self.reason)


def launch(
    cfg: RunConfig,
    run_dir: Path,
    num_actors: int,
    steps: int | None = None,
    minutes: float | None = None,
    live: bool | None = None,
    resume: bool = False,
    dashboard_port: int | None = None,
    backend: str = "local",
    address: str = "auto",
) -> int:
    """Run the whole topology; returns the process exit code.

    `dashboard_port` set: also serve the run's web dashboard on that loopback port.
    `backend` `ray`: the services run where the Ray cluster at `address` places them
    (`services.runners.ray_backend`); `local`: as subprocesses here.

    Holds the run folder's lock (`services.plumbing.runlock`) for the whole run: a second launcher
    on
    the same folder exits 2 naming this one's pid.
    """
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    if backend == "ray":
        run_dir = run_dir.resolve()  # every node names the folder by the same path
    if live is None:
        live = sys.stdout.isatty()
    budget = Budget.resumed(run_dir, steps, minutes) if resume else Budget(steps, minutes)
    if resume and (spent := budget.already_spent()):
        print(
            f"launch: {run_dir} already finished its budget ({spent}); extend it with "
            "--resume --steps N (more transitions) or --minutes M",
            file=sys.stderr,
        )
        return 2
    lock = RunLock(run_dir)
    try:
        generation = lock.acquire()
    except RunFolderBusy as err:
        print(f"launch: {err}", file=sys.stderr)
        return 2
    os.environ[GENERATION_ENV] = str(generation)
    try:
        try:
            spawner = make_spawner(backend, cfg, run_dir, num_actors, address)
        except BackendUnavailable as err:
            print(f"launch: {err}", file=sys.stderr)
            return 2
        try:
            launcher = Launcher(cfg, run_dir, num_actors, budget, live, resume, spawner)
        except ConfigMismatch as err:
            spawner.close()
            print(f"launch: {err}", file=sys.stderr)
            return 2
        if cfg.warm_start.teacher != "none" and not resume:
            print(
                f"[launch] learner: warm start first ({cfg.warm_start.episodes} "
                f"{cfg.warm_start.teacher} episodes, {cfg.warm_start.updates} updates; "
                "a few minutes, see its log); actors wait for its weights",
                file=sys.stderr,
                flush=True,
            )
        if dashboard_port is not None:
            from services.watchers.dashboard.server import start_for_launch

            start_for_launch(launcher.endpoint, cfg.name, run_dir, dashboard_port)
        return launcher.run()
    finally:
        lock.release()
