"""Who may say what in a run: session security and Zenoh access-control rules from the config.

`session_security` turns the run config's `transport.tls` / `transport.auth` into the
`services.plumbing.transport.Security` of one identity (`learner`, `replay`, `evaluator`,
`actor-<id>`,
`router`, `monitor`; see `services.plumbing.certs.identity`). `acl_rules` generates the Zenoh
`access_control` object every session of a secured run carries (the router is where it
bites: services of a secured run are its clients). Default deny; under `adfq/<run>/`
everyone authenticated may subscribe, query and watch liveliness, and each identity may
write only its own keys:

| identity    | put                                          | queryable + reply   |
|-------------|----------------------------------------------|---------------------|
| learner     | weights, replay/priorities, stats/learner/*  | weights             |
| replay      | replay/acks/*, stats/replay/*                | replay/sample       |
| actor-<i>   | transitions/<i>, stats/actor/<i>             | -                   |
| evaluator   | metrics/eval, stats/evaluator/*              | -                   |
| router      | stats/router/*                               | -                   |

plus its own liveliness token `alive/<role>/...`. A subject is a certificate common name
(TLS) and/or a username (auth), both required when both are on. `DenialLog` counts what the
rules refused, from Zenoh's own access-control log lines (Zenoh keeps no counter of them).
"""

from __future__ import annotations

import logging
import os
import re
import sys
import threading
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

from adfq.config import AuthConfig, TransportConfig
from services.plumbing.certs import MONITOR, ROUTER, identity
from services.plumbing.transport import Keys, Security

log = logging.getLogger("adfq.access")

READ = ["declare_subscriber", "query", "liveliness_query", "declare_liveliness_subscriber"]
"""Messages every authenticated identity may send (and receive) under the run's prefix."""
WRITE = ["put", "delete", "reply", "declare_queryable", "liveliness_token"]
"""Messages delivered to anyone (egress) but accepted (ingress) only as the table says."""


def secured(transport: TransportConfig) -> bool:
    """Whether the run uses TLS or authentication (its services then go through the router)."""
    return transport.tls.enabled or transport.auth.enabled


def write_grants(run: str, num_actors: int) -> dict[str, dict[str, list[str]]]:
    """identity -> message -> key expressions it may send (ingress at the router)."""
    keys = Keys(run)
    p = keys.prefix
    grants: dict[str, dict[str, list[str]]] = {
        "learner": {
            "put": [keys.weights, keys.replay_priorities, f"{p}/stats/learner/*"],
            "declare_queryable": [keys.weights],
            "reply": [keys.weights],
        },
        "replay": {
            "put": [f"{p}/replay/acks/*", f"{p}/stats/replay/*"],
            "declare_queryable": [keys.replay_sample],
            "reply": [keys.replay_sample],
        },
        "evaluator": {"put": [keys.metrics_eval, f"{p}/stats/evaluator/*"]},
        ROUTER: {"put": [f"{p}/stats/router/*"]},
        MONITOR: {},
    }
    for i in range(num_actors):
        sid = str(i)
        grants[identity("actor", sid)] = {
            "put": [keys.transitions(sid), keys.stats("actor", sid)],
            "liveliness_token": [keys.alive("actor", sid)],
        }
    for who, grant in grants.items():
        if not who.startswith("actor-") and who != MONITOR:
            grant["liveliness_token"] = [f"{p}/alive/{who}/*"]
    return grants


