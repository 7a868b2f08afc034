"""The dashboard server over real Zenoh and HTTP: two runs on one network, the event stream."""

from __future__ import annotations

import json
import time
import urllib.request

from services.plumbing import wire
from services.plumbing.transport import (
    STATS,
    Keys,
    declare_alive,
    declare_publisher,
    free_port,
    open_session,
)
from services.watchers.dashboard.server import Dashboard
from services.watchers.sources import Target

from .helpers import wait_for


def _get(url: str):
    with urllib.request.urlopen(url, timeout=5) as reply:
        return json.loads(reply.read())


def _first_event(url: str) -> tuple[str, dict]:
    """The first server-sent event of a stream: (event name, data)."""
    with urllib.request.urlopen(url, timeout=10) as reply:
        name = None
        for raw in reply:
            line = raw.decode().rstrip("\n")
            if line.startswith("event: "):
                name = line[len("event: ") :]
            elif line.startswith("data: ") and name:
                return name, json.loads(line[len("data: ") :])
    raise AssertionError("the stream ended without an event")


def test_two_runs_on_one_network_each_get_their_page():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_session("router", [endpoint], (), False)
    peer = open_session("peer", None, [endpoint], False)
    port = free_port()
    dashboard = Dashboard(Target([endpoint], None, None), "127.0.0.1", port)
    tokens, pubs, thread = [], [], None
    try:
        thread = dashboard.start_thread()
        for run, steps in (("run-a", 11.0), ("run-b", 22.0)):
            keys = Keys(run)
            tokens.append(declare_alive(peer, keys.alive("actor", "0")))
            pubs.append((run, steps, declare_publisher(peer, keys.stats("actor", "0"), STATS)))

        def publish() -> None:
            for run, steps, pub in pubs:
                msg = wire.Stats("actor", "0", time.time_ns(), {"steps_per_s": steps})
                pub.put(wire.encode(msg, run))

        url = f"http://127.0.0.1:{port}/"
        runs = wait_for(
            lambda: publish() or (_get(url + "api/runs")["runs"] == ["run-a", "run-b"]),
            20,
            "both runs",
            interval=0.2,
        )
        assert runs
        name, body = _first_event(url + "events?run=run-b")
        assert name == "snapshot" and body["run"] == "run-b"
        assert body["runs"] == ["run-a", "run-b"]
        ys = {p[4] for p in body["points"] if p[1] == "actor_rate"}
        assert ys == {22.0}, "run-b's page shows another run's numbers"
        assert body["services"][0]["alive"] is True
        page = urllib.request.urlopen(url, timeout=5).read().decode()
        assert 'id="run-select"' in page and "static/uPlot.iife.min.js" in page
        library = urllib.request.urlopen(url + "static/uPlot.iife.min.js", timeout=5).read()
        assert len(library) > 40_000  # vendored: no CDN
    finally:
        dashboard.server.should_exit = True
        for token in tokens:
            token.undeclare()
        for _, _, pub in pubs:
            pub.undeclare()
        if thread is not None:
            thread.join(timeout=10)  # the server stops, then closes its Zenoh feed
            assert not thread.is_alive()
        peer.close()
        router.close()
