"""The run folder's layout, in one place: every command and service finds its files here.

A run folder holds the resolved `config.toml` (written once, atomically, so every process
of the run and a resumed run read the same config), the learner's checkpoints, the replay's
snapshot and append log, the services' MCAP recordings and logs, TensorBoard event files,
the launcher's `launch.json` / `budget.json` / `run.lock`, the `--secure` secrets and the
outputs of `evaluate` and `plot`. Files that let someone join or take over the run (`launch.json`,
`run.lock`, `secrets/`) are owner-only.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from adfq.config import RunConfig, dump_toml

__all__ = ["ConfigMismatch", "RunDir", "SECRET_FILE_MODE", "SECRET_DIR_MODE"]

SECRET_FILE_MODE = 0o600
SECRET_DIR_MODE = 0o700


class ConfigMismatch(RuntimeError):
    """A different config is already saved in the run folder (and this is not a resume)."""


class RunDir:
    """Paths of one run folder and the one write every process agrees on (`config.toml`).

    Args:
        root: the run folder (created only by the writing methods and `ensure`).
    """

    CONFIG = "config.toml"
    LAUNCH = "launch.json"
    BUDGET = "budget.json"
    SUMMARY = "launch-summary.txt"
    LOCK = "run.lock"
    CHECKPOINT = "learner.safetensors"
    BEST = "best.safetensors"
    HIGH_WATER = "versions-reserved.json"
    SNAPSHOT = "replay.safetensors"

    def __init__(self, root: Path | str) -> None:
        self.root = Path(root)

    def __repr__(self) -> str:
        return f"RunDir({str(self.root)!r})"

    def __str__(self) -> str:
        return str(self.root)

    @property
    def name(self) -> str:
        return self.root.name

    # config ---------------------------------------------------------------------------
    @property
    def config(self) -> Path:
        return self.root / self.CONFIG

    def has_config(self) -> bool:
        return self.config.is_file()

    def write_config_once(self, cfg: RunConfig, *, resume: bool = False) -> bool:
        """Save `cfg` as `config.toml` unless the same config is there; returns whether it wrote.

        Atomic (temporary file in the folder, then rename), so a reader never sees half a
        file. A different saved config is replaced only when `resume` is set (a resume may
        change settings with `--set`).

        Raises:
            ConfigMismatch: a different config is saved and `resume` is not set.
        """
        text = dump_toml(cfg)
        if self.config.exists():
            if self.config.read_text() == text:
                return False
            if not resume:
                raise ConfigMismatch(
                    f"{self.config} holds a different config (resume the run, or use a new "
                    "--run-dir)"
                )
        self.ensure()
        write_atomic(self.config, text)
        return True

    # learner, evaluator ----------------------------------------------------------------
    @property
    def checkpoints(self) -> Path:
        return self.root / "checkpoints"

    @property
    def checkpoint(self) -> Path:
        """The learner's latest checkpoint."""
        return self.checkpoints / self.CHECKPOINT

    @property
    def best(self) -> Path:
        """The evaluator's best-scoring weights."""
        return self.checkpoints / self.BEST

    @property
    def high_water(self) -> Path:
        """The learner's reserved weights-version ceiling (`services.plumbing.versions`)."""
        return self.checkpoints / self.HIGH_WATER

    # replay ----------------------------------------------------------------------------
    @property
    def replay(self) -> Path:
        return self.root / "replay"

    @property
    def snapshot(self) -> Path:
        return self.replay / self.SNAPSHOT

    @property
    def replay_log(self) -> Path:
        """The replay's append log folder (batches since the last snapshot)."""
        return self.replay / "log"

    @property
    def replay_memmap(self) -> Path:
        """The memory-mapped replay buffer's files (`replay.storage = "memmap"`)."""
        return self.replay / "memmap"

    # recordings, logs, outputs ---------------------------------------------------------
    @property
    def recordings(self) -> Path:
        return self.root / "recordings"

    @property
    def tensorboard(self) -> Path:
        """TensorBoard event files (`services.watchers.tensorboard`)."""
        return self.root / "tensorboard"

    @property
    def logs(self) -> Path:
        return self.root / "logs"

    def service_log(self, role: str, service_id: str) -> Path:
        return self.logs / f"{role}-{service_id}.log"

    def evaluation(self, label: str, suffix: str = ".json") -> Path:
        """`evaluate`'s output for the `label` ("latest", "best") checkpoint."""
        return self.root / f"evaluation-{label}{suffix}"

    @property
    def plots(self) -> Path:
        return self.root / "plots"

    # launcher --------------------------------------------------------------------------
    @property
    def launch_state(self) -> Path:
        """`launch.json`: the router endpoint and the services' pids (owner-only)."""
        return self.root / self.LAUNCH

    @property
    def budget(self) -> Path:
        return self.root / self.BUDGET

    @property
    def summary(self) -> Path:
        return self.root / self.SUMMARY

    @property
    def lock(self) -> Path:
        return self.root / self.LOCK

    @property
    def secrets(self) -> Path:
        """The `--secure` CA, certificates and passwords (owner-only folder)."""
        return self.root / "secrets"

    def write_launch_state(self, text: str) -> None:
        """Replace `launch.json` atomically, owner-only."""
        self.ensure()
        write_atomic(self.launch_state, text, mode=SECRET_FILE_MODE)

    def write_budget(self, text: str) -> None:
        self.ensure()
        write_atomic(self.budget, text)

    def ensure(self) -> RunDir:
        """Create the run folder (and its parents) if missing."""
        self.root.mkdir(parents=True, exist_ok=True)
        return self

    def ensure_secrets(self) -> Path:
        """Create `secrets/` owner-only (0700) and return it."""
        self.ensure()
        self.secrets.mkdir(mode=SECRET_DIR_MODE, exist_ok=True)
        os.chmod(self.secrets, SECRET_DIR_MODE)
        return self.secrets


def write_atomic(path: Path, text: str, mode: int = 0o644) -> None:
    """Write `text` to `path` through a temporary file in the same folder and a rename."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, mode)
        with os.fdopen(fd, "w") as out:
            out.write(text)
            out.flush()
            os.fsync(out.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
