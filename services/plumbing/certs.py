"""A private CA, per-service certificates and passwords for a test or small cluster.

`make_secrets` writes what `transport.tls` and `transport.auth` read (docs/operations.md,
"Access control: TLS, mutual TLS, passwords"): `ca.pem` (+ `ca.key`, to add services later),
one `<identity>.pem` / `<identity>.key` pair per service whose certificate's common name is
the service's identity (`learner`,
`replay`, `evaluator`, `actor-0`, ..., `router`, `monitor`: the names Zenoh's access-control
subjects match on), and, for user/password authentication, `passwords.txt` (Zenoh's
`user:password` dictionary, for the router) and one `<identity>.password` per service.
Keys and passwords are created owner-only (0600) in an owner-only (0700) folder. Every
certificate names `localhost` and `127.0.0.1` (services on one host link to each other on
loopback); the router's also names the hosts given, so clients on other machines can
verify it. This is a convenience for tests and small clusters, not a PKI.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
import secrets
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from services.plumbing.transport import check_name

CA_CERT = "ca.pem"
CA_KEY = "ca.key"
DICTIONARY = "passwords.txt"
ROUTER = "router"
"""Identity of the Zenoh router (`adfq-train router`, the launcher's embedded router)."""
MONITOR = "monitor"
"""Identity of read-only clients (`adfq-train status`)."""
VALID_DAYS = 365


def identity(role: str, service_id: str | int = "0") -> str:
    """A service's identity: its role, or `actor-<id>` for actors (one per actor).

    Raises:
        ValueError: a role or id that is not one key chunk.
    """
    check_name("role", role)
    if role == "actor":
        return f"actor-{check_name('actor id', str(service_id))}"
    return role


def default_identities(num_actors: int) -> list[str]:
    """Everyone in a run of `num_actors` actors: services, router and monitor."""
    if num_actors < 1:
        raise ValueError(f"actors: must be >= 1 (got {num_actors})")
    return [
        ROUTER,
        "replay",
        "learner",
        "evaluator",
        *(identity("actor", i) for i in range(num_actors)),
        MONITOR,
    ]


@dataclass(frozen=True)
class Made:
    """What `make_secrets` wrote."""

    out: Path
    identities: tuple[str, ...]
    passwords: bool

    def cert(self, who: str) -> Path:
        return self.out / f"{who}.pem"

    def key(self, who: str) -> Path:
        return self.out / f"{who}.key"

    @property
    def ca(self) -> Path:
        return self.out / CA_CERT


def make_secrets(
    out: Path,
    identities: Sequence[str],
    *,
    router_hosts: Iterable[str] = (),
    passwords: bool = True,
    days: int = VALID_DAYS,
) -> Made:
    """Write a CA and a certificate (and password) per identity into `out` (made 0700).

    Args:
        out: folder to write into; must not hold a CA already (nothing is overwritten).
        identities: certificate common names, e.g. `default_identities(2)`.
        router_hosts: host names or IP addresses the router is reached at from other
            machines (added to the router's certificate).
        passwords: also write `passwords.txt` and `<identity>.password`.
        days: validity of every certificate.

    Raises:
        ValueError: a bad identity or host, duplicates, or `out` holds a CA already.
    """
    names = [check_name("identity", who) for who in identities]
    if len(set(names)) != len(names) or not names:
        raise ValueError(f"identities: must be distinct and non-empty (got {names})")
    hosts = [_san(host) for host in router_hosts]
    if (out / CA_CERT).exists():
        raise ValueError(f"--out: {out} holds a CA already ({CA_CERT}); use an empty folder")
    out.mkdir(parents=True, exist_ok=True)
    out.chmod(0o700)
    now = dt.datetime.now(dt.UTC)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "adfq-train CA")])
    ca = (
        _builder(ca_name, ca_name, ca_key.public_key(), now, days)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(_usage(ca=True), critical=True)
        .sign(ca_key, hashes.SHA256())
    )
    _write_key(out / CA_KEY, ca_key)
    (out / CA_CERT).write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    lines = []
    for who in names:
        key = ec.generate_private_key(ec.SECP256R1())
        sans: list[x509.GeneralName] = [
            x509.DNSName(who),
            x509.DNSName("localhost"),
            x509.IPAddress(ipaddress.ip_address("127.0.0.1")),
        ]
        if who == ROUTER:
            sans += [host for host in hosts if host not in sans]
        subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, who)])
        cert = (
            _builder(subject, ca_name, key.public_key(), now, days)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(_usage(ca=False), critical=True)
            .add_extension(
                x509.ExtendedKeyUsage(
                    [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
                ),
                critical=False,
            )
            .add_extension(x509.SubjectAlternativeName(sans), critical=False)
            .sign(ca_key, hashes.SHA256())
        )
        _write_key(out / f"{who}.key", key)
        (out / f"{who}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        if passwords:
            password = secrets.token_urlsafe(24)
            _write_secret(out / f"{who}.password", password + "\n")
            lines.append(f"{who}:{password}\n")
    if passwords:
        _write_secret(out / DICTIONARY, "".join(lines))
    return Made(out, tuple(names), passwords)


def _builder(subject, issuer, public_key, now: dt.datetime, days: int) -> x509.CertificateBuilder:
    return (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(issuer)
        .public_key(public_key)
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=days))
    )


def _usage(ca: bool) -> x509.KeyUsage:
    return x509.KeyUsage(
        digital_signature=not ca,
        content_commitment=False,
        key_encipherment=False,
        data_encipherment=False,
        key_agreement=not ca,
        key_cert_sign=ca,
        crl_sign=ca,
        encipher_only=False,
        decipher_only=False,
    )


def _san(host: str) -> x509.GeneralName:
    try:
        return x509.IPAddress(ipaddress.ip_address(host))
    except ValueError:
        pass
    if not host or not all(part.isalnum() or "-" in part for part in host.split(".")):
        raise ValueError(f"--router-host: {host!r} is neither an IP address nor a host name")
    return x509.DNSName(host)


def _write_key(path: Path, key: ec.EllipticCurvePrivateKey) -> None:
    pem = key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )
    _write_secret(path, pem)


def _write_secret(path: Path, data: bytes | str) -> None:
    """Create `path` owner-only (0600) before anything is written into it."""
    raw = data.encode() if isinstance(data, str) else data
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as file:
        file.write(raw)
