"""Access control on loopback: real certificates from `certs make`, a real `adfq-train router`
subprocess with mTLS + passwords + the run's ACL, and real Zenoh client sessions."""

from __future__ import annotations

import signal
import socket
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh
from cryptography import x509
from cryptography.x509.oid import NameOID

from adfq.config import load_config
from services.plumbing import access, transport, wire
from services.plumbing.access import DenialLog, acl_rules, session_security
from services.plumbing.certs import make_secrets
from services.plumbing.transport import Keys, Security
from services.runners.access_cli import secrets_overrides

RUN = "acl"
KEYS = Keys(RUN)


def _cli(*args: str, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "services.cli", *args],
        capture_output=True,
        text=True,
        timeout=60,
        **kwargs,
    )


@pytest.fixture(scope="module")
def secrets(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("access") / "secrets"
    done = _cli("certs", "make", "--out", str(out), "--actors", "2")
    assert done.returncode == 0, done.stderr
    return out


@pytest.fixture(scope="module")
def router(secrets):
    """`adfq-train router --secrets DIR` on a loopback TLS port; yields its endpoint."""
    ep = transport.local_endpoint("tls")
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "services.cli",
            "router",
            "--listen",
            ep,
            "--secrets",
            str(secrets),
            "--set",
            f"name={RUN}",
            "--set",
            "actor.num_actors=2",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        _connect("monitor", secrets, ep, retry_for=30).close()
        yield ep
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 0
        proc.stderr.close()


def _cfg(secrets: Path):
    return load_config(None, [f"name={RUN}", "actor.num_actors=2", *secrets_overrides(secrets)])


def _connect(who: str, secrets: Path, ep: str, retry_for: float = 0.0, **change) -> zenoh.Session:
    security = session_security(_cfg(secrets).transport, RUN, 2, who)
    assert security is not None
    if change:
        security = Security(**{**security.__dict__, **change})
    return transport.open_session("client", connect=[ep], security=security, retry_for=retry_for)


def test_certs_make_writes_owner_only_secrets_with_identity_common_names(secrets):
    assert stat.S_IMODE(secrets.stat().st_mode) == 0o700
    for who in ("router", "replay", "learner", "evaluator", "actor-0", "actor-1", "monitor"):
        cert = x509.load_pem_x509_certificate((secrets / f"{who}.pem").read_bytes())
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == who
        for secret in (f"{who}.key", f"{who}.password"):
            assert stat.S_IMODE((secrets / secret).stat().st_mode) == 0o600, secret
    assert stat.S_IMODE((secrets / "passwords.txt").stat().st_mode) == 0o600
    again = _cli("certs", "make", "--out", str(secrets))
    assert again.returncode == 2 and "holds a CA already" in again.stderr


def test_acl_rules_give_each_identity_only_its_own_keys():
    rules = acl_rules(RUN, 2, by_cert=True, by_user=True)
    assert rules["default_permission"] == "deny"
    by_id = {rule["id"]: rule for rule in rules["rules"]}
    assert by_id["learner:put"]["key_exprs"][0] == KEYS.weights
    assert by_id["actor-1:put"]["key_exprs"] == [KEYS.transitions("1"), KEYS.stats("actor", "1")]
    assert all(
        KEYS.weights not in by_id[r]["key_exprs"]
        for r in by_id
        if r != "learner:put" and r.endswith(":put")
    )
    subject = next(s for s in rules["subjects"] if s["id"] == "actor-0")
    assert subject == {"id": "actor-0", "cert_common_names": ["actor-0"], "usernames": ["actor-0"]}
    with pytest.raises(ValueError, match="tls or transport.auth"):
        acl_rules(RUN, 2, by_cert=False, by_user=False)


def test_plain_tcp_endpoint_is_refused_when_tls_is_on(secrets):
    security = session_security(_cfg(secrets).transport, RUN, 2, "learner")
    with pytest.raises(ValueError, match="not TLS"):
        transport.zenoh_config("client", connect=["tcp/127.0.0.1:7447"], security=security)


def test_strangers_cannot_connect_and_the_run_does_not_notice(secrets, router, tmp_path):
    other_ca = make_secrets(tmp_path / "other", ["learner"], passwords=False)
    replay = _connect("replay", secrets, router)
    learner = _connect("learner", secrets, router)
    try:
        inbox = transport.subscribe(replay, KEYS.weights)
        stats = transport.subscribe(replay, KEYS.stats("router", "0"), keep_latest=True)
        pub = transport.declare_publisher(learner, KEYS.weights, transport.WEIGHTS)
        assert transport.wait_for_subscribers(pub, timeout=10)
        strangers = {
            "no client certificate": dict(cert=None, key=None, mtls=False),
            "certificate of another CA": dict(
                cert=str(other_ca.cert("learner")), key=str(other_ca.key("learner"))
            ),
            "wrong password": dict(password="not-the-password"),
            "no password": dict(user=None),
        }
        for what, change in strangers.items():
            with pytest.raises(zenoh.ZError):
                _connect("learner", secrets, router, **change).close()
                pytest.fail(f"{what}: connected")
        with pytest.raises(zenoh.ZError):  # plain TCP to the TLS port
            transport.open_session("client", connect=[router.replace("tls/", "tcp/")]).close()
        pub.put(b"still-flowing")
        got = inbox.recv(timeout=10)
        assert got is not None and got.payload.to_bytes() == b"still-flowing"

        def counted():
            sample = stats.recv(timeout=2)
            values = (
                wire.decode(sample.payload.to_bytes(), wire.Stats, RUN).values if sample else {}
            )
            return values if values.get("refused_connections", 0) >= len(strangers) else None

        reasons = " | ".join(_wait(counted, 15)["refused_connections_by"])
        for expected in ("no certificates", "invalid peer certificate", "Invalid password"):
            assert expected in reasons, reasons
        inbox.close()
        stats.close()
        pub.undeclare()
    finally:
        learner.close()
        replay.close()


def test_valid_credentials_of_another_role_cannot_publish_weights_or_transitions(secrets, router):
    sessions = {who: _connect(who, secrets, router) for who in ("replay", "actor-0", "evaluator")}
    try:
        listener = sessions["replay"]
        weights = transport.subscribe(listener, KEYS.weights)
        moves = transport.subscribe(listener, KEYS.transitions_all)
        router_stats = transport.subscribe(listener, KEYS.stats("router", "0"), keep_latest=True)
        forged = [
            ("actor-0", KEYS.weights, b"forged-weights"),
            ("evaluator", KEYS.weights, b"forged-weights"),
            ("evaluator", KEYS.transitions("0"), b"forged-batch"),
            ("actor-0", KEYS.transitions("1"), b"forged-batch"),
            ("actor-0", KEYS.transitions("0"), b"own-batch"),
        ]
        for who, key, data in forged:
            pub = transport.declare_publisher(sessions[who], key, transport.TRANSITIONS)
            assert transport.wait_for_subscribers(pub, timeout=10), (who, key)
            pub.put(data)
            pub.undeclare()
        forged.pop()
        got = moves.recv(timeout=10)
        assert got is not None and got.payload.to_bytes() == b"own-batch"
        assert str(got.key_expr) == KEYS.transitions("0")
        time.sleep(0.3)
        assert moves.drain() == [] and weights.drain() == []

        def refused():
            sample = router_stats.recv(timeout=2)
            if sample is None:
                return None
            values = wire.decode(sample.payload.to_bytes(), wire.Stats, RUN).values
            return values if values.get("denied", 0) >= len(forged) else None

        values = _wait(refused, 15)
        by = values["denied_by"]
        for who, key, _ in forged:
            assert by.get(f"{who} Put (ingress) {key}", 0) >= 1, (who, key, by)
        assert not any(k.startswith("actor-0 Put (ingress) " + KEYS.transitions("0")) for k in by)
    finally:
        for session in sessions.values():
            session.close()


def _wait(predicate, timeout: float):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
    raise AssertionError(f"the router's stats never showed the refusals within {timeout} s")


def test_denial_log_skips_zenohs_permission_cache_blocks():
    seen: list[str] = []
    denials = DenialLog(on_denial=seen.append)
    target = access.ACL_TARGET
    zid, other = "a1b2", "c3d4"
    subject = "Interface(lo)+CertCommonName(actor-0)+Username(actor-0)+Transport(Tls)+a1b2"
    lines = [
        f"T ThreadId(07) {target}: ACL (ingress): caching permissions for `adfq/acl/weights` ...",
        f"T ThreadId(07) {target}: {zid} on {subject} is unauthorized to Put (ingress) on "
        "adfq/acl/weights",
        f"T ThreadId(07) {target}: {zid} on {subject} is authorized to Query (ingress) on "
        "adfq/acl/weights",
        f"T ThreadId(07) {target}: Using cached result: {zid} is unauthorized to Put (ingress) "
        "on adfq/acl/weights",
        f"T ThreadId(08) {target}: Using cached result: {other} is authorized to Put (ingress) "
        "on adfq/acl/transitions/0",
        f"T ThreadId(07) {target}: {zid} on {subject} is unauthorized to Put (ingress) on "
        "adfq/acl/transitions/1",
    ]
    lines += [
        f"2026-12-16T12:35:15Z  WARN acc-0 ThreadId(06) {access.TLS_TARGET}: peer sent no "
        "certificates. Hint: increase the "
        "system open file limit.",
        f"2026-12-16T12:35:16Z DEBUG acc-0 ThreadId(05) {access.ACCEPT_TARGET}: "
        "UsrPwd extension - Recv OpenSyn. Invalid password. at /src/usrpwd.rs:400.",
        f"2026-12-16T12:35:17Z DEBUG acc-0 ThreadId(05) {access.ACCEPT_TARGET}: "
        "New transport link accepted from a1b2 to c3d4",
    ]
    for line in lines:
        denials.feed(line + "\n")
    assert denials.refused_connections() == {
        "tls: peer sent no certificates": 1,
        "auth: Recv OpenSyn. Invalid password.": 1,
    }
    assert denials.snapshot() == {
        "actor-0 Put (ingress) adfq/acl/weights": 1,
        "actor-0 Put (ingress) adfq/acl/transitions/1": 1,
    }
    assert len(seen) == 2


def test_service_commands_refuse_to_listen_in_a_secured_run(secrets, tmp_path):
    done = _cli("replay", "--run-dir", str(tmp_path / "run"), "--secrets", str(secrets))
    assert done.returncode == 2 and "--mode client" in done.stderr
    partial = tmp_path / "partial"
    partial.mkdir()
    (partial / "ca.pem").write_bytes((secrets / "ca.pem").read_bytes())
    done = _cli(
        "learner",
        "--run-dir",
        str(tmp_path / "run"),
        "--secrets",
        str(partial),
        "--mode",
        "client",
        "--connect",
        "tls/127.0.0.1:7447",
    )
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip().splitlines() == [
        f"learner: transport.tls.cert: no file {partial / 'learner.pem'}"
    ]
    assert secrets_overrides(None) == []


def test_launch_wiring_of_a_secured_run(secrets, tmp_path):
    from services.runners.access_cli import credential_problems
    from services.runners.launch import service_argv

    argv = service_argv("actor", "1", tmp_path, "tls/127.0.0.1:7447", secured=True)
    assert argv[argv.index("--mode") + 1] == "client" and "--listen" not in argv
    partial = tmp_path / "partial"
    partial.mkdir()
    for name in ("ca.pem", "router.pem", "router.key", "replay.pem", "replay.key"):
        (partial / name).write_bytes((secrets / name).read_bytes())
    cfg = load_config(None, ["actor.num_actors=1", *secrets_overrides(partial)])
    found = credential_problems(cfg)
    assert {line.split(":")[0] for line in found} == {"learner", "evaluator", "actor-0"}
    assert all("no file" in line for line in found)


def test_server_only_tls_with_passwords_identifies_clients_by_username(secrets):
    cfg = load_config(
        None, [f"name={RUN}", *secrets_overrides(secrets), "transport.tls.mtls=false"]
    )
    router_security = session_security(cfg.transport, RUN, 2, "router", router=True)
    assert router_security is not None and router_security.acl is not None
    assert all("cert_common_names" not in s for s in router_security.acl["subjects"])
    ep = transport.local_endpoint("tls")
    with transport.open_session("router", [ep], security=router_security):
        learner = session_security(cfg.transport, RUN, 2, "learner")
        assert learner is not None
        no_cert = Security(**{**learner.__dict__, "cert": None, "key": None})
        transport.open_session("client", connect=[ep], security=no_cert).close()
        with pytest.raises(zenoh.ZError):
            wrong = Security(**{**no_cert.__dict__, "password": "nope"})
            transport.open_session("client", connect=[ep], security=wrong).close()
    no_auth = load_config(
        None,
        [*secrets_overrides(secrets), "transport.tls.mtls=false", "transport.auth.enabled=false"],
    )
    with pytest.raises(ValueError, match="tell identities apart"):
        session_security(no_auth.transport, RUN, 2, "router", router=True)


def test_router_binds_loopback_unless_told_otherwise(secrets):
    try:
        with socket.socket() as probe:
            probe.bind(("0.0.0.0", 7447))
    except OSError:
        pytest.skip("port 7447 is taken on this machine")
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.cli", "router", "--secrets", str(secrets)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = proc.stderr.readline()
        assert line.startswith("router listening on tls/127.0.0.1:7447 "), line
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 0
        proc.stderr.close()


def test_config_names_what_an_enabled_tls_or_auth_section_lacks():
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match="tls enabled: ca, cert, key must be set"):
        load_config(None, ["transport.tls.enabled=true"])
    with pytest.raises(ValidationError, match="dictionary_file or password_file"):
        load_config(None, ["transport.auth.enabled=true"])
    assert not access.secured(load_config(None, []).transport)
