"""The stand-up robot in a headless pybullet world: load, pose, servo, sense.

``Sim`` owns one pybullet client in DIRECT mode (never a GUI), a floor and one ``Robot``. The
joints are position servos with the MX-28 limits of ``envs.standup.body.spec``: pybullet's
constraint-based position motor with the stall torque as its force limit and the no-load speed as
its velocity clamp (an implicit motor stays stable on the small distal links, where an explicit PD
torque loop at 240 Hz would not). Sensing gives what the thesis's robot had (section 3.2): joint
angles, IMU roll/pitch and rates, plus the foot/hand ground-contact pattern and the COM height.
"""

from __future__ import annotations

import math

import numpy as np
import pybullet
from pybullet_utils.bullet_client import BulletClient

from envs.standup.body.spec import (
    JOINT_NAMES,
    LATERAL_FRICTION,
    LINKS,
    N_JOINTS,
    NO_LOAD_SPEED,
    STALL_TORQUE,
)
from envs.standup.body.urdf import urdf_path

SUPPORT_LINKS = ("l_foot", "r_foot", "l_lower_arm", "r_lower_arm")
"""Links whose floor contact forms the support pattern [left foot, right foot, left hand, right
hand]; its mirror swaps the two pairs."""


def attitude_from_quaternion(quat: tuple[float, ...] | np.ndarray) -> tuple[float, float]:
    """IMU-style (roll, pitch) [rad] of the torso from its world orientation (x, y, z, w).

    Both come from the world up vector seen in the torso frame, u = Rᵀ e_z:
    pitch = atan2(−u_x, u_z) ∈ (−π, π] (+π/2 prone, −π/2 supine, 0 upright; thesis's θ), and
    roll = atan2(u_y, ‖(u_x, u_z)‖) ∈ [−π/2, π/2] (positive leaning right), which stays defined
    when the robot lies on its chest or back, unlike the Euler roll at pitch ±π/2.
    """
    x, y, z, w = (float(v) for v in quat)
    # third row of the rotation matrix world_from_torso = world z axis in the torso frame
    ux = 2.0 * (x * z - w * y)
    uy = 2.0 * (y * z + w * x)
    uz = 1.0 - 2.0 * (x * x + y * y)
    return math.atan2(uy, math.hypot(ux, uz)), math.atan2(-ux, uz)


