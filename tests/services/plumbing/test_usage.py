"""A service's cost as its stats report it: CPU seconds and resident memory of the process."""

import time

from services.plumbing.usage import cpu_seconds, rss_bytes


def test_resident_memory_follows_what_the_process_touches():
    before = rss_bytes()
    block = bytearray(128 * 2**20)  # zero pages: resident only once written
    block[::4096] = b"\x01" * len(block[::4096])
    grown = rss_bytes() - before
    del block
    assert 120 * 2**20 <= grown <= 200 * 2**20, f"grew {grown / 2**20:.0f} MiB for 128 MiB"


def test_cpu_seconds_count_work_not_waiting():
    start = cpu_seconds()
    time.sleep(0.3)
    slept = cpu_seconds() - start
    start, deadline = cpu_seconds(), time.perf_counter() + 0.3
    while time.perf_counter() < deadline:
        pass
    busy = cpu_seconds() - start
    assert slept < 0.1 and busy > 0.1, (slept, busy)
