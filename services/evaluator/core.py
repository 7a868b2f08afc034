"""Evaluator core: runs the current weights for a few episodes on fixed seeds (thesis 5.4.1:
every 2000 steps, 5 episodes, epsilon-greedy with epsilon = 0.05 on the greedy policy argmax mu).

Besides the returns it measures the overestimation of Fig 5.6: the mean predicted value of the
chosen actions along the evaluation episodes (mu(s, a) for ADFQ, Q(s, a) for DQN) next to the
mean discounted return actually collected from those states onward (a truncated episode's tail
beyond the time limit is not counted). The episode seeds and the policy's random draws are the
same at every evaluation, so two evaluations of the same weights give the same numbers.

On the chapter-7 tracking envs it also runs a slice of the section 7.4.3 protocol on fixed
seeds (``evaluator.protocol_episodes`` per set, epsilon-greedy on the means with
``evaluator.eps``): the normalised
information J-bar of the in-sight set at q = 0.02 and the discovery rate and collision
attempts of the navigation set on training maps, so a live run shows whether it learns to
track and to find a target; ``adfq-train reproduce tracking`` runs the whole protocol.

No sockets, no threads; the Zenoh evaluator service wraps it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from adfq.config import RunConfig, derive_seed
from adfq.nets import build_network
from adfq.policies import Policy

__all__ = ["EvaluatorCore", "TRACKING_ENVS"]

TRACKING_ENVS = ("adfq/ATTN-v0", "adfq/TargetTracking-v1")
"""Env ids evaluated with the chapter-7 protocol slice as well as by their return."""
PROTOCOL_SETS = {"in-sight/q=0.02": "insight", "navigation/train": "navigation"}
"""Chapter-7 sets of the live evaluation -> the prefix of their result keys."""


class _NetworkPolicy:
    """``act(obs)``: epsilon-greedy on the network's means (the protocol's evaluation policy).

    Epsilon (the author's ``test_eps``, 0.05) matters here: a purely greedy policy repeats one
    bad choice against a wall for the rest of a tracking episode.
    """

    def __init__(self, net: torch.nn.Module, policy: Policy) -> None:
        self.net = net
        self.policy = policy

    def act(self, obs: Any) -> int:
        with torch.no_grad():
            out = self.net(torch.as_tensor(np.asarray(obs, dtype=np.float32)).unsqueeze(0))
        values = out[0] if isinstance(out, tuple) else out
        return int(self.policy(values, 0)[0])


class EvaluatorCore:
    """Evaluates published weights on ``cfg.evaluator.episodes`` fixed-seed episodes.

    Args:
        cfg: the run config.
        env_factory: builds one env (``envs.env_factory`` of ``cfg.env`` by default).
    """

    def __init__(self, cfg: RunConfig, env_factory: Callable[[], gym.Env] | None = None) -> None:
        if env_factory is None:
            from envs import env_factory as make

            env_factory = make(cfg.env.id, cfg.env.kwargs)
        self.cfg = cfg
        self.env = env_factory()
        space = self.env.action_space
        if not isinstance(space, gym.spaces.Discrete):
            raise ValueError(f"env {cfg.env.id}: needs a Discrete action space, got {space}")
        self.num_actions = int(space.n)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(derive_seed(cfg.seed, "eval-net"))
            self.net = build_network(cfg, self.env.observation_space, self.num_actions)
        self.net.eval().requires_grad_(False)
        self.seeds = [
            derive_seed(cfg.seed, "eval-episode", i) for i in range(cfg.evaluator.episodes)
        ]
        self.protocol_sets: list[Any] = []
        if cfg.env.id in TRACKING_ENVS and cfg.evaluator.protocol_episodes > 0:
            from envs.tracking.evaluation import protocol_sets

            chosen = protocol_sets(
                episodes=cfg.evaluator.protocol_episodes, protocols=("in-sight", "navigation")
            )
            self.protocol_sets = [s for s in chosen if s.label in PROTOCOL_SETS]

    def _protocol(self) -> dict[str, float]:
        """The chapter-7 slice (empty for other envs): J-bar, discovery, collision attempts."""
        if not self.protocol_sets:
            return {}
        import gymnasium

        from envs.tracking.evaluation import evaluate

        def make(**kwargs: Any) -> gym.Env:
            return gymnasium.make(f"envs:{self.cfg.env.id}", **{**self.cfg.env.kwargs, **kwargs})

        policy = Policy(
            "egreedy",
            seed=derive_seed(self.cfg.seed, "eval-protocol-policy"),
            fixed_eps=self.cfg.evaluator.eps,
        )
        rows = evaluate(
            {"learner": _NetworkPolicy(self.net, policy)},
            self.protocol_sets,
            make_env=make,
            progress=False,
        )
        out: dict[str, float] = {}
        for label, prefix in PROTOCOL_SETS.items():
            mine = [r for r in rows if r["set"] == label]
            if not mine:
                continue
            if prefix == "insight":
                out["insight_J_bar"] = float(np.mean([r["J_bar"] for r in mine]))
            else:
                out[f"{prefix}_discovery"] = float(np.mean([r["discovered"] for r in mine]))
                out[f"{prefix}_collisions"] = float(np.mean([r["collisions"] for r in mine]))
        return out

    def evaluate(
        self, state_dict: dict[str, torch.Tensor], version: int, step: int | None = None
    ) -> dict[str, Any]:
        """Run the evaluation episodes with these weights.

        Args:
            state_dict: online network weights (``LearnerCore.state_dict()``).
            version: their weights version (echoed in the result).
            step: the run's env step (echoed in the result).

        Returns:
            dict with version, step, returns (list), return_mean, return_std, length_mean,
            q_mean (mean predicted value of the chosen actions) and discounted_return_mean;
            on chapter-7 envs also insight_J_bar, navigation_discovery and
            navigation_collisions.
        """
        self.net.load_state_dict(state_dict)
        gamma = self.cfg.algo.gamma
        policy = Policy(
            "egreedy",
            seed=derive_seed(self.cfg.seed, "eval-policy"),
            fixed_eps=self.cfg.evaluator.eps,
        )
        returns: list[float] = []
        lengths: list[int] = []
        q_values: list[float] = []
        disc_returns: list[float] = []
        for seed in self.seeds:
            obs, _ = self.env.reset(seed=seed)
            rewards: list[float] = []
            while True:
                x = torch.as_tensor(np.asarray(obs)).unsqueeze(0)
                with torch.no_grad():
                    out = self.net(x)
                values = out[0] if isinstance(out, tuple) else out
                action = int(policy(values, 0)[0])
                q_values.append(float(values[0, action]))
                obs, reward, terminated, truncated, _ = self.env.step(action)
                rewards.append(float(reward))
                if terminated or truncated:
                    break
            returns.append(sum(rewards))
            lengths.append(len(rewards))
            g = 0.0
            tail = []
            for r in reversed(rewards):
                g = r + gamma * g
                tail.append(g)
            disc_returns.extend(reversed(tail))
        return {
            "version": version,
            "step": step,
            "returns": returns,
            "return_mean": float(np.mean(returns)),
            "return_std": float(np.std(returns)),
            "length_mean": float(np.mean(lengths)),
            "q_mean": float(np.mean(q_values)),
            "discounted_return_mean": float(np.mean(disc_returns)),
            **self._protocol(),
        }
