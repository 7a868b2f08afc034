"""The dashboard server over real Zenoh and HTTP: two runs on one network, the event stream."""

from __future__ import annotations

import io
import json
import time
import urllib.error
import urllib.request

import pytest

from services.plumbing import wire
from services.plumbing.transport import (
    METRICS,
    STATS,
    Keys,
    declare_alive,
    declare_publisher,
    free_port,
    open_session,
)
from services.watchers.dashboard.server import Dashboard
from services.watchers.sources import Target
from tests.services.helpers import wait_for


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


@pytest.mark.slow
def test_the_evaluators_picture_reaches_the_page_and_a_bad_one_is_counted():
    """A real evaluator core draws its episode; it travels over Zenoh in the wire format."""
    import numpy as np
    from PIL import Image

    from adfq.config import load_config
    from services.evaluator.core import EvaluatorCore
    from services.evaluator.frames import episode_picture

    cfg = load_config(None, ["env.kwargs.episode_len=8", "net.hidden=[16]"], base="attn")
    picture = episode_picture(EvaluatorCore(cfg))
    assert picture is not None and "navigation" in picture.caption
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_session("router", [endpoint], (), False)
    peer = open_session("peer", None, [endpoint], False)
    port = free_port()
    dashboard = Dashboard(Target([endpoint], "run-f", None), "127.0.0.1", port)
    keys = Keys("run-f")
    pub = declare_publisher(peer, keys.metrics_frame, METRICS)
    thread = None
    try:
        thread = dashboard.start_thread()
        url = f"http://127.0.0.1:{port}/"
        good = wire.EvalFrame(
            version=7,
            env_steps=400,
            time_ns=time.time_ns(),
            caption=picture.caption,
            png=np.frombuffer(picture.png, np.uint8),
        )

        def sent() -> dict | None:
            pub.put(b"not a message")
            pub.put(wire.encode(good, "run-f"))
            body = _get(url + "api/frames?run=run-f")
            return body if body["frames"] and body["rejected"] else None

        body = wait_for(sent, 20, "the picture and the bad message", interval=0.3)
        frame = body["frames"][-1]
        assert frame["version"] == 7 and frame["env_steps"] == 400
        assert len({f["seq"] for f in body["frames"]}) == len(body["frames"]) >= 1
        with urllib.request.urlopen(f"{url}frames/run-f/{frame['seq']}.png", timeout=5) as reply:
            assert reply.headers["Content-Type"] == "image/png"
            image = Image.open(io.BytesIO(reply.read()))
            assert image.size[0] >= 200 and image.size == image.size[::-1]
        name, snapshot = _first_event(url + "events?run=run-f")
        seqs = [f["seq"] for f in snapshot["frames"]]
        # the last loop of `sent` may land one more picture after its check
        assert name == "snapshot" and frame["seq"] in seqs and seqs[-1] >= frame["seq"]
        assert snapshot["frames_rejected"] >= 1
        try:
            urllib.request.urlopen(f"{url}frames/run-f/999999.png", timeout=5)
            raise AssertionError("a picture never kept was served")
        except urllib.error.HTTPError as err:
            assert err.code == 404
    finally:
        dashboard.server.should_exit = True
        pub.undeclare()
        if thread is not None:
            thread.join(timeout=10)
        peer.close()
        router.close()


def test_two_run_folders_of_one_preset_each_get_their_page(tmp_path):
    """`dashboard --run-dir A --run-dir B`: two launches (two routers), both runs named
    "attn"; the picker names them by folder and keeps their numbers apart."""
    from services.watchers.sources import resolve_target

    routers, peers, pubs, targets = [], [], [], []
    for folder, steps in (("a", 11.0), ("b", 22.0)):
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        routers.append(open_session("router", [endpoint], (), False))
        peers.append(open_session("peer", None, [endpoint], False))
        pubs.append((steps, declare_publisher(peers[-1], Keys("attn").stats("actor", "0"), STATS)))
        (tmp_path / folder).mkdir()
        (tmp_path / folder / "launch.json").write_text(
            json.dumps({"endpoint": endpoint, "run": "attn"})
        )
        targets.append(resolve_target(None, None, tmp_path / folder))
    port = free_port()
    dashboard = Dashboard(targets, "127.0.0.1", port)
    thread = None
    try:
        thread = dashboard.start_thread()
        url = f"http://127.0.0.1:{port}/"

        def publish() -> bool:
            for steps, pub in pubs:
                msg = wire.Stats("actor", "0", time.time_ns(), {"steps_per_s": steps})
                pub.put(wire.encode(msg, "attn"))
            return _get(url + "api/runs")["runs"] == ["attn@a", "attn@b"]

        assert wait_for(publish, 20, "both run folders", interval=0.2)
        for name, steps in (("attn@a", 11.0), ("attn@b", 22.0)):
            body = wait_for(
                lambda n=name: _get(f"{url}api/state?run={n}")["points"],
                10,
                f"points of {name}",
            )
            assert {p[4] for p in body if p[1] == "actor_rate"} == {steps}
    finally:
        dashboard.server.should_exit = True
        if thread is not None:
            thread.join(timeout=10)
        for _, pub in pubs:
            pub.undeclare()
        for session in (*peers, *routers):
            session.close()
