"""The thin runtime every Zenoh service shares: config, session, liveliness, stats, signals.

A service (`services/<role>/service.py`) is a loop around its pure core; this module gives
that loop what it needs from the outside world and nothing else: the resolved run config
and run folder, a Zenoh session with explicit endpoints, a liveliness token at
`alive/<role>/<id>` (discovery and failure detection), periodic stats on `stats/<role>/<id>`
(also written to the service's MCAP recording), a counter for rejected messages, and a
stop event set by SIGTERM/SIGINT so the loop can end cleanly (checkpoint, snapshot,
finish the MCAP file) and exit 0.
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, TypeVar

import zenoh

from adfq.config import RunConfig, load_config
from services.plumbing import usage, wire
from services.plumbing.access import session_security
from services.plumbing.certs import identity
from services.plumbing.recording import Recorder
from services.plumbing.rundir import RunDir
from services.plumbing.runlock import Generation
from services.plumbing.signals import StopEvent
from services.plumbing.stats import ServiceStats, publish_values
from services.plumbing.transport import STATS, Keys, declare_alive, declare_publisher, open_session

M = TypeVar("M")


@dataclass
class Endpoints:
    """Where a service's Zenoh session listens and what it connects to."""

    connect: list[str] = field(default_factory=list)
    listen: list[str] = field(default_factory=list)
    mode: str = "peer"


def resolve_run(
    run_dir: Path, config_path: Path | None = None, overrides: list[str] | None = None
) -> RunConfig:
    """The run's config: `run_dir/config.toml` if it exists, else `config_path`, then overrides.

    The first service (or `launch`) to resolve a run writes `config.toml`, so every process
    of the run, and a resumed run, reads the same config.
    """
    folder = RunDir(run_dir)
    saved = folder.has_config()
    cfg = load_config(folder.config if saved else config_path, overrides)
    if not saved:
        folder.write_config_once(cfg)
    return cfg


def configure_logging(role: str, service_id: str) -> logging.Logger:
    """Log lines to stderr prefixed with the service's role and id."""
    logging.basicConfig(
        level=logging.INFO,
        format=f"%(asctime)s {role}/{service_id} %(levelname)s %(name)s: %(message)s",
    )
    return logging.getLogger(f"adfq.{role}")


class SessionUnavailable(RuntimeError):
    """A service could not open its Zenoh session: no router reachable (client mode), the
    listen port taken, or credentials refused; ``stopped`` when a stop signal ended the wait."""

    def __init__(self, message: str, stopped: bool) -> None:
        super().__init__(message)
        self.stopped = stopped


