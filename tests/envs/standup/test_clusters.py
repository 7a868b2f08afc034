"""Clustering of thesis 3.2: the shipped artifact drives the env; EM fits are per region."""

from __future__ import annotations

import json

import numpy as np
import pytest

from envs.standup.body.spec import LOWER, N_JOINTS, UPPER
from envs.standup.clusters import (
    collect_poses,
    fit_clusters,
    load_cluster_poses,
    save_cluster_poses,
)
from envs.standup.env import StandupEnv, StandupPoseEnv, with_overrides
from envs.standup.poses import STAND

QUICK = with_overrides(
    dt=1.0 / 120.0, control_substeps=1, motion_time=0.3, settle_time=0.2, max_steps=6
)


def test_shipped_artifact_drives_both_envs():
    poses = load_cluster_poses()
    assert len(poses) == 27 and poses[-1] is STAND
    assert sum(k.name.startswith("F") for k in poses) == 13
    for k in poses:
        assert k.q.shape == (N_JOINTS,) and np.all(k.q >= LOWER) and np.all(k.q <= UPPER)
        if k.name != STAND.name:
            assert (k.pitch >= 0) == k.name.startswith("F")
    env = StandupPoseEnv(poses=poses, config=QUICK)
    env.reset(seed=0)
    obs, *_ = env.step(0)
    assert env.action_space.n == 27 and env.observation_space.contains(obs)
    env.close()
    discrete = StandupEnv(poses=poses, config=QUICK)
    state, _ = discrete.reset(seed=0)
    assert discrete.observation_space.contains(state)
    discrete.close()


def test_fit_is_per_region_deterministic_and_round_trips(tmp_path):
    pytest.importorskip("sklearn")
    u = collect_poses(2, seed=0, config=QUICK)
    assert u.shape[1] == N_JOINTS + 2 and (u[:, -1] >= 0).any() and (u[:, -1] < 0).any()
    poses = fit_clusters(u, n_forward=2, n_backward=2, seed=0)
    assert [k.name for k in poses] == ["F0", "F1", "B0", "B1", "stand"]
    assert all(k.pitch >= 0 for k in poses[:2]) and all(k.pitch < 0 for k in poses[2:4])
    again = fit_clusters(u, n_forward=2, n_backward=2, seed=0)
    for a, b in zip(poses, again, strict=True):
        np.testing.assert_array_equal(a.q, b.q)
    path = tmp_path / "clusters.json"
    save_cluster_poses(poses, path, {"test": True})
    loaded = load_cluster_poses(path)
    assert loaded[-1] is STAND
    np.testing.assert_allclose(loaded[0].q, poses[0].q, atol=1e-6)
    with pytest.raises(ValueError, match="collect more"):
        fit_clusters(u[:3], n_forward=5, n_backward=5)
    with pytest.raises(ValueError, match="expected shape"):
        fit_clusters(u[:, :5])


def test_loading_rejects_another_schema(tmp_path):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({"schema_version": 99, "poses": []}))
    with pytest.raises(ValueError, match="schema_version"):
        load_cluster_poses(path)
