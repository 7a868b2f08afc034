"""Checks a run before any of its processes start, so a bad run fails once, clearly.

`adfq-train launch` calls `problems` first: the env id exists and builds, the network fits the
env's observations (one forward pass), and on a resumed run the learner checkpoint and the
replay snapshot load (or, when the latest is damaged, the previous one). Without it each
failure would show up only as every service crashing and being restarted, with the reason
buried in `logs/`.
"""

from __future__ import annotations

import logging
from pathlib import Path

from adfq.config import RunConfig
from services.plumbing.atomic import load_latest, previous_path
from services.plumbing.rundir import RunDir

__all__ = ["problems"]

_LOG = logging.getLogger("adfq.launch")


def problems(cfg: RunConfig, run_dir: Path, check_device: bool = True) -> list[str]:
    """One line per problem that would stop the run (empty: it may start).

    Args:
        cfg: the resolved run config.
        run_dir: the run folder (its checkpoint and snapshot are checked when present).
        check_device: whether `learner.device` must exist on this machine (not where another
            node runs the learner).
    """
    import gymnasium as gym
    import torch

    from adfq.nets import build_network
    from envs import env_factory
    from services.replay.core import ReplayCore

    try:
        env = env_factory(cfg.env.id, cfg.env.kwargs)()
    except Exception as err:  # gymnasium raises several kinds for an unknown or broken id
        if cfg.env.kwargs and "unexpected keyword argument" in str(err):
            # Typically a preset's env options carried over to another env by --env.
            keys = ", ".join(sorted(cfg.env.kwargs))
            return [
                f"env.kwargs: {keys} do not fit {cfg.env.id!r} ({err}); drop them with "
                "--set 'env.kwargs={}' or choose a preset for this env"
            ]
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
        device = cfg.learner.device
        if check_device and device.startswith("cuda") and not torch.cuda.is_available():
            return [f"learner.device: {device!r} is not available on this machine"]
        if device == "mps" and not torch.backends.mps.is_available():
            return [f"learner.device: {device!r} is not available on this machine"]
        from services.learner.core import LearnerCore

        def restore_checkpoint(path: Path) -> None:
            LearnerCore(cfg, env.observation_space, int(space.n)).restore(path)

        checks = (
            ("checkpoint", RunDir(run_dir).checkpoint, restore_checkpoint),
            (
                "replay snapshot",
                RunDir(run_dir).snapshot,
                ReplayCore(cfg.replay_schedule(), memmap_dir=RunDir(run_dir).replay_memmap).restore,
            ),
        )
        found = []
        for what, path, load in checks:
            if not (path.exists() or previous_path(path).exists()):
                continue
            try:
                load_latest(path, load, _LOG)
            except Exception as err:  # any unreadable file: safetensors, JSON, shapes
                found.append(f"{what} {path}: does not load (nor a previous one): {err}")
        return found
    finally:
        env.close()
