"""Zenoh plumbing of the distributed service: session, key expressions, QoS and liveliness.

Everything a service needs to talk to the others, and nothing about what it says (bytes are
made in `services.plumbing.wire`). `Keys` spells the key expressions of docs/design.md
("Transport: key expressions and QoS"), all under `adfq/<run>/` so that two runs never mix.
`zenoh_config` builds a config with explicit endpoints and multicast scouting off by default
(unrelated runs on a LAN must not find each other); a `Security` adds TLS (`tls/` endpoints
only), mutual TLS, user/password and access-control entries (`services.plumbing.access` makes
it from the run config). Traffic classes (`QoS`) follow the Zenoh measurements listed in that
section: weights and the learner-replay loop use BLOCK congestion control (never silently
lost, real back-pressure) on their own priorities, transitions BLOCK on a lower one, stats
DROP on yet another, because mixing BLOCK and DROP on one priority stalls the DROP traffic.

Hot loops never run in Zenoh's callbacks: `Inbox` keeps samples (or queries) in a bounded
Zenoh channel and the owner's thread pulls them. Liveliness tokens (`declare_alive`,
`list_alive`, `watch_alive`) give discovery and failure detection. This module implements
no thesis equations; it carries the actor-learner data flow of the deep ADFQ experiments
(thesis ch. 5).
"""

from __future__ import annotations

import json
import logging
import re
import socket
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

import zenoh

log = logging.getLogger("adfq.transport")

ROOT = "adfq"
"""First chunk of every key expression."""

MODES = ("peer", "client", "router")
_NAME = re.compile(r"[A-Za-z0-9._-]+")  # the run-name rule of adfq.config.RunConfig
T = TypeVar("T", zenoh.Sample, zenoh.Query)


def check_name(field: str, value: str) -> str:
    """Return `value` if it is usable as one key chunk (run name, role, service id).

    Raises:
        ValueError: empty, or not only letters, digits, '.', '_' and '-'.
    """
    if not isinstance(value, str) or not _NAME.fullmatch(value):
        raise ValueError(
            f"{field}: must be non-empty letters, digits, '.', '_' or '-' (got {value!r})"
        )
    return value


@dataclass(frozen=True)
class Keys:
    """The key expressions of one run (docs/design.md, "Transport: key expressions and QoS").

    Args:
        run: run name, one key chunk.

    Raises:
        ValueError: `run` is not a valid key chunk.
    """

    run: str

    def __post_init__(self) -> None:
        check_name("run", self.run)

    @property
    def prefix(self) -> str:
        """`adfq/<run>`."""
        return f"{ROOT}/{self.run}"

    def transitions(self, actor: str) -> str:
        """`adfq/<run>/transitions/<actor>`: an actor's transition batches."""
        return f"{self.prefix}/transitions/{check_name('actor', actor)}"

    @property
    def transitions_all(self) -> str:
        """Wildcard matching every actor's transitions (replay subscribes to it)."""
        return f"{self.prefix}/transitions/*"

    @property
    def replay_sample(self) -> str:
        """`adfq/<run>/replay/sample`: replay's queryable; the learner asks for batches."""
        return f"{self.prefix}/replay/sample"

    def replay_acks(self, actor: str) -> str:
        """`adfq/<run>/replay/acks/<actor>`: replay's insert acknowledgements to one actor."""
        return f"{self.prefix}/replay/acks/{check_name('actor', actor)}"

    @property
    def replay_priorities(self) -> str:
        """`adfq/<run>/replay/priorities`: the learner's priority updates."""
        return f"{self.prefix}/replay/priorities"

    @property
    def weights(self) -> str:
        """`adfq/<run>/weights`: weights broadcast, and the learner's latest-weights queryable."""
        return f"{self.prefix}/weights"

    def stats(self, role: str, service_id: str) -> str:
        """`adfq/<run>/stats/<role>/<id>`: a service's stats."""
        return f"{self.prefix}/stats/{check_name('role', role)}/{check_name('id', service_id)}"

    @property
    def stats_all(self) -> str:
        """Wildcard matching every service's stats."""
        return f"{self.prefix}/stats/**"

    @property
    def metrics_eval(self) -> str:
        """`adfq/<run>/metrics/eval`: the evaluator's protocol results."""
        return f"{self.prefix}/metrics/eval"

    @property
    def metrics_frame(self) -> str:
        """`adfq/<run>/metrics/frame`: the evaluator's picture of an evaluation episode."""
        return f"{self.prefix}/metrics/frame"

    def alive(self, role: str, service_id: str) -> str:
        """`adfq/<run>/alive/<role>/<id>`: a service's liveliness token."""
        return f"{self.prefix}/alive/{check_name('role', role)}/{check_name('id', service_id)}"

    def alive_role(self, role: str) -> str:
        """Wildcard matching the liveliness tokens of one role."""
        return f"{self.prefix}/alive/{check_name('role', role)}/*"

    @property
    def alive_all(self) -> str:
        """Wildcard matching every liveliness token of the run."""
        return f"{self.prefix}/alive/**"

    def last_chunks(self, key: str, section: str) -> tuple[str, ...]:
        """The chunks after `adfq/<run>/<section>/` in a concrete key.

        E.g. `last_chunks("adfq/r/alive/actor/3", "alive") == ("actor", "3")`.

        Raises:
            ValueError: `key` is not under `adfq/<run>/<section>/`.
        """
        head = f"{self.prefix}/{section}/"
        if not key.startswith(head) or len(key) == len(head):
            raise ValueError(f"key {key!r} is not under {head!r}")
        return tuple(key[len(head) :].split("/"))