def acl_rules(run: str, num_actors: int, *, by_cert: bool, by_user: bool) -> dict[str, Any]:
    """The Zenoh `access_control` object of a run (default deny; see the module table).

    Args:
        run: run name (key prefix `adfq/<run>`).
        num_actors: actors of the run (one identity each: `actor-0` ...).
        by_cert: match identities by certificate common name (TLS).
        by_user: match identities by username (auth); with `by_cert` both must match.

    Raises:
        ValueError: neither `by_cert` nor `by_user` (nothing to tell identities apart).
    """
    if not (by_cert or by_user):
        raise ValueError("access control needs transport.tls or transport.auth on")
    prefix = f"{Keys(run).prefix}/**"
    rules: list[dict[str, Any]] = [
        {"id": "read", "permission": "allow", "messages": READ, "key_exprs": [prefix]},
        {
            "id": "deliver",
            "permission": "allow",
            "messages": WRITE,
            "flows": ["egress"],
            "key_exprs": [prefix],
        },
    ]
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for who, grant in write_grants(run, num_actors).items():
        subject: dict[str, Any] = {"id": who}
        if by_cert:
            subject["cert_common_names"] = [who]
        if by_user:
            subject["usernames"] = [who]
        subjects.append(subject)
        own = []
        for message, key_exprs in grant.items():
            rule_id = f"{who}:{message}"
            rules.append(
                {
                    "id": rule_id,
                    "permission": "allow",
                    "messages": [message],
                    "flows": ["ingress"],
                    "key_exprs": key_exprs,
                }
            )
            own.append(rule_id)
        policies.append({"id": who, "rules": ["read", "deliver", *own], "subjects": [who]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def session_security(
    transport: TransportConfig, run: str, num_actors: int, who: str, *, router: bool = False
) -> Security | None:
    """The `Security` of identity `who` in a run (None: the run is not secured).

    Only the router's session (`router=True`) carries the access-control rules: it is the
    one point every message of a secured run passes (the services are its clients), and
    rules on a client would judge the router's forwarding, not the original sender.

    Raises:
        ValueError: a file named by the config is missing, or `who` has no password.
    """
    if not secured(transport):
        return None
    tls, auth = transport.tls, transport.auth
    fields: dict[str, Any] = {}
    if tls.enabled:
        fields.update(
            ca=_existing("transport.tls.ca", tls.ca, who),
            cert=_existing("transport.tls.cert", tls.cert, who),
            key=_existing("transport.tls.key", tls.key, who),
            mtls=tls.mtls,
        )
    if auth.enabled:
        fields.update(user=who, password=password_for(auth, who))
        if auth.dictionary_file:
            fields["dictionary_file"] = _existing(
                "transport.auth.dictionary_file", auth.dictionary_file, who
            )
    if router and transport.access_control:
        by_cert = tls.enabled and tls.mtls
        if not (by_cert or auth.enabled):
            raise ValueError(
                "transport.access_control: needs transport.tls.mtls or transport.auth to tell "
                "identities apart (TLS without client certificates names nobody)"
            )
        fields["acl"] = acl_rules(run, num_actors, by_cert=by_cert, by_user=auth.enabled)
    return Security(**fields)


def password_for(auth: AuthConfig, who: str) -> str:
    """`who`'s password: its `password_file`, else its line in `dictionary_file`.

    Raises:
        ValueError: no such file or no line for `who`.
    """
    if auth.password_file:
        path = _existing("transport.auth.password_file", auth.password_file, who)
        password = Path(path).read_text().strip()
        if not password:
            raise ValueError(f"transport.auth.password_file: {path} is empty")
        return password
    path = _existing("transport.auth.dictionary_file", auth.dictionary_file, who)
    for line in Path(path).read_text().splitlines():
        user, sep, password = line.partition(":")
        if sep and user == who:
            return password.strip()
    raise ValueError(f"transport.auth.dictionary_file: {path} has no line for {who!r}")


def _existing(field: str, pattern: str, who: str) -> str:
    path = Path(pattern.replace("{identity}", who)).expanduser()
    if not path.is_file():
        raise ValueError(f"{field}: no file {path}")
    return str(path.resolve())


# --- counting refusals -------------------------------------------------------------------------

ACL_TARGET = "zenoh::net::routing::interceptor::access_control"
TLS_TARGET = "zenoh_link_tls::unicast"
"""Warns of refused TLS handshakes ("peer sent no certificates", "invalid peer certificate")."""
ACCEPT_TARGET = "zenoh_transport::unicast::establishment::accept"
"""Debug lines of accepted and refused sessions ("UsrPwd extension - ... Invalid password")."""
_ANSI = re.compile(r"\x1b\[[0-9;]*m")
_THREAD = re.compile(r"ThreadId\((\d+)\)")
_HEADER = re.compile(r"ACL \((ingress|egress)\): caching permissions for `([^`]*)`")
_DECISION = re.compile(
    r"(?:Using cached result: (?P<czid>[0-9a-f]+)|(?P<zid>[0-9a-f]+) on (?P<subject>\S+)) "
    r"is (?P<verdict>authorized|unauthorized) to (?P<action>.+?) \((?P<flow>ingress|egress)\)"
    r" on (?P<key>\S+)\s*$"
)
_NAMES = re.compile(r"(?:CertCommonName|Username)\(([^)]*)\)")


class DenialLog:
    """Counts what Zenoh refused in this process: messages by who and what, and connections.

    Zenoh drops a refused message silently and counts nothing; it only writes a trace line
    per access-control decision (target `ACL_TARGET`), and a log line per refused TLS
    handshake (`TLS_TARGET`) or password (`ACCEPT_TARGET`), to file descriptor 1. `start`
    sends that descriptor into a pipe read by a thread (Python's `sys.stdout` moves to a
    copy of the old one, so prints still reach the terminal) and turns on those lines only.
    When Zenoh first maps a key it logs every permission for it in a block; those lines are
    not decisions and are skipped. Each refusal is logged (the first of each kind as a
    warning) and counted: messages in `counts` as `"<identity> <action> (<flow>) <key>"`,
    connections in `connections` by Zenoh's reason.

    Args:
        on_denial: called with each refusal's text (e.g. to publish stats at once).
    """

    def __init__(self, on_denial: Callable[[str], None] | None = None) -> None:
        self.counts: Counter[str] = Counter()
        self.connections: Counter[str] = Counter()
        self._names: dict[str, str] = {}
        self._block: dict[str, tuple[str, str]] = {}
        self._lock = threading.Lock()
        self._on_denial = on_denial
        self._thread: threading.Thread | None = None

    @property
    def total(self) -> int:
        with self._lock:
            return sum(self.counts.values())

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self.counts)

    def refused_connections(self) -> dict[str, int]:
        with self._lock:
            return dict(self.connections)

    def start(self) -> None:
        """Capture Zenoh's log; call once per process, before opening the secured session."""
        import zenoh

        if self._thread is not None:
            return
        sys.stdout.flush()
        read_fd, write_fd = os.pipe()
        saved = os.dup(1)
        os.dup2(write_fd, 1)
        os.close(write_fd)
        sys.stdout = os.fdopen(saved, "w", buffering=1)
        before = os.environ.get("RUST_LOG")
        targets = f"{ACL_TARGET}=trace,{TLS_TARGET}=warn,{ACCEPT_TARGET}=debug"
        os.environ["RUST_LOG"] = f"{before or 'error'},{targets}"
        zenoh.try_init_log_from_env()
        if before is None:  # children (services) must not inherit the trace setting
            del os.environ["RUST_LOG"]
        else:
            os.environ["RUST_LOG"] = before
        self._thread = threading.Thread(
            target=self._pump, args=(read_fd,), name="acl-log", daemon=True
        )
        self._thread.start()

    def _pump(self, fd: int) -> None:
        with os.fdopen(fd, "r", errors="replace") as lines:
            for line in lines:
                self.feed(line)

    def feed(self, line: str) -> None:
        """Read one Zenoh log line (public for tests of the parser)."""
        if "Using cached result" in line and " is authorized " in line:
            return  # the common line (one per allowed message): no regex for it
        text = _ANSI.sub("", line).rstrip("\n")
        if ACL_TARGET not in text:
            self._connection(text)
            return
        thread = _THREAD.search(text)
        tid = thread.group(1) if thread else ""
        header = _HEADER.search(text)
        if header:
            self._block[tid] = (header.group(1), header.group(2))
            return
        decision = _DECISION.search(text)
        if decision is None:
            return
        flow, key = decision.group("flow"), decision.group("key")
        zid = decision.group("zid") or decision.group("czid")
        if decision.group("subject"):
            names = _NAMES.findall(decision.group("subject"))
            if names:
                self._names[zid] = names[0]
            if self._block.get(tid) == (flow, key):
                return
        self._block.pop(tid, None)
        if decision.group("verdict") != "unauthorized":
            return
        who = self._names.get(zid, zid)
        what = f"{who} {decision.group('action')} ({flow}) {key}"
        with self._lock:
            self.counts[what] += 1
            first = self.counts[what] == 1
        (log.warning if first else log.info)("access control refused: %s", what)
        if self._on_denial is not None:
            self._on_denial(what)

    def _connection(self, text: str) -> None:
        """Count a refused connection; pass every other non-ACL line on to stderr."""
        reason = None
        if TLS_TARGET in text and " WARN " in text:
            reason = "tls: " + text.split(f"{TLS_TARGET}: ", 1)[-1].split(". Hint", 1)[0]
        elif ACCEPT_TARGET in text and "UsrPwd extension" in text:
            reason = "auth: " + text.split("UsrPwd extension - ", 1)[-1].split(" at /", 1)[0]
        elif ACCEPT_TARGET in text:
            return  # sessions accepted: not news
        if reason is None:
            if text.strip():
                print(text, file=sys.stderr)
            return
        with self._lock:
            self.connections[reason] += 1
            first = self.connections[reason] == 1
        (log.warning if first else log.info)("connection refused: %s", reason)
