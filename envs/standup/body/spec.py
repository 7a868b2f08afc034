"""The DarwIn-OP-like body of the stand-up task (thesis chapter 3): one table of physical facts.

Every number of the robot lives here: link masses, centres of mass and inertias (Webots
``Darwin-op.proto`` facts, SI units), link offsets (UPennalizers ``OPKinematics.h`` and Webots
anchors), collision boxes, joint limits and the MX-28 servo limits (stall torque 2.5 N·m and no-load
speed 5.76 rad/s at 12 V). ``envs.standup.body.urdf`` generates the URDF from this table; the URDF
is never edited by hand. Sources: ``docs/reproducing.md``, "The stand-up robot: facts from the
sources", sections 1–5.

Our joint convention (one convention, used everywhere in ``envs.standup``): robot frame x forward,
y left, z up; in the zero pose the robot stands straight with the arms hanging down. Every joint
axis is +x (roll), +y (pitch) or +z (yaw) of its parent link in the zero pose, identical on the
left and the right. Consequences: positive pitch swings a hanging limb backward (hip flexion and
shoulder flexion are negative, knee flexion positive, positive ankle pitch points the toes down);
positive roll moves a hanging limb to the robot's left. The left/right mirror of a pose therefore
swaps sides and negates exactly the roll and yaw joints (shoulder roll, hip yaw, hip roll, ankle
roll, head pan), which is the thesis code's ``symmetric()`` map (sources, section 7).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

STALL_TORQUE = 2.5
"""MX-28 stall torque at 12 V [N·m]: the force limit of every joint motor."""
NO_LOAD_SPEED = 5.76
"""MX-28 no-load speed at 12 V (55 rpm) [rad/s]: the velocity limit of every joint."""
JOINT_DAMPING = 0.002
"""Viscous joint damping [N·m·s/rad] (Webots model)."""
LATERAL_FRICTION = 0.9
"""Coulomb friction of every robot link against the floor (rubber-ish feet, plastic shell)."""

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Box:
    """A collision (and visual) box: full edge lengths and centre offset in the link frame [m]."""

    size: Vec3
    offset: Vec3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Link:
    """One rigid link: mass [kg], COM [m] and principal inertia [kg·m²] in its own frame."""

    name: str
    mass: float
    com: Vec3
    inertia: Vec3
    boxes: tuple[Box, ...] = ()
    sphere_radius: float = 0.0
    """Radius of a collision sphere at the COM (the head); 0 for none."""


@dataclass(frozen=True)
class Joint:
    """A revolute joint: the child link's frame sits at ``origin`` in the parent frame."""

    name: str
    parent: str
    child: str
    origin: Vec3
    axis: str
    """'x' (roll), 'y' (pitch) or 'z' (yaw)."""
    lower: float
    upper: float


def _side(name: str, side: str) -> str:
    return f"{side}_{name}"


def _mirror_range(lower: float, upper: float, axis: str, s: float) -> tuple[float, float]:
    """Limits of a right-side joint from its left-side twin (roll/yaw limits flip sign)."""
    if s > 0 or axis == "y":
        return lower, upper
    return -upper, -lower


def _flip_y(v: Vec3, s: float) -> Vec3:
    return (v[0], s * v[1], v[2])


