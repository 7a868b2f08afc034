"""Fitting the representative poses (thesis 3.2, 3.6.2): random-motion data, static fix-up.

``collect_random_motion`` collects pose data u = [q, φ, θ] as section 3.6.2 describes: from
seeded falls, moves of one randomly chosen limb (left arm, right arm, left leg, right leg) in a
random direction, within the joint limits and rejected when the goal pose self-collides; a share
of the moves follows the manual motion instead (``follow_probability``), so the data also cover
the poses of standing up (pure limb motions from lying poses rarely leave the floor).

``fix_up`` is the thesis's fit-time repair: "some centroids cannot describe static poses or
cause self collisions, so it is necessary to modify values of such centroids to values of their
closest static poses". A centroid is static when the robot, placed at its joint angles and
attitude and held there, stays within ``tol`` of it; otherwise (or when it self-collides) it is
replaced by the nearest collected pose of its region that passes both tests. Every collected
pose was observed after a settle, so candidates are static poses the robot actually reached.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from envs.standup.body.robot import Sim
from envs.standup.body.spec import JOINT_NAMES, JOINTS, LOWER, N_JOINTS, UPPER
from envs.standup.env import StandupConfig, StandupPoseEnv
from envs.standup.poses import STAND, KeyPose

LIMBS: dict[str, np.ndarray] = {
    limb: np.array([i for i, n in enumerate(JOINT_NAMES) if n.startswith(prefix) and part(n)])
    for limb, prefix, part in (
        ("left arm", "l_", lambda n: "shoulder" in n or "elbow" in n),
        ("right arm", "r_", lambda n: "shoulder" in n or "elbow" in n),
        ("left leg", "l_", lambda n: not ("shoulder" in n or "elbow" in n)),
        ("right leg", "r_", lambda n: not ("shoulder" in n or "elbow" in n)),
    )
}
"""Joint indices of each limb (3 per arm, 6 per leg)."""


def attitude_quaternion(roll: float, pitch: float) -> tuple[float, float, float, float]:
    """Torso orientation (x, y, z, w) with IMU roll φ and pitch θ (``attitude_from_quaternion``'s
    inverse at zero yaw): the rotation R_x(φ) R_y(θ)."""
    sx, cx = math.sin(roll / 2), math.cos(roll / 2)
    sy, cy = math.sin(pitch / 2), math.cos(pitch / 2)
    return (sx * cy, cx * sy, sx * sy, cx * cy)


class PoseChecker:
    """Self-collision and static-pose tests on one headless ``Sim``.

    Link pairs that touch in the zero pose, and links at most two joints apart (the hip and
    ankle assemblies, whose roll and pitch axes coincide on the real robot), never count as a
    self-collision.

    Args:
        dt: physics step of the static test [s].
        settle_time: how long a placed pose is held before it is compared [s].
        tol: ‖u_settled − z‖₂ [rad] within which a pose counts as static.
        margin: penetration depth [m] that counts as a self-collision.
    """

    def __init__(
        self,
        dt: float = 1.0 / 120.0,
        settle_time: float = 1.0,
        tol: float = 0.35,
        margin: float = 0.003,
    ) -> None:
        self.sim = Sim(dt=dt)
        self.settle_steps = round(settle_time / dt)
        self.tol, self.margin = tol, margin
        ids = [-1, *self.sim.joint_ids]
        self.pairs = [(a, b) for i, a in enumerate(ids) for b in ids[i + 1 :]]
        self.sim.set_pose(np.zeros(N_JOINTS), base_pos=(0.0, 0.0, 2.0))
        structural = {pair for pair in self.pairs if self._touching(*pair, margin=0.0)}
        parent_of = {j.child: j.parent for j in JOINTS}
        index = {name: self.sim.link_ids[name] for name in self.sim.link_ids}
        neighbours = set()
        for child, parent in parent_of.items():
            neighbours.add(tuple(sorted((index[child], index[parent]))))
            if parent in parent_of:
                neighbours.add(tuple(sorted((index[child], index[parent_of[parent]]))))
        self.pairs = [p for p in self.pairs if p not in structural and p not in neighbours]

    def close(self) -> None:
        """Release the pybullet client."""
        self.sim.close()

    def _touching(self, a: int, b: int, margin: float) -> bool:
        points = self.sim.p.getClosestPoints(
            self.sim.robot, self.sim.robot, 0.0, linkIndexA=a, linkIndexB=b
        )
        return any(pt[8] < -margin for pt in points)

    def self_collides(self, q: np.ndarray) -> bool:
        """Whether joint angles ``q`` ``[N_JOINTS]`` make two non-neighbouring links overlap."""
        self.sim.set_pose(np.asarray(q, dtype=np.float64), base_pos=(0.0, 0.0, 2.0))
        return any(self._touching(a, b, self.margin) for a, b in self.pairs)

    def settle(self, z: np.ndarray) -> np.ndarray:
        """Place the robot on the floor at centroid z = [q, φ, θ], hold q; the settled u."""
        sim, q = self.sim, np.clip(z[:N_JOINTS], LOWER, UPPER)
        quat = attitude_quaternion(float(z[N_JOINTS]), float(z[N_JOINTS + 1]))
        sim.reset()
        sim.set_pose(q, base_pos=(0.0, 0.0, 1.0), base_orn=quat)
        lowest = min(
            sim.p.getAABB(sim.robot, i)[0][2] for i in [-1, *range(sim.p.getNumJoints(sim.robot))]
        )
        sim.set_pose(q, base_pos=(0.0, 0.0, 1.0 - lowest + 0.002), base_orn=quat)
        sim.step(self.settle_steps)
        return np.concatenate([sim.joint_angles(), sim.attitude()])

    def is_static(self, z: np.ndarray) -> bool:
        """Whether the robot placed at z stays within ``tol`` of it."""
        return float(np.linalg.norm(self.settle(z) - z)) < self.tol


@dataclass(frozen=True)
class FixUp:
    """What ``fix_up`` did to one centroid."""

    name: str
    static: bool
    self_collides: bool
    moved_by: float
    """‖z_new − z‖₂ [rad]; 0 when the centroid was kept."""


def fix_up(
    poses: tuple[KeyPose, ...],
    data: np.ndarray,
    checker: PoseChecker,
    max_tries: int = 8,
) -> tuple[tuple[KeyPose, ...], list[FixUp]]:
    """Move every clustered centroid that is not static or self-collides to the closest static
    pose among the collected data of its region (pitch ≥ 0 for F…, < 0 for B…).

    Args:
        poses: fitted poses (``clusters.fit_clusters``); the stand pose is kept as it is.
        data: the collected u ``[n, N_JOINTS + 2]`` the clusters were fitted to.
        checker: the collision and static tests.
        max_tries: nearest candidates tested before the nearest collision-free one is taken.

    Returns:
        the repaired poses (same names and order) and one ``FixUp`` per clustered pose.
    """
    data = np.asarray(data, dtype=np.float64)
    out: list[KeyPose] = []
    report: list[FixUp] = []
    for pose in poses:
        if pose is STAND or pose.name == STAND.name:
            out.append(pose)
            continue
        z = np.concatenate([pose.q, [pose.roll, pose.pitch]])
        collides = checker.self_collides(pose.q)
        static = checker.is_static(z)
        if static and not collides:
            out.append(pose)
            report.append(FixUp(pose.name, True, False, 0.0))
            continue
        forward = pose.name.startswith("F") if pose.name[:1] in "FB" else pose.pitch >= 0
        region = data[(data[:, -1] >= 0) == forward]
        order = np.argsort(np.linalg.norm(region - z, axis=1))
        chosen = None
        for k in order[:max_tries]:
            if not checker.self_collides(region[k, :N_JOINTS]) and checker.is_static(region[k]):
                chosen = region[k]
                break
        if chosen is None:
            chosen = next(
                (region[k] for k in order if not checker.self_collides(region[k, :N_JOINTS])),
                region[order[0]],
            )
        q = np.clip(chosen[:N_JOINTS], LOWER, UPPER)
        out.append(KeyPose(pose.name, q, float(chosen[N_JOINTS]), float(chosen[N_JOINTS + 1])))
        report.append(FixUp(pose.name, static, collides, float(np.linalg.norm(chosen - z))))
    return tuple(out), report


def random_limb_goal(
    rng: np.random.Generator, q: np.ndarray, step: float = 0.8
) -> tuple[np.ndarray, str]:
    """q with one random limb moved by ``step`` [rad] along a random direction, clipped to the
    joint limits (thesis 3.6.2); returns the goal and the limb's name."""
    limb = list(LIMBS)[int(rng.integers(len(LIMBS)))]
    idx = LIMBS[limb]
    direction = rng.normal(size=idx.size)
    goal = np.array(q, dtype=np.float64)
    goal[idx] += step * direction / np.linalg.norm(direction)
    return np.clip(goal, LOWER, UPPER), limb


