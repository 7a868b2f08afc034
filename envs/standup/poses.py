"""Key poses of the stand-up task: the stand pose, the manual motions M_F and M_B, fallen poses.

The thesis (section 3.2) defines each representative action as "move all joints to the goal
pose of one cluster centroid", a centroid being 20 joint angles plus a goal roll and pitch. The
envs' default representative actions are the key poses of our two hand-designed stand-up
motions (the fitted clusters are the alternative, ``envs.standup.clusters``): M_F gets up
from lying on the chest (prone, pitch ≥ 0, the thesis's forward region F); M_B from lying on the
back (supine, the backward region B) rolls over onto the chest and continues as M_F, so the
F poses double as the thesis's finalizing states shared by both regions. Played in order they are
also the manual baseline the thesis compares against ("manually designed stand-up motion",
figure 3.6). Angles follow ``envs.standup.body.spec``'s convention, in its joint order.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from envs.standup.body.spec import JOINT_NAMES, LOWER, MIRROR_SIGN, N_JOINTS, UPPER

_INDEX = {name: i for i, name in enumerate(JOINT_NAMES)}
_ARM = ("shoulder_pitch", "shoulder_roll", "elbow")
_LEG = ("hip_yaw", "hip_roll", "hip_pitch", "knee", "ankle_pitch", "ankle_roll")


def symmetric_pose(
    arm: tuple[float, float, float],
    leg: tuple[float, float, float, float, float, float],
    head: tuple[float, float] = (0.0, 0.0),
) -> np.ndarray:
    """A left/right symmetric pose ``[N_JOINTS]`` from the left arm and left leg angles [rad].

    The right side is the mirror of the left (roll and yaw negated, pitch kept).
    """
    q = np.zeros(N_JOINTS)
    for side in ("l", "r"):
        for names, values in ((_ARM, arm), (_LEG, leg)):
            for name, value in zip(names, values, strict=True):
                i = _INDEX[f"{side}_{name}"]
                q[i] = value if side == "l" else MIRROR_SIGN[i] * value
    q[_INDEX["head_pan"]], q[_INDEX["head_tilt"]] = head
    return np.clip(q, LOWER, UPPER)


@dataclass(frozen=True)
class KeyPose:
    """One representative action: goal joint angles and the attitude expected on reaching them."""

    name: str
    q: np.ndarray
    """Goal joint angles ``[N_JOINTS]`` [rad]."""
    roll: float
    """Goal roll [rad] (thesis's z_{n_J+1}, used by reward term ξ5)."""
    pitch: float
    """Goal pitch [rad] (thesis's z_{n_J+2})."""


def pose(
    l_arm: tuple[float, float, float],
    r_arm: tuple[float, float, float],
    l_leg: tuple[float, float, float, float, float, float],
    r_leg: tuple[float, float, float, float, float, float],
    head: tuple[float, float] = (0.0, 0.0),
) -> np.ndarray:
    """A pose ``[N_JOINTS]`` from per-limb angles [rad] (arm: shoulder pitch, roll, elbow; leg:
    hip yaw, roll, pitch, knee, ankle pitch, roll; head: pan, tilt), clipped to the limits."""
    q = np.zeros(N_JOINTS)
    for side, names, values in (
        ("l", _ARM, l_arm),
        ("r", _ARM, r_arm),
        ("l", _LEG, l_leg),
        ("r", _LEG, r_leg),
    ):
        for name, value in zip(names, values, strict=True):
            q[_INDEX[f"{side}_{name}"]] = value
    q[_INDEX["head_pan"]], q[_INDEX["head_tilt"]] = head
    return np.clip(q, LOWER, UPPER)


_STRAIGHT = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

STAND = KeyPose(
    "stand", symmetric_pose((0.0, 0.25, -0.3), (0.0, 0.0, -0.15, 0.3, -0.15, 0.0)), 0.0, 0.0
)
"""The goal: standing with slightly bent knees and elbows (shared by M_F and M_B)."""

# Forward region F, up from lying on the chest. The arms first travel sideways along the floor to
# overhead (sweeping them straight down from the hips would lever the hips up into a headstand),
# then press the chest up; the legs fold under into a deep squat whose flat feet put the COM over
# the soles, and the robot rises through a half squat.
M_F: tuple[KeyPose, ...] = (
    KeyPose("F1_arms_out", symmetric_pose((0.0, 1.5, 0.0), _STRAIGHT), 0.0, math.pi / 2),
    KeyPose("F2_arms_twist", symmetric_pose((-3.0, 1.5, 0.0), _STRAIGHT), 0.0, math.pi / 2),
    KeyPose("F3_arms_overhead", symmetric_pose((-3.0, 0.2, 0.0), _STRAIGHT), 0.0, math.pi / 2),
    KeyPose("F4_press_up", symmetric_pose((-1.5, 0.2, 0.0), _STRAIGHT), 0.0, 1.1),
    KeyPose(
        "F5_knees_in", symmetric_pose((-1.5, 0.2, 0.0), (0.0, 0.0, -1.7, 2.2, 0.5, 0.0)), 0.0, 1.0
    ),
    KeyPose(
        "F6_squat", symmetric_pose((-0.75, 0.2, 0.0), (0.0, 0.0, -1.95, 2.3, -0.9, 0.0)), 0.0, 0.55
    ),
    KeyPose(
        "F7_half_rise",
        symmetric_pose((-0.6, 0.2, -0.3), (0.0, 0.0, -1.2, 1.8, -0.6, 0.0)),
        0.0,
        0.0,
    ),
    STAND,
)

# Backward region B, up from lying on the back: roll over onto the chest (the right arm presses
# the floor from the side while the left one reaches back over the head), then M_F.
M_B: tuple[KeyPose, ...] = (
    KeyPose(
        "B1_right_arm_out",
        pose((0.0, 0.2, 0.0), (0.0, -1.5, 0.0), _STRAIGHT, _STRAIGHT),
        0.0,
        -math.pi / 2,
    ),
    KeyPose(
        "B2_arms_back",
        pose((3.0, 0.2, 0.0), (1.57, -1.5, 0.0), _STRAIGHT, _STRAIGHT),
        0.0,
        -math.pi / 2,
    ),
    KeyPose(
        "B3_right_arm_press",
        pose((3.0, 0.2, 0.0), (1.57, 0.0, 0.0), _STRAIGHT, (0.0, 0.0, -0.5, 0.0, 0.0, 0.0)),
        -0.8,
        -1.9,
    ),
    KeyPose(
        "B4_roll_over",
        pose((3.0, 0.2, 0.0), (3.0, 0.0, 0.0), _STRAIGHT, (0.0, 0.0, -0.5, 0.0, 0.0, 0.0)),
        -0.3,
        1.7,
    ),
    *M_F,
)


def _unique(poses: tuple[KeyPose, ...]) -> tuple[KeyPose, ...]:
    out: list[KeyPose] = []
    for pose in poses:
        if not any(pose is seen for seen in out):
            out.append(pose)
    return tuple(out)


def _index_of(pose: KeyPose) -> int:
    return next(i for i, k in enumerate(REPRESENTATIVE_POSES) if k is pose)


REPRESENTATIVE_POSES: tuple[KeyPose, ...] = _unique(M_F + M_B)
"""The Discrete action table: action k moves all joints to ``REPRESENTATIVE_POSES[k].q``."""

STAND_ACTION = _index_of(STAND)
M_F_ACTIONS = tuple(_index_of(k) for k in M_F)
"""M_F as action indices (the manual stand-up from prone)."""
M_B_ACTIONS = tuple(_index_of(k) for k in M_B)
"""M_B as action indices (the manual stand-up from supine)."""


def _about(axis: str, angle: float) -> tuple[float, float, float, float]:
    """The rotation by ``angle`` about a coordinate axis as a quaternion (x, y, z, w)."""
    s, c = math.sin(angle / 2), math.cos(angle / 2)
    return {"x": (s, 0.0, 0.0, c), "y": (0.0, s, 0.0, c), "z": (0.0, 0.0, s, c)}[axis]


def _quat_mul(
    a: tuple[float, float, float, float], b: tuple[float, float, float, float]
) -> tuple[float, float, float, float]:
    """Hamilton product a ⊗ b of (x, y, z, w) quaternions (rotation b first, then a)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def fallen_pose(
    rng: np.random.Generator, side: str, spread: float = 0.5
) -> tuple[np.ndarray, tuple[float, float, float, float]]:
    """A random fallen configuration to drop the robot from.

    Args:
        rng: the source of randomness (seeded by the env's reset).
        side: "prone" (on the chest, pitch +π/2) or "supine" (on the back, pitch −π/2).
        spread: half-width [rad] of the uniform perturbation of every joint around a lying pose.

    Returns:
        joint angles ``[N_JOINTS]`` and the torso orientation quaternion (x, y, z, w): lying on
        the chosen side, at a random heading, rolled by up to ±0.3 rad about its long axis.

    Raises:
        ValueError: on an unknown side.
    """
    if side not in ("prone", "supine"):
        raise ValueError(f"side: must be 'prone' or 'supine' (got {side!r})")
    base = symmetric_pose((0.0, 0.3, -0.3), (0.0, 0.05, -0.3, 0.5, -0.2, 0.0))
    q = np.clip(base + rng.uniform(-spread, spread, N_JOINTS), LOWER, UPPER)
    pitch = math.pi / 2 if side == "prone" else -math.pi / 2
    tilt = float(rng.uniform(-0.3, 0.3))
    yaw = float(rng.uniform(-math.pi, math.pi))
    # heading about world z, lie down about y, then roll about the torso's own long axis z
    quat = _quat_mul(_quat_mul(_about("z", yaw), _about("y", pitch)), _about("z", tilt))
    return q, quat
