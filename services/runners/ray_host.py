"""The Ray actor that runs one service's process on its node (`launch --backend ray`).

Ray only places it and carries the launcher's small control calls (start, poll, signal, wait,
log tail); the service itself is the same `adfq-train <role>` process as in a local launch, a
child of this actor with the parent-death signal, so it stops when the actor dies. Its data
goes over Zenoh, never through Ray's object store.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import ray

from services.runners.spawn import last_line, start_process

NODE_IP = "{node_ip}"
"""A placeholder in a service's argv: this node's address (where its Zenoh peer listens)."""


class ServiceHost:
    """One service's process on this Ray node, started and watched for the launcher.

    Args:
        log_path: the service's log on this node.
        env: variables set for the service over this worker's environment (which holds the
            `CUDA_VISIBLE_DEVICES` Ray chose for a GPU placement).
        cwd: the launcher's working directory (relative run folders), if this node has it.
        files: text files the service reads (the run's config) written where a node lacks them.
    """

    def __init__(self, log_path: str, env: dict[str, str], cwd: str, files: dict[str, str]) -> None:
        self.log_path = Path(log_path)
        self.env = {**os.environ, **env}
        self.cwd = cwd if os.path.isdir(cwd) else None
        for path, text in files.items():
            target = Path(path)
            if not target.exists():
                target.parent.mkdir(parents=True, exist_ok=True)
                target.write_text(text)
        self.proc: subprocess.Popen | None = None

    def start(self, argv: list[str]) -> tuple[int, str]:
        """Start the service; returns its pid and this node's id."""
        ip = ray.util.get_node_ip_address()
        argv = [sys.executable, *(a.replace(NODE_IP, ip) for a in argv[1:])]
        self.proc = start_process(argv, self.log_path, env=self.env, cwd=self.cwd)
        return self.proc.pid, ray.get_runtime_context().get_node_id()

    def poll(self) -> int | None:
        return self.proc.poll() if self.proc else None

    def signal(self, sig: int) -> None:
        if self.proc and self.proc.poll() is None:
            self.proc.send_signal(sig)

    def wait(self, timeout: float) -> int | None:
        """Its exit code once it exits, or None if it still runs after `timeout` s."""
        if self.proc is None:
            return None
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            return None

    def last_line(self) -> str:
        return last_line(self.log_path)
