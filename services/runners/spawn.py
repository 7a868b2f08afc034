"""Where a launched service runs: the seam between `launch`'s supervision and its processes.

The launcher decides when a service starts, restarts and stops (docs/design.md, "Launch
supervision"); a `Spawner` decides where. `LocalSpawner` starts `adfq-train <role>` as a
subprocess of this machine (the default backend); `services.runners.ray_backend.RaySpawner`
starts the same command on a node of a Ray cluster. Both hand back a `ServiceProcess`, the
part of `subprocess.Popen` the launcher uses, plus where the process runs and its log's last
line.
"""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

if TYPE_CHECKING:
    from adfq.config import RunConfig

LOOPBACK = "127.0.0.1"
BACKENDS = ("local", "ray")


class BackendUnavailable(RuntimeError):
    """The chosen backend cannot run this launch; the message says why in one line."""


class ServiceProcess(Protocol):
    """One running (or finished) service process, wherever it runs."""

    pid: int | None
    node: str
    """Where it runs: `local`, or the id of the Ray node."""

    @property
    def returncode(self) -> int | None: ...

    def poll(self) -> int | None:
        """Its exit code, or None while it runs."""

    def send_signal(self, sig: int) -> None: ...

    def wait(self, timeout: float | None = None) -> int:
        """Wait for it to exit; raises `subprocess.TimeoutExpired` after `timeout` s."""

    def kill(self) -> None: ...

    def last_line(self) -> str:
        """The last non-empty line of its log (a crashed service's error)."""


class Spawner(Protocol):
    """Starts services somewhere; owns whatever it set up for that (none, or a Ray session)."""

    listen_host: str
    """The host a service on this backend listens on (Zenoh peer links)."""
    router_host: str
    """The host the launcher's embedded router listens on, reachable by every service."""

    def spawn(self, role: str, service_id: str, argv: list[str], log_path: Path) -> ServiceProcess:
        """Start `argv` as service `role/service_id`, its output appended to `log_path`."""

    def close(self) -> None:
        """Release what the backend holds (after every service stopped)."""


def last_line(log_path: Path) -> str:
    """The last non-empty line of a log file ("" when it cannot be read)."""
    try:
        lines = log_path.read_text(errors="replace").strip().splitlines()
    except OSError:
        return ""
    return lines[-1] if lines else ""


def start_process(
    argv: list[str], log_path: Path, env: dict[str, str] | None = None, cwd: str | None = None
) -> subprocess.Popen:
    """Start `argv` in a session of its own, output to `log_path`, SIGHUP when its parent dies."""
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with open(log_path, "ab") as log:
        return subprocess.Popen(
            argv,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            preexec_fn=die_with_parent,
            env=env,
            cwd=cwd,
        )


def die_with_parent() -> None:
    """In the child before exec: SIGHUP it when its parent dies, even by SIGKILL (Linux).

    Without it a killed launcher leaves its services training on as orphans. SIGHUP, not the
    launcher's own SIGTERM, so a service tells a dead launcher from an orderly stop and skips
    the waits and the final snapshot nobody needs then (`ServiceShell.orphaned`).
    """
    if sys.platform.startswith("linux"):
        import ctypes

        pr_set_pdeathsig = 1
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(pr_set_pdeathsig, signal.SIGHUP)


class LocalProcess:
    """A service that is a subprocess of the launcher."""

    node = "local"

    def __init__(self, proc: subprocess.Popen, log_path: Path) -> None:
        self.proc = proc
        self.pid: int | None = proc.pid
        self.log_path = log_path

    @property
    def returncode(self) -> int | None:
        return self.proc.returncode

    def poll(self) -> int | None:
        return self.proc.poll()

    def send_signal(self, sig: int) -> None:
        self.proc.send_signal(sig)

    def wait(self, timeout: float | None = None) -> int:
        return self.proc.wait(timeout=timeout)

    def kill(self) -> None:
        self.proc.kill()

    def last_line(self) -> str:
        return last_line(self.log_path)


class LocalSpawner:
    """The `local` backend: every service is a subprocess on this machine, on loopback."""

    listen_host = LOOPBACK
    router_host = LOOPBACK

    def spawn(self, role: str, service_id: str, argv: list[str], log_path: Path) -> LocalProcess:
        return LocalProcess(start_process(argv, log_path), log_path)

    def close(self) -> None:
        pass


def make_spawner(
    backend: str, cfg: RunConfig, run_dir: Path, num_actors: int, address: str
) -> Spawner:
    """The spawner of `launch --backend BACKEND` (`ray`: joins the cluster at `address`).

    Raises:
        BackendUnavailable: an unknown backend, Ray not installed, or the cluster cannot run it.
    """
    if backend == "local":
        return LocalSpawner()
    if backend != "ray":
        raise BackendUnavailable(f"--backend: must be one of {', '.join(BACKENDS)} (got {backend})")
    try:
        from services.runners.ray_backend import RaySpawner
    except ModuleNotFoundError as err:
        if (err.name or "").split(".")[0] != "ray":
            raise
        raise BackendUnavailable(
            "--backend ray needs Ray, which is not installed: pip install 'adfq-train[ray]'"
        ) from err
    return RaySpawner(cfg, run_dir, num_actors, address)


def router_hosts(backend: str, address: str = "auto") -> tuple[str, ...]:
    """Where services reach the router besides loopback (`--secure` names them in the router's
    certificate): under Ray, this head's address on the route to the cluster's `address`
    (`HOST:PORT`), and the address Ray itself picks for this node.

    Ray's own pick probes a public address and falls back to the host name's, which on a node
    without a route out (a private network, a namespace) is not the address the cluster uses.
    """
    if backend != "ray":
        return ()
    try:
        from ray.util import get_node_ip_address
    except ModuleNotFoundError:
        return ()  # `make_spawner` then says Ray is missing
    hosts = [route_source(address), get_node_ip_address()]
    return tuple(dict.fromkeys(host for host in hosts if host))


def route_source(address: str) -> str | None:
    """This machine's IPv4 address on the route to `address` (`HOST:PORT`; None for `auto`, a
    name that does not resolve, or no route). A UDP socket's connect sends nothing."""
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        return None
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            probe.connect((host, int(port)))
            return str(probe.getsockname()[0])
    except OSError:
        return None
