"""Fit-time fix-up of thesis 3.2 and the fit-clusters command: real pybullet, real CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from envs.standup.body.robot import attitude_from_quaternion
from envs.standup.body.spec import LOWER, N_JOINTS, UPPER
from envs.standup.clusters import load_cluster_poses
from envs.standup.fitting import (
    LIMBS,
    PoseChecker,
    attitude_quaternion,
    fix_up,
    random_limb_goal,
)
from envs.standup.poses import M_F, STAND, KeyPose, pose


@pytest.fixture(scope="module")
def checker():
    c = PoseChecker()
    yield c
    c.close()


def test_attitude_quaternion_inverts_the_imu_attitude():
    for roll, pitch in ((0.0, 0.0), (0.3, 1.2), (-0.5, -1.4), (0.1, 2.5)):
        got = attitude_from_quaternion(attitude_quaternion(roll, pitch))
        np.testing.assert_allclose(got, (roll, pitch), atol=1e-9)


def test_self_collision_ignores_joint_neighbours_and_finds_crossed_legs(checker):
    assert not checker.self_collides(STAND.q)
    assert not any(checker.self_collides(k.q) for k in M_F)  # the deep squat included
    arm = (0.0, 0.0, 0.0)
    crossed = pose(arm, arm, (0.0, -0.6, 0.0, 0.0, 0.0, 0.0), (0.0, 0.6, 0.0, 0.0, 0.0, 0.0))
    assert checker.self_collides(crossed)


def test_fix_up_moves_a_non_static_centroid_to_a_static_pose(checker):
    lying = M_F[0]
    z_lying = np.concatenate([lying.q, [lying.roll, lying.pitch]])
    settled = checker.settle(z_lying)
    assert checker.is_static(settled)
    # standing straight but pitched 1.0 rad forward: the robot falls over, so it is not static
    tipping = KeyPose("F0", STAND.q.copy(), 0.0, 1.0)
    z_tip = np.concatenate([tipping.q, [0.0, 1.0]])
    assert not checker.is_static(z_tip)
    kept = KeyPose("F1", lying.q.copy(), lying.roll, float(settled[-1]))
    data = np.stack([settled, z_tip + 0.01, z_tip * np.r_[np.ones(N_JOINTS), 1.0, -1.0]])
    poses, report = fix_up((tipping, kept, STAND), data, checker, max_tries=3)
    assert [k.name for k in poses] == ["F0", "F1", "stand"] and poses[2] is STAND
    np.testing.assert_allclose(poses[0].q, np.clip(settled[:N_JOINTS], LOWER, UPPER))
    assert poses[0].pitch == settled[-1] and checker.is_static(
        np.concatenate([poses[0].q, [poses[0].roll, poses[0].pitch]])
    )
    assert report[0].moved_by > 0.5 and not report[0].static
    assert poses[1] is kept and report[1].moved_by == 0.0


def test_random_limb_goal_moves_one_limb_within_the_limits():
    rng = np.random.default_rng(0)
    q = STAND.q.copy()
    for _ in range(20):
        goal, limb = random_limb_goal(rng, q)
        moved = np.flatnonzero(np.abs(goal - q) > 1e-12)
        assert set(moved) <= set(LIMBS[limb]) and moved.size > 0


def test_fit_clusters_cli_writes_a_loadable_artifact(tmp_path):
    pytest.importorskip("sklearn")
    from typer.testing import CliRunner

    from services.cli import app

    out = tmp_path / "clusters.json"
    args = ["--out", str(out), "--samples", "10", "--moves", "4", "--forward", "2"]
    done = CliRunner().invoke(app, ["standup", "fit-clusters", *args, "--backward", "2"])
    assert done.exit_code == 0, done.output
    assert "2 + 2 clusters" in done.output
    poses = load_cluster_poses(out)
    assert [k.name for k in poses] == ["F0", "F1", "B0", "B1", "stand"]
    assert all(k.pitch >= 0 for k in poses[:2]) and all(k.pitch < 0 for k in poses[2:4])
    meta = json.loads(out.read_text())["meta"]
    assert meta["schema_version"] == 1 and meta["moves_per_fall"] == 4
    bad = CliRunner().invoke(
        app, ["standup", "fit-clusters", "--out", str(tmp_path / "x.json"), "--follow", "2"]
    )
    assert bad.exit_code == 2 and "follow: must be in [0, 1]" in bad.output
    assert not (tmp_path / "x.json").exists()
