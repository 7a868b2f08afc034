"""The robot body: mass, height, standing still, servo limits, the mirror map through FK."""

from __future__ import annotations

import math

import numpy as np
import pybullet
import pytest

from envs.standup.body import spec
from envs.standup.body.robot import Sim, attitude_from_quaternion
from envs.standup.body.urdf import urdf_path, urdf_xml
from envs.standup.env import StandupConfig
from envs.standup.poses import STAND


@pytest.fixture(scope="module")
def sim():
    s = Sim()
    yield s
    s.close()


def test_total_mass_is_darwin_op():
    assert spec.total_mass() == pytest.approx(2.9, abs=0.1)
    assert len(spec.JOINTS) == 20 and spec.N_JOINTS == 20


def test_urdf_is_generated_once_per_content(tmp_path, sim):
    first = urdf_path(tmp_path)
    assert urdf_path(tmp_path) == first
    assert first.read_text() == urdf_xml()
    p = sim.p
    assert p.getNumJoints(sim.robot) == 20
    for joint, j in zip(spec.JOINTS, sim.joint_ids, strict=True):
        info = p.getJointInfo(sim.robot, j)
        assert info[2] == pybullet.JOINT_REVOLUTE
        assert (info[8], info[9]) == pytest.approx((joint.lower, joint.upper))
        assert info[10] == pytest.approx(spec.STALL_TORQUE)
        assert info[11] == pytest.approx(spec.NO_LOAD_SPEED)
    total = sum(p.getDynamicsInfo(sim.robot, i)[0] for i in [-1, *range(20)])
    assert total == pytest.approx(spec.total_mass(), abs=1e-6)


def test_standing_height(sim):
    sim.set_pose(np.zeros(spec.N_JOINTS), base_pos=(0.0, 0.0, 0.3017))
    assert sim.head_top_height() == pytest.approx(0.45, abs=0.03)


def test_stands_still_for_five_seconds_under_position_control(sim):
    sim.reset()
    sim.p.setPhysicsEngineParameter(numSolverIterations=StandupConfig().solver_iterations)
    sim.set_pose(STAND.q, base_pos=(0.0, 0.0, 0.305))
    sim.step(60)  # touch down from the 3 mm placement gap
    start, _ = sim.base_pose()
    sim.step(round(5.0 / sim.dt))
    end, _ = sim.base_pose()
    roll, pitch = sim.attitude()
    assert np.linalg.norm(end - start) < 0.01
    assert abs(roll) < 0.02 and abs(pitch) < 0.05
    assert sim.support()[:2].tolist() == [1.0, 1.0]


def test_servos_respect_mx28_torque_and_speed(sim):
    sim.reset()
    sim.set_pose(np.zeros(spec.N_JOINTS), base_pos=(0.0, 0.0, 1.0))
    sim.p.changeDynamics(sim.robot, -1, mass=0.0)  # pin the torso in the air
    target = np.clip(np.full(spec.N_JOINTS, 1.0), spec.LOWER, spec.UPPER)
    top_speed, top_torque = 0.0, 0.0
    for _ in range(120):
        sim.command(target)
        sim.step()
        states = sim.p.getJointStates(sim.robot, sim.joint_ids)
        top_speed = max(top_speed, max(abs(s[1]) for s in states))
        top_torque = max(top_torque, max(abs(s[3]) for s in states))
    assert top_speed <= spec.NO_LOAD_SPEED + 1e-6
    assert top_torque <= spec.STALL_TORQUE + 1e-6
    assert top_speed > 0.9 * spec.NO_LOAD_SPEED  # the limit binds on a 1 rad step


def test_mirror_map_is_an_involution():
    rng = np.random.default_rng(0)
    q = rng.uniform(spec.LOWER, spec.UPPER, (50, spec.N_JOINTS))
    np.testing.assert_array_equal(spec.mirror_joints(spec.mirror_joints(q)), q)
    # the mirror of a pose within the limits is within the limits
    m = spec.mirror_joints(q)
    assert np.all(m >= spec.LOWER - 1e-12) and np.all(m <= spec.UPPER + 1e-12)
    with pytest.raises(ValueError, match="last axis"):
        spec.mirror_joints(np.zeros(18))


def test_mirrored_pose_is_the_reflection_through_forward_kinematics(sim):
    sim.reset()
    names = [link.name for link in spec.LINKS]

    def twin(name: str) -> str:
        side = {"l_": "r_", "r_": "l_"}.get(name[:2])
        return side + name[2:] if side else name

    partner = [names.index(twin(n)) for n in names]
    reflect = np.array([1.0, -1.0, 1.0])
    rng = np.random.default_rng(1)
    for _ in range(10):
        q = rng.uniform(spec.LOWER, spec.UPPER)
        sim.set_pose(q, base_pos=(0.0, 0.0, 1.0))
        original = sim.link_positions()
        sim.set_pose(spec.mirror_joints(q), base_pos=(0.0, 0.0, 1.0))
        mirrored = sim.link_positions()
        np.testing.assert_allclose(mirrored[partner], original * reflect, atol=1e-9)
        assert np.abs(original[:, 1]).max() > 0.05  # a real pose, not a degenerate one


def test_attitude_is_defined_lying_down():
    def about(axis: str, angle: float) -> tuple[float, ...]:
        s, c = math.sin(angle / 2), math.cos(angle / 2)
        return {"x": (s, 0.0, 0.0, c), "y": (0.0, s, 0.0, c)}[axis]

    assert attitude_from_quaternion((0.0, 0.0, 0.0, 1.0)) == pytest.approx((0.0, 0.0))
    assert attitude_from_quaternion(about("y", math.pi / 2)) == pytest.approx((0.0, math.pi / 2))
    assert attitude_from_quaternion(about("y", -math.pi / 2)) == pytest.approx((0.0, -math.pi / 2))
    assert attitude_from_quaternion(about("x", 0.3)) == pytest.approx((0.3, 0.0))
    assert attitude_from_quaternion(about("y", 0.4)) == pytest.approx((0.0, 0.4))
