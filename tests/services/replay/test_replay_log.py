"""The replay's append log: records survive whole, a torn tail is skipped, segments rotate."""

from __future__ import annotations

import os

from services.replay.log import BATCH, SAMPLED, ReplayLog, read_segments, segment_numbers


def test_records_come_back_in_order_across_segments(tmp_path):
    log = ReplayLog(tmp_path, fsync_every_s=None)
    log.append(b"a" * 1000)
    first_new = log.rotate()
    log.append(b"b")
    log.append_sampled(123_456_789_012)
    log.append(b"")
    log.close()
    tagged = list(read_segments(tmp_path, 0))
    assert tagged == [
        (BATCH, b"a" * 1000),
        (BATCH, b"b"),
        (SAMPLED, (123_456_789_012).to_bytes(8, "little")),
        (BATCH, b""),
    ]
    assert list(read_segments(tmp_path, first_new)) == tagged[1:]


def test_a_torn_last_record_ends_its_segment_and_nothing_before_it_is_lost(tmp_path):
    log = ReplayLog(tmp_path, fsync_every_s=None)
    for i in range(5):
        log.append(bytes([i]) * 100)
    log.close()
    path = tmp_path / f"{segment_numbers(tmp_path)[0]:08d}.log"
    size = path.stat().st_size
    os.truncate(path, size - 3)
    assert [body for _, body in read_segments(tmp_path, 0)] == [bytes([i]) * 100 for i in range(4)]
    data = bytearray(path.read_bytes())
    data[10] ^= 0xFF  # corrupt the first record's body: its CRC fails, the segment ends there
    path.write_bytes(bytes(data))
    assert list(read_segments(tmp_path, 0)) == []


def test_a_reopened_log_starts_a_new_segment_and_drop_before_deletes_covered_ones(tmp_path):
    log = ReplayLog(tmp_path, fsync_every_s=None)
    log.append(b"old")
    log.close()
    again = ReplayLog(tmp_path, fsync_every_s=0.001)
    assert again.segment == 1
    again.append(b"new")
    again.rotate()
    assert again.drop_before(1) == 1
    again.close()
    assert segment_numbers(tmp_path) == [1, 2]
    assert list(read_segments(tmp_path, 0)) == [(BATCH, b"new")]
