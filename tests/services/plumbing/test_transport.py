"""Tests for services/plumbing/transport.py with real Zenoh sessions on loopback and real
subprocesses.

Every session uses explicit tcp/127.0.0.1 endpoints with multicast scouting off, and every
wait has a deadline, so a broken transport fails a test instead of hanging it.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh

from adfq.batches import transition_rows
from services.plumbing import transport, wire
from services.plumbing.transport import Keys

RUN = "transport-test"
KEYS = Keys(RUN)
REPO = Path(__file__).resolve().parents[3]


def batch(seq: int, actor: str = "actor-0") -> wire.TransitionBatch:
    n = 4
    return wire.TransitionBatch(
        actor_id=actor,
        incarnation="inc-1",
        seq=seq,
        weights_version=0,
        env_id="adfq/Loop-v0",
        data=transition_rows(
            observation=np.full((n, 2), seq, np.float32),
            action=np.zeros(n, np.int64),
            reward=np.ones(n, np.float32),
            next_observation=np.full((n, 2), seq + 1, np.float32),
            terminated=np.zeros(n, bool),
            truncated=np.zeros(n, bool),
            weights_version=np.zeros(n, np.int64),
        ),
    )


def wait_linked(session: zenoh.Session, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while not (session.info.peers_zid() or session.info.routers_zid()):
        assert time.monotonic() < deadline, "sessions did not link"
        time.sleep(0.01)


@pytest.fixture
def pair() -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    """Two peer sessions: `a` listens on a loopback port, `b` connects to it."""
    ep = transport.local_endpoint()
    a = transport.open_session("peer", listen=[ep])
    b = transport.open_session("peer", listen=[], connect=[ep])
    try:
        wait_linked(b)
        yield a, b
    finally:
        b.close()
        a.close()


# --- keys and config ------------------------------------------------------------------------------


def test_keys_spell_design_md_and_wildcards_match() -> None:
    assert KEYS.transitions("actor-3") == "adfq/transport-test/transitions/actor-3"
    assert KEYS.replay_sample == "adfq/transport-test/replay/sample"
    assert KEYS.replay_priorities == "adfq/transport-test/replay/priorities"
    assert KEYS.weights == "adfq/transport-test/weights"
    assert KEYS.stats("learner", "0") == "adfq/transport-test/stats/learner/0"
    assert KEYS.metrics_eval == "adfq/transport-test/metrics/eval"
    assert KEYS.alive("actor", "1") == "adfq/transport-test/alive/actor/1"
    pairs = [
        (KEYS.transitions_all, KEYS.transitions("a")),
        (KEYS.stats_all, KEYS.stats("replay", "main")),
        (KEYS.alive_all, KEYS.alive("actor", "9")),
        (KEYS.alive_role("actor"), KEYS.alive("actor", "9")),
    ]
    for wildcard, concrete in pairs:
        assert zenoh.KeyExpr(wildcard).includes(zenoh.KeyExpr(concrete))
    assert not zenoh.KeyExpr(KEYS.alive_role("actor")).includes(
        zenoh.KeyExpr(KEYS.alive("learner", "0"))
    )
    assert not zenoh.KeyExpr(Keys("other").transitions_all).intersects(
        zenoh.KeyExpr(KEYS.transitions("a"))
    )
    assert KEYS.last_chunks(KEYS.alive("actor", "4"), "alive") == ("actor", "4")
    with pytest.raises(ValueError, match="not under"):
        KEYS.last_chunks("adfq/other/alive/actor/4", "alive")
    for bad in ("", "a/b", "*", "x y", "$z"):
        with pytest.raises(ValueError, match="run"):
            Keys(bad)
    with pytest.raises(ValueError, match="actor"):
        KEYS.transitions("a*")


def test_zenoh_config_sets_explicit_endpoints_and_refuses_bad_input() -> None:
    config = transport.zenoh_config(
        "peer", listen=["tcp/127.0.0.1:7000"], connect=["tcp/127.0.0.1:7001"]
    )
    assert "tcp/127.0.0.1:7000" in config.get_json("listen/endpoints")
    assert "tcp/127.0.0.1:7001" in config.get_json("connect/endpoints")
    assert config.get_json("scouting/multicast/enabled") == "false"
    assert config.get_json("mode") == '"peer"'
    with pytest.raises(ValueError, match="mode"):
        transport.zenoh_config("broker")
    with pytest.raises(ValueError, match="client"):
        transport.zenoh_config("client")
    with pytest.raises(ValueError, match="listen"):
        transport.zenoh_config(listen=["127.0.0.1:7000"])
    with pytest.raises(ValueError, match="zenoh config"):
        transport.zenoh_config(extra={"no/such/entry": 1})
    with pytest.raises(ValueError, match="port"):
        transport.endpoint(0)
    port = transport.free_port()
    assert transport.endpoint(port) == f"tcp/127.0.0.1:{port}"


# --- pub/sub, queries, liveliness in one process --------------------------------------------------


def test_pub_sub_delivers_wire_messages_in_order_with_their_qos(pair) -> None:
    a, b = pair
    with transport.subscribe(a, KEYS.transitions_all, capacity=256) as inbox:
        pub = transport.declare_publisher(b, KEYS.transitions("actor-0"), transport.TRANSITIONS)
        try:
            assert transport.wait_for_subscribers(pub, timeout=10)
            for seq in range(50):
                pub.put(wire.encode(batch(seq), RUN))
            got = []
            while len(got) < 50:
                sample = inbox.recv(timeout=10)
                assert sample is not None, f"only {len(got)} of 50 arrived"
                got.append(sample)
        finally:
            pub.undeclare()
    assert {str(s.key_expr) for s in got} == {KEYS.transitions("actor-0")}
    assert all(s.priority == zenoh.Priority.DATA for s in got)
    assert all(s.congestion_control == zenoh.CongestionControl.BLOCK for s in got)
    decoded = [wire.decode(s.payload.to_bytes(), wire.TransitionBatch, RUN) for s in got]
    assert [m.seq for m in decoded] == list(range(50))
    assert all((m.data == batch(m.seq).data).all() for m in decoded)
    assert inbox.recv(timeout=0.01) is None  # closed


def test_keep_latest_inbox_holds_only_the_newest_sample() -> None:
    with transport.open_session(listen=[]) as s:
        latest = transport.subscribe(s, KEYS.weights, capacity=1, keep_latest=True)
        fifo = transport.subscribe(s, KEYS.weights, capacity=16)
        for version in range(10):
            s.put(KEYS.weights, str(version).encode())
        assert [x.payload.to_bytes() for x in latest.drain()] == [b"9"]
        assert len(fifo.drain(limit=4)) == 4 and len(fifo.drain()) == 6
        latest.close()
        fifo.close()
        with pytest.raises(ValueError, match="capacity"):
            transport.subscribe(s, KEYS.weights, capacity=0)


def test_close_releases_a_receiver_waiting_without_timeout() -> None:
    with transport.open_session(listen=[]) as s:
        inbox = transport.subscribe(s, KEYS.stats_all)
        results: list[object] = []
        waiter = threading.Thread(target=lambda: results.append(inbox.recv()))
        waiter.start()
        time.sleep(0.05)
        inbox.close()
        waiter.join(timeout=10)
        assert not waiter.is_alive() and results == [None]
        assert inbox.drain() == []


def test_queries_callback_pull_and_error_replies(pair) -> None:
    a, b = pair

    def sample(request: bytes | None) -> bytes:
        assert request is not None
        req = wire.decode(request, wire.SampleRequest, RUN)
        return wire.encode(wire.NotReady(req.request_id, f"need {req.batch_size}"), RUN)

    served = transport.serve(a, KEYS.replay_sample, sample)
    broken = transport.serve(a, KEYS.replay_priorities, lambda _: 1 / 0)
    pulled = transport.queryable(a, KEYS.weights)
    stop = threading.Event()

    def answer_pulled() -> None:
        while not stop.is_set():
            query = pulled.recv(timeout=0.05)
            if query is not None:
                transport.answer(query, KEYS.weights, b"weights-v7")

    worker = threading.Thread(target=answer_pulled)
    worker.start()
    try:
        request = wire.encode(wire.SampleRequest(request_id=5, batch_size=32, batches=1), RUN)
        reply = None
        deadline = time.monotonic() + 10
        while reply is None and time.monotonic() < deadline:  # queryable declaration propagates
            reply = transport.get_one(b, KEYS.replay_sample, request, timeout=2)
        assert reply is not None
        answered = wire.decode(reply, (wire.SampleReply, wire.NotReady), RUN)
        assert isinstance(answered, wire.NotReady)
        assert (answered.request_id, answered.reason) == (5, "need 32")
        weights = None
        while weights is None and time.monotonic() < deadline:
            weights = transport.get_one(b, KEYS.weights, timeout=2, qos=transport.WEIGHTS)
        assert weights == b"weights-v7"
        with pytest.raises(transport.QueryError, match="ZeroDivisionError"):
            while time.monotonic() < deadline:
                transport.get_one(b, KEYS.replay_priorities, b"x", timeout=2)
        assert transport.get_one(b, f"{KEYS.prefix}/nobody/home", timeout=0.5) is None
    finally:
        stop.set()
        worker.join(timeout=5)
        pulled.close()
        served.undeclare()
        broken.undeclare()


def test_liveliness_token_appears_and_disappears(pair) -> None:
    a, b = pair
    with transport.watch_alive(a, KEYS.alive_all) as changes:
        token = transport.declare_alive(b, KEYS.alive("learner", "0"))
        assert transport.wait_alive(a, KEYS.alive_role("learner")) == [KEYS.alive("learner", "0")]
        first = changes.recv(timeout=10)
        assert first is not None and first.kind == zenoh.SampleKind.PUT
        token.undeclare()
        gone = changes.recv(timeout=10)
        assert gone is not None and gone.kind == zenoh.SampleKind.DELETE
        assert str(gone.key_expr) == KEYS.alive("learner", "0")
        assert transport.list_alive(a, KEYS.alive_all) == []


def test_router_mode_routes_between_two_clients() -> None:
    ep = transport.local_endpoint()
    with transport.open_session("router", listen=[ep]) as router:
        left = transport.open_session("client", connect=[ep])
        right = transport.open_session("client", connect=[ep])
        try:
            wait_linked(left)
            wait_linked(right)
            assert left.info.peers_zid() == [] and len(left.info.routers_zid()) == 1
            kinds = [tr.whatami for tr in router.info.transports()]
            assert kinds == [zenoh.WhatAmI.CLIENT] * 2, kinds
            inbox = transport.subscribe(right, KEYS.stats_all)
            pub = transport.declare_publisher(left, KEYS.stats("actor", "0"), transport.STATS)
            assert transport.wait_for_subscribers(pub, timeout=10)
            stats = wire.Stats("actor", "0", time.time_ns(), {"steps_per_s": 250.0})
            pub.put(wire.encode(stats, RUN))
            sample = inbox.recv(timeout=10)
            assert sample is not None
            back = wire.decode(sample.payload.to_bytes(), wire.Stats, RUN)
            assert back.values == {"steps_per_s": 250.0}
            token = transport.declare_alive(left, KEYS.alive("actor", "0"))
            assert transport.wait_alive(right, KEYS.alive_all) == [KEYS.alive("actor", "0")]
            served = transport.serve(right, KEYS.weights, lambda _: b"w")
            reply = None
            deadline = time.monotonic() + 10
            while reply is None and time.monotonic() < deadline:
                reply = transport.get_one(left, KEYS.weights, timeout=2)
            assert reply == b"w"
            served.undeclare()
            token.undeclare()
            pub.undeclare()
            inbox.close()
        finally:
            left.close()
            right.close()
        deadline = time.monotonic() + 10
        while router.info.transports():
            assert time.monotonic() < deadline, "router still sees a closed session"
            time.sleep(0.01)


def test_a_client_fails_without_router_unless_it_retries() -> None:
    ep = transport.local_endpoint()
    with pytest.raises(zenoh.ZError):
        transport.open_session("client", connect=[ep])
    sessions: list[zenoh.Session] = []
    late = threading.Timer(0.3, lambda: sessions.append(transport.open_session("router", [ep])))
    late.start()
    try:
        client = transport.open_session("client", connect=[ep], retry_for=20)
        try:
            wait_linked(client)
            assert len(client.info.routers_zid()) == 1
        finally:
            client.close()
    finally:
        late.join()
        for session in sessions:
            session.close()


# --- across processes -----------------------------------------------------------------------------

CHILD = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    from services.plumbing import transport, wire
    from adfq.batches import transition_rows
    endpoint, run = sys.argv[1], sys.argv[2]
    keys = transport.Keys(run)
    session = transport.open_session("peer", listen=[], connect=[endpoint])
    token = transport.declare_alive(session, keys.alive("actor", "7"))
    served = transport.serve(session, keys.stats("actor", "7"), lambda req: b"echo:" + req)
    pub = transport.declare_publisher(session, keys.transitions("actor-7"), transport.TRANSITIONS)
    if not transport.wait_for_subscribers(pub, timeout=20):
        sys.exit(3)
    for seq in range(20):
        n = 3
        pub.put(wire.encode(wire.TransitionBatch(
            "actor-7", "child", seq, 1, "adfq/Loop-v0", transition_rows(
            np.full((n, 2), seq, np.float32), np.zeros(n, np.int64), np.ones(n, np.float32),
            np.zeros((n, 2), np.float32), np.zeros(n, bool), np.zeros(n, bool),
            np.ones(n, np.int64))), run))
    print("sent", flush=True)
    time.sleep(120)
    """
)


