"""Obstacle library and random map generator (Fig 7.3)."""

from __future__ import annotations

import numpy as np
import pytest

from envs.tracking.obstacles import library, random_obstacle_map, rotate_stamp


def test_libraries_are_distinct_20m_stamps():
    train, unseen = library("train"), library("unseen")
    assert len(train) == 8 and len(unseen) == 4
    stamps = list(train.values()) + list(unseen.values())
    for s in stamps:
        assert s.shape == (50, 50) and 100 < s.sum() < 2500
    flat = {s.tobytes() for s in stamps}
    assert len(flat) == 12
    with pytest.raises(ValueError, match="library"):
        library("nope")


def test_rotation():
    s = library("train")["l_shape"]
    r0 = rotate_stamp(s, 0.0)
    r90 = rotate_stamp(s, 90.0)
    assert r0.shape == (72, 72) and r0.sum() == s.sum()
    assert np.array_equal(np.rot90(r0), r90)
    r18 = rotate_stamp(s, 18.0)
    assert abs(int(r18.sum()) - int(s.sum())) < 0.1 * s.sum()


def test_random_map_reproducible_and_distinct():
    gm1, lay1 = random_obstacle_map(np.random.default_rng(3), "train")
    gm2, lay2 = random_obstacle_map(np.random.default_rng(3), "train")
    gm3, _ = random_obstacle_map(np.random.default_rng(4), "train")
    assert gm1.shape == (181, 181)
    assert lay1 == lay2 and np.array_equal(gm1.occupied, gm2.occupied)
    assert not np.array_equal(gm1.occupied, gm3.occupied)
    names = [n for n, _ in lay1]
    assert len(set(names)) == 4 and set(names) <= set(library("train"))
    assert all(rot % 18.0 == 0 for _, rot in lay1)
    _, lay_u = random_obstacle_map(np.random.default_rng(3), "unseen")
    assert {n for n, _ in lay_u} == set(library("unseen"))
    # Each quadrant centre region holds an obstacle, the corridors between them are free.
    assert gm1.occupied[30:61, 30:61].any() and not gm1.occupied[85:96, 1:-1].any()


def test_grown_obstacles_reach_the_authors_area_and_keep_the_draws():
    """grow=4 thickens every shape to the author's mean area (1 108 cells) on the same layout."""
    from envs.tracking.obstacles import grow_stamp

    plain, grown = library("train"), library("train", grow=4)
    assert 1000 < np.mean([s.sum() for s in grown.values()]) < 1150
    assert np.mean([s.sum() for s in plain.values()]) < 500
    for name, stamp in plain.items():
        assert (grown[name] >= stamp).all() and not grown[name][0].any()
    dot = np.zeros((50, 50), dtype=bool)
    dot[25, 25] = True
    disk = grow_stamp(dot, 2)
    assert disk.sum() == 13 and disk[23, 25] and disk[25, 27] and not disk[23, 23]
    gm, lay = random_obstacle_map(np.random.default_rng(3), "unseen")
    gm4, lay4 = random_obstacle_map(np.random.default_rng(3), "unseen", grow=4)
    assert lay4 == lay and gm4.occupied.sum() > 1.5 * gm.occupied.sum()
    assert (gm4.occupied >= gm.occupied).all()
    with pytest.raises(ValueError, match="obstacle_grow"):
        library("train", grow=6)


def test_the_env_grows_its_obstacles_and_names_a_bad_value():
    import gymnasium as gym

    import envs  # noqa: F401

    plain = gym.make("envs:adfq/ATTN-v0").unwrapped
    grown = gym.make("envs:adfq/ATTN-v0", obstacle_grow=4).unwrapped
    plain.reset(seed=5)
    grown.reset(seed=5)
    assert plain.map_layout == grown.map_layout
    assert grown.map.occupied.sum() > plain.map.occupied.sum()
    with pytest.raises(ValueError, match="obstacle_grow"):
        gym.make("envs:adfq/ATTN-v0", obstacle_grow=2.5)