@dataclass(frozen=True)
class QoS:
    """A traffic class: congestion control, priority and express flag of a put or get."""

    congestion: zenoh.CongestionControl
    priority: zenoh.Priority
    express: bool = False


WEIGHTS = QoS(zenoh.CongestionControl.BLOCK, zenoh.Priority.INTERACTIVE_LOW)
"""Weights broadcast and latest-weights queries: never dropped, ahead of all data."""
CONTROL = QoS(zenoh.CongestionControl.BLOCK, zenoh.Priority.DATA_HIGH)
"""Learner <-> replay: sample queries (and their replies) and priority updates."""
TRANSITIONS = QoS(zenoh.CongestionControl.BLOCK, zenoh.Priority.DATA)
"""Actor -> replay transition batches: back-pressure slows actors instead of losing data."""
STATS = QoS(zenoh.CongestionControl.DROP, zenoh.Priority.DATA_LOW)
"""Periodic stats: a lost one is replaced by the next."""
METRICS = QoS(zenoh.CongestionControl.BLOCK, zenoh.Priority.BACKGROUND)
"""Evaluation results: few, and each one matters."""


# --- configuration and session ----------------------------------------------------------------


@dataclass(frozen=True)
class Security:
    """TLS, user/password and access-control settings of one session (all optional).

    With `ca` set the session speaks TLS only (`tls/host:port` endpoints; plain tcp is
    refused) and verifies the other side's certificate against `ca`; `cert`/`key` are this
    session's own (presented when listening and, with `mtls`, when connecting); `mtls` makes
    a listener require a client certificate. `user`/`password` authenticate this session;
    `dictionary_file` (`user:password` lines) is what a listener accepts. `acl` is a Zenoh
    `access_control` object (see `services.plumbing.access`).
    """

    ca: str | None = None
    cert: str | None = None
    key: str | None = None
    mtls: bool = True
    user: str | None = None
    password: str | None = None
    dictionary_file: str | None = None
    acl: Mapping[str, Any] | None = None

    @property
    def tls(self) -> bool:
        return self.ca is not None

    def entries(self) -> dict[str, Any]:
        """The Zenoh config entries, path -> JSON value."""
        out: dict[str, Any] = {}
        if self.ca is not None:
            tls = "transport/link/tls"
            out["transport/link/protocols"] = ["tls"]
            out[f"{tls}/root_ca_certificate"] = self.ca
            out[f"{tls}/enable_mtls"] = self.mtls
            if self.cert is not None and self.key is not None:
                out[f"{tls}/listen_certificate"] = self.cert
                out[f"{tls}/listen_private_key"] = self.key
                out[f"{tls}/connect_certificate"] = self.cert
                out[f"{tls}/connect_private_key"] = self.key
        if self.user is not None:
            out["transport/auth/usrpwd/user"] = self.user
            out["transport/auth/usrpwd/password"] = self.password or ""
        if self.dictionary_file is not None:
            out["transport/auth/usrpwd/dictionary_file"] = self.dictionary_file
        if self.acl is not None:
            out["access_control"] = dict(self.acl)
        return out


