"""What TLS, passwords and the router's access rules (with refusal counting) cost in throughput.

Side by side in one process: an actor-0 client publishes transition-sized messages (BLOCK)
through a router to a replay client: over plain TCP, over mutual TLS with passwords, with
the run's access-control rules added, and with `DenialLog` counting added (Zenoh's
per-decision trace lines read by a thread). Prints messages/s of each and the ratio.

    deploy/venv-run python bench/access.py [--messages 5000] [--size 16384]
"""

from __future__ import annotations

import argparse
import tempfile
import threading
import time
from pathlib import Path

from adfq.config import load_config
from services.plumbing.certs import default_identities, make_secrets
from services.plumbing.transport import (
    TRANSITIONS,
    Keys,
    declare_publisher,
    local_endpoint,
    open_session,
    subscribe,
    wait_for_subscribers,
)
from services.runners.access_cli import secrets_overrides
from services.runners.router import Router

RUN = "bench"


def one_mode(overrides: list[str], messages: int, size: int, count: bool = True) -> float:
    """Messages/s received through a router configured by `overrides`."""
    from services.plumbing.access import session_security

    cfg = load_config(None, [f"name={RUN}", *overrides])
    tls = cfg.transport.tls.enabled
    ep = local_endpoint("tls" if tls else "tcp")
    router = Router(cfg, [ep], count_denials=count)
    keys = Keys(RUN)
    sessions = [
        open_session("client", connect=[ep], security=session_security(cfg.transport, RUN, 1, who))
        for who in ("replay", "actor-0")
    ]
    try:
        inbox = subscribe(sessions[0], keys.transitions_all, capacity=1024)
        pub = declare_publisher(sessions[1], keys.transitions("0"), TRANSITIONS)
        assert wait_for_subscribers(pub, timeout=10), "no subscriber matched"
        payload = bytes(size)
        received = 0

        def pull() -> None:
            nonlocal received
            while received < messages:
                if inbox.recv(timeout=10) is None:
                    return
                received += 1

        puller = threading.Thread(target=pull)
        start = time.perf_counter()
        puller.start()
        for _ in range(messages):
            pub.put(payload)
        puller.join()
        elapsed = time.perf_counter() - start
        assert received == messages, f"received {received} of {messages}"
        pub.undeclare()
        inbox.close()
        denied = router.denials.total if router.denials is not None else 0
        assert denied == 0, f"the rules refused {denied} allowed messages"
        return messages / elapsed
    finally:
        for session in sessions:
            session.close()
        router.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--messages", type=int, default=5000)
    parser.add_argument("--size", type=int, default=16384, help="bytes per message")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        secrets = Path(tmp) / "secrets"
        make_secrets(secrets, default_identities(1))
        secure = secrets_overrides(secrets)
        rates = {
            "plain tcp": one_mode([], args.messages, args.size),
            "mTLS + passwords": one_mode(
                [*secure, "transport.access_control=false"], args.messages, args.size
            ),
            "mTLS + passwords + ACL": one_mode(secure, args.messages, args.size, count=False),
            # last: the trace log it turns on stays on for the process
            "mTLS + passwords + ACL + counting": one_mode(secure, args.messages, args.size),
        }
    plain = rates["plain tcp"]
    for name, rate in rates.items():
        print(f"{name:36s} {rate:9.0f} msg/s of {args.size} B  ratio to plain {rate / plain:5.2f}")


if __name__ == "__main__":
    main()
