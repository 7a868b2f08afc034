"""Two hosts in network namespaces joined by a veth pair: replay + learner + router on one,
an actor on the other, over mutual TLS with passwords and the run's access rules (certificates
from `certs make`). Transitions must cross to replay and weights must reach the actor."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

from tests.services.helpers import FAST, cli, log_tail, stats_records, wait_for

pytestmark = pytest.mark.slow

HOST_A, HOST_B = "10.213.7.1", "10.213.7.2"


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True)


@pytest.fixture
def two_hosts():
    """Namespaces (a, b) with a veth link; skipped with the reason where they cannot be made."""
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("network namespaces need root and iproute2 ('ip')")
    tag = uuid.uuid4().hex[:6]
    a, b = f"adfq-a-{tag}", f"adfq-b-{tag}"
    try:
        _ip("netns", "add", a)
        _ip("netns", "add", b)
    except subprocess.CalledProcessError as err:
        for ns in (a, b):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        pytest.skip(f"cannot create network namespaces here: {err.stderr.decode().strip()}")
    try:
        _ip("link", "add", f"va-{tag}", "type", "veth", "peer", "name", f"vb-{tag}")
        _ip("link", "set", f"va-{tag}", "netns", a)
        _ip("link", "set", f"vb-{tag}", "netns", b)
        for ns, dev, addr in ((a, f"va-{tag}", HOST_A), (b, f"vb-{tag}", HOST_B)):
            _ip("-n", ns, "addr", "add", f"{addr}/24", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
        yield a, b
    finally:
        for ns in (a, b):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


def _stop(procs: list[subprocess.Popen], timeout: float) -> None:
    """SIGTERM in reverse start order, then wait for each (kill -9 after `timeout` s)."""
    for proc in reversed(procs):
        proc.send_signal(signal.SIGTERM)
    for proc in procs:
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()


def _in(ns: str, argv: list[str], log) -> subprocess.Popen:
    return subprocess.Popen(
        ["ip", "netns", "exec", ns, *argv], stdout=log, stderr=subprocess.STDOUT
    )


def test_actor_on_another_host_through_a_router(two_hosts, tmp_path):
    a, b = two_hosts
    router_ep = f"tls/{HOST_A}:7447"
    run = "twohost"
    secrets = tmp_path / "secrets"
    made = subprocess.run(
        cli("certs", "make", "--out", str(secrets), "--actors", "1", "--router-host", HOST_A),
        capture_output=True,
        timeout=60,
    )
    assert made.returncode == 0, made.stderr
    secure = ["--secrets", str(secrets)]
    common = ["--set", f"name={run}", *FAST, "--mode", "client", "--connect", router_ep, *secure]
    host_a_dir, host_b_dir = tmp_path / "host-a", tmp_path / "host-b"
    procs = []
    with open(tmp_path / "services.log", "wb") as log:
        procs.append(
            _in(a, cli("router", "--listen", router_ep, "--set", f"name={run}", *secure), log)
        )
        procs.append(_in(a, cli("replay", "--run-dir", str(host_a_dir), *common), log))
        procs.append(_in(a, cli("learner", "--run-dir", str(host_a_dir), *common), log))
        procs.append(
            _in(b, cli("actor", "--run-dir", str(host_b_dir), "--actor-id", "0", *common), log)
        )
    try:
        seen = {}

        def status():
            out = subprocess.run(
                [
                    "ip",
                    "netns",
                    "exec",
                    b,
                    *cli(
                        "status",
                        "--connect",
                        router_ep,
                        "--run",
                        run,
                        "--wait",
                        "1.5",
                        "--json",
                        *secure,
                    ),
                ],
                capture_output=True,
                text=True,
                timeout=60,
            )
            seen["last"] = json.loads(out.stdout) if out.stdout.strip() else out.stderr[-1500:]
            return seen["last"] if out.stdout.strip() else None

        def explain():
            last = json.dumps(seen.get("last"), indent=1)[-3000:]
            return f"last status: {last}\nservices.log:\n{log_tail(tmp_path / 'services.log')}"

        def flowing():
            s = status()
            if not s:
                return None
            replay = s["stats"].get("replay/0", {})
            actor = s["stats"].get("actor/0", {})
            ok = replay.get("inserted", 0) >= 500 and actor.get("version", -1) >= 1
            return ok and s

        s = wait_for(flowing, 150, "transitions in replay and weights at the actor", 1.0, explain)
        assert {"replay/0", "learner/0", "actor/0"} <= set(s["alive"])
        assert s["stats"]["replay/0"]["actors"]["0"]["transitions"] >= 500
        assert s["stats"]["replay/0"]["gaps"] == 0
        assert s["stats"]["router/0"]["secured"] and s["stats"]["router/0"]["denied"] == 0

        probe = subprocess.run(
            [
                "ip",
                "netns",
                "exec",
                b,
                sys.executable,
                "-m",
                "tests.services.access_probe",
                str(secrets),
                router_ep,
                run,
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert probe.returncode == 0, probe.stderr
        assert json.loads(probe.stdout) == {
            "no_certificate": "refused",
            "wrong_password": "refused",
            f"adfq/{run}/weights": "matched",
            f"adfq/{run}/transitions/1": "matched",
        }
        before = s["stats"]["replay/0"]["inserted"]

        def refused_and_unnoticed():
            s = status()
            denied = s["stats"].get("router/0", {}).get("denied_by", {}) if s else {}
            counted = denied.get(f"actor-0 Put (ingress) adfq/{run}/weights", 0) >= 1 and (
                denied.get(f"actor-0 Put (ingress) adfq/{run}/transitions/1", 0) >= 1
            )
            refused = s["stats"]["router/0"].get("refused_connections", 0) >= 2 if s else False
            return counted and refused and s["stats"]["replay/0"]["inserted"] > before and s

        s = wait_for(
            refused_and_unnoticed, 60, "refusals counted while the run goes on", 1.0, explain
        )
        assert s["stats"]["replay/0"]["gaps"] == 0 and s["stats"]["replay/0"]["rejected"] == 0
        assert s["stats"]["actor/0"]["rejected"] == 0  # no forged weights reached the actor
    finally:
        _stop(procs, 30)


def _ray_node(ns: str, args: list[str], log) -> subprocess.Popen:
    """`ray start ... --block` in namespace `ns`: the node lives as long as this process."""
    ray = str(Path(sys.executable).with_name("ray"))
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    argv = ["ip", "netns", "exec", ns, ray, "start", "--block", "--disable-usage-stats", *args]
    return subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, env=env)


def _ray_nodes(ns: str, address: str) -> dict[str, str]:
    """{node id: node address} of the live nodes of the cluster at `address`, seen from `ns`."""
    script = (
        f"import json, ray; ray.init(address={address!r}, logging_level='ERROR'); "
        "alive = [n for n in ray.nodes() if n['Alive']]; "
        "print(json.dumps({n['NodeID']: n['NodeManagerAddress'] for n in alive}))"
    )
    done = subprocess.run(
        ["ip", "netns", "exec", ns, sys.executable, "-c", script],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_a_ray_launch_places_the_actor_on_the_other_host_over_mtls(two_hosts, tmp_path):
    """A Ray head in namespace a (replay, learner, evaluator, the router), a worker node in b
    with the actor slots: `launch --backend ray --secure` puts the actor on b, its transitions
    cross the veth link to replay through the TLS router, and the run reaches its budget."""
    pytest.importorskip("ray")
    a, b = two_hosts
    address, budget = f"{HOST_A}:6390", 1500
    temp = Path(f"/tmp/adfq-ray-{uuid.uuid4().hex[:6]}")  # short: Ray's socket paths are bounded
    nodes = []
    with open(tmp_path / "ray.log", "wb") as log:
        nodes.append(
            _ray_node(
                a,
                [
                    "--head",
                    "--node-ip-address",
                    HOST_A,
                    "--port",
                    address.rsplit(":", 1)[1],
                    "--num-cpus",
                    "1",
                    "--resources",
                    '{"adfq_storage": 1}',
                    "--include-dashboard",
                    "false",
                    "--temp-dir",
                    str(temp),
                ],
                log,
            )
        )
        try:
            wait_for(lambda: _ray_nodes(a, address), 120, "the Ray head in namespace a")
            nodes.append(
                _ray_node(
                    b,
                    [
                        "--address",
                        address,
                        "--node-ip-address",
                        HOST_B,
                        "--num-cpus",
                        "1",
                        "--resources",
                        '{"adfq_actor": 1}',
                    ],
                    log,
                )
            )
            found = wait_for(
                lambda: len(n := _ray_nodes(a, address)) == 2 and n, 120, "the worker in b"
            )
            run_dir = tmp_path / "run"
            launch = [
                "ip",
                "netns",
                "exec",
                a,
                *cli("launch", "--run-dir", str(run_dir), "--backend", "ray", "--address"),
                address,
                "--secure",
                "--actors",
                "1",
                "--preset",
                "cartpole",
                "--env",
                "adfq/StochasticCartPole-v0",
                "--steps",
                str(budget),
                *FAST,
                "--set",
                "learner.train_freq=4",
            ]
            done = subprocess.run(launch, capture_output=True, text=True, timeout=400)
            assert done.returncode == 0, done.stderr[-3000:]
            assert "step budget reached" in done.stderr
            state = json.loads((run_dir / "launch.json").read_text())
            placed = {name: found[s["node"]] for name, s in state["services"].items()}
            assert placed["actor/0"] == HOST_B
            assert {placed[n] for n in ("replay/0", "learner/0", "evaluator/0")} == {HOST_A}
            replay = stats_records(run_dir, "replay")[-1]
            assert budget <= replay["inserted"] < budget + 50 and replay["gaps"] == 0
            assert state["endpoint"].startswith(f"tls/{HOST_A}:")  # every service joined over TLS
            actor = stats_records(run_dir, "actor")[-1]
            assert actor["version"] >= 1 and actor["rejected"] == 0  # weights crossed back to b
        finally:
            _stop(nodes, 60)
            shutil.rmtree(temp, ignore_errors=True)
