"""The stand-up evaluation protocol of thesis 3.6.3: 15 fixed fallen poses, success and speed.

Each trial drops the robot in one seeded fallen pose (``EVAL_STARTS``: seeds 9000 … 9014,
prone and supine alternating, the env's own random limbs) and runs a policy until it stands
(success) or the env's step limit truncates. The thesis reports the failures among 15 trials
and, per trial, 1 / transitions (Fig 3.6, higher is faster). ``ManualMotion`` is the manual
baseline: M_F when the robot lies on its chest (pitch ≥ 0), M_B otherwise, played in order.
``protocol_results`` is the evaluator's stand-up protocol (registered in ``envs.protocols``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from envs.standup.body.spec import N_JOINTS
from envs.standup.poses import M_B, M_F, KeyPose

N_TRIALS = 15
EVAL_STARTS: tuple[tuple[int, str], ...] = tuple(
    (9000 + i, "prone" if i % 2 == 0 else "supine") for i in range(N_TRIALS)
)
"""(reset seed, side) of the 15 fixed fallen poses."""

Policy = Callable[[np.ndarray, int], int]
"""policy(observation, step index within the trial) -> action."""


class ManualMotion:
    """The manual stand-up (M_F from prone, M_B from supine) on an env's action table.

    Raises:
        ValueError: if the table lacks a key pose of M_F or M_B.
    """

    def __init__(self, action_poses: Sequence[KeyPose]) -> None:
        def index(pose: KeyPose) -> int:
            for i, k in enumerate(action_poses):
                if k is pose or k.name == pose.name:
                    return i
            raise ValueError(f"action table: lacks the manual motion's pose {pose.name!r}")

        self.forward = [index(k) for k in M_F]
        self.backward = [index(k) for k in M_B]
        self._plan = self.forward

    def __call__(self, obs: np.ndarray, step: int) -> int:
        if step == 0:
            self._plan = self.forward if obs[N_JOINTS + 1] >= 0 else self.backward
        return self._plan[min(step, len(self._plan) - 1)]


def run_trial(env: Any, policy: Policy, seed: int, side: str) -> dict[str, Any]:
    """One trial from the fallen pose (seed, side); the env's step limit ends a failure.

    Returns:
        {"seed", "side", "success", "transitions", "return", "actions"}.
    """
    obs, _ = env.reset(seed=seed, options={"side": side})
    actions: list[int] = []
    ret = 0.0
    while True:
        a = int(policy(obs, len(actions)))
        actions.append(a)
        obs, reward, terminated, truncated, _ = env.step(a)
        ret += float(reward)
        if terminated or truncated:
            break
    return {
        "seed": seed,
        "side": side,
        "success": bool(terminated),
        "transitions": len(actions),
        "return": ret,
        "actions": actions,
    }


def evaluate(
    env: Any, policy: Policy, starts: Sequence[tuple[int, str]] = EVAL_STARTS
) -> list[dict[str, Any]]:
    """``run_trial`` from every start, in order."""
    return [run_trial(env, policy, seed, side) for seed, side in starts]


def summarise(trials: Sequence[dict[str, Any]]) -> dict[str, float]:
    """successes, success_rate and mean_transitions (over the successful trials; NaN if none)."""
    wins = [t["transitions"] for t in trials if t["success"]]
    return {
        "trials": float(len(trials)),
        "successes": float(len(wins)),
        "success_rate": len(wins) / len(trials) if trials else float("nan"),
        "mean_transitions": float(np.mean(wins)) if wins else float("nan"),
    }


def protocol_results(ctx: Any) -> dict[str, float | int | None]:
    """The evaluator's stand-up protocol: the policy of ``ctx`` (an ``envs.protocols``
    ``EvalContext``) at ``evaluator.eps`` from the first ``ctx.episodes`` (else
    ``evaluator.episodes``, 15 in the standup preset) fixed fallen poses.

    Returns:
        ``episodes``, ``eps``, ``success_rate`` (the headline), ``successes``,
        ``mean_transitions`` (None when none stood up), ``speed`` (mean of 1 / transitions,
        0 for a failure: Fig 3.6's y-axis) and ``return_mean`` / ``return_std``.
    """
    from adfq.config import derive_seed

    eps = ctx.cfg.evaluator.eps
    starts = EVAL_STARTS[: ctx.episodes or ctx.cfg.evaluator.episodes]
    env = ctx.env()
    agent = ctx.make_policy(eps, derive_seed(0, "standup", "policy"))
    trials = []

    def policy(obs: np.ndarray, step: int) -> int:
        if step == 0 and hasattr(agent, "reset"):
            agent.reset(env)
        return int(agent.act(obs))

    try:
        for seed, side in starts:
            ctx.check_stop()
            trials.append(run_trial(env, policy, seed, side))
    finally:
        env.close()
    s = summarise(trials)
    returns = [t["return"] for t in trials]
    return {
        "episodes": len(trials),
        "eps": eps,
        "success_rate": s["success_rate"],
        "successes": int(s["successes"]),
        "mean_transitions": None if np.isnan(s["mean_transitions"]) else s["mean_transitions"],
        "speed": float(np.mean([t["success"] / t["transitions"] for t in trials])),
        "return_mean": float(np.mean(returns)),
        "return_std": float(np.std(returns)),
    }
