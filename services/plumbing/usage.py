"""What a service process costs the machine: its CPU seconds and resident memory.

Every service's stats carry both (`ServiceShell.publish_stats`), so `status`, the live table
and the recordings show, per role, the CPU and memory that `bench/` and the README quote.
"""

from __future__ import annotations

import os
import resource
import time

__all__ = ["cpu_seconds", "rss_bytes"]

_PAGE_BYTES = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096


def cpu_seconds() -> float:
    """User + system CPU seconds of this process so far, all its threads together."""
    return time.process_time()


def rss_bytes() -> int:
    """This process's resident memory now (``/proc/self/statm``); where there is no procfs,
    its peak (``getrusage``), the closest the platform reports."""
    try:
        with open("/proc/self/statm", "rb") as f:
            return int(f.read().split()[1]) * _PAGE_BYTES
    except (OSError, IndexError, ValueError):
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        return peak if os.uname().sysname == "Darwin" else peak * 1024
