"""The symmetric spaces of thesis 3.4: S, X, A, B and the state assignment s_t = min(s, s̄).

A representative pose is a centroid z = [q_1 … q_{N_J}, φ, θ] (thesis 3.2). Its mirror z̄ swaps
the left and right limbs (``spec.mirror_joints``), negates the roll φ and keeps the pitch θ. The
state space S holds the centroids (clusters, then the key poses of M_F and M_B) and the action
space A the same poses as goals; X and B hold the mirrors of the poses that are not bilaterally
symmetric themselves (‖z̄ − z‖ ≥ ``symmetry_tol``), so the finalizing and the symmetric key poses
have no twin. The environment's action table is A followed by B.

``SymmetricSpaces.assign(u)`` finds the nearest centroid among Z ∪ Z̄; a nearest one in X means
the robot is in the mirror of a state of S, which the LS learner then treats as that state with
every action mirrored (thesis Algorithm 6, lines 7–16). The regions F (forward, θ ≥ 0), B
(backward) and "both" (finalizing) decide the prior-knowledge initial Q of section 3.6.2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from envs.standup.body.spec import N_JOINTS, mirror_joints
from envs.standup.poses import M_B, M_F, REPRESENTATIVE_POSES, STAND, KeyPose

FORWARD, BACKWARD, BOTH = "F", "B", "FB"
"""Region labels: forward (chest down), backward (back down), finalizing (in both)."""
FINALIZING = (M_F[-2].name, STAND.name)
"""The two key poses shared by M_F and M_B that end every stand-up (the thesis's 27 and 28)."""


def pose_vector(pose: KeyPose) -> np.ndarray:
    """The centroid z = [q, φ, θ] ``[N_JOINTS + 2]`` of a representative pose."""
    return np.concatenate([pose.q, [pose.roll, pose.pitch]])


def mirror_u(u: np.ndarray) -> np.ndarray:
    """The left/right mirror of pose vectors u = [q, φ, θ] ``[..., N_JOINTS + 2]``.

    Raises:
        ValueError: if the last axis is not ``N_JOINTS + 2`` long.
    """
    u = np.asarray(u, dtype=np.float64)
    if u.shape[-1] != N_JOINTS + 2:
        raise ValueError(f"u: last axis must be {N_JOINTS + 2} long (got shape {u.shape})")
    out = u.copy()
    out[..., :N_JOINTS] = mirror_joints(u[..., :N_JOINTS])
    out[..., N_JOINTS] = -u[..., N_JOINTS]
    return out


def mirror_pose(pose: KeyPose) -> KeyPose:
    """The mirrored representative pose, named with a trailing apostrophe."""
    return KeyPose(pose.name + "'", mirror_joints(pose.q), -pose.roll, pose.pitch)


def region_of(pose: KeyPose) -> str:
    """F, B or FB (finalizing) for a clustered or key pose.

    Key poses: the last two of M_F (shared by M_B) are finalizing, the rest of M_F is F and the
    poses only M_B uses are B. Clustered poses: their name's region (``clusters.fit_clusters``
    names them F… and B…), else the sign of their pitch.
    """
    if pose.name in FINALIZING:
        return BOTH
    if any(pose is k for k in M_F):
        return FORWARD
    if any(pose is k for k in M_B):
        return BACKWARD
    if pose.name[:1] in (FORWARD, BACKWARD):
        return pose.name[:1]
    return FORWARD if pose.pitch >= 0 else BACKWARD


def standup_state_poses(clustered: tuple[KeyPose, ...] = ()) -> tuple[KeyPose, ...]:
    """S (= A): the clustered poses (without their stand pose), then the M_F / M_B key poses."""
    return tuple(k for k in clustered if k is not STAND and k.name != STAND.name) + tuple(
        REPRESENTATIVE_POSES
    )


@dataclass(frozen=True)
class SymmetricSpaces:
    """S, X, A, B of thesis 3.4 over a table of representative poses.

    Attributes:
        poses: S = A, ``n_s`` poses.
        centroids: Z ``[n_s, N_JOINTS + 2]``.
        twin: ``[n_s]`` index in X of each state's mirror, −1 for self-symmetric states.
        mirrored: X = B, the mirrors of the non-symmetric poses, ``n_x`` of them.
        mirrored_centroids: Z̄ ``[n_x, N_JOINTS + 2]``.
        regions: ``[n_s]`` F / B / FB of each pose of S (the mirror shares its region).
    """

    poses: tuple[KeyPose, ...]
    centroids: np.ndarray
    twin: np.ndarray
    mirrored: tuple[KeyPose, ...]
    mirrored_centroids: np.ndarray
    regions: tuple[str, ...]

    @property
    def n_s(self) -> int:
        """|S| = |A|."""
        return len(self.poses)

    @property
    def n_x(self) -> int:
        """|X| = |B|."""
        return len(self.mirrored)

    @property
    def action_poses(self) -> tuple[KeyPose, ...]:
        """The env's action table A ∪ B: ``n_s + n_x`` poses."""
        return self.poses + self.mirrored

    @property
    def all_centroids(self) -> np.ndarray:
        """Z ∪ Z̄ ``[n_s + n_x, N_JOINTS + 2]``, S first."""
        return np.concatenate([self.centroids, self.mirrored_centroids])

    def mirror_state(self, index: int) -> int:
        """s̄ for an index of S ∪ X (S first): the twin's index; a symmetric state is its own."""
        if index < self.n_s:
            t = int(self.twin[index])
            return index if t < 0 else self.n_s + t
        return int(np.flatnonzero(self.twin == index - self.n_s)[0])

    def mirror_actions(self) -> np.ndarray:
        """ā for every action of A ∪ B ``[n_s + n_x]`` (a permutation and an involution)."""
        out = np.arange(self.n_s + self.n_x)
        for i, t in enumerate(self.twin):
            if t >= 0:
                out[i], out[self.n_s + t] = self.n_s + t, i
        return out

    def manual_successor(self, index: int) -> int:
        """The prior's next pose (an action of A ∪ B) for a state of S ∪ X.

        A key pose's successor is the next pose of its manual motion (M_F, or M_B for the poses
        only M_B uses; the stand pose's is itself). A clustered pose takes the successor of its
        nearest key pose of the same region; a state of X the mirror of its twin's.
        """
        if index >= self.n_s:
            return int(self.mirror_actions()[self.manual_successor(self.mirror_state(index))])
        names = [k.name for k in self.poses]
        pose = self.poses[index]
        if pose.name not in {k.name for k in M_B}:
            region = self.regions[index]
            keys = [
                i
                for i, k in enumerate(self.poses)
                if k.name in {m.name for m in M_B}
                and (self.regions[i] == region or (region == FORWARD and self.regions[i] == BOTH))
            ]
            dist = np.linalg.norm(self.centroids[keys] - self.centroids[index], axis=1)
            pose = self.poses[keys[int(np.argmin(dist))]]
        motion = M_F if any(pose.name == k.name for k in M_F) else M_B
        at = [k.name for k in motion].index(pose.name)
        return names.index(motion[min(at + 1, len(motion) - 1)].name)

    def action_region(self, action: int) -> str:
        """The region of an action of A ∪ B."""
        return self.regions[action if action < self.n_s else self.mirror_state(action)]

    def nearest(self, u: np.ndarray, within: int | None = None) -> int:
        """argmin_k ‖z_k − u‖₂ over the first ``within`` centroids of Z ∪ Z̄ (default all)."""
        table = self.all_centroids[: within or self.n_s + self.n_x]
        return int(np.argmin(np.linalg.norm(table - np.asarray(u, dtype=np.float64), axis=1)))

    def assign(self, u: np.ndarray) -> tuple[int, bool]:
        """s_t = min(s, s̄): the state of S and whether u was nearest to its mirror (in X)."""
        k = self.nearest(u)
        if k < self.n_s:
            return k, False
        return self.mirror_state(k), True


def build_spaces(
    poses: tuple[KeyPose, ...] | None = None, symmetry_tol: float = 0.05
) -> SymmetricSpaces:
    """S, X, A, B from a pose table (default: ``standup_state_poses()``, the key poses only).

    Args:
        poses: S = A; a pose whose mirror lies within ``symmetry_tol`` of it gets no twin.
        symmetry_tol: ‖z̄ − z‖₂ [rad] below which a pose counts as bilaterally symmetric.

    Raises:
        ValueError: on an empty table or duplicate pose names.
    """
    poses = tuple(poses) if poses is not None else standup_state_poses()
    if not poses:
        raise ValueError("poses: the state table is empty")
    names = [k.name for k in poses]
    if len(set(names)) != len(names):
        raise ValueError(
            f"poses: duplicate names {sorted({n for n in names if names.count(n) > 1})}"
        )
    z = np.stack([pose_vector(k) for k in poses])
    twin = np.full(len(poses), -1, dtype=np.int64)
    mirrored: list[KeyPose] = []
    for i, k in enumerate(poses):
        if np.linalg.norm(mirror_u(z[i]) - z[i]) >= symmetry_tol:
            twin[i] = len(mirrored)
            mirrored.append(mirror_pose(k))
    zbar = np.stack([pose_vector(k) for k in mirrored]) if mirrored else np.zeros((0, z.shape[1]))
    return SymmetricSpaces(
        poses=poses,
        centroids=z,
        twin=twin,
        mirrored=tuple(mirrored),
        mirrored_centroids=zbar,
        regions=tuple(region_of(k) for k in poses),
    )