class ServiceShell:
    """Session, liveliness token, stats publisher, rejects counter, recorder and stop event.

    Args:
        role: "actor", "replay", "learner", "evaluator".
        service_id: the id within the role ("0", "1", ...).
        cfg: the resolved run config.
        run_dir: the run folder (recordings go to `run_dir/recordings`).
        endpoints: Zenoh endpoints and mode.
        stats_every_s: seconds between stats messages.
    """

    def __init__(
        self,
        role: str,
        service_id: str,
        cfg: RunConfig,
        run_dir: Path,
        endpoints: Endpoints,
        *,
        stats_every_s: float = 1.0,
    ) -> None:
        self.role = role
        self.service_id = service_id
        self.cfg = cfg
        self.run = cfg.name
        self.run_dir = run_dir
        self.folder = RunDir(run_dir)
        self.log = logging.getLogger(f"adfq.{role}")
        self.keys = Keys(cfg.name)
        self.stop = StopEvent()
        self._orphaned = False
        self._install_signals()
        retry_for = cfg.transport.connect_retry_s if endpoints.mode == "client" else 0.0
        try:
            self.session: zenoh.Session = open_session(
                endpoints.mode,
                endpoints.listen or None,
                endpoints.connect,
                cfg.transport.multicast_scouting,
                security=session_security(
                    cfg.transport, cfg.name, cfg.actor.num_actors, identity(role, service_id)
                ),
                retry_for=retry_for,
                give_up=self.stop.is_set,
            )
        except zenoh.ZError as err:
            stopped = self.stop.is_set()
            if stopped:
                message = f"{role}/{service_id}: stopped while waiting for its Zenoh session"
            else:
                message = (
                    f"{role}/{service_id}: no Zenoh session ({endpoints.mode} mode, connect "
                    f"{endpoints.connect or 'none'}, after {retry_for:.0f} s of retries: "
                    f"transport.connect_retry_s): {err}"
                )
            raise SessionUnavailable(message, stopped=stopped) from err
        self._token = declare_alive(self.session, self.keys.alive(role, service_id))
        self._stats_pub = declare_publisher(self.session, self.keys.stats(role, service_id), STATS)
        self.rejects = wire.RejectCounter(self.log, what=f"{role} message")
        self.recorder = Recorder(
            self.folder.recordings,
            cfg.name,
            prefix=f"{role}-{service_id}",
            roll_minutes=30.0,
            transitions_sample_every=cfg.replay.record_transitions_every,
        )
        self.generation = Generation.from_env(run_dir)
        self._declared: list[Any] = []
        self._stats_every = stats_every_s
        self._last_stats = 0.0
        self.started = time.monotonic()
        self.superseded = False

    @property
    def orphaned(self) -> bool:
        """The launcher that started this service is gone (its parent-death signal, SIGHUP,
        came): stop at once, skipping the waits and the final snapshot of a clean stop, since
        replay's append log and the checkpoints already hold it."""
        return self._orphaned

    def _install_signals(self) -> None:
        def on_signal(signum: int, _frame: Any) -> None:
            self.log.info("signal %d: stopping", signum)
            self.stop.set()

        def on_parent_death(_signum: int, _frame: Any) -> None:
            # Sent as the launcher's main thread dies, while its pid may still be the parent.
            self.log.info("the launcher is gone (SIGHUP): stopping")
            self._orphaned = True
            self.stop.set()

        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, on_signal)
            signal.signal(signal.SIGINT, on_signal)
            signal.signal(signal.SIGHUP, on_parent_death)

    def own(self, declared: M) -> M:
        """Remember a subscriber, queryable or publisher so `close` undeclares it first."""
        self._declared.append(declared)
        return declared

    def decode(self, data: bytes, expected: type[M], source: str | None = None, **kwargs: Any):
        """Decode a message, or count and log (once per kind) why it was rejected: M | None."""
        try:
            return wire.decode(data, expected, self.run, **kwargs)
        except wire.WireError as err:
            self.rejects.reject(err, source)
            return None

    def may_write(self) -> bool:
        """Whether this service still owns the run folder; if not, log it and stop.

        Call before every durable write (`services.plumbing.runlock`): an orphan of an older
        launcher
        generation must not overwrite what the resumed run writes.
        """
        if not self.generation.superseded():
            return True
        if not self.stop.is_set():
            self.log.error(
                "run folder taken over by launcher generation %s (this service is of %s): "
                "not writing, stopping",
                self.generation.current(),
                self.generation.own,
            )
            self.superseded = True
            self.stop.set()
        return False

    def stats_due(self) -> bool:
        """Whether `stats_every_s` passed since the last published stats."""
        return time.monotonic() - self._last_stats >= self._stats_every

    def publish_stats(self, stats: ServiceStats) -> None:
        """Publish and record a stats snapshot (adds uptime, CPU seconds, resident memory and
        rejected-message counts).

        Once a second, so it is also where a superseded service notices and stops.
        """
        self._last_stats = time.monotonic()
        if not self.may_write():
            return
        values = {
            **publish_values(stats),
            "uptime_s": round(self._last_stats - self.started, 3),
            "cpu_s": round(usage.cpu_seconds(), 3),
            "rss_mb": round(usage.rss_bytes() / 2**20, 1),
            "rejected": self.rejects.total,
            "rejected_by_kind": self.rejects.counts,
        }
        now = time.time_ns()
        msg = wire.Stats(self.role, self.service_id, now, values)
        try:
            self._stats_pub.put(wire.encode(msg, self.run))
        except wire.WireError as err:
            self.log.warning("stats not sent: %s", err)
            return
        self.recorder.metric(f"/stats/{self.role}/{self.service_id}", values, now)

    def close(self) -> None:
        """Undeclare everything, finish the recording and close the session (idempotent)."""
        for declared in reversed(self._declared):
            try:
                if hasattr(declared, "undeclare"):
                    declared.undeclare()
                else:
                    declared.close()
            except Exception as exc:  # a closed session must not stop the rest of the cleanup
                self.log.debug("undeclare failed: %s", exc)
        self._declared.clear()
        for declared in (self._stats_pub, self._token):
            try:
                declared.undeclare()
            except Exception as exc:
                self.log.debug("undeclare failed: %s", exc)
        self.recorder.close()
        self.session.close()


class _Service(Protocol):
    def run(self) -> None: ...


def run_service(
    role: str,
    service_id: str,
    run_dir: Path,
    endpoints: Endpoints,
    build: Callable[[ServiceShell], _Service],
) -> None:
    """A service process's life: logging, shell, `build(shell).run()` on one torch thread
    (torch only where the service imported it: a numpy actor never loads it), close."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    configure_logging(role, service_id)
    shell = ServiceShell(role, service_id, resolve_run(run_dir), run_dir, endpoints)
    try:
        service = build(shell)
        if (torch := sys.modules.get("torch")) is not None:
            torch.set_num_threads(1)
        service.run()
    finally:
        shell.close()
    if shell.superseded:
        raise SystemExit(3)
