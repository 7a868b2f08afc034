"""Benchmark: simulated seconds and actions per second of one stand-up env (pybullet DIRECT).

Plays the manual motions (M_F from prone, M_B from supine, alternating; resets included) and
random actions in ``adfq/StandupPose-v0`` on one core and prints, per second of this process's
CPU time (what one core delivers, even when other jobs share the machine) and per wall-clock
second, the simulated seconds of the actions (a reset's 1.5 s fall costs time but is not
counted) and the actions, next to the goal of >= 20 actions/s per core. Two configurations: the
registered default, which the ``standup`` preset and ``reproduce standup`` use (120 Hz physics
and commands, 1 s motion, 0.5 s settle) and the thesis code's timing (240 Hz physics, 1 s
motion + 1 s settle; the same M_F / M_B outcomes). Physics is the cost (pybullet's
stepSimulation is ~90 % of an action), so several envs per actor would not raise the rate per
core; more actors (cores) do.

Usage: ``OMP_NUM_THREADS=1 .venv/bin/python bench/standup_env.py [--actions 120]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from envs.standup.env import StandupConfig, StandupPoseEnv, with_overrides
from envs.standup.poses import M_B_ACTIONS, M_F_ACTIONS

GOAL_ACTIONS_PER_S = 20.0
CONFIGS = {
    "default (120 Hz, 1 s + 0.5 s)": StandupConfig(),
    "thesis code (240 Hz, 1 s + 1 s)": with_overrides(
        dt=1.0 / 240.0, control_substeps=2, settle_time=1.0
    ),
}


def run(env: StandupPoseEnv, actions: int, manual: bool, seed: int = 0) -> dict[str, float]:
    """Play ``actions`` actions (resets included); rates per CPU and per wall second."""
    rng = np.random.default_rng(seed)
    c0, t0, sim0 = time.process_time(), time.perf_counter(), 0.0
    done, episode, successes = 0, 0, 0
    sim_time = 0.0
    while done < actions:
        side = "prone" if episode % 2 == 0 else "supine"
        env.reset(seed=seed + episode, options={"side": side})
        sim0 = env.sim.time
        plan = M_F_ACTIONS if side == "prone" else M_B_ACTIONS
        for k in range(env.config.max_steps):
            a = plan[k % len(plan)] if manual else int(rng.integers(env.action_space.n))
            _, _, term, trunc, _ = env.step(a)
            done += 1
            successes += int(term)
            if term or trunc or done >= actions:
                break
        sim_time += env.sim.time - sim0
        episode += 1
    cpu, wall = time.process_time() - c0, time.perf_counter() - t0
    return {
        "actions_cpu": done / cpu,
        "actions_wall": done / wall,
        "sim_cpu": sim_time / cpu,
        "sim_wall": sim_time / wall,
        "episodes": episode,
        "successes": successes,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--actions", type=int, default=120, help="actions per measurement")
    args = parser.parse_args()
    print(f"goal: >= {GOAL_ACTIONS_PER_S:.0f} actions/s per core")
    header = f"{'config':36s} {'policy':7s} {'act/s cpu':>10s} {'act/s wall':>10s}"
    print(header + f" {'sim-s/s cpu':>11s} {'sim-s/s wall':>12s}  episodes (stood up)")
    for name, config in CONFIGS.items():
        env = StandupPoseEnv(config=config)
        for policy in ("manual", "random"):
            r = run(env, args.actions, manual=policy == "manual")
            print(
                f"{name:36s} {policy:7s} {r['actions_cpu']:10.1f} {r['actions_wall']:10.1f} "
                f"{r['sim_cpu']:11.1f} {r['sim_wall']:12.1f}  "
                f"{r['episodes']:.0f} ({r['successes']:.0f})  "
                f"{r['actions_cpu'] / GOAL_ACTIONS_PER_S:.2f}x goal"
            )
        env.close()


if __name__ == "__main__":
    main()
