"""Evaluator core: runs published weights through their env family's protocol.

The protocol comes from ``envs.protocols.lookup(cfg.env.id)``: tracking (chapter 7: in-sight
at the run's q and v_max, navigation and discovery on training and unseen maps, two-target
when N = 2; J-bar, eta, discovery rate, collision attempts with their SDs), CartPole
(section 5.4.1: 5 episodes at epsilon = 0.05, with the Fig 5.6 overestimation inputs: the
mean predicted value of the chosen actions next to the mean discounted return collected from
those states), Atari (``evaluator.episodes`` at ``evaluator.eps``), tabular and the others.
The episode seeds and the policy's draws are the protocol's, the same at every evaluation,
so two evaluations of the same weights give the same numbers and curves compare across
versions and runs.

``EvalSchedule`` is the one schedule of inline and distributed runs: an evaluation is due at
every multiple of ``evaluator.every_steps`` env steps (transitions summed over all actors);
when several multiples pass during one evaluation, the next takes the newest weights once and
the passed ones are counted as skipped.

No sockets, no threads; the Zenoh evaluator service wraps it, with the network's numpy twin
(``evaluator.network``), so that process never imports torch.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal

import gymnasium as gym

from adfq.config import RunConfig
from adfq.policies import NetworkPolicy, build_acting_network
from envs.protocols import (
    SELECTION_BASE_SEED,
    EvalContext,
    EvalProtocol,
    lookup,
    run_protocol,
)

__all__ = ["EvalSchedule", "EvaluatorCore"]


class EvalSchedule:
    """Due at env steps ``every, 2 every, ...``; ``taken(step)`` moves past ``step``.

    Args:
        every: ``evaluator.every_steps``.
        after: the env step of the last evaluation (a resumed run), or 0.
    """

    def __init__(self, every: int, after: int = 0) -> None:
        if every < 1:
            raise ValueError(f"every_steps: must be >= 1 (got {every})")
        self.every = every
        self.next_due = (after // every + 1) * every
        self.skipped = 0

    def due(self, env_steps: int) -> bool:
        """Whether an evaluation is due at ``env_steps``."""
        return env_steps >= self.next_due

    def taken(self, env_steps: int) -> int:
        """Record an evaluation at ``env_steps``; returns the due points it stood in for
        beyond the first (also added to ``skipped``)."""
        if env_steps < self.next_due:
            return 0
        passed = (env_steps - self.next_due) // self.every + 1
        self.next_due += passed * self.every
        skipped = passed - 1
        self.skipped += skipped
        return skipped


class EvaluatorCore:
    """Evaluates published weights with the protocol of ``cfg.env.id``.

    Args:
        cfg: the run config.
        env_factory: builds one env (``envs.env_factory`` of ``cfg.env`` by default); it is
            used for the protocol's episodes that need no options of their own.
        protocol: instead of the registry's.
        network: "torch" plays the run's torch network, "numpy" its numpy twin
            (``adfq.numpy_nets``; the same outputs to float32 rounding, no torch import).
    """

    def __init__(
        self,
        cfg: RunConfig,
        env_factory: Callable[[], gym.Env] | None = None,
        protocol: EvalProtocol | None = None,
        network: Literal["torch", "numpy"] = "torch",
    ) -> None:
        from envs import env_factory as make

        self.cfg = cfg
        self.protocol = protocol or lookup(cfg.env.id)
        plain = env_factory or make(cfg.env.id, cfg.env.kwargs)
        self._plain = plain

        def make_env(**overrides: Any) -> gym.Env:
            if not overrides:
                return plain()
            return make(cfg.env.id, {**cfg.env.kwargs, **overrides})()

        self.make_env = make_env
        self.env = plain()
        space = self.env.action_space
        if not isinstance(space, gym.spaces.Discrete):
            raise ValueError(f"env {cfg.env.id}: needs a Discrete action space, got {space}")
        self.num_actions = int(space.n)
        self.network = network
        self.net = build_acting_network(cfg, self.env.observation_space, self.num_actions, network)

    def context(
        self,
        episodes: int | None = None,
        should_stop: Callable[[], bool] | None = None,
        base_seed: int = SELECTION_BASE_SEED,
    ) -> EvalContext:
        """The protocol context of the network as it is loaded now."""
        return EvalContext(
            self.cfg,
            lambda eps, seed: NetworkPolicy(self.net, eps, seed),
            self.make_env,
            episodes,
            should_stop or (lambda: False),
            base_seed,
        )

    def evaluate(
        self,
        state_dict: dict[str, Any],
        version: int,
        step: int | None = None,
        episodes: int | None = None,
        should_stop: Callable[[], bool] | None = None,
        *,
        report: bool = False,
        base_seed: int = SELECTION_BASE_SEED,
    ) -> dict[str, Any]:
        """Run the protocol with these weights.

        Args:
            state_dict: online network weights (``LearnerCore.state_dict()``; numpy arrays
                for the numpy network).
            version: their weights version (echoed in the result).
            step: the run's env step (echoed in the result).
            episodes: episodes per set instead of the config's.
            should_stop: polled between episodes (``envs.protocols.EvaluationStopped``).
            report: play the protocol's full thesis report instead of its live sets.
            base_seed: the tracking sets' seeds (the live default selects the best version
                on other episodes than the reported tables' ``REPORT_BASE_SEED``).

        Returns:
            ``version``, ``step``, ``protocol``, ``headline`` and the protocol's scalars
            (``return_mean``, ``return_std``, ``length_mean``, ``q_mean``,
            ``discounted_return_mean``, ...; see ``envs.protocols``).

        Raises:
            RuntimeError: weights that do not fit the network.
        """
        self.net.load_state_dict(state_dict)
        ctx = self.context(episodes, should_stop, base_seed)
        results = run_protocol(self.protocol, ctx, report)
        return {"version": version, "step": step, **results}
