"""Command-line side of access control: `certs make`, `--secrets DIR`, and the router's session.

`--secrets DIR` (on `launch`, every service command, `router` and `status`) is shorthand for
the `transport.tls` / `transport.auth` settings that point at a folder made by
`adfq-train certs make`; `launch --secure` makes such a folder inside the run folder.
The router itself is `services.runners.router`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from services.plumbing.certs import CA_CERT, DICTIONARY, ROUTER, default_identities, make_secrets

SecretsOpt = Annotated[
    Path | None,
    typer.Option(
        "--secrets",
        help="folder made by `certs make`: TLS (mutual) and passwords from it",
    ),
]

certs_app = typer.Typer(help="Make certificates and passwords for TLS and authentication.")


def secrets_overrides(folder: Path | None) -> list[str]:
    """The `--set` overrides that turn on TLS (mTLS) and, where it holds passwords, auth.

    Raises:
        typer.Exit(2): `folder` has no CA certificate.
    """
    if folder is None:
        return []
    folder = folder.expanduser().resolve()
    if not (folder / CA_CERT).is_file():
        typer.echo(f"--secrets: {folder} has no {CA_CERT} (make one with `certs make`)", err=True)
        raise typer.Exit(2)
    out = [
        "transport.tls.enabled=true",
        f"transport.tls.ca={json.dumps(str(folder / CA_CERT))}",
        f"transport.tls.cert={json.dumps(str(folder / '{identity}.pem'))}",
        f"transport.tls.key={json.dumps(str(folder / '{identity}.key'))}",
    ]
    if any(folder.glob("*.password")):
        out += [
            "transport.auth.enabled=true",
            f"transport.auth.password_file={json.dumps(str(folder / '{identity}.password'))}",
        ]
        if (folder / DICTIONARY).is_file():
            out.append(f"transport.auth.dictionary_file={json.dumps(str(folder / DICTIONARY))}")
    return out


@certs_app.command("make")
def certs_make(
    out: Annotated[Path, typer.Option("--out", help="empty folder to write into (made 0700)")],
    actors: Annotated[int, typer.Option("--actors", min=1, help="actor certificates")] = 2,
    services: Annotated[
        list[str] | None,
        typer.Option(
            "--services",
            help="identities to make instead of the default set (router, replay, learner, "
            "evaluator, actor-0.., monitor)",
        ),
    ] = None,
    router_host: Annotated[
        list[str] | None,
        typer.Option("--router-host", help="host name or IP other machines reach the router at"),
    ] = None,
    passwords: Annotated[
        bool, typer.Option("--passwords/--no-passwords", help="also make passwords")
    ] = True,
) -> None:
    """Make a CA and a certificate (CN = identity), key and password per service."""
    names = list(services) if services else default_identities(actors)
    try:
        made = make_secrets(out, names, router_hosts=router_host or (), passwords=passwords)
    except ValueError as err:
        typer.echo(f"certs make: {err}", err=True)
        raise typer.Exit(2) from err
    typer.echo(f"wrote a CA and {len(made.identities)} certificates to {out}:")
    typer.echo("  " + ", ".join(made.identities))
    typer.echo(f"use them with --secrets {out}")


def credential_problems(cfg) -> list[str]:
    """One line per identity of the run whose credential files are missing (launch preflight)."""
    from services.plumbing.access import session_security
    from services.plumbing.certs import identity

    who = [ROUTER, "replay", "learner", "evaluator"]
    who += [identity("actor", i) for i in range(cfg.actor.num_actors)]
    found = []
    for name in who:
        try:
            session_security(cfg.transport, cfg.name, cfg.actor.num_actors, name)
        except ValueError as err:
            found.append(f"{name}: {err}")
    return found


def check_service_credentials(cfg, role: str, service_id: str) -> None:
    """Exit 2 with one line when a secured run's service lacks its credential files."""
    from services.plumbing.access import session_security
    from services.plumbing.certs import identity

    try:
        session_security(cfg.transport, cfg.name, cfg.actor.num_actors, identity(role, service_id))
    except ValueError as err:
        typer.echo(f"{role}: {err}", err=True)
        raise typer.Exit(2) from err


def monitor_security(secrets: Path | None, run_dir: Path | None):
    """`status`'s credentials: from `--secrets`, else from the run folder's config (or None)."""
    from adfq.config import load_config
    from services.plumbing.access import session_security
    from services.plumbing.certs import MONITOR
    from services.plumbing.rundir import RunDir

    saved = RunDir(run_dir).config if run_dir is not None else None
    if secrets is not None:
        cfg = load_config(None, secrets_overrides(secrets))
    elif saved is not None and saved.is_file():
        cfg = load_config(saved)
    else:
        return None
    try:
        return session_security(cfg.transport, cfg.name, 1, MONITOR)
    except ValueError as err:
        typer.echo(f"status: {err}", err=True)
        raise typer.Exit(2) from err


def make_run_secrets(run_dir: Path, num_actors: int, router_hosts: tuple[str, ...] = ()) -> Path:
    """`launch --secure`: a CA, certificates and passwords in `<run>/secrets` (0700); the
    router's certificate also names `router_hosts` (its address for services on other nodes)."""
    from services.plumbing.rundir import RunDir

    folder = RunDir(run_dir).ensure_secrets()
    if not (folder / CA_CERT).exists():
        make_secrets(folder, default_identities(num_actors), router_hosts=router_hosts)
    return folder