LEASE_MS = 2000
"""Link lease: a peer silent this long (hung, cut off) is dropped and its liveliness tokens go
with it, so a service's death is seen within 2 s even when no TCP reset announces it (Zenoh's
default is 10 s; keep-alives go 4 times per lease)."""


def zenoh_config(
    mode: str = "peer",
    listen: Sequence[str] | None = None,
    connect: Sequence[str] = (),
    multicast_scouting: bool = False,
    extra: Mapping[str, Any] | None = None,
    security: Security | None = None,
) -> zenoh.Config:
    """Build a Zenoh config with explicit endpoints.

    Args:
        mode: "peer" (direct links, the default), "client" (through a router) or "router".
        listen: endpoints to listen on, e.g. `["tcp/127.0.0.1:7447"]`; None keeps Zenoh's
            default (peer: a random port on all interfaces; router: port 7447).
        connect: endpoints to connect to; a peer keeps retrying one that is not up yet.
        multicast_scouting: find other sessions by UDP multicast (off: only explicit links).
        extra: more config entries, path -> JSON value, e.g.
            `{"transport/link/tx/lease": 3000}`.
        security: TLS, authentication and access control (endpoints must then be `tls/`).

    Returns:
        The `zenoh.Config`.

    Raises:
        ValueError: unknown mode, an endpoint without a protocol, a plain endpoint with TLS
            on, a client with nothing to connect to, or an entry Zenoh rejects.
    """
    if mode not in MODES:
        raise ValueError(f"mode: must be one of {', '.join(MODES)} (got {mode!r})")
    endpoints = {"listen": list(listen or ()), "connect": list(connect)}
    for field, values in endpoints.items():
        for endpoint in values:
            if not isinstance(endpoint, str) or "/" not in endpoint:
                raise ValueError(
                    f"{field}: endpoint {endpoint!r} must look like 'tcp/127.0.0.1:7447'"
                )
            if security is not None and security.tls and not endpoint.startswith("tls/"):
                raise ValueError(
                    f"{field}: endpoint {endpoint!r} is not TLS while transport.tls is on "
                    "(use tls/host:port)"
                )
    if mode == "client" and not connect:
        raise ValueError("connect: a client needs at least one router endpoint")
    entries: dict[str, Any] = {
        "mode": mode,
        "connect/endpoints": endpoints["connect"],
        "scouting/multicast/enabled": multicast_scouting,
        "transport/link/tx/lease": LEASE_MS,
    }
    if listen is not None:
        entries["listen/endpoints"] = endpoints["listen"]
    entries.update(security.entries() if security is not None else {})
    entries.update(extra or {})
    config = zenoh.Config()
    for path, value in entries.items():
        try:
            config.insert_json5(path, json.dumps(value))
        except zenoh.ZError as exc:
            raise ValueError(f"zenoh config {path}={value!r}: {exc}") from exc
    return config


