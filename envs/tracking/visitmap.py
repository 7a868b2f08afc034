"""Visit-frequency map and the five egocentric patches of the ATTN input (section 7.2).

Visit frequency (Eq 7.2): every step all cells decay ``lambda <- lambda * 0.7^(tau v / r)``
(v = mean belief speed, r = sensor range) and the cells swept by the sensor rays are set to 1.
The ATTN network sees five 25 x 25 patches at the map resolution (10 m each) in the agent
frame, stacked channels-first ``[5, 25, 25]``:

- ch 0: occupancy directly ahead, centre (5, 0) m; free -1, occupied or outside +1.
- ch 1: visit frequency on the left, centre (0, +10) m.
- ch 2: visit frequency on the right, centre (0, -10) m.

(``side_ahead`` moves the left/right centres forward: 5 m puts them at forward [0, 10] m,
beside the occupancy patch, where the author's ``map_utils`` samples them.)
- ch 3: visit frequency further ahead, centre (15, 0) m.
- ch 4: visit frequency behind, centre (-5, 0) m.

Centres are agent-frame (forward, left). Visit channels hold lambda - 1 on free cells and +1
on occupied or outside cells.

Element ``[c, i, j]`` samples the agent-frame point ``centre_c + ((i - 12) res, (j - 12) res)``:
``i`` runs forward along the heading, ``j`` to the agent's left. All sampling is one
vectorised lookup of 3125 points.
"""

from __future__ import annotations

import math

import numpy as np

from envs.tracking.agent import TAU
from envs.tracking.gridmap import GridMap
from envs.tracking.sensor import SENSOR_RANGE

PATCH_CELLS = 25
NUM_PATCHES = 5
PATCH_CENTRES = np.array([(5.0, 0.0), (0.0, 10.0), (0.0, -10.0), (15.0, 0.0), (-5.0, 0.0)])
"""Agent-frame centres (forward, left) in metres of the five patches."""


def patch_centres(side_ahead: float = 0.0) -> np.ndarray:
    """``PATCH_CENTRES`` with the left/right patches centred ``side_ahead`` metres forward."""
    centres = PATCH_CENTRES.copy()
    centres[1:3, 0] = side_ahead
    return centres


DECAY_BASE = 0.7


class VisitMap:
    """Visit-frequency values over a map and the egocentric patch sampler.

    Args:
        gridmap: the map (shape, resolution, occupancy).
        centres: [5, 2] agent-frame patch centres (default ``PATCH_CENTRES``).
    """

    def __init__(self, gridmap: GridMap, centres: np.ndarray = PATCH_CENTRES) -> None:
        if centres.shape != (NUM_PATCHES, 2):
            raise ValueError(f"centres: expected shape [5, 2], got {centres.shape}")
        self.map = gridmap
        self.centres = centres
        self.values = np.zeros(gridmap.shape, dtype=np.float64)
        self._flat = self.values.ravel()
        self._occ_flat = gridmap.occupied.ravel()
        res = gridmap.resolution
        k = (np.arange(PATCH_CELLS) - PATCH_CELLS // 2) * res
        fi, lj = np.meshgrid(k, k, indexing="ij")
        # [5, 25, 25] agent-frame sample coordinates, flattened for one lookup.
        self._fwd = (centres[:, 0, None, None] + fi[None]).ravel()
        self._left = (centres[:, 1, None, None] + lj[None]).ravel()
        self._is_occ_channel = np.zeros((NUM_PATCHES, PATCH_CELLS * PATCH_CELLS), dtype=bool)
        self._is_occ_channel[0] = True
        self._is_occ_channel = self._is_occ_channel.ravel()

    def reset(self) -> None:
        """Forget every visit (all cells 0)."""
        self.values.fill(0.0)

    def decay(self, mean_speed: float, tau: float = TAU) -> None:
        """Decay every cell by ``0.7^(tau * mean_speed / r_sensor)``."""
        if mean_speed > 0:
            self.values *= DECAY_BASE ** (tau * mean_speed / SENSOR_RANGE)

    def refresh(self, scanned: np.ndarray) -> None:
        """Set the scanned cells (flat indices) to 1."""
        self._flat[scanned] = 1.0

    def patches(self, pose: np.ndarray) -> np.ndarray:
        """The five egocentric patches at ``pose``.

        Args:
            pose: ``[3]`` agent pose (x, y, theta).

        Returns:
            ``[5, 25, 25]`` float32 in [-1, 1].
        """
        c, s = math.cos(pose[2]), math.sin(pose[2])
        wx = pose[0] + c * self._fwd - s * self._left
        wy = pose[1] + s * self._fwd + c * self._left
        flat = self.map.flat_index(wx, wy)  # outside samples land on the occupied border
        blocked = self._occ_flat[flat]
        free_val = np.where(self._is_occ_channel, -1.0, self._flat[flat] - 1.0)
        out = np.where(blocked, 1.0, free_val)
        return out.astype(np.float32).reshape(NUM_PATCHES, PATCH_CELLS, PATCH_CELLS)
