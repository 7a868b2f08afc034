"""Every file in deploy/ is parsed here, and the commands in it are checked against the CLI."""

from __future__ import annotations

import configparser
import json
import os
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from services.plumbing.transport import free_port

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"
ROOT = DEPLOY.parent


def _cli_accepts(argv: list[str]) -> subprocess.CompletedProcess:
    """Parse a service command line with the real CLI (`--help` stops before it runs)."""
    assert Path(argv[0]).name == "adfq-train", argv
    return subprocess.run(
        [sys.executable, "-m", "services.cli", *argv[1:], "--help"],
        capture_output=True,
        text=True,
        timeout=60,
    )


def _compose(name: str = "compose.yaml") -> dict:
    return yaml.safe_load((DEPLOY / name).read_text())


def _mounts(service: dict) -> list[str]:
    """The container paths of a service's volumes (`src:/path[:ro]`, src may hold ':')."""
    return [p for v in service.get("volumes", []) for p in v.split(":") if p.startswith("/")]


def _flag(argv: list[str], flag: str) -> str:
    return argv[argv.index(flag) + 1]


def test_compose_services_run_valid_commands_against_the_router():
    compose = _compose()
    services = compose["services"]
    assert {"router", "replay", "learner", "evaluator", "actor"} <= set(services)
    router_port = _flag(services["router"]["command"], "--listen").rsplit(":", 1)[1]
    for name, service in services.items():
        argv = service["command"]
        done = _cli_accepts(argv)
        assert done.returncode == 0, f"{name}: {done.stderr}"
        assert _flag(argv, "--secrets") == "/secrets", name
        assert "/secrets" in _mounts(service), name
        if name != "router":
            assert _flag(argv, "--connect") == f"tls/router:{router_port}"
            assert _flag(argv, "--mode") == "client"
            assert "/runs" in _mounts(service)


def test_compose_publishes_ports_only_of_tls_listeners():
    for name in ("compose.yaml", "compose.actors.yaml"):
        for service, spec in _compose(name)["services"].items():
            argv = spec["command"]
            if spec.get("ports"):
                assert "--secrets" in argv, f"{name} {service} publishes a port without TLS"
                assert _flag(argv, "--listen").startswith("tls/"), f"{name} {service}"
            assert "--listen" not in argv or _flag(argv, "--listen").startswith("tls/")


def test_second_machine_compose_runs_only_tls_actors():
    services = _compose("compose.actors.yaml")["services"]
    assert services and all(name.startswith("actor-") for name in services)
    for name, spec in services.items():
        argv = [
            a.replace("${ADFQ_ROUTER:?set ADFQ_ROUTER=tls/<machine A>:7447}", "tls/192.0.2.10:7447")
            for a in spec["command"]
        ]
        if name == "actor-1":  # the others differ only in --actor-id
            done = _cli_accepts(argv)
            assert done.returncode == 0, f"{name}: {done.stderr}"
        assert _flag(argv, "--actor-id") == name.split("-")[1]
        assert _flag(argv, "--connect").startswith("tls/") and "--secrets" in argv
        assert not spec.get("ports")


def test_dockerfile_copies_what_exists():
    lines = (DEPLOY / "Dockerfile").read_text().splitlines()
    copies = [line.split()[1:-1] for line in lines if line.startswith("COPY")]
    for sources in copies:
        for source in sources:
            assert (ROOT / source).exists(), source
    cmd = next(line for line in lines if line.startswith("CMD"))
    assert json.loads(cmd[3:])[0] == "adfq-train"


def _units() -> list[Path]:
    return sorted((DEPLOY / "systemd").glob("*.service"))


def _env() -> dict[str, str]:
    text = (DEPLOY / "systemd" / "adfq.env").read_text()
    pairs = [line.split("=", 1) for line in text.splitlines() if line and not line.startswith("#")]
    return dict(pairs)


def _exec_start(unit: Path, env: dict[str, str]) -> list[str]:
    parser = configparser.ConfigParser(interpolation=None, strict=True)
    parser.optionxform = str
    parser.read(unit)
    assert {"Unit", "Service", "Install"} <= set(parser.sections())
    assert parser["Service"]["KillSignal"] == "SIGTERM"
    line = parser["Service"]["ExecStart"].replace("%i", "0")
    for key, value in env.items():
        line = line.replace("${" + key + "}", value)
    assert "${" not in line, f"{unit.name}: unresolved variable in {line}"
    return shlex.split(line)


@pytest.mark.parametrize("unit", _units(), ids=lambda p: p.name)
def test_systemd_unit_runs_a_valid_command(unit):
    argv = _exec_start(unit, _env())
    done = _cli_accepts(argv)
    assert done.returncode == 0, done.stderr


def test_systemd_units_use_tls_endpoints_and_secrets():
    env = _env()
    assert env["ADFQ_ROUTER"].startswith("tls/") and env["ADFQ_ROUTER_LISTEN"].startswith("tls/")
    for unit in _units():
        assert "--secrets" in _exec_start(unit, env), unit.name


def test_router_unit_command_serves_and_stops_on_sigterm(tmp_path):
    port = free_port()
    secrets = tmp_path / "secrets"
    made = subprocess.run(
        [sys.executable, "-m", "services.cli", "certs", "make", "--out", str(secrets)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert made.returncode == 0, made.stderr
    run_config = tmp_path / "run.toml"
    run_config.write_text('name = "deploytest"\n')
    env = {
        **_env(),
        "ADFQ_ROUTER_LISTEN": f"tls/127.0.0.1:{port}",
        "ADFQ_SECRETS": str(secrets),
        "ADFQ_RUN_CONFIG": str(run_config),
    }
    argv = _exec_start(DEPLOY / "systemd" / "adfq-router.service", env)
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.cli", *argv[1:]], stderr=subprocess.PIPE
    )
    try:
        deadline = time.monotonic() + 30
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                assert time.monotonic() < deadline, "router never listened"
                time.sleep(0.2)
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 0
        proc.stderr.close()


def test_venv_bootstrap_script_is_valid_bash():
    done = subprocess.run(["bash", "-n", str(DEPLOY / "venv-run")], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


@pytest.mark.slow
def test_two_commands_started_together_install_the_venv_once(tmp_path):
    """After a change to pyproject.toml, `launch` and `dashboard` started at once: one installs,
    the other waits for it under the lock and runs (both used to install, and one failed)."""
    (tmp_path / "deploy").mkdir()
    shutil.copy(DEPLOY / "venv-run", tmp_path / "deploy" / "venv-run")
    (tmp_path / "probe").mkdir()
    (tmp_path / "probe" / "__init__.py").write_text("NAME = 'probe'\n")
    (tmp_path / "pyproject.toml").write_text(
        '[build-system]\nrequires = ["setuptools>=61"]\nbuild-backend = "setuptools.build_meta"\n'
        '[project]\nname = "probe"\nversion = "0"\n'
        "[project.optional-dependencies]\ndev = []\n"
        '[tool.setuptools]\npackages = ["probe"]\n'
    )
    env = {**os.environ, "ADFQ_VENV": str(tmp_path / "venv")}
    argv = ["bash", str(tmp_path / "deploy" / "venv-run"), "python", "-c", "import probe"]
    procs = [subprocess.Popen(argv, env=env, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [p.communicate(timeout=400)[1] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    assert sum(out.count("installing") for out in outs) == 1, outs
