"""`adfq-train dashboard`: a local web page that shows a run live (Starlette + uvicorn).

The server holds a `Monitor` fed over Zenoh (and from the run's MCAP files when the run folder
is known) and pushes it to the browser as server-sent events on `/events?run=NAME`: first a
`snapshot` event with the history so far, then an `update` event with the new points, the
service rows and the runs on the network whenever something changed. The page
(`static/index.html`, `app.js`, the vendored uPlot chart library) ships in this package, so
it works offline. `EventSource` reconnects by itself; the server outlives any service of the
run, so a page left open survives a learner restart. Binds 127.0.0.1 unless told otherwise.
"""

from __future__ import annotations

import asyncio
import json
import sys
import threading
import time
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, Response, StreamingResponse
from starlette.routing import Mount, Route
from starlette.staticfiles import StaticFiles

from services.watchers.model import Monitor
from services.watchers.sources import Target, open_monitor

STATIC = Path(__file__).parent / "static"
PUSH_EVERY_S = 0.05
"""How often the event stream looks for new points (the page's share of the lag)."""
KEEPALIVE_S = 15.0


def _snapshot(monitor: Monitor, run: str | None) -> dict[str, Any]:
    with monitor.lock:
        model = monitor.runs.get(run) if run else None
        body = model.snapshot() if model else {"run": run, "charts": [], "points": [], "seq": 0}
    return {**body, "runs": monitor.names(), "server_ns": time.time_ns()}


async def _stream(
    request: Request, monitor: Monitor, stopping: Callable[[], bool]
) -> AsyncIterator[str]:
    """The event stream of one page: a snapshot, then updates as the run's model changes.

    Ends when `stopping()` turns true, so the server can shut down without cutting streams.
    """
    asked = request.query_params.get("run") or None
    run = asked or monitor.default_run()
    seq, version, runs_seen, last_sent = -1, -1, [], time.monotonic()
    while not stopping():
        if run is None:
            run = monitor.default_run()
        event = None
        if seq < 0 and run is not None and run in monitor.names():
            body = _snapshot(monitor, run)
            seq, event = body["seq"], ("snapshot", body)
            with monitor.lock:
                version = monitor.runs[run].version
        elif seq >= 0:
            names = monitor.names()
            with monitor.lock:
                model = monitor.runs[run]
                if model.version != version or names != runs_seen:
                    points = model.since(seq)
                    seq, version = model.seq, model.version
                    event = (
                        "update",
                        {
                            "run": run,
                            "points": [list(p) for p in points],
                            "charts": [vars(c) for c in model.charts()],
                            "services": model.services_json(time.time_ns()),
                            "last_eval": model.last_eval,
                            "env_steps": model.env_steps,
                            "runs": names,
                            "server_ns": time.time_ns(),
                        },
                    )
            runs_seen = names
        if event is not None:
            last_sent = time.monotonic()
            yield f"event: {event[0]}\ndata: {json.dumps(event[1])}\n\n"
        elif time.monotonic() - last_sent > KEEPALIVE_S:
            last_sent = time.monotonic()
            yield ": keepalive\n\n"
        await asyncio.sleep(PUSH_EVERY_S)


def create_app(monitor: Monitor, stopping: Callable[[], bool] = lambda: False) -> Starlette:
    """The web app over `monitor`: `/`, `/events`, `/api/state`, `/api/runs`, `/static/*`.

    `stopping()` true ends the open event streams (the server is shutting down).
    """

    async def index(_request: Request) -> Response:
        return FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-store"})

    async def events(request: Request) -> Response:
        return StreamingResponse(
            _stream(request, monitor, stopping),
            media_type="text/event-stream",
            headers={"Cache-Control": "no-store", "X-Accel-Buffering": "no"},
        )

    async def state(request: Request) -> Response:
        run = request.query_params.get("run") or monitor.default_run()
        return JSONResponse(_snapshot(monitor, run))

    async def runs(_request: Request) -> Response:
        return JSONResponse({"runs": monitor.names(), "default": monitor.default_run()})

    return Starlette(
        routes=[
            Route("/", index),
            Route("/events", events),
            Route("/api/state", state),
            Route("/api/runs", runs),
            Mount("/static", StaticFiles(directory=STATIC), name="static"),
        ]
    )


class Dashboard:
    """The dashboard of one target: monitor, Zenoh feed and uvicorn server (`url` once up).

    Raises:
        TargetError: Zenoh cannot reach the endpoint.
    """

    def __init__(self, target: Target, host: str = "127.0.0.1", port: int = 8050) -> None:
        import uvicorn

        self.monitor, self.feed = open_monitor(target)
        config = uvicorn.Config(
            create_app(self.monitor, lambda: self.server.should_exit),
            host=host,
            port=port,
            log_level="warning",
            lifespan="off",
            timeout_graceful_shutdown=2,
        )
        self.server = uvicorn.Server(config)
        shown = "127.0.0.1" if host in ("0.0.0.0", "") else host
        self.url = f"http://{shown}:{port}/"

    def run(self) -> None:
        """Serve until SIGINT/SIGTERM (uvicorn's handlers), then close the feed."""
        try:
            self.server.run()
        finally:
            self.feed.close()

    def start_thread(self, timeout: float = 10.0) -> threading.Thread:
        """Serve from a daemon thread (inside `launch`); returns once the port is bound.

        Raises:
            RuntimeError: the server did not come up (port taken) within `timeout` seconds.
        """
        thread = threading.Thread(target=self.run, name="dashboard", daemon=True)
        thread.start()
        deadline = time.monotonic() + timeout
        while not self.server.started:
            if not thread.is_alive() or time.monotonic() > deadline:
                raise RuntimeError(f"dashboard: could not serve {self.url}")
            time.sleep(0.05)
        return thread


def _check_port(host: str, port: int) -> None:
    """Raise TargetError naming the port when it cannot be bound (taken, or a bad host)."""
    import socket

    from services.watchers.sources import TargetError

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((host, port))
        except OSError as err:
            raise TargetError(f"--port: cannot bind {host}:{port} ({err.strerror})") from err


def dashboard_command(
    connect: list[str] | None,
    run: str | None,
    run_dir: Path | None,
    port: int,
    host: str,
) -> int:
    """`adfq-train dashboard`: serve until interrupted; exit 2 with one line on bad options."""
    from services.watchers.sources import TargetError, resolve_target

    try:
        target = resolve_target(connect, run, run_dir)
        _check_port(host, port)
        dashboard = Dashboard(target, host, port)
    except TargetError as err:
        print(f"dashboard: {err}", file=sys.stderr)
        return 2
    print(f"dashboard at {dashboard.url}", flush=True)
    dashboard.run()
    return 0


def start_for_launch(endpoint: str, run: str, run_dir: Path, port: int) -> str | None:
    """`launch --dashboard`: serve the run's dashboard from a thread of the launcher.

    Returns the URL, or None after printing why not (a dashboard that cannot start must not
    stop the run).
    """
    from services.watchers.sources import TargetError

    try:
        _check_port("127.0.0.1", port)
        dashboard = Dashboard(Target([endpoint], run, run_dir), "127.0.0.1", port)
        dashboard.start_thread()
    except (TargetError, RuntimeError) as err:
        print(f"[launch] no dashboard: {err}", file=sys.stderr, flush=True)
        return None
    print(f"[launch] dashboard at {dashboard.url}", file=sys.stderr, flush=True)
    return dashboard.url
