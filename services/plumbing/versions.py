"""Weights versions: the learner's durable high-water mark, and the check that uses it.

The learner reserves versions in blocks (`VERSION_BLOCK`) in a fsynced file before it publishes
a version of a new block, so a learner restarted after `kill -9` continues above everything it
ever published, and every reader of the run folder knows the highest version that can be real.
`VersionCeiling` is that check for actors and the evaluator: a version above the reservation is
from no learner of this run (a forged or foreign message) and is refused.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

from services.plumbing.rundir import RunDir

__all__ = ["VERSION_BLOCK", "VersionCeiling", "reserve_versions"]

VERSION_BLOCK = 10_000
"""Versions reserved at a time in the high-water file."""


def reserve_versions(path: Path, above: int) -> int:
    """Record that versions up to ``above + VERSION_BLOCK`` may be published; returns it.

    Written atomically and fsynced before any version of the block goes out.
    """
    reserved = above + VERSION_BLOCK
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w") as f:
        json.dump({"reserved": reserved}, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return reserved


def reserved_versions(path: Path) -> int:
    """The last reservation (0 when there is none or the file is unreadable)."""
    try:
        return int(json.loads(path.read_text())["reserved"])
    except (OSError, ValueError, KeyError, TypeError):
        return 0


class VersionCeiling:
    """`allows(version)`: False for a version above what the run's learner ever reserved.

    The reservation is re-read only when a version exceeds the one last read, so the check costs
    nothing while versions stay inside a block: at once for a version of the next block (the
    learner may just have reserved it), at most every `refresh_s` for one further above (a flood of
    forged versions costs a file read per `refresh_s`, and delays no real one). A service that
    does not share the learner's run folder (a remote actor) has no file to read and allows
    every version: there the transport's access control (only the learner's identity may
    publish weights) is what keeps forged weights out.
    """

    def __init__(self, run_dir: Path, refresh_s: float = 0.5) -> None:
        self.path = RunDir(run_dir).high_water
        self.refresh_s = refresh_s
        self.ceiling = reserved_versions(self.path)
        self._read_at = time.monotonic()
        self.refused = 0

    def allows(self, version: int) -> bool:
        if version <= self.ceiling:
            return True
        now = time.monotonic()
        next_block = version <= self.ceiling + VERSION_BLOCK
        if next_block or now - self._read_at >= self.refresh_s or self.ceiling == 0:
            self.ceiling = reserved_versions(self.path)
            self._read_at = now
        if not self.path.exists() or version <= self.ceiling:
            return True
        self.refused += 1
        return False