class Sim:
    """A headless pybullet world with a floor and the robot.

    Args:
        dt: physics time step [s].
        position_gain: pybullet position-motor gain (stiffness of the servo loop, 0–1).
        velocity_gain: pybullet velocity-motor gain (damping of the servo loop).
    """

    def __init__(
        self, dt: float = 1.0 / 240.0, position_gain: float = 0.3, velocity_gain: float = 1.0
    ) -> None:
        self.dt = dt
        self.position_gain = position_gain
        self.velocity_gain = velocity_gain
        self.p = BulletClient(connection_mode=pybullet.DIRECT)
        self._build()

    def _build(self) -> None:
        p = self.p
        p.resetSimulation()
        p.setGravity(0.0, 0.0, -9.81)
        p.setTimeStep(self.dt)
        floor_col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[5.0, 5.0, 0.05])
        floor_vis = p.createVisualShape(
            p.GEOM_BOX, halfExtents=[5.0, 5.0, 0.05], rgbaColor=[0.55, 0.6, 0.55, 1.0]
        )
        self.floor = p.createMultiBody(0.0, floor_col, floor_vis, basePosition=[0.0, 0.0, -0.05])
        p.changeDynamics(self.floor, -1, lateralFriction=1.0)
        self.robot = p.loadURDF(
            str(urdf_path()), basePosition=[0.0, 0.0, 1.0], flags=p.URDF_USE_INERTIA_FROM_FILE
        )
        by_name = {}
        for j in range(p.getNumJoints(self.robot)):
            info = p.getJointInfo(self.robot, j)
            by_name[info[1].decode()] = j
            by_name[info[12].decode()] = j  # child link name -> link index
        self.joint_ids = [by_name[n] for n in JOINT_NAMES]
        self.link_ids = {
            link.name: (-1 if link.name == "torso" else by_name[link.name]) for link in LINKS
        }
        self.support_ids = [self.link_ids[n] for n in SUPPORT_LINKS]
        self.masses = np.array([link.mass for link in LINKS])
        for link in LINKS:
            p.changeDynamics(self.robot, self.link_ids[link.name], lateralFriction=LATERAL_FRICTION)
        for j in self.joint_ids:
            p.changeDynamics(self.robot, j, maxJointVelocity=NO_LOAD_SPEED)
        for name in ("l_foot", "r_foot"):
            # friction anchors stop the slow creep of feet in static contact (1 cm per 5 s
            # standing without them at 20 solver iterations)
            p.changeDynamics(self.robot, self.link_ids[name], frictionAnchor=1)
        self.time = 0.0

    def reset(self) -> None:
        """Rebuild the world from scratch (bit-for-bit deterministic restarts)."""
        self._build()

    def close(self) -> None:
        """Disconnect the pybullet client (idempotent)."""
        if getattr(self, "p", None) is not None:
            self.p.disconnect()
            self.p = None  # type: ignore[assignment]

    # ------------------------------------------------------------------ posing and servoing

    def set_pose(
        self,
        q: np.ndarray,
        base_pos: tuple[float, float, float] = (0.0, 0.0, 0.5),
        base_orn: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0),
    ) -> None:
        """Teleport to pose ``q`` ``[N_JOINTS]`` at rest, torso COM at ``base_pos``; hold q."""
        p = self.p
        p.resetBasePositionAndOrientation(self.robot, base_pos, base_orn)
        p.resetBaseVelocity(self.robot, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
        for j, angle in zip(self.joint_ids, q, strict=True):
            p.resetJointState(self.robot, j, float(angle), 0.0)
        self.command(q)

    def command(self, q_target: np.ndarray) -> None:
        """Position targets ``[N_JOINTS]`` for every servo (torque- and speed-limited)."""
        self.p.setJointMotorControlArray(
            self.robot,
            self.joint_ids,
            pybullet.POSITION_CONTROL,
            targetPositions=[float(v) for v in q_target],
            forces=[STALL_TORQUE] * N_JOINTS,
            positionGains=[self.position_gain] * N_JOINTS,
            velocityGains=[self.velocity_gain] * N_JOINTS,
        )

    def step(self, n: int = 1) -> None:
        """Advance the physics by ``n`` time steps."""
        for _ in range(n):
            self.p.stepSimulation()
        self.time += n * self.dt

    # ------------------------------------------------------------------ sensing

    def joint_angles(self) -> np.ndarray:
        """Measured joint angles ``[N_JOINTS]`` [rad]."""
        states = self.p.getJointStates(self.robot, self.joint_ids)
        return np.array([s[0] for s in states])

    def joint_velocities(self) -> np.ndarray:
        """Measured joint velocities ``[N_JOINTS]`` [rad/s]."""
        states = self.p.getJointStates(self.robot, self.joint_ids)
        return np.array([s[1] for s in states])

    def base_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Torso COM position ``[3]`` and orientation quaternion ``[4]`` (x, y, z, w)."""
        pos, orn = self.p.getBasePositionAndOrientation(self.robot)
        return np.array(pos), np.array(orn)

    def attitude(self) -> tuple[float, float]:
        """IMU (roll, pitch) [rad]; see ``attitude_from_quaternion``."""
        return attitude_from_quaternion(self.p.getBasePositionAndOrientation(self.robot)[1])

    def gyro(self) -> np.ndarray:
        """Torso angular velocity in the torso frame ``[3]`` [rad/s] (x roll, y pitch, z yaw)."""
        _, orn = self.p.getBasePositionAndOrientation(self.robot)
        omega = np.array(self.p.getBaseVelocity(self.robot)[1])
        rot = np.array(self.p.getMatrixFromQuaternion(orn)).reshape(3, 3)
        return rot.T @ omega

    def link_positions(self) -> np.ndarray:
        """World COM positions ``[len(LINKS), 3]`` in ``spec.LINKS`` order (torso first)."""
        out = np.empty((len(LINKS), 3))
        out[0] = self.p.getBasePositionAndOrientation(self.robot)[0]
        ids = [self.link_ids[link.name] for link in LINKS[1:]]
        states = self.p.getLinkStates(self.robot, ids, computeForwardKinematics=True)
        for i, s in enumerate(states, start=1):
            out[i] = s[0]
        return out

    def com_height(self) -> float:
        """Height of the whole-body centre of mass above the floor [m] (thesis's H_t)."""
        return float(self.masses @ self.link_positions()[:, 2] / self.masses.sum())

    def head_top_height(self) -> float:
        """Height of the top of the head [m] (the robot's standing height when upright)."""
        state = self.p.getLinkState(
            self.robot, self.link_ids["head"], computeForwardKinematics=True
        )
        head = next(link for link in LINKS if link.name == "head")
        return float(state[0][2] + head.sphere_radius)

    def support(self) -> np.ndarray:
        """Floor contact of [left foot, right foot, left hand, right hand] as 0/1 ``[4]``."""
        contacts = self.p.getContactPoints(bodyA=self.robot, bodyB=self.floor)
        touching = {c[3] for c in contacts}
        return np.array([1.0 if i in touching else 0.0 for i in self.support_ids])

    def render(self, width: int = 160, height: int = 120) -> np.ndarray:
        """An RGB camera image ``[height, width, 3]`` uint8 from pybullet's TinyRenderer."""
        target, _ = self.p.getBasePositionAndOrientation(self.robot)
        view = self.p.computeViewMatrixFromYawPitchRoll(
            cameraTargetPosition=[target[0], target[1], 0.2],
            distance=1.0,
            yaw=60.0,
            pitch=-20.0,
            roll=0.0,
            upAxisIndex=2,
        )
        proj = self.p.computeProjectionMatrixFOV(
            fov=60.0, aspect=width / height, nearVal=0.05, farVal=10.0
        )
        _, _, rgba, _, _ = self.p.getCameraImage(
            width, height, view, proj, renderer=pybullet.ER_TINY_RENDERER
        )
        return np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[:, :, :3].copy()
