"""`adfq-train dashboard`: a local web page that shows a run live (Starlette + uvicorn).

The server holds a `Monitor` fed over Zenoh (and from the run's MCAP files when the run folder
is known) and pushes it to the browser as server-sent events on `/events?run=NAME`: first a
`snapshot` event with the history so far, then an `update` event with the new points, the
service rows and the runs on the network whenever something changed. Both carry the page's
layout (`panels.panels_json`: the charts grouped by question) and the list of the evaluator's
episode pictures (`episodes.FrameStore`), each served as `/frames/<run>/<seq>.png`. The page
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

from services.watchers.dashboard.episodes import EpisodeFeed, FrameStore
from services.watchers.dashboard.panels import SpreadMonitor, panels_json
from services.watchers.model import Monitor, RunModel
from services.watchers.sources import Target, TargetError, ZenohFeed, feed_monitor

STATIC = Path(__file__).parent / "static"
PUSH_EVERY_S = 0.05
"""How often the event stream looks for new points (the page's share of the lag)."""
KEEPALIVE_S = 15.0


def _snapshot(monitor: Monitor, frames: FrameStore, run: str | None) -> dict[str, Any]:
    with monitor.lock:
        model = monitor.runs.get(run) if run else None
        body = model.snapshot() if model else {"run": run, "charts": [], "points": [], "seq": 0}
        layout = panels_json(model) if model else {}
    return {
        **body,
        "layout": layout,
        "frames": frames.listing(run),
        "frames_rejected": frames.rejects.total,
        "runs": monitor.names(),
        "server_ns": time.time_ns(),
    }


async def _stream(
    request: Request, monitor: Monitor, frames: FrameStore, stopping: Callable[[], bool]
) -> AsyncIterator[str]:
    """The event stream of one page: a snapshot, then updates as the run's model changes.

    Ends when `stopping()` turns true, so the server can shut down without cutting streams.
    """
    asked = request.query_params.get("run") or None
    run = asked or monitor.default_run()
    seq, version, runs_seen, last_sent = -1, -1, [], time.monotonic()
    frame_seen, layout_sent = 0, None
    while not stopping():
        if run is None:
            run = monitor.default_run()
        event = None
        if seq < 0 and run is not None and run in monitor.names():
            body = _snapshot(monitor, frames, run)
            seq, event = body["seq"], ("snapshot", body)
            frame_seen, layout_sent = frames.latest_seq(run), body["layout"]
            with monitor.lock:
                version = monitor.runs[run].version
        elif seq >= 0:
            names = monitor.names()
            newest_frame = frames.latest_seq(run)
            with monitor.lock:
                model = monitor.runs[run]
                changed = model.version != version or newest_frame != frame_seen
                if changed or names != runs_seen:
                    points = model.since(seq)
                    seq, version = model.seq, model.version
                    layout = panels_json(model)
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
                            "layout": layout if layout != layout_sent else None,
                            "frames": frames.listing(run) if newest_frame != frame_seen else None,
                            "frames_rejected": frames.rejects.total,
                            "server_ns": time.time_ns(),
                        },
                    )
                    frame_seen, layout_sent = newest_frame, layout
            runs_seen = names
        if event is not None:
            last_sent = time.monotonic()
            yield f"event: {event[0]}\ndata: {json.dumps(event[1])}\n\n"
        elif time.monotonic() - last_sent > KEEPALIVE_S:
            last_sent = time.monotonic()
            yield ": keepalive\n\n"
        await asyncio.sleep(PUSH_EVERY_S)


def create_app(
    monitor: Monitor,
    stopping: Callable[[], bool] = lambda: False,
    frames: FrameStore | None = None,
) -> Starlette:
    """The web app over `monitor` and the episode pictures in `frames`: `/`, `/events`,
    `/api/state`, `/api/runs`, `/api/frames`, `/frames/<run>/<seq>.png`, `/static/*`.

    `stopping()` true ends the open event streams (the server is shutting down).
    """
    store = frames if frames is not None else FrameStore()

    async def index(_request: Request) -> Response:
        return FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-store"})

    async def events(request: Request) -> Response:
        return StreamingResponse(
            _stream(request, monitor, store, stopping),
            media_type="text/event-stream",
            headers={"Cache-Control": "no-store", "X-Accel-Buffering": "no"},
        )

    async def state(request: Request) -> Response:
        run = request.query_params.get("run") or monitor.default_run()
        return JSONResponse(_snapshot(monitor, store, run))

    async def runs(_request: Request) -> Response:
        return JSONResponse({"runs": monitor.names(), "default": monitor.default_run()})

    async def frame_list(request: Request) -> Response:
        run = request.query_params.get("run") or monitor.default_run()
        body = {"run": run, "frames": store.listing(run), "rejected": store.rejects.total}
        return JSONResponse(body)

    async def frame_png(request: Request) -> Response:
        found = store.get(request.path_params["run"], request.path_params["seq"])
        if found is None:
            return Response("no such picture (kept: the newest few)", status_code=404)
        cache = {"Cache-Control": "max-age=3600"}
        return Response(found.png, media_type="image/png", headers=cache)

    return Starlette(
        routes=[
            Route("/", index),
            Route("/events", events),
            Route("/api/state", state),
            Route("/api/runs", runs),
            Route("/api/frames", frame_list),
            Route("/frames/{run}/{seq:int}.png", frame_png),
            Mount("/static", StaticFiles(directory=STATIC), name="static"),
        ]
    )


