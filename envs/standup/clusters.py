"""Representative states and actions by clustering (thesis section 3.2, Algorithm 5).

Pose data u = [q_1 … q_{N_J}, φ, θ] are collected by random motions from random fallen poses
(``collect_poses``): each step moves to a noisy key pose, mostly the next one of the manual
motion (probability 0.8 for the default artifact), otherwise a random one, so the data cover the
poses visited while standing up and the detours around them (with fewer followed steps the
data, and so the centroids, are dominated by lying poses). EM for Gaussian mixtures
(scikit-learn's ``GaussianMixture``; uniform priors and spherical initial covariances, as in the
thesis) is fitted separately to the forward region (θ ≥ 0, F) and the backward region (θ < 0,
B) (``fit_clusters``). Each centroid z_k becomes one representative pose: its joint part
(clipped to the joint limits, our stand-in for the thesis's "modify to the closest static pose")
is the action's goal and its (φ, θ) the goal attitude of reward term ξ5. The stand pose is
appended as the shared finalizing action.

``collect_falls`` is the collection loop it shares with ``fitting.collect_random_motion``.
``load_cluster_poses()`` reads the shipped default artifact (``data/clusters_default.json``,
written by ``python -m envs.standup.clusters``) without scikit-learn; pass the result as
``StandupPoseEnv(poses=...)``.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from envs.standup.body.spec import JOINT_NAMES, LOWER, N_JOINTS, UPPER
from envs.standup.env import StandupConfig, StandupPoseEnv, with_overrides
from envs.standup.poses import M_B, M_F, REPRESENTATIVE_POSES, STAND, KeyPose

ARTIFACT = Path(__file__).with_name("data") / "clusters_default.json"
"""The shipped default clustering (13 forward + 13 backward centroids, then the stand pose)."""
SCHEMA_VERSION = 1

COLLECT_CONFIG = with_overrides(dt=1.0 / 120.0, control_substeps=1, settle_time=0.5)
"""Faster physics for data collection; the M_F / M_B outcomes match the default's."""


def collect_poses(
    episodes: int,
    seed: int = 0,
    config: StandupConfig = COLLECT_CONFIG,
    follow_probability: float = 0.8,
    noise: float = 0.15,
) -> np.ndarray:
    """Pose data from random motions after random falls.

    Args:
        episodes: number of falls (alternately prone and supine), each followed by up to
            ``config.max_steps`` moves (an episode ends once the robot stands).
        seed: seeds the falls and the motions.
        config: env settings for the collection.
        follow_probability: chance that a move goes to the manual motion's next key pose.
        noise: standard deviation [rad] of the Gaussian noise added to every goal joint.

    Returns:
        u ``[n, N_JOINTS + 2]``: joint angles, roll, pitch after the fall and after every move.
    """
    env = StandupPoseEnv(config=config)
    try:
        return collect_falls(
            env, episodes, seed, config.max_steps, follow_probability, random_key_pose, noise
        )
    finally:
        env.close()


def random_key_pose(rng: np.random.Generator, env: StandupPoseEnv) -> np.ndarray:
    """The joint angles of a uniformly drawn representative pose."""
    return REPRESENTATIVE_POSES[int(rng.integers(len(REPRESENTATIVE_POSES)))].q


def collect_falls(
    env: StandupPoseEnv,
    episodes: int,
    seed: int,
    moves: int,
    follow_probability: float,
    other_goal: Callable[[np.random.Generator, StandupPoseEnv], np.ndarray],
    noise: float | None = None,
) -> np.ndarray:
    """u ``[n, N_JOINTS + 2]`` after each of ``episodes`` seeded falls and every move after it.

    Falls are alternately prone and supine. A move goes to the manual motion's next key pose
    with probability ``follow_probability``, else to ``other_goal(rng, env)``; with ``noise``
    (not None) Gaussian noise of that standard deviation [rad] is added to every goal. A fall
    gets up to ``moves`` moves and ends once the robot stands. ``env`` stays open.
    """
    rng = np.random.default_rng(seed)
    rows: list[np.ndarray] = []
    for episode in range(episodes):
        side = "prone" if episode % 2 == 0 else "supine"
        env.reset(seed=seed * 100_003 + episode, options={"side": side})
        plan, progress = (M_F if side == "prone" else M_B), 0
        rows.append(pose_data(env))
        for _ in range(moves):
            if rng.random() < follow_probability:
                goal = plan[min(progress, len(plan) - 1)].q
                progress += 1
            else:
                goal = other_goal(rng, env)
            if noise is not None:
                goal = goal + rng.normal(0.0, noise, N_JOINTS)
            env.move_to(goal)
            rows.append(pose_data(env))
            if env.is_standing():
                break
    return np.array(rows)