def open_session(
    mode: str = "peer",
    listen: Sequence[str] | None = None,
    connect: Sequence[str] = (),
    multicast_scouting: bool = False,
    extra: Mapping[str, Any] | None = None,
    *,
    security: Security | None = None,
    config: zenoh.Config | None = None,
    retry_for: float = 0.0,
    give_up: Callable[[], bool] | None = None,
) -> zenoh.Session:
    """Open a Zenoh session (arguments as `zenoh_config`, or a ready `config`).

    A peer opens even when its connect endpoints are not up yet (it keeps retrying them);
    a client fails at once without a reachable router, unless `retry_for` gives it time
    (a client started before its router, on another machine).

    The session is a context manager; close it on exit (after undeclaring what was declared
    on it), as services do on SIGTERM.

    With `security` (TLS, mTLS, user/password), a session whose credentials the other side
    refuses fails to open like one with nobody to connect to.

    Args:
        security: see `Security`.
        retry_for: keep retrying a failed open for this many seconds.
        give_up: polled between retries; stop retrying once it returns True (a stop signal).

    Raises:
        ValueError: bad arguments (see `zenoh_config`).
        zenoh.ZError: Zenoh could not open the session (no router for a client, the listen
            port taken), after `retry_for` seconds.
    """
    if config is None:
        config = zenoh_config(mode, listen, connect, multicast_scouting, extra, security)
    deadline = time.monotonic() + retry_for
    told = False
    while True:
        try:
            return zenoh.open(config)
        except zenoh.ZError as err:
            if time.monotonic() >= deadline or (give_up is not None and give_up()):
                raise
            if not told:
                log.warning("cannot open the session yet (%s); retrying for %.0f s", err, retry_for)
                told = True
            time.sleep(0.25)


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that was free a moment ago (tests and `launch` pick endpoints with it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        return int(sock.getsockname()[1])


def endpoint(port: int, host: str = "127.0.0.1", protocol: str = "tcp") -> str:
    """`<protocol>/<host>:<port>`, e.g. `tcp/127.0.0.1:7447`.

    Raises:
        ValueError: port out of 1..65535.
    """
    if not 0 < port < 65536:
        raise ValueError(f"port: must be in 1..65535 (got {port})")
    return f"{protocol}/{host}:{port}"


def local_endpoint(protocol: str = "tcp") -> str:
    """A fresh loopback endpoint, `<protocol>/127.0.0.1:<free port>` (tcp or tls)."""
    return endpoint(free_port(), protocol=protocol)


# --- publishing ---------------------------------------------------------------------------------


def declare_publisher(session: zenoh.Session, key: str, qos: QoS) -> zenoh.Publisher:
    """Declare a publisher on `key` with traffic class `qos` (e.g. `TRANSITIONS`).

    Put `bytes` on it (`publisher.put(data)`); undeclare it before closing the session.
    """
    return session.declare_publisher(
        key, congestion_control=qos.congestion, priority=qos.priority, express=qos.express
    )


def has_subscribers(publisher: zenoh.Publisher) -> bool:
    """Whether any subscriber currently matches the publisher's key."""
    status: Any = publisher.matching_status
    return bool(getattr(status, "matching", status))


def wait_for_subscribers(publisher: zenoh.Publisher, timeout: float) -> bool:
    """Wait until a subscriber matches the publisher (e.g. an actor waiting for replay).

    Returns:
        True if one matched within `timeout` seconds.
    """
    deadline = time.monotonic() + timeout
    while not has_subscribers(publisher):
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.005)
    return True


# --- receiving -----------------------------------------------------------------------------------


