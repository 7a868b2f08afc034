"""Visit-frequency map and egocentric patches on a hand-built map."""

from __future__ import annotations

import math

import numpy as np
import pytest

from envs.tracking.gridmap import GridMap
from envs.tracking.visitmap import PATCH_CENTRES, VisitMap, patch_centres


def _map():
    occ = np.zeros((150, 150), dtype=bool)
    occ[80:82, 60:90] = True  # a wall at x in [32.0, 32.8) m, y in [24, 36) m
    return GridMap(occ)


def test_occupancy_patch_ahead_is_known():
    vm = VisitMap(_map())
    # Facing +x from (30.0, 30.2), ahead sample [i, j] sits at the cell centre
    # (30.2 + 0.4 i, 30.2 + 0.4 (j - 12)): the wall's cells 80 and 81 are rows i = 5 and 6.
    p = vm.patches(np.array([30.0, 30.2, 0.0]))
    assert p.shape == (5, 25, 25) and p.dtype == np.float32
    expected = -np.ones((25, 25), dtype=np.float32)
    expected[5:7, :] = 1.0
    assert np.array_equal(p[0], expected)


def test_side_patches_are_mirror_images():
    vm = VisitMap(_map())
    # Facing +y from (22.2, 30.2), the right patch's column j sits at x = 32.2 + 0.4 (12 - j):
    # the wall is columns 11 and 12 on every row.
    right = vm.patches(np.array([22.2, 30.2, math.pi / 2]))[2]
    expected = -np.ones((25, 25), dtype=np.float32)
    expected[:, 11:13] = 1.0
    assert np.array_equal(right, expected)
    left = vm.patches(np.array([22.2, 30.2, -math.pi / 2]))[1]  # facing -y: same side
    assert np.array_equal(right, left[::-1, ::-1])


def test_outside_is_occupied_and_visits_show():
    gm = _map()
    vm = VisitMap(gm)
    ahead = vm.patches(np.array([2.0, 30.2, math.pi]))[0]  # facing the border from 2 m
    assert (ahead[4:] == 1.0).all() and (ahead[:4] == -1.0).all()
    vm.refresh(np.array([40 * gm.shape[1] + 75]))  # cell (40, 75), centre (16.2, 30.2)
    behind = vm.patches(np.array([21.2, 30.2, 0.0]))[4]  # its centre sample is that cell
    assert behind[12, 12] == 0.0 and (behind == 0.0).sum() == 1
    assert (behind[behind != 0.0] == -1.0).all()
    vm.decay(mean_speed=10.0, tau=1.0)
    assert vm.values[40, 75] == np.float64(0.7)
    vm.reset()
    assert not vm.values.any()


def test_side_patches_ahead_move_forward_by_side_ahead():
    """``patch_centres(5)``: left/right patches at forward [0, 10] m, as the author samples."""
    gm = _map()
    assert np.array_equal(patch_centres(0.0), PATCH_CENTRES)
    centres = patch_centres(5.0)
    assert centres[1].tolist() == [5.0, 10.0] and centres[2].tolist() == [5.0, -10.0]
    assert np.array_equal(centres[[0, 3, 4]], PATCH_CENTRES[[0, 3, 4]])
    # The side patches 5 m ahead sample exactly the points the default ones sample from a pose
    # 5 m further along the heading (facing +y beside the wall, which both must see).
    pose = np.array([22.2, 20.2, math.pi / 2])
    moved = pose + np.array([0.0, 5.0, 0.0])
    ahead = VisitMap(gm, centres).patches(pose)[1:3]
    assert np.array_equal(ahead, VisitMap(gm).patches(moved)[1:3])
    assert (ahead[1] == 1.0).any() and not np.array_equal(ahead, VisitMap(gm).patches(pose)[1:3])
    with pytest.raises(ValueError, match="centres"):
        VisitMap(gm, centres[:3])