def collect_random_motion(
    episodes: int,
    seed: int = 0,
    config: StandupConfig | None = None,
    follow_probability: float = 0.5,
    moves: int = 20,
    checker: PoseChecker | None = None,
) -> np.ndarray:
    """Pose data u ``[n, N_JOINTS + 2]`` from random limb motions after seeded falls.

    Args:
        episodes: falls, alternately prone and supine.
        seed: seeds the falls, the limbs and the directions.
        config: env settings (default ``clusters.COLLECT_CONFIG``).
        follow_probability: chance that a move goes to the manual motion's next key pose.
        moves: moves per fall (fewer once the robot stands).
        checker: self-collision test for the goals (one is made when None).

    Returns:
        u observed after every fall and every move.
    """
    from envs.standup.clusters import COLLECT_CONFIG, collect_falls, random_key_pose

    own = checker is None
    pose_checker = checker or PoseChecker()

    def limb_goal(rng: np.random.Generator, env: StandupPoseEnv) -> np.ndarray:
        """One limb moved (up to 5 tries to miss a self-collision), else a random key pose."""
        for _try in range(5):
            goal, _ = random_limb_goal(rng, env.sim.joint_angles())
            if not pose_checker.self_collides(goal):
                return goal
        return random_key_pose(rng, env)

    env = StandupPoseEnv(config=config or COLLECT_CONFIG)
    try:
        return collect_falls(env, episodes, seed, moves, follow_probability, limb_goal)
    finally:
        env.close()
        if own:
            pose_checker.close()
