"""Checks a run before any of its processes start, so a bad run fails once, clearly.

`adfq-train launch` calls `problems` first: the env id exists and builds, the network fits the
env's observations (one forward pass), and on a resumed run the learner checkpoint and the
replay snapshot load. Without it each failure would show up only as every service crashing
and being restarted, with the reason buried in `logs/`.
"""

from __future__ import annotations

from pathlib import Path

from adfq.config import RunConfig

__all__ = ["problems"]


def problems(cfg: RunConfig, run_dir: Path) -> list[str]:
    """One line per problem that would stop the run (empty: it may start).

    Args:
        cfg: the resolved run config.
        run_dir: the run folder (its checkpoint and snapshot are checked when present).
    """
    import gymnasium as gym
    import torch

    from adfq.nets import build_network
    from envs import env_factory
    from services.learner.service import checkpoint_path
    from services.replay.core import ReplayCore
    from services.replay.service import snapshot_path

    try:
        env = env_factory(cfg.env.id, cfg.env.kwargs)()
    except Exception as err:  # gymnasium raises several kinds for an unknown or broken id
        return [f"env.id: {cfg.env.id!r} does not build: {err}"]
    try:
        space = env.action_space
        if not isinstance(space, gym.spaces.Discrete):
            return [f"env.id: {cfg.env.id!r} has a {space} action space; ADFQ needs Discrete"]
        obs, _ = env.reset(seed=cfg.seed)
        shape = tuple(env.observation_space.shape or ())
        try:
            net = build_network(cfg, env.observation_space, int(space.n))
            with torch.no_grad():
                net(torch.as_tensor(obs).unsqueeze(0))
        except (ValueError, RuntimeError) as err:
            return [
                f"net.body: {cfg.net.body!r} does not fit {cfg.env.id} observations {shape}: {err}"
            ]
        found = []
        checkpoint = checkpoint_path(run_dir)
        if checkpoint.exists():
            from services.learner.core import LearnerCore

            try:
                LearnerCore(cfg, env.observation_space, int(space.n)).restore(checkpoint)
            except Exception as err:  # any unreadable file: safetensors, JSON, shapes
                found.append(f"checkpoint {checkpoint}: does not load: {err}")
        snapshot = snapshot_path(run_dir)
        if snapshot.exists():
            try:
                ReplayCore(cfg.replay_schedule()).restore(snapshot)
            except Exception as err:
                found.append(f"replay snapshot {snapshot}: does not load: {err}")
        return found
    finally:
        env.close()
