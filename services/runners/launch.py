"""`adfq-train launch`: the whole topology on one machine, supervised (docs/design.md, "Launch
supervision").

The launcher writes the resolved config into the run folder, opens an embedded Zenoh
router on a loopback port (explicit endpoint, multicast scouting off) that every service
joins as a peer (peers then link to each other directly, the router is only the meeting
point that outlives any service), and starts replay, learner, evaluator and N actors as
subprocesses of `adfq-train <role>` (which get SIGHUP if the launcher dies). It restarts
any crashed service with exponential backoff (replay restores its snapshot, the learner its
checkpoint) and gives up with exit 1 on a service that keeps failing before it is ready,
shows a live status table from the services' stats, ends the run when the `--steps` /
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
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from adfq.config import RunConfig
from services.plumbing import access, wire
from services.plumbing.rundir import ConfigMismatch, RunDir
from services.plumbing.runlock import GENERATION_ENV, RunFolderBusy, RunLock
from services.plumbing.stats import (
    ActorStats,
    LearnerStats,
    ReplayStats,
    RouterStats,
    fmt,
    model_for,
    parse_stats,
)
from services.plumbing.transport import Keys, local_endpoint, subscribe, watch_alive
from services.runners.router import Router

STOP_ORDER = (("actor", "evaluator"), ("learner",), ("replay",))
BACKOFF_START_S = 1.0
BACKOFF_MAX_S = 30.0
DRAIN_STALL_S = 15.0
"""At the end of a budget, how long the learner may make no progress before it is stopped."""


@dataclass
class Child:
    """One supervised service process."""

    role: str
    service_id: str
    argv: list[str]
    log_path: Path
    proc: subprocess.Popen | None = None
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
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.log_path, "ab") as log:
            self.proc = subprocess.Popen(
                self.argv,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
                preexec_fn=_die_with_parent,
            )
        self.started_at = time.monotonic()
        self.restart_at = None
        self.ready = False

    def last_error(self) -> str:
        """The last non-empty line of the service's log (its traceback's final line)."""
        try:
            lines = self.log_path.read_text(errors="replace").strip().splitlines()
        except OSError:
            return ""
        return lines[-1] if lines else ""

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
    role: str, service_id: str, run_dir: Path, connect: str, secured: bool = False
) -> list[str]:
    """The command line that runs one service of the run (the same one a person types).

    A secured run's services are clients of the router, so all traffic passes its
    access-control rules; otherwise they are peers that also link to each other directly.
    """
    argv = [sys.executable, "-m", "services.cli", role, "--run-dir", str(run_dir)]
    if secured:
        argv += ["--connect", connect, "--mode", "client"]
    else:
        argv += ["--connect", connect, "--listen", "tcp/127.0.0.1:0"]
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
    ) -> None:
        self.cfg = cfg
        self.run_dir = run_dir
        self.folder = RunDir(run_dir)
        self.budget = budget
        self.live = live
        self.keys = Keys(cfg.name)
        self.stop = threading.Event()
        self.stats: dict[str, Any] = {}
        """The latest stats of each 'role/id', parsed into its role's model
        (`services.plumbing.stats`)."""
        self.last_eval: dict[str, Any] = {}
        self.reason = ""
        self.exit_code = 0
        self.budget_spent = False
        self._budget_saved = 0.0
        self.folder.write_config_once(cfg, resume=resume)
        secured = access.secured(cfg.transport)
        self.endpoint = local_endpoint("tls" if cfg.transport.tls.enabled else "tcp")
        self.router = Router(cfg, [self.endpoint])
        self.session = self.router.session
        self.stats_in = subscribe(self.session, self.keys.stats_all, capacity=4096)
        self.eval_in = subscribe(self.session, self.keys.metrics_eval, capacity=256)
        self.alive_in = watch_alive(self.session, self.keys.alive_all)
        self.tokens: set[str] = set()
        self.seen_tokens: set[str] = set()
        roles = [("replay", "0"), ("learner", "0"), ("evaluator", "0")]
        roles += [("actor", str(i)) for i in range(num_actors)]
        self.children = [
            Child(
                role,
                sid,
                service_argv(role, sid, run_dir, self.endpoint, secured),
                self.folder.service_log(role, sid),
            )
            for role, sid in roles
        ]
        self._by_name = {child.name: child for child in self.children}

    def _on_signal(self, signum: int, _frame: Any) -> None:
        self.reason = f"signal {signum}"
        self.stop.set()

    def write_state(self) -> None:
        """`launch.json` in the run folder: the router endpoint and the services' pids."""
        state = {
            "run": self.cfg.name,
            "endpoint": self.endpoint,
            "launcher_pid": os.getpid(),
            "services": {
                c.name: {"pid": c.proc.pid if c.proc else None, "restarts": c.restarts}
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
        self._supervise()
        spent = self.budget.spent(self._replay().inserted)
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
        for sample in self.stats_in.drain(limit=1000):
            try:
                msg = wire.decode(sample.payload.to_bytes(), wire.Stats, self.cfg.name)
            except wire.WireError:
                continue
            name = f"{msg.role}/{msg.service_id}"
            parsed = parse_stats(msg.role, msg.values)
            if parsed is not None:
                self.stats[name] = parsed
            child = self._by_name.get(name)
            if child is not None and child.alive():
                child.ready, child.start_failures = True, 0
        for sample in self.alive_in.drain(limit=1000):
            name = "/".join(self.keys.last_chunks(str(sample.key_expr), "alive"))
            if sample.kind == zenoh.SampleKind.PUT:
                self.tokens.add(name)
                self.seen_tokens.add(name)
            elif name in self.tokens:
                self.tokens.discard(name)
                if not self.stop.is_set():
                    print(f"[launch] {name}: liveliness token gone", file=sys.stderr, flush=True)
        for sample in self.eval_in.drain(limit=100):
            try:
                msg = wire.decode(sample.payload.to_bytes(), wire.Stats, self.cfg.name)
            except wire.WireError:
                continue
            self.last_eval = msg.values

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
        self._collect()
        self.stats_in.close()
        self.eval_in.close()
        self.alive_in.close()
        self.router.close()
        self.budget.save(self.run_dir)
        self.folder.summary.write_text(self.status_line() + "\n")

    def expected_updates(self) -> int | None:
        """Learner updates the schedule owes for what replay inserted (None: no limiter)."""
        schedule = self.cfg.replay_schedule()
        spi = schedule.samples_per_insert or 0.0
        inserted = self._replay().inserted
        if spi <= 0:
            return None
        owed = (inserted - (schedule.min_size or 0)) * spi / self.cfg.learner.batch_size
        return max(int(owed), 0)

    def _drain_learner(self) -> None:
        """After the actors stopped on budget: let the learner make the updates it is owed.

        With the rate limiter on, the learner trails the actors by up to the limiter's window;
        waiting here makes a distributed run end with the inline trainer's update count.
        """
        learner = self._by_name["learner/0"]
        last_step, last_progress = -1, time.monotonic()
        while learner.alive():
            self._collect()
            step = self._learner().step
            owed = self.expected_updates()
            if owed is None or step >= owed:
                return
            if step > last_step:
                last_step, last_progress = step, time.monotonic()
            elif time.monotonic() - last_progress > DRAIN_STALL_S:
                print(
                    f"[launch] learner stalled at step {step} of {owed} owed; stopping it",
                    file=sys.stderr,
                    flush=True,
                )
                return
            time.sleep(0.2)

    def eval_summary(self) -> str:
        """The last evaluation in a line: return, and the chapter-7 metrics when present."""
        ev = self.last_eval
        text = f"return {fmt(ev.get('return_mean'))} at version {ev.get('version', '-')}"
        if "insight_J_bar" in ev:
            text += (
                f", in-sight J {fmt(ev.get('insight_J_bar'))}, navigation discovery "
                f"{fmt(ev.get('navigation_discovery'))} (collisions "
                f"{fmt(ev.get('navigation_collisions'))})"
            )
        return text

    def _replay(self) -> ReplayStats:
        stats = self.stats.get("replay/0")
        return stats if isinstance(stats, ReplayStats) else ReplayStats()

    def _learner(self) -> LearnerStats:
        stats = self.stats.get("learner/0")
        return stats if isinstance(stats, LearnerStats) else LearnerStats()

    def status_line(self) -> str:
        replay, learner = self._replay(), self._learner()
        actors = [v for v in self.stats.values() if isinstance(v, ActorStats)]
        steps_per_s = sum(a.steps_per_s or 0.0 for a in actors)
        return (
            f"replay {replay.size} (inserted {replay.inserted}, gaps "
            f"{replay.gaps}) | learner step {learner.step} version "
            f"{learner.version} loss {fmt(learner.loss)} | actors "
            f"{steps_per_s:.0f} steps/s | eval {self.eval_summary()} | "
            f"restarts {sum(c.restarts for c in self.children)}{self._refusals()}"
        )

    def _refusals(self) -> str:
        """The secured router's refusal counts (empty for an open run)."""
        router = self.stats.get("router/0")
        if not isinstance(router, RouterStats):
            return ""
        return (
            f" | router refused {router.denied} messages, {router.refused_connections} connections"
        )

    def table(self):
        """The live status table: one row per service."""
        from rich.table import Table

        table = Table(title=f"adfq-train run {self.cfg.name}  ({self.run_dir})", expand=False)
        for column in ("service", "state", "restarts", "throughput", "details"):
            table.add_column(column)
        for child in self.children:
            stats = self.stats.get(child.name)
            state = "up" if child.alive() else "restarting" if child.restart_at else "down"
            if child.alive() and child.name in self.seen_tokens - self.tokens:
                state = "no token"
            table.add_row(child.name, state, str(child.restarts), *self._describe(child, stats))
        table.caption = f"last eval: {self.eval_summary()}{self._refusals()}   {self.reason}"
        return table

    def _describe(self, child: Child, stats: Any) -> tuple[str, str]:
        """(throughput, details) of one service's row, from its parsed stats (None: none yet)."""
        if stats is None:
            stats = model_for(child.role)()
        learner = self.stats.get("learner/0")
        return stats.row(learner.version if isinstance(learner, LearnerStats) else None)


def _die_with_parent() -> None:
    """In the child before exec: SIGHUP it when the launcher dies, even by SIGKILL (Linux).

    Without it a killed launcher leaves its services training on as orphans. SIGHUP, not the
    launcher's own SIGTERM, so a service tells a dead launcher from an orderly stop and skips
    the waits and the final snapshot nobody needs then (`ServiceShell.orphaned`).
    """
    if sys.platform.startswith("linux"):
        import ctypes

        pr_set_pdeathsig = 1
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(pr_set_pdeathsig, signal.SIGHUP)


def launch(
    cfg: RunConfig,
    run_dir: Path,
    num_actors: int,
    steps: int | None = None,
    minutes: float | None = None,
    live: bool | None = None,
    resume: bool = False,
    dashboard_port: int | None = None,
) -> int:
    """Run the whole topology; returns the process exit code.

    `dashboard_port` set: also serve the run's web dashboard on that loopback port.

    Holds the run folder's lock (`services.plumbing.runlock`) for the whole run: a second launcher
    on
    the same folder exits 2 naming this one's pid.
    """
    os.environ.setdefault("OMP_NUM_THREADS", "1")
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
            launcher = Launcher(cfg, run_dir, num_actors, budget, live, resume=resume)
        except ConfigMismatch as err:
            print(f"launch: {err}", file=sys.stderr)
            return 2
        if dashboard_port is not None:
            from services.watchers.dashboard.server import start_for_launch

            start_for_launch(launcher.endpoint, cfg.name, run_dir, dashboard_port)
        return launcher.run()
    finally:
        lock.release()
