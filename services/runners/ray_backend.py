"""`launch --backend ray`: Ray places the services, Zenoh still carries all their data.

The launcher (and with it the run's Zenoh router) runs on the Ray head and keeps all of its
supervision; only where a service runs changes. Each service gets a small Ray actor
(`services.runners.ray_host.ServiceHost`) placed by resources (`placement`): replay, learner
and evaluator on the node that holds the run folder (custom resource `adfq_storage`; the
learner also takes a GPU when `learner.device` is cuda), actors spread over the nodes that
offer `adfq_actor` slots. Services listen on their node's address and join the router at the
head's address. No transition or weight goes through Ray's object store.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path
from typing import Any

import ray
from ray.exceptions import GetTimeoutError, RayActorError

from adfq.config import RunConfig
from services.plumbing.rundir import RunDir
from services.runners.ray_host import NODE_IP, ServiceHost
from services.runners.spawn import BackendUnavailable

STORAGE = "adfq_storage"
"""Custom resource of the node that holds the run folder (replay, learner, evaluator)."""
ACTOR_SLOT = "adfq_actor"
"""Custom resource: one slot per actor process a node offers."""
STORAGE_SHARE = 0.01
"""What one storage service takes of `adfq_storage`, so all three fit on a node with 1."""
PLACEMENT_TIMEOUT_S = 120.0
"""How long a service may wait for a node (then it counts as a failed start)."""
CALL_TIMEOUT_S = 10.0
"""Longest wait on one control call to a host."""
POLL_EVERY_S = 0.2
"""A process's state is asked for at most this often (the launcher polls many times a tick)."""
LOST = -9
"""The exit code given to a service whose host or node is gone."""


class RayUnavailable(BackendUnavailable):
    """The Ray backend cannot run this launch (no cluster, or it lacks the resources)."""


def placement(role: str, cfg: RunConfig) -> dict[str, Any]:
    """Ray actor options that place one service: its resources and scheduling strategy."""
    if role == "actor":
        return {"num_cpus": 0, "resources": {ACTOR_SLOT: 1}, "scheduling_strategy": "SPREAD"}
    options: dict[str, Any] = {"num_cpus": 0, "resources": {STORAGE: STORAGE_SHARE}}
    if role == "learner" and cfg.learner.device.startswith("cuda"):
        options["num_gpus"] = 1
    return options


def missing_resources(offered: dict[str, float], cfg: RunConfig, num_actors: int) -> list[str]:
    """What the cluster's resources (`ray.cluster_resources()`) lack for this run, in words."""
    found = []
    if offered.get(STORAGE, 0) <= 0:
        found.append(f"no node offers {STORAGE} (start the run folder's node with --resources)")
    if offered.get(ACTOR_SLOT, 0) < num_actors:
        found.append(
            f"{num_actors} actors need {num_actors} {ACTOR_SLOT} slots; the cluster offers "
            f"{offered.get(ACTOR_SLOT, 0):g}"
        )
    if cfg.learner.device.startswith("cuda") and offered.get("GPU", 0) < 1:
        found.append("learner.device is cuda but the cluster offers no GPU")
    return found


