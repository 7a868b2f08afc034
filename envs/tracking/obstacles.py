"""Obstacle library and random map generator of thesis section 7.4.2 (Fig 7.3).

Each obstacle is a 20 m x 20 m stamp (50 x 50 cells at 0.4 m), a union of rectangles. The
training library has eight convex and concave shapes, the unseen library four others; both
are our own designs following the descriptions of Fig 7.3. A random map is a 181 x 181 grid
(72.4 m) with border walls and four distinct obstacles of one library at the quadrant
centres, each rotated by a random multiple of 18 degrees. Everything derives from a numpy
``Generator``, so a map is reproducible from its seed.

Our shapes cover 496 cells on average (240-601); the author's training library covers 1 108
(637-1 608). ``grow`` thickens every shape by a disk of that many cells: 4 gives 1 067
(640-1 324), the author's scale, for screening what larger obstacles change.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from envs.tracking.gridmap import RESOLUTION, GridMap

STAMP_CELLS = 50
"""Side of an obstacle stamp in cells (20 m at 0.4 m)."""

RANDOM_MAP_CELLS = 181
"""Side of a random obstacle map in cells (72.4 m)."""

QUADRANT_CENTRES = ((45, 45), (45, 135), (135, 45), (135, 135))
"""Cells where the four obstacles are centred."""

ROTATION_STEP_DEG = 18.0

MAX_GROW = 5
"""Largest ``grow`` in cells: every shape lies at least 5 cells inside its stamp, so it stays
whole."""

# Rectangles (row0, row1, col0, col1), half-open, in stamp cells; rows run along x, cols along y.
_TRAINING: dict[str, list[tuple[int, int, int, int]]] = {
    "rectangle": [(12, 38, 15, 35)],
    "u_shape": [(8, 14, 8, 42), (8, 42, 8, 14), (8, 42, 36, 42)],
    "offcentre_bar": [(30, 36, 5, 45)],
    "s_staircase": [(5, 18, 5, 18), (15, 30, 15, 30), (27, 42, 27, 42)],
    "l_shape": [(8, 42, 8, 16), (34, 42, 8, 42)],
    "inverted_t": [(8, 16, 5, 45), (8, 42, 21, 29)],
    "gamma": [(8, 42, 8, 16), (8, 16, 8, 40)],
    "z_shape": [(5, 13, 5, 30), (5, 45, 21, 29), (37, 45, 20, 45)],
}
_UNSEEN: dict[str, list[tuple[int, int, int, int]]] = {
    "i_beam": [(6, 12, 8, 42), (6, 44, 21, 29), (38, 44, 8, 42)],
    "descending_staircase": [(5, 45, 5, 13), (5, 37, 13, 21), (5, 29, 21, 29), (5, 21, 29, 37)],
    "notched_l_block": [(8, 42, 8, 24), (30, 42, 24, 42)],
    "diagonal_zigzag": [
        (5, 13, 5, 13),
        (11, 19, 11, 19),
        (17, 25, 5, 25),
        (23, 31, 17, 31),
        (29, 37, 25, 45),
        (35, 43, 37, 45),
    ],
}
# Cells cleared after the union: the notch cut into the L-block's long side.
_CARVED: dict[str, list[tuple[int, int, int, int]]] = {"notched_l_block": [(18, 26, 8, 16)]}


def _stamp(
    rects: list[tuple[int, int, int, int]], carve: list[tuple[int, int, int, int]]
) -> np.ndarray:
    grid = np.zeros((STAMP_CELLS, STAMP_CELLS), dtype=bool)
    for r0, r1, c0, c1 in rects:
        grid[r0:r1, c0:c1] = True
    for r0, r1, c0, c1 in carve:
        grid[r0:r1, c0:c1] = False
    return grid


def grow_stamp(stamp: np.ndarray, cells: int) -> np.ndarray:
    """Dilate a stamp by a disk of radius `cells` (``[S, S]`` bool in, same shape out)."""
    out = stamp.copy()
    s = stamp.shape[0]
    for di in range(-cells, cells + 1):
        for dj in range(-cells, cells + 1):
            if di * di + dj * dj > cells * cells:
                continue
            src = stamp[max(0, -di) : s - max(0, di), max(0, -dj) : s - max(0, dj)]
            out[max(0, di) : s - max(0, -di), max(0, dj) : s - max(0, -dj)] |= src
    return out


def library(name: str, grow: int = 0) -> dict[str, np.ndarray]:
    """The obstacle stamps of a library.

    Args:
        name: ``"train"`` (8 shapes) or ``"unseen"`` (4 shapes).
        grow: cells added around every shape (0 to ``MAX_GROW``).

    Returns:
        Shape name -> ``[50, 50]`` bool stamp.

    Raises:
        ValueError: for an unknown library name or a `grow` out of range.
    """
    if not 0 <= grow <= MAX_GROW:
        raise ValueError(f"obstacle_grow: must be in [0, {MAX_GROW}] cells (got {grow})")
    if name not in ("train", "unseen"):
        raise ValueError(f"library: must be 'train' or 'unseen' (got {name!r})")
    return dict(_built_library(name, grow))


@functools.lru_cache(maxsize=16)
def _built_library(name: str, grow: int) -> dict[str, np.ndarray]:
    """The stamps of a library, built once per (name, grow) and read-only: every reset of a
    random map draws from them, and growing them costs about a millisecond."""
    shapes = _TRAINING if name == "train" else _UNSEEN
    stamps = {k: _stamp(v, _CARVED.get(k, [])) for k, v in shapes.items()}
    built = {k: grow_stamp(v, grow) if grow else v for k, v in stamps.items()}
    for stamp in built.values():
        stamp.flags.writeable = False
    return built


def rotate_stamp(stamp: np.ndarray, angle_deg: float) -> np.ndarray:
    """Rotate a square stamp about its centre onto a canvas that holds every rotation.

    Nearest-neighbour inverse mapping, so the result is still a clean boolean grid.

    Args:
        stamp: ``[S, S]`` bool.
        angle_deg: counter-clockwise rotation in degrees.

    Returns:
        ``[C, C]`` bool, ``C = ceil(S * sqrt(2))`` rounded up to the parity of ``S`` so that
        both grids share their centre exactly (right angles then rotate without loss).
    """
    s = stamp.shape[0]
    c = int(math.ceil(s * math.sqrt(2.0)))
    c += (c - s) % 2
    centre_out = (c - 1) / 2.0
    centre_in = (s - 1) / 2.0
    ii, jj = np.meshgrid(np.arange(c) - centre_out, np.arange(c) - centre_out, indexing="ij")
    a = math.radians(angle_deg)
    ca, sa = math.cos(a), math.sin(a)
    src_i = np.rint(ca * ii + sa * jj + centre_in).astype(np.int64)
    src_j = np.rint(-sa * ii + ca * jj + centre_in).astype(np.int64)
    valid = (src_i >= 0) & (src_i < s) & (src_j >= 0) & (src_j < s)
    out = np.zeros((c, c), dtype=bool)
    out[valid] = stamp[src_i[valid], src_j[valid]]
    return out


def random_obstacle_map(
    rng: np.random.Generator, library_name: str = "train", grow: int = 0
) -> tuple[GridMap, list[tuple[str, float]]]:
    """Draw a 72.4 m map with four distinct obstacles at the quadrant centres.

    Args:
        rng: the source of randomness (the env's ``np_random``).
        library_name: ``"train"`` or ``"unseen"``.
        grow: cells added around every shape (:func:`library`); the draws do not depend on it.

    Returns:
        The map and, per quadrant, ``(shape name, rotation in degrees)``.

    Raises:
        ValueError: for an unknown library name or a `grow` out of range.
    """
    lib = library(library_name, grow)
    names = sorted(lib)
    chosen = rng.choice(len(names), size=4, replace=False)
    rotations = rng.integers(0, int(360 / ROTATION_STEP_DEG), size=4) * ROTATION_STEP_DEG
    occ = np.zeros((RANDOM_MAP_CELLS, RANDOM_MAP_CELLS), dtype=bool)
    layout = []
    for (ci, cj), k, rot in zip(QUADRANT_CENTRES, chosen, rotations, strict=True):
        name = names[int(k)]
        patch = rotate_stamp(lib[name], float(rot))
        h = patch.shape[0] // 2
        occ[ci - h : ci - h + patch.shape[0], cj - h : cj - h + patch.shape[1]] |= patch
        layout.append((name, float(rot)))
    return GridMap(occ, RESOLUTION), layout