class Inbox(Generic[T]):
    """Samples (or queries) waiting in a bounded Zenoh channel; the owner's thread pulls them.

    Made by `subscribe`, `watch_alive` or `queryable`. `recv` and `drain` may run in one
    thread while another calls `close`. A context manager.
    """

    def __init__(self, source: Any, key: str) -> None:
        self._source = source
        self._lock = threading.Lock()
        self._closed = False
        self.key = key
        """The key expression the inbox listens on."""

    def recv(self, timeout: float | None = None) -> T | None:
        """The next item, waiting up to `timeout` seconds (None: until one arrives).

        Returns:
            The item, or None on timeout or once the inbox is closed.
        """
        deadline = None if timeout is None else time.monotonic() + timeout
        pause = 1e-4
        while True:
            item = self._try_recv()
            if item is not None or self._closed:
                return item
            now = time.monotonic()
            if deadline is not None and now >= deadline:
                return None
            # Zenoh's blocking recv cannot be interrupted by close(): poll with backoff instead.
            wait = pause if deadline is None else min(pause, deadline - now)
            time.sleep(wait)
            pause = min(pause * 2, 0.005)

    def drain(self, limit: int | None = None) -> list[T]:
        """Everything waiting now (at most `limit` items), without blocking."""
        items: list[T] = []
        while limit is None or len(items) < limit:
            item = self._try_recv()
            if item is None:
                break
            items.append(item)
        return items

    def close(self) -> None:
        """Undeclare the subscriber or queryable; idempotent."""
        with self._lock:
            if not self._closed:
                self._closed = True
                self._source.undeclare()

    def __enter__(self) -> Inbox[T]:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _try_recv(self) -> T | None:
        with self._lock:
            if self._closed:
                return None
            return self._source.try_recv()


def subscribe(
    session: zenoh.Session, key: str, *, capacity: int = 1024, keep_latest: bool = False
) -> Inbox[zenoh.Sample]:
    """Subscribe to `key` (wildcards allowed) into a bounded channel.

    Args:
        session: an open session.
        key: key expression, e.g. `Keys(run).transitions_all`.
        capacity: channel size in samples.
        keep_latest: when full, drop the oldest sample (RingChannel; for weights and stats,
            where only the newest matters). Otherwise the channel blocks Zenoh's receive
            thread (FifoChannel), which with BLOCK publishers is end-to-end back-pressure;
            keep pulling, though: a BLOCK put that cannot be queued for 5 s closes the
            publisher's link (docs/design.md, "Transport: key expressions and QoS").

    Returns:
        An `Inbox` of `zenoh.Sample` (`sample.payload.to_bytes()`, `str(sample.key_expr)`).

    Raises:
        ValueError: capacity < 1.
    """
    handler = _channel(capacity, keep_latest)
    return Inbox(session.declare_subscriber(key, handler), key)


def queryable(
    session: zenoh.Session, key: str, *, capacity: int = 64, complete: bool = True
) -> Inbox[zenoh.Query]:
    """Declare a queryable on `key` whose queries are pulled from a bounded channel.

    Answer each query with `answer` (the replay service serves sample queries this way in
    its own loop, between inserts, without locks).

    Raises:
        ValueError: capacity < 1.
    """
    handler = _channel(capacity, keep_latest=False)
    return Inbox(session.declare_queryable(key, handler, complete=complete), key)


def answer(query: zenoh.Query, key: str, payload: bytes | None, error: str | None = None) -> None:
    """Reply to a pulled query with `payload` (or with `error`), then finalise it.

    Args:
        query: from a `queryable` inbox.
        key: the concrete key to reply on (the queryable's key).
        payload: reply bytes; None sends no reply (the asker's `get_one` returns None).
        error: if given, send an error reply instead (the asker's `get_one` raises).
    """
    try:
        if error is not None:
            query.reply_err(error.encode())
        elif payload is not None:
            query.reply(key, payload)
    finally:
        query.drop()


def serve(
    session: zenoh.Session, key: str, handler: Callable[[bytes | None], bytes | None]
) -> zenoh.Queryable:
    """Answer queries on `key` from Zenoh's thread with `handler(request bytes) -> reply`.

    For light, rare queries (the learner's latest-weights queryable). The handler returning
    None sends no reply; raising sends an error reply with the exception text (and logs it).
    Undeclare the returned queryable before closing the session.
    """

    def on_query(query: zenoh.Query) -> None:
        request = query.payload.to_bytes() if query.payload is not None else None
        try:
            reply = handler(request)
        except Exception as exc:  # a broken request must not kill Zenoh's thread
            log.exception("queryable %s failed", key)
            query.reply_err(f"{type(exc).__name__}: {exc}".encode())
            return
        if reply is not None:
            query.reply(key, reply)

    return session.declare_queryable(key, on_query, complete=True)