def pose_data(env: StandupPoseEnv) -> np.ndarray:
    """u = [q, roll, pitch] ``[N_JOINTS + 2]`` of the robot now."""
    return np.concatenate([env.sim.joint_angles(), env.sim.attitude()])


def fit_clusters(
    u: np.ndarray, n_forward: int = 13, n_backward: int = 13, seed: int = 0
) -> tuple[KeyPose, ...]:
    """EM for Gaussian mixtures per region; centroids as representative poses, then STAND.

    Args:
        u: pose data ``[n, N_JOINTS + 2]`` (``collect_poses``).
        n_forward: N_{c,F}, clusters of the forward region (pitch ≥ 0).
        n_backward: N_{c,B}, clusters of the backward region (pitch < 0).
        seed: seeds EM's k-means initialisation.

    Returns:
        ``n_forward + n_backward + 1`` poses named F0…, B0…, and "stand" last.

    Raises:
        ValueError: on a wrong data shape, or a region with fewer points than clusters.
    """
    from sklearn.mixture import GaussianMixture

    u = np.asarray(u, dtype=np.float64)
    if u.ndim != 2 or u.shape[1] != N_JOINTS + 2:
        raise ValueError(f"u: expected shape [n, {N_JOINTS + 2}] (got {u.shape})")
    out: list[KeyPose] = []
    for region, mask, k in (("F", u[:, -1] >= 0, n_forward), ("B", u[:, -1] < 0, n_backward)):
        x = u[mask]
        if len(x) < k:
            raise ValueError(f"region {region}: {len(x)} poses for {k} clusters; collect more")
        d = x.shape[1]
        variance = float(x.var(axis=0).mean())
        model = GaussianMixture(
            n_components=k,
            covariance_type="full",
            reg_covar=1e-3,
            weights_init=np.full(k, 1.0 / k),
            precisions_init=np.repeat(np.eye(d)[None] / variance, k, axis=0),
            max_iter=200,
            random_state=seed,
        ).fit(x)
        order = (
            np.argsort(-model.means_[:, -1]) if region == "F" else np.argsort(model.means_[:, -1])
        )
        for i, z in enumerate(model.means_[order]):
            q = np.clip(z[:N_JOINTS], LOWER, UPPER)
            out.append(KeyPose(f"{region}{i}", q, float(z[-2]), float(z[-1])))
    out.append(STAND)
    return tuple(out)


def save_cluster_poses(poses: tuple[KeyPose, ...], path: Path, meta: dict) -> None:
    """Write poses as JSON (schema version, joint order, poses, ``meta`` about their origin)."""
    doc = {
        "schema_version": SCHEMA_VERSION,
        "joint_names": list(JOINT_NAMES),
        "meta": meta,
        "poses": [
            {
                "name": k.name,
                "q": [round(float(v), 6) for v in k.q],
                "roll": k.roll,
                "pitch": k.pitch,
            }
            for k in poses
        ],
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=1) + "\n")


def load_cluster_poses(path: Path = ARTIFACT) -> tuple[KeyPose, ...]:
    """Read poses written by ``save_cluster_poses``; the entry "stand" becomes ``poses.STAND``.

    Raises:
        ValueError: on another schema version or joint order.
    """
    doc = json.loads(Path(path).read_text())
    if doc.get("schema_version") != SCHEMA_VERSION:
        raise ValueError(
            f"{path}: schema_version must be {SCHEMA_VERSION} (got {doc.get('schema_version')})"
        )
    if doc.get("joint_names") != list(JOINT_NAMES):
        raise ValueError(f"{path}: joint order differs from envs.standup.body.spec.JOINT_NAMES")
    return tuple(
        STAND
        if p["name"] == STAND.name
        else KeyPose(p["name"], np.array(p["q"]), float(p["roll"]), float(p["pitch"]))
        for p in doc["poses"]
    )


def main() -> None:
    parser = argparse.ArgumentParser(description="Fit the default stand-up clusters.")
    parser.add_argument("--episodes", type=int, default=60, help="random falls to collect from")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--follow", type=float, default=0.8, help="chance that a move follows the manual motion"
    )
    parser.add_argument("--out", type=Path, default=ARTIFACT)
    args = parser.parse_args()
    u = collect_poses(args.episodes, seed=args.seed, follow_probability=args.follow)
    poses = fit_clusters(u, seed=args.seed)
    meta = {
        "episodes": args.episodes,
        "seed": args.seed,
        "follow_probability": args.follow,
        "poses_collected": len(u),
    }
    save_cluster_poses(poses, args.out, meta)
    print(f"{len(u)} poses -> {len(poses)} representative poses in {args.out}")


if __name__ == "__main__":
    main()
