"""The learner's version reservations and the ceiling actors and the evaluator check against."""

from __future__ import annotations

from services.plumbing.rundir import RunDir
from services.plumbing.versions import VERSION_BLOCK, VersionCeiling, reserve_versions


def test_a_version_of_the_next_block_is_allowed_as_soon_as_the_learner_reserved_it(tmp_path):
    """A forged version just made the ceiling re-read the file; the learner then crosses into its
    next block: the first real version of that block is allowed at once, not after `refresh_s`."""
    high_water = RunDir(tmp_path).high_water
    reserve_versions(high_water, 0)
    ceiling = VersionCeiling(tmp_path, refresh_s=3600.0)
    assert ceiling.allows(VERSION_BLOCK)
    assert not ceiling.allows(10 * VERSION_BLOCK)  # forged: far above anything reserved
    reserve_versions(high_water, VERSION_BLOCK)
    assert ceiling.allows(VERSION_BLOCK + 3)
    assert ceiling.refused == 1


def test_versions_above_the_next_block_are_refused_and_counted_until_reserved(tmp_path):
    high_water = RunDir(tmp_path).high_water
    reserve_versions(high_water, 0)
    ceiling = VersionCeiling(tmp_path, refresh_s=0.0)
    far = 3 * VERSION_BLOCK
    assert [ceiling.allows(far) for _ in range(3)] == [False, False, False]
    assert ceiling.refused == 3
    reserve_versions(high_water, far)
    assert ceiling.allows(far) and ceiling.refused == 3


def test_a_folder_without_a_reservation_allows_every_version(tmp_path):
    """A remote actor has no learner file to read: the transport's access control guards it."""
    assert VersionCeiling(tmp_path).allows(10**9)
