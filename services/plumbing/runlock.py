"""Who may write a run folder: the launcher that holds its lock, and that launcher's services.

A launcher takes an exclusive `flock` on `<run>/run.lock` for its whole life (the kernel drops
it when the process dies, even by `kill -9`) and writes its pid and a generation number one
above the last. Its services get the generation in `ADFQ_RUN_GENERATION`; before every durable
write (checkpoint, snapshot) and once a second they compare it with the lock file's, and a
service of an older generation (an orphan still finishing after its launcher died, while a new
launcher resumed the run) refuses to write and stops. A second launcher on a folder whose lock
is held exits with the holder's pid. Services started by hand (no launcher) have no generation
and are not checked.
"""

from __future__ import annotations

import fcntl
import json
import os
from pathlib import Path

from services.plumbing.rundir import RunDir

__all__ = ["GENERATION_ENV", "RunFolderBusy", "RunLock", "Generation"]

GENERATION_ENV = "ADFQ_RUN_GENERATION"


class RunFolderBusy(RuntimeError):
    """Another live launcher holds the run folder."""


def _read(path: Path) -> dict:
    try:
        return json.loads(path.read_text() or "{}")
    except (OSError, ValueError):
        return {}


class RunLock:
    """The launcher's hold on a run folder (`acquire`, then keep the object alive).

    Raises:
        RunFolderBusy: from `acquire` when another process holds the lock.
    """

    def __init__(self, run_dir: Path) -> None:
        self.path = RunDir(run_dir).lock
        self.generation = 0
        self._fd: int | None = None

    def acquire(self) -> int:
        """Take the lock and the next generation number; returns that number."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o600)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError as err:
            os.close(fd)
            holder = _read(self.path).get("pid", "?")
            raise RunFolderBusy(
                f"{self.path.parent} is in use by launcher pid {holder} (stop it, or wait for it)"
            ) from err
        self.generation = int(_read(self.path).get("generation", 0)) + 1
        record = json.dumps({"pid": os.getpid(), "generation": self.generation}).encode()
        os.ftruncate(fd, 0)
        os.pwrite(fd, record, 0)
        os.fsync(fd)
        self._fd = fd
        return self.generation

    def release(self) -> None:
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None


class Generation:
    """A service's generation and the check that it still owns the run folder."""

    def __init__(self, run_dir: Path, own: int | None) -> None:
        self.path = RunDir(run_dir).lock
        self.own = own

    @classmethod
    def from_env(cls, run_dir: Path) -> Generation:
        value = os.environ.get(GENERATION_ENV)
        return cls(run_dir, int(value) if value else None)

    def current(self) -> int | None:
        """The generation in the lock file now (None: no lock file)."""
        value = _read(self.path).get("generation")
        return None if value is None else int(value)

    def superseded(self) -> bool:
        """Whether a newer launcher took the run folder over (never for unchecked services)."""
        if self.own is None:
            return False
        now = self.current()
        return now is not None and now != self.own