class QueryError(RuntimeError):
    """A queryable answered with an error reply."""


def get_one(
    session: zenoh.Session,
    key: str,
    payload: bytes | None = None,
    *,
    timeout: float = 5.0,
    qos: QoS = CONTROL,
) -> bytes | None:
    """Send a query and return the first reply's bytes.

    Args:
        session: an open session.
        key: the queryable's key (e.g. `Keys(run).replay_sample`).
        payload: request bytes (e.g. an encoded `wire.SampleRequest`).
        timeout: seconds to wait for a reply.
        qos: traffic class of the query; replies travel with the same QoS.

    Returns:
        The reply bytes, or None if no queryable answered in time (returns at once when no
        queryable matches the key at all).

    Raises:
        QueryError: the first reply was an error reply.
    """
    replies = session.get(
        key,
        payload=payload,
        timeout=timeout,
        consolidation=zenoh.ConsolidationMode.NONE,
        congestion_control=qos.congestion,
        priority=qos.priority,
        express=qos.express,
    )
    for reply in replies:
        ok = reply.ok
        if ok is not None:
            return ok.payload.to_bytes()
        err = reply.err
        detail = err.payload.to_bytes().decode("utf-8", "replace") if err is not None else "?"
        raise QueryError(f"query on {key} failed: {detail}")
    return None


def _channel(capacity: int, keep_latest: bool) -> Any:
    if capacity < 1:
        raise ValueError(f"capacity: must be >= 1 (got {capacity})")
    if keep_latest:
        return zenoh.handlers.RingChannel(capacity)
    return zenoh.handlers.FifoChannel(capacity)


# --- liveliness -----------------------------------------------------------------------------------


def declare_alive(session: zenoh.Session, key: str) -> zenoh.LivelinessToken:
    """Declare a liveliness token on `key` (e.g. `Keys(run).alive("actor", "0")`).

    The token disappears when undeclared, when the session closes, or when the process dies
    (after the link lease on a network; at once on one host).
    """
    return session.liveliness().declare_token(key)


def list_alive(session: zenoh.Session, key: str, timeout: float = 1.0) -> list[str]:
    """The keys of the liveliness tokens alive now that match `key` (wildcards allowed), sorted.

    Args:
        timeout: seconds to wait for remote answers.
    """
    found = set()
    for reply in session.liveliness().get(key, timeout=timeout):
        if reply.ok is not None:
            found.add(str(reply.ok.key_expr))
    return sorted(found)


def wait_alive(
    session: zenoh.Session, key: str, count: int = 1, timeout: float = 10.0
) -> list[str]:
    """Wait until at least `count` tokens match `key`; returns those alive at the end."""
    deadline = time.monotonic() + timeout
    while True:
        left = deadline - time.monotonic()
        alive = list_alive(session, key, timeout=min(1.0, max(left, 0.01)))
        if len(alive) >= count or left <= 0:
            return alive
        time.sleep(0.02)


def watch_alive(
    session: zenoh.Session, key: str, *, history: bool = True, capacity: int = 256
) -> Inbox[zenoh.Sample]:
    """Subscribe to liveliness changes of tokens matching `key`.

    Each sample's `kind` is `zenoh.SampleKind.PUT` when a token appears and
    `zenoh.SampleKind.DELETE` when it disappears; `str(sample.key_expr)` is its key.

    Args:
        history: also report the tokens already alive when subscribing.
        capacity: channel size (FIFO: no change is dropped).
    """
    handler = _channel(capacity, keep_latest=False)
    return Inbox(session.liveliness().declare_subscriber(key, handler, history=history), key)