class Dashboard:
    """The dashboard of one target or several (each run on the page's picker): monitor, a
    Zenoh feed per target and the uvicorn server (`url` once up).

    Raises:
        TargetError: Zenoh cannot reach an endpoint.
    """

    def __init__(
        self, targets: Target | list[Target], host: str = "127.0.0.1", port: int = 8050
    ) -> None:
        import uvicorn

        targets = [targets] if isinstance(targets, Target) else targets
        self.monitor = SpreadMonitor(targets[0].run if len(targets) == 1 else None)
        self.frames = FrameStore()
        self.feeds: list[ZenohFeed] = []
        self.episodes: list[EpisodeFeed] = []
        try:
            for target, shown in zip(targets, _page_names(targets), strict=True):
                self.feeds.append(feed_monitor(_Renamed(self.monitor, target.run, shown), target))
                session = self.feeds[-1].session
                self.episodes.append(EpisodeFeed(session, self.frames, target.run, shown))
        except TargetError:
            self.close()
            raise
        config = uvicorn.Config(
            create_app(self.monitor, lambda: self.server.should_exit, self.frames),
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
        """Serve until SIGINT/SIGTERM (uvicorn's handlers), then close the feeds."""
        try:
            self.server.run()
        finally:
            self.close()

    def close(self) -> None:
        """Close the picture feeds, then the stats feeds and their sessions (idempotent)."""
        for episodes in self.episodes:
            episodes.close()
        for feed in self.feeds:
            feed.close()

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


def _page_names(targets: list[Target]) -> list[str | None]:
    """The name each target's run has on the page: its own, or with its folder's name when
    two targets' runs share one (two launches of one preset)."""
    runs = [t.run for t in targets]
    return [
        f"{t.run}@{t.run_dir.name}" if t.run and t.run_dir and runs.count(t.run) > 1 else t.run
        for t in targets
    ]


class _Renamed:
    """The monitor as one target's feed sees it: its run kept under the page's name for it.

    Args:
        monitor: the dashboard's monitor.
        run: the run the feed reads (None: every run, kept under its own name).
        shown: the page's name for `run`.
    """

    def __init__(self, monitor: SpreadMonitor, run: str | None, shown: str | None) -> None:
        self.monitor, self.run, self.shown = monitor, run, shown
        self.lock = monitor.lock

    def model(self, run: str) -> RunModel | None:
        """The model of `run` under its page name."""
        if self.run is None:
            return self.monitor.model(run)
        return self.monitor.model(self.shown or run) if run == self.run else None


def _check_port(host: str, port: int) -> None:
    """Raise TargetError naming the port when it cannot be bound (taken, or a bad host)."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((host, port))
        except OSError as err:
            raise TargetError(f"--port: cannot bind {host}:{port} ({err.strerror})") from err


def dashboard_command(
    connect: list[str] | None,
    run: str | None,
    run_dirs: list[Path],
    port: int,
    host: str,
) -> int:
    """`adfq-train dashboard`: serve until interrupted; exit 2 with one line on bad options.

    Each `--run-dir` is one target (its own router and run); none: `--connect` and `--run`.
    """
    from services.watchers.sources import resolve_target

    try:
        if len(run_dirs) > 1 and run is not None:
            raise TargetError("--run: give it with one --run-dir at most")
        found = [resolve_target(connect, run, d) for d in run_dirs or [None]]
        _check_port(host, port)
        dashboard = Dashboard(found, host, port)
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
    try:
        _check_port("127.0.0.1", port)
        dashboard = Dashboard(Target([endpoint], run, run_dir), "127.0.0.1", port)
        dashboard.start_thread()
    except (TargetError, RuntimeError) as err:
        print(f"[launch] no dashboard: {err}", file=sys.stderr, flush=True)
        return None
    print(f"[launch] dashboard at {dashboard.url}", file=sys.stderr, flush=True)
    return dashboard.url
