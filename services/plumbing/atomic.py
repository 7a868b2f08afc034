"""Durable files for checkpoints and snapshots: write whole or not at all, keep the previous one.

``write_durably`` writes to a temporary file in the same folder, fsyncs it, moves the current
file aside as ``<stem>.prev<suffix>`` and renames the new one into place (then fsyncs the
folder), so a crash at any moment leaves a complete latest file, a complete previous one, or
both. ``load_latest`` reads the latest and falls back to the previous one when the latest does
not load (a torn write from a crash outside our control, a disk error), saying so.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

__all__ = ["load_latest", "previous_path", "write_durably"]

T = TypeVar("T")


def previous_path(path: Path) -> Path:
    """Where the file before ``path``'s latest version is kept: ``<stem>.prev<suffix>``."""
    return path.with_name(f"{path.stem}.prev{path.suffix}")


def _fsync(path: Path, directory: bool = False) -> None:
    fd = os.open(path, os.O_RDONLY | (os.O_DIRECTORY if directory else 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_durably(path: Path, write: Callable[[Path], None]) -> Path:
    """Write ``path`` through ``write(tmp_path)``, keeping the file it replaces as previous.

    Args:
        path: the final file.
        write: writes the whole content to the temporary path it is given.

    Returns:
        ``path``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    write(tmp)
    _fsync(tmp)
    if path.exists():
        os.replace(path, previous_path(path))
    os.replace(tmp, path)
    _fsync(path.parent, directory=True)
    return path


def load_latest(path: Path, load: Callable[[Path], T], log: logging.Logger) -> tuple[T, Path]:
    """``load(path)``, or ``load`` of the previous file when the latest does not load.

    Returns:
        (what ``load`` returned, the path it was loaded from).

    Raises:
        FileNotFoundError: neither file exists.
        Exception: whatever ``load`` raised for the latest file when there is no previous
            one, or for the previous one too.
    """
    path = Path(path)
    previous = previous_path(path)
    if not path.exists():
        if not previous.exists():
            raise FileNotFoundError(path)
        log.warning("%s is missing; loading the previous %s", path, previous)
        return load(previous), previous
    try:
        return load(path), path
    except Exception as err:  # any unreadable content: truncated safetensors, bad JSON
        if not previous.exists():
            raise
        log.warning("%s does not load (%s); loading the previous %s", path, err, previous)
        return load(previous), previous
