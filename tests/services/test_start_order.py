"""Services on several machines start in any order: a client-mode service started before its
router waits for it (`transport.connect_retry_s`), and one whose router never comes exits 1
with the reason, not a traceback; a stop signal ends the wait at once."""

from __future__ import annotations

import json
import signal
import subprocess
import time
from pathlib import Path

import pytest

from services.plumbing.transport import local_endpoint
from tests.services.helpers import FAST, cli, log_tail, wait_for

pytestmark = pytest.mark.slow


def _status(ep: str, run: str) -> dict | None:
    out = subprocess.run(
        cli("status", "--connect", ep, "--run", run, "--wait", "1.5", "--json"),
        capture_output=True,
        text=True,
        timeout=60,
    )
    return json.loads(out.stdout) if out.stdout.strip() else None


def _wait_until_waiting(log_path: Path) -> None:
    """Until the service's log says it is waiting for its router."""
    wait_for(
        lambda: "cannot open the session yet" in log_path.read_text(errors="replace"),
        120,
        "the replay to report it is waiting for its router",
        explain=lambda: log_tail(log_path),
    )


def test_a_client_service_started_before_its_router_joins_when_the_router_comes(tmp_path):
    ep, run = local_endpoint(), "late-router"
    client = ["--mode", "client", "--connect", ep, "--set", f"name={run}", *FAST]
    log_path = tmp_path / "services.log"
    with open(log_path, "wb") as log:
        replay = subprocess.Popen(
            cli("replay", "--run-dir", str(tmp_path / "run"), *client),
            stdout=log,
            stderr=subprocess.STDOUT,
        )
        router = None
        try:
            _wait_until_waiting(log_path)
            time.sleep(2.0)
            assert replay.poll() is None, log_tail(log_path)
            router = subprocess.Popen(
                cli("router", "--listen", ep, "--set", f"name={run}"),
                stdout=log,
                stderr=subprocess.STDOUT,
            )

            def replay_alive():
                s = _status(ep, run)
                return s and "replay/0" in s["alive"] and s

            wait_for(
                replay_alive,
                120,
                "the replay alive through the late router",
                1.0,
                lambda: log_tail(log_path),
            )
        finally:
            for proc in (replay, router):
                if proc is not None:
                    proc.send_signal(signal.SIGTERM)
            assert replay.wait(timeout=60) == 0, log_tail(log_path)
            if router is not None:
                router.wait(timeout=60)


def test_a_client_service_whose_router_never_comes_exits_1_with_the_reason(tmp_path):
    done = subprocess.run(
        cli(
            "replay",
            "--run-dir",
            str(tmp_path / "run"),
            "--mode",
            "client",
            "--connect",
            local_endpoint(),
            "--set",
            "transport.connect_retry_s=1",
        ),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 1
    assert "transport.connect_retry_s" in done.stderr and "Traceback" not in done.stderr


def test_a_stop_signal_ends_the_wait_for_a_router_with_exit_0(tmp_path):
    log_path = tmp_path / "replay.log"
    with open(log_path, "wb") as log:
        replay = subprocess.Popen(
            cli(
                "replay",
                *("--run-dir", str(tmp_path / "run"), "--mode", "client"),
                *("--connect", local_endpoint(), "--set", "transport.connect_retry_s=600"),
            ),
            stdout=log,
            stderr=subprocess.STDOUT,
        )
    try:
        _wait_until_waiting(log_path)
        replay.send_signal(signal.SIGTERM)
        assert replay.wait(timeout=30) == 0, log_tail(log_path)
        assert "stopped while waiting" in log_path.read_text()
    finally:
        if replay.poll() is None:
            replay.kill()
