"""Benchmark: steps per second of the tracking envs and where a step spends its time.

For each variant (TargetTracking-v0/v1 and ATTN-v0 on empty and random obstacle maps, one and
two targets) it steps random actions on one core, resets included, and prints steps/s next to
the speed goals set for the tracking envs (v1 >= 2000, ATTN-v0 >= 500). Steps/s is given per
second of this process's CPU time (what one core delivers, even when other jobs share the
machine) and per wall-clock second. A second pass under cProfile gives each component's share
of the step time (profiling slows everything, so only the shares are read).

Usage: ``.venv/bin/python bench/tracking_env.py [--steps 3000]``
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import time

import numpy as np

from envs.tracking.envs import ATTNEnv, TargetTrackingV0Env, TargetTrackingV1Env

COMPONENTS = {
    "agent (SE(2) + collision)": ("agent.py", "se2_step"),
    "targets": ("targets.py", "step"),
    "sensor (FOV, LOS, noise)": ("sensor.py", ("observable", "measure")),
    "Kalman update/predict": ("belief.py", ("update", "predict", "logdet")),
    "ray cast": ("sensor.py", "cast_rays"),
    "visit map": ("visitmap.py", ("decay", "refresh")),
    "patches": ("visitmap.py", "patches"),
    "features": ("envs.py", "features"),
    "reset (map, init)": ("envs.py", "reset"),
}


def variants() -> list[tuple[str, type, dict]]:
    out = []
    for name, cls in (
        ("v0", TargetTrackingV0Env),
        ("v1", TargetTrackingV1Env),
        ("ATTN-v0", ATTNEnv),
    ):
        for map_name in ("empty", "train"):
            for n in (1, 2):
                out.append(
                    (f"{name} {map_name:5s} N={n}", cls, {"map_name": map_name, "num_targets": n})
                )
    return out


def run(env, steps: int, seed: int = 0) -> tuple[float, float]:
    """Steps per CPU second and per wall second of ``steps`` random steps."""
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    c0, t0 = time.process_time(), time.perf_counter()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(int(rng.integers(12)))
        if term or trunc:
            env.reset()
    cpu, wall = time.process_time() - c0, time.perf_counter() - t0
    return steps / max(cpu, 1e-9), steps / max(wall, 1e-9)


def shares(env, steps: int) -> dict[str, float]:
    prof = cProfile.Profile()
    prof.enable()
    run(env, steps)
    prof.disable()
    stats = pstats.Stats(prof).stats
    total = sum(v[2] for v in stats.values())
    out = {}
    for label, (fname, funcs) in COMPONENTS.items():
        funcs = (funcs,) if isinstance(funcs, str) else funcs
        cum = sum(
            v[3]
            for (file, _line, fn), v in stats.items()
            if os.path.basename(file) == fname and fn in funcs
        )
        out[label] = cum / total if total > 0 else 0.0
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3000, help="steps per variant")
    args = parser.parse_args()
    goal = {"v0": None, "v1": 2000.0, "ATTN-v0": 500.0}
    print(f"{'variant':24s} {'steps/s (CPU)':>14s} {'(wall)':>8s}  goal")
    for label, cls, kwargs in variants():
        sps, wall = run(cls(**kwargs), args.steps)
        g = goal[label.split()[0]]
        mark = "" if g is None else (f">= {g:.0f} ok" if sps >= g else f">= {g:.0f} MISSED")
        print(f"{label:24s} {sps:14.0f} {wall:8.0f}  {mark}")
    print("\nshare of step time per component (cProfile, cumulative; obstacle maps, N=1):")
    for label, cls in (("v1", TargetTrackingV1Env), ("ATTN-v0", ATTNEnv)):
        sh = shares(cls(map_name="train"), args.steps // 3)
        parts = "  ".join(f"{k} {v:5.1%}" for k, v in sh.items())
        print(f"{label:8s} {parts}")


if __name__ == "__main__":
    main()