def _build() -> tuple[tuple[Link, ...], tuple[Joint, ...]]:
    links: list[Link] = [
        Link(
            "torso",
            0.975599,
            (-0.01, 0.0, -0.04),
            (3.108e-3, 6.379e-3, 5.332e-3),
            (
                Box((0.090, 0.114, 0.100), (-0.005, 0.0, -0.015)),
                Box((0.076, 0.100, 0.060), (-0.005, 0.0, -0.090)),
            ),
        ),
        Link("neck", 0.0243577, (0.0, 0.0, 0.011), (5.14e-6, 8.19e-6, 1.14e-5)),
        Link(
            "head",
            0.158042,
            (0.005, 0.0, 0.0),
            (1.240e-4, 1.178e-4, 1.158e-4),
            sphere_radius=0.042,
        ),
    ]
    joints: list[Joint] = [
        Joint("head_pan", "torso", "neck", (0.0, 0.0, 0.051), "z", -1.81, 1.81),
        Joint("head_tilt", "neck", "head", (0.0, 0.0, 0.020), "y", -0.60, 0.94),
    ]
    for side, s in (("l", 1.0), ("r", -1.0)):
        arm_links = [
            Link(
                "shoulder",
                0.025913,
                (0.0, 0.0, 0.0),
                (9.78e-6, 1.05e-5, 5.48e-6),
                (Box((0.044, 0.027, 0.022)),),
            ),
            Link(
                "upper_arm",
                0.168377,
                (0.0, 0.0, -0.030),
                (1.220e-4, 3.81e-5, 1.134e-4),
                (Box((0.040, 0.036, 0.076), (0.0, 0.0, -0.030)),),
            ),
            Link(
                "lower_arm",
                0.0592885,
                (0.0, 0.0, -0.060),
                (8.69e-5, 2.12e-5, 8.68e-5),
                (Box((0.036, 0.027, 0.113), (0.0, 0.0, -0.0725)),),
            ),
        ]
        leg_links = [
            Link(
                "hip_yaw_link",
                0.0270692,
                (0.0, 0.0, 0.0),
                (1.50e-5, 1.13e-5, 6.18e-6),
                (Box((0.050, 0.022, 0.028), (0.0, 0.0, 0.0)),),
            ),
            Link(
                "hip_roll_link",
                0.167108,
                (0.0, 0.0, -0.005),
                (1.226e-4, 1.107e-4, 4.19e-5),
                (Box((0.077, 0.036, 0.043), (0.0, 0.0, 0.0)),),
            ),
            Link(
                "thigh",
                0.119043,
                (0.0, 0.0, -0.0465),
                (9.80e-5, 3.28e-5, 1.149e-4),
                (Box((0.042, 0.053, 0.060), (0.0, 0.0, -0.0465)),),
            ),
            Link(
                "tibia",
                0.0703098,
                (0.0, 0.0, -0.0465),
                (9.34e-5, 4.63e-5, 1.135e-4),
                (Box((0.041, 0.064, 0.060), (0.0, 0.0, -0.0465)),),
            ),
            Link(
                "ankle_link",
                0.167108,
                (0.0, 0.0, 0.005),
                (1.208e-4, 1.089e-4, 4.19e-5),
                (Box((0.045, 0.036, 0.030), (0.0, 0.0, 0.0)),),
            ),
            Link(
                "foot",
                0.0794462,
                (0.0, 0.011, -0.027),
                (6.83e-5, 8.79e-5, 3.58e-5),
                (Box((0.105, 0.066, 0.013), (0.0, 0.011, -0.027)),),
            ),
        ]
        for link in arm_links + leg_links:
            links.append(
                Link(
                    _side(link.name, side),
                    link.mass,
                    _flip_y(link.com, s),
                    link.inertia,
                    tuple(Box(b.size, _flip_y(b.offset, s)) for b in link.boxes),
                )
            )
        # (name, parent, child, origin of the left side, axis, left limits)
        chain = [
            ("shoulder_pitch", "torso", "shoulder", (0.0, 0.082, 0.0), "y", -3.14, 3.14),
            ("shoulder_roll", "shoulder", "upper_arm", (0.0, 0.0, -0.016), "x", -0.75, 2.25),
            ("elbow", "upper_arm", "lower_arm", (0.016, 0.0, -0.060), "y", -2.40, 0.20),
            ("hip_yaw", "torso", "hip_yaw_link", (-0.005, 0.037, -0.0936), "z", -0.70, 1.50),
            ("hip_roll", "hip_yaw_link", "hip_roll_link", (0.0, 0.0, -0.0286), "x", -1.00, 1.00),
            ("hip_pitch", "hip_roll_link", "thigh", (0.0, 0.0, 0.0), "y", -2.00, 0.50),
            ("knee", "thigh", "tibia", (0.0, 0.0, -0.093), "y", -0.05, 2.30),
            ("ankle_pitch", "tibia", "ankle_link", (0.0, 0.0, -0.093), "y", -1.40, 1.40),
            ("ankle_roll", "ankle_link", "foot", (0.0, 0.0, 0.0), "x", -0.70, 1.00),
        ]
        for name, parent, child, origin, axis, lo, hi in chain:
            lo, hi = _mirror_range(lo, hi, axis, s)
            joints.append(
                Joint(
                    _side(name, side),
                    parent if parent == "torso" else _side(parent, side),
                    _side(child, side),
                    _flip_y(origin, s),
                    axis,
                    lo,
                    hi,
                )
            )
    return tuple(links), tuple(joints)