class RayProcess:
    """A service process on a Ray node, seen through its host actor."""

    def __init__(self, host: Any, started: Any) -> None:
        self.host = host
        self._started = started
        self._pid: int | None = None
        self._node = ""
        self._code: int | None = None
        self._polled = 0.0
        self._error = ""

    def _resolve(self) -> None:
        """Wait for the host to be placed and the service started (once)."""
        if self._started is None:
            return
        started, self._started = self._started, None
        try:
            self._pid, self._node = ray.get(started, timeout=PLACEMENT_TIMEOUT_S)
        except GetTimeoutError:
            self._code = LOST
            self._error = f"no Ray node could take it within {PLACEMENT_TIMEOUT_S:.0f} s"
        except RayActorError as err:
            self._code, self._error = LOST, f"its Ray host died: {err}"

    @property
    def pid(self) -> int | None:
        self._resolve()
        return self._pid

    @property
    def node(self) -> str:
        self._resolve()
        return self._node

    @property
    def returncode(self) -> int | None:
        return self._code

    def _call(self, method: str, *args: Any, timeout: float = CALL_TIMEOUT_S) -> Any:
        return ray.get(getattr(self.host, method).remote(*args), timeout=timeout)

    def poll(self) -> int | None:
        self._resolve()
        if self._code is not None or time.monotonic() - self._polled < POLL_EVERY_S:
            return self._code
        self._polled = time.monotonic()
        try:
            self._code = self._call("poll")
        except RayActorError:
            self._code = LOST
        except GetTimeoutError:
            pass
        return self._code

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            try:
                self._call("signal", int(sig))
            except (RayActorError, GetTimeoutError):
                pass

    def wait(self, timeout: float | None = None) -> int:
        self._resolve()
        limit = 3600.0 if timeout is None else timeout
        deadline = time.monotonic() + limit
        while self._code is None:
            left = deadline - time.monotonic()
            if left <= 0:
                raise subprocess.TimeoutExpired(f"service pid {self._pid}", limit)
            step = min(left, 5.0)
            try:
                self._code = self._call("wait", step, timeout=step + CALL_TIMEOUT_S)
            except RayActorError:
                self._code = LOST
            except GetTimeoutError:
                pass
        return self._code

    def kill(self) -> None:
        """SIGKILL the service, then end its host."""
        self.send_signal(signal.SIGKILL)
        ray.kill(self.host, no_restart=True)

    def last_line(self) -> str:
        if self._error:
            return self._error
        try:
            return str(self._call("last_line"))
        except (RayActorError, GetTimeoutError):
            return "its Ray host is gone"


class RaySpawner:
    """Starts each service through a Ray actor placed by `placement`.

    Args:
        cfg: the run config (placement, and the config text a node without the folder gets).
        run_dir: the run folder on the storage node, absolute (every node uses the same path).
        num_actors: actor processes the run starts (checked against the slots offered).
        address: the cluster (`auto`, or the head's `HOST:PORT`).

    Raises:
        RayUnavailable: no cluster there, the launcher is not on its head, or it lacks a
            resource the run needs.
    """

    def __init__(self, cfg: RunConfig, run_dir: Path, num_actors: int, address: str) -> None:
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        try:
            ray.init(
                address=address,
                namespace="adfq",
                include_dashboard=False,
                log_to_driver=False,
                configure_logging=False,
            )
        except (ConnectionError, RuntimeError, ValueError) as err:
            raise RayUnavailable(f"no Ray cluster at {address}: {err}") from err
        here = ray.get_runtime_context().get_node_id()
        head = [n for n in ray.nodes() if n["Alive"] and "node:__internal_head__" in n["Resources"]]
        if head and head[0]["NodeID"] != here:
            ray.shutdown()
            raise RayUnavailable(
                "run `launch --backend ray` on the Ray head (the router runs there)"
            )
        found = missing_resources(ray.cluster_resources(), cfg, num_actors)
        if found:
            ray.shutdown()
            raise RayUnavailable("; ".join(found))
        self.cfg = cfg
        self.router_host = ray.util.get_node_ip_address()
        self.listen_host = NODE_IP
        self.config_path = RunDir(run_dir).config
        self.env = {k: v for k, v in os.environ.items() if k.startswith("ADFQ_")}
        self.env.setdefault("OMP_NUM_THREADS", os.environ.get("OMP_NUM_THREADS", "1"))
        self.hosts: dict[str, Any] = {}
        self.host_class = ray.remote(ServiceHost)

    def spawn(self, role: str, service_id: str, argv: list[str], log_path: Path) -> RayProcess:
        """A new host for this start (the last one, whose process exited, is ended)."""
        name = f"{role}/{service_id}"
        if name in self.hosts:
            ray.kill(self.hosts.pop(name), no_restart=True)
        files = {str(self.config_path): self.config_path.read_text()}
        host = self.host_class.options(max_restarts=0, **placement(role, self.cfg)).remote(
            str(log_path), self.env, os.getcwd(), files
        )
        self.hosts[name] = host
        return RayProcess(host, host.start.remote(argv))

    def close(self) -> None:
        for host in self.hosts.values():
            ray.kill(host, no_restart=True)
        self.hosts.clear()
        ray.shutdown()