def test_two_processes_pub_sub_query_and_liveliness_after_sigkill() -> None:
    ep = transport.local_endpoint()
    with transport.open_session("peer", listen=[ep]) as parent:
        changes = transport.watch_alive(parent, KEYS.alive_role("actor"))
        inbox = transport.subscribe(parent, KEYS.transitions_all)
        child = subprocess.Popen(
            [sys.executable, "-c", CHILD, ep, RUN], cwd=REPO, stdout=subprocess.PIPE, text=True
        )
        try:
            assert child.stdout is not None
            assert child.stdout.readline().strip() == "sent"
            seqs = []
            while len(seqs) < 20:
                sample = inbox.recv(timeout=10)
                assert sample is not None, f"only {len(seqs)} of 20 batches arrived"
                seqs.append(wire.decode(sample.payload.to_bytes(), wire.TransitionBatch, RUN).seq)
            assert seqs == list(range(20))
            assert transport.get_one(parent, KEYS.stats("actor", "7"), b"hi", timeout=5) == (
                b"echo:hi"
            )
            appeared = changes.recv(timeout=10)
            assert appeared is not None and appeared.kind == zenoh.SampleKind.PUT
            assert str(appeared.key_expr) == KEYS.alive("actor", "7")
            assert transport.list_alive(parent, KEYS.alive_all) == [KEYS.alive("actor", "7")]
        finally:
            os.kill(child.pid, signal.SIGKILL)
            child.wait(timeout=10)
            assert child.stdout is not None
            child.stdout.close()
        assert child.returncode == -signal.SIGKILL
        gone = changes.recv(timeout=15)
        assert gone is not None and gone.kind == zenoh.SampleKind.DELETE
        assert str(gone.key_expr) == KEYS.alive("actor", "7")
        assert transport.list_alive(parent, KEYS.alive_all) == []
        changes.close()
        inbox.close()