LINKS, _JOINTS_BUILD_ORDER = _build()

JOINT_NAMES: tuple[str, ...] = (
    "l_shoulder_pitch",
    "l_shoulder_roll",
    "l_elbow",
    "r_shoulder_pitch",
    "r_shoulder_roll",
    "r_elbow",
    "l_hip_yaw",
    "l_hip_roll",
    "l_hip_pitch",
    "l_knee",
    "l_ankle_pitch",
    "l_ankle_roll",
    "r_hip_yaw",
    "r_hip_roll",
    "r_hip_pitch",
    "r_knee",
    "r_ankle_pitch",
    "r_ankle_roll",
    "head_pan",
    "head_tilt",
)
"""The env's joint order: LArm, RArm, LLeg, RLeg as in the thesis code's 18-joint pose vectors
(sources, section 7), then the two neck joints. Every pose array in ``envs.standup`` uses this
order."""

JOINTS: tuple[Joint, ...] = tuple(
    next(j for j in _JOINTS_BUILD_ORDER if j.name == n) for n in JOINT_NAMES
)
N_JOINTS = len(JOINTS)
LOWER = np.array([j.lower for j in JOINTS])
"""Lower joint limits [rad], ``[N_JOINTS]``."""
UPPER = np.array([j.upper for j in JOINTS])
"""Upper joint limits [rad], ``[N_JOINTS]``."""

HEAD_TOP = 0.042
"""Height of the top of the head above the head link origin in the zero pose [m]."""


def _mirror_tables() -> tuple[np.ndarray, np.ndarray]:
    index = {n: i for i, n in enumerate(JOINT_NAMES)}
    perm = np.empty(N_JOINTS, dtype=np.int64)
    sign = np.ones(N_JOINTS)
    for i, joint in enumerate(JOINTS):
        name = joint.name
        if name[:2] in ("l_", "r_"):
            other = ("r_" if name[0] == "l" else "l_") + name[2:]
        else:
            other = name
        perm[i] = index[other]
        if joint.axis in ("x", "z"):
            sign[i] = -1.0
    return perm, sign


MIRROR_PERM, MIRROR_SIGN = _mirror_tables()
"""``mirror(q)[i] = MIRROR_SIGN[i] * q[MIRROR_PERM[i]]``: swap sides, negate roll and yaw."""


def mirror_joints(q: np.ndarray) -> np.ndarray:
    """The left/right mirror of joint vectors ``[..., N_JOINTS]`` (an involution).

    Raises:
        ValueError: if the last axis is not ``N_JOINTS`` long.
    """
    q = np.asarray(q, dtype=np.float64)
    if q.shape[-1] != N_JOINTS:
        raise ValueError(f"joint vector: last axis must be {N_JOINTS} long (got shape {q.shape})")
    return q[..., MIRROR_PERM] * MIRROR_SIGN


def standing_torso_height() -> float:
    """Height of the torso COM above the floor in the zero pose, standing upright [m].

    The left leg's chain of joint offsets plus the foot box's lower face, less the torso COM's
    offset below the torso origin: 0.3417 − 0.04 = 0.3017 m (sources, section 1: 0.342 m origin).
    """
    by_child = {j.child: j for j in JOINTS}
    depth, link = 0.0, "l_foot"
    while link in by_child:
        depth -= by_child[link].origin[2]
        link = by_child[link].parent
    foot = next(x for x in LINKS if x.name == "l_foot").boxes[0]
    sole = depth - foot.offset[2] + foot.size[2] / 2
    return sole + LINKS[0].com[2]


def total_mass() -> float:
    """Sum of all link masses [kg]."""
    return float(sum(link.mass for link in LINKS))
