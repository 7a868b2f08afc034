"""URDF of the stand-up robot, generated from the body table in ``envs.standup.body.spec``.

The XML is a pure function of the table; ``urdf_path()`` writes it once per content hash into a
cache directory under the system temp dir (atomically, so concurrent processes are safe) and
returns the path for ``pybullet.loadURDF``. Nothing here is hand-edited or copied from another
model.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

from envs.standup.body.spec import (
    JOINT_DAMPING,
    JOINTS,
    LINKS,
    NO_LOAD_SPEED,
    STALL_TORQUE,
    Link,
)

_AXES = {"x": "1 0 0", "y": "0 1 0", "z": "0 0 1"}


def _v(v: tuple[float, ...]) -> str:
    return " ".join(f"{x:.6g}" for x in v)


def _link_xml(link: Link) -> str:
    ixx, iyy, izz = link.inertia
    parts = [
        f'  <link name="{link.name}">',
        "    <inertial>",
        f'      <origin xyz="{_v(link.com)}" rpy="0 0 0"/>',
        f'      <mass value="{link.mass:.6g}"/>',
        f'      <inertia ixx="{ixx:.6g}" ixy="0" ixz="0" iyy="{iyy:.6g}" iyz="0" izz="{izz:.6g}"/>',
        "    </inertial>",
    ]
    shapes = [(f'<box size="{_v(b.size)}"/>', b.offset) for b in link.boxes]
    if link.sphere_radius > 0:
        shapes.append((f'<sphere radius="{link.sphere_radius:.6g}"/>', link.com))
    for tag in ("visual", "collision"):
        for geometry, offset in shapes:
            parts += [
                f"    <{tag}>",
                f'      <origin xyz="{_v(offset)}" rpy="0 0 0"/>',
                f"      <geometry>{geometry}</geometry>",
                f"    </{tag}>",
            ]
    parts.append("  </link>")
    return "\n".join(parts)


def urdf_xml() -> str:
    """The robot's URDF as a string (deterministic: same table, same bytes)."""
    parts = ['<?xml version="1.0"?>', '<robot name="adfq_standup_darwin">']
    parts += [_link_xml(link) for link in LINKS]
    for joint in JOINTS:
        parts += [
            f'  <joint name="{joint.name}" type="revolute">',
            f'    <parent link="{joint.parent}"/>',
            f'    <child link="{joint.child}"/>',
            f'    <origin xyz="{_v(joint.origin)}" rpy="0 0 0"/>',
            f'    <axis xyz="{_AXES[joint.axis]}"/>',
            f'    <limit lower="{joint.lower:.6g}" upper="{joint.upper:.6g}" '
            f'effort="{STALL_TORQUE:.6g}" velocity="{NO_LOAD_SPEED:.6g}"/>',
            f'    <dynamics damping="{JOINT_DAMPING:.6g}" friction="0"/>',
            "  </joint>",
        ]
    parts.append("</robot>")
    return "\n".join(parts) + "\n"


def urdf_path(cache_dir: Path | None = None) -> Path:
    """Write the URDF (if not cached yet) and return its path.

    Args:
        cache_dir: where to keep it; default ``<tempdir>/adfq-train-standup``.

    Returns:
        the path of ``robot-<hash>.urdf``, whose name changes whenever the body table does.
    """
    xml = urdf_xml()
    digest = hashlib.sha256(xml.encode()).hexdigest()[:16]
    directory = cache_dir or Path(tempfile.gettempdir()) / "adfq-train-standup"
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / f"robot-{digest}.urdf"
    if not path.exists():
        fd, tmp = tempfile.mkstemp(dir=directory, suffix=".urdf.tmp")
        with os.fdopen(fd, "w") as f:
            f.write(xml)
        os.replace(tmp, path)
    return path
