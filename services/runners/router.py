"""A run's Zenoh router: TLS listeners, the password dictionary, the run's access-control
rules, and the count of what those rules refused, published as the router's stats
(`stats/router/0`) and logged. `launch` hosts one; `adfq-train router` runs one alone
(`serve_router`)."""

from __future__ import annotations

import threading
import time

import typer

from services.plumbing.certs import ROUTER
from services.plumbing.signals import StopEvent

__all__ = ["Router", "serve_router"]


class Router:
    """A run's Zenoh router session, secured per `cfg.transport`.

    A secured router declares `alive/router/0` and publishes its stats every second on
    `stats/router/0`; with access control on they hold the count of what Zenoh refused
    (`services.plumbing.access.DenialLog`) as `denied` and `denied_by`, and of the connections it
    refused as `refused_connections` and `refused_connections_by` (`count_denials=False`: rules
    without counting, for benchmarks).

    Raises:
        ValueError: bad endpoints or missing credential files.
    """

    def __init__(
        self,
        cfg,
        endpoints: list[str],
        connect: list[str] | None = None,
        *,
        count_denials: bool = True,
    ) -> None:
        from services.plumbing.access import DenialLog, session_security
        from services.plumbing.transport import (
            STATS,
            Keys,
            declare_alive,
            declare_publisher,
            open_session,
        )

        self.run = cfg.name
        security = session_security(
            cfg.transport, cfg.name, cfg.actor.num_actors, ROUTER, router=True
        )
        self.secured = security is not None
        counted = count_denials and security is not None and security.acl is not None
        self.denials = DenialLog() if counted else None
        if self.denials is not None:
            self.denials.start()
        self.session = open_session(
            "router", endpoints, list(connect or []), False, security=security
        )
        self._stop = threading.Event()
        self._declared: list = []
        if self.secured:
            keys = Keys(cfg.name)
            self._declared = [
                declare_alive(self.session, keys.alive("router", "0")),
                declare_publisher(self.session, keys.stats("router", "0"), STATS),
            ]
            self._thread = threading.Thread(target=self._publish, name="router-stats", daemon=True)
            self._thread.start()

    def _publish(self) -> None:
        from services.plumbing import wire
        from services.plumbing.stats import RouterStats, publish_values

        while not self._stop.wait(1.0):
            values: dict = {"secured": self.secured}
            if self.denials is not None:
                refused = self.denials.refused_connections()
                values.update(
                    denied=self.denials.total,
                    denied_by=self.denials.snapshot(),
                    refused_connections=sum(refused.values()),
                    refused_connections_by=refused,
                )
            stats = RouterStats(**values)
            msg = wire.Stats("router", "0", time.time_ns(), publish_values(stats))
            try:
                self._declared[1].put(wire.encode(msg, self.run))
            except Exception:  # the session closing under the thread ends it
                return

    def close(self) -> None:
        """Stop publishing, undeclare and close the session (idempotent)."""
        if self._stop.is_set():
            return
        self._stop.set()
        if self._declared:
            self._thread.join(timeout=5)
        for declared in reversed(self._declared):
            declared.undeclare()
        self.session.close()


def serve_router(
    cfg, endpoints: list[str], connect: list[str], stop: threading.Event | StopEvent
) -> None:
    """`adfq-train router`: run the run's router until `stop` is set.

    Raises:
        ValueError: bad endpoints or missing credential files.
    """
    router = Router(cfg, endpoints, connect)
    note = " (TLS/auth and access control on)" if router.secured else ""
    typer.echo(f"router listening on {', '.join(endpoints)}{note}", err=True)
    try:
        stop.wait()
    finally:
        router.close()
