"""`StatsStream` on a real Zenoh link: what does not decode is dropped and counted, and the
stream keeps decoding what follows."""

from __future__ import annotations

import time

from services.plumbing import wire
from services.plumbing.transport import Keys, local_endpoint, open_session
from services.watchers.sources import StatsStream

RUN = "stream-test"


def test_malformed_stats_are_counted_and_the_next_good_one_decodes():
    endpoint = local_endpoint()
    publisher = open_session("peer", [endpoint], [], False)
    watcher = open_session("peer", [], [endpoint], False, retry_for=10.0)
    try:
        stream = StatsStream(watcher, RUN, evals=False, alive=False)
        key = f"{Keys(RUN).prefix}/stats/actor/0"
        good = wire.encode(wire.Stats("actor", "0", time.time_ns(), {"steps": 7}), RUN)
        foreign = wire.encode(wire.Stats("actor", "0", time.time_ns(), {"steps": 8}), "other")
        arrived = []
        deadline = time.monotonic() + 15.0
        while not arrived and time.monotonic() < deadline:
            publisher.put(key, b"not a message")
            publisher.put(key, foreign)
            publisher.put(key, good)
            time.sleep(0.2)
            arrived = stream.drain()
        assert arrived, "no stats message crossed the link"
        run, record = arrived[0]
        assert run == RUN and record.values == {"steps": 7}
        counts = stream.rejects.counts
        assert set(counts) == {"malformed", "run"}  # each kind once or more, nothing else
        stream.close()
    finally:
        watcher.close()
        publisher.close()
