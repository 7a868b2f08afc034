"""What strangers and a client of the wrong role get from a secured router (run in a netns).

`python -m tests.services.access_probe SECRETS ENDPOINT RUN` tries to connect without a
client certificate and with a wrong password, then, with actor-0's valid credentials, puts
forged weights and a forged transition batch for another actor (once a subscriber matches,
so the client sends them); prints the outcomes as JSON.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import zenoh

from adfq.config import load_config
from services.plumbing import transport
from services.plumbing.access import session_security
from services.plumbing.transport import Keys, Security
from services.runners.access_cli import secrets_overrides


def main(secrets: str, ep: str, run: str) -> None:
    cfg = load_config(None, [f"name={run}", *secrets_overrides(Path(secrets))])
    own = session_security(cfg.transport, run, 1, "actor-0")
    assert own is not None
    out = {}
    strangers = {
        "no_certificate": dict(cert=None, key=None, mtls=False),
        "wrong_password": dict(password="x"),
    }
    for what, change in strangers.items():
        try:
            security = Security(**{**own.__dict__, **change})
            transport.open_session("client", connect=[ep], security=security).close()
            out[what] = "connected"
        except zenoh.ZError:
            out[what] = "refused"
    keys = Keys(run)
    with transport.open_session("client", connect=[ep], security=own) as session:
        for key, data in ((keys.weights, b"forged-weights"), (keys.transitions("1"), b"batch")):
            pub = transport.declare_publisher(session, key, transport.TRANSITIONS)
            out[key] = "matched" if transport.wait_for_subscribers(pub, 20) else "no subscriber"
            pub.put(data)
            pub.undeclare()
        time.sleep(0.5)
    print(json.dumps(out))


if __name__ == "__main__":
    main(*sys.argv[1:4])
