"""Actor core: acts in its environments with a CPU copy of the network and emits transitions
(the experience-generation half of DQN / Deep ADFQ, thesis 5.2-5.4; Ape-X-style actors).

No sockets, no threads: the Zenoh actor service calls ``set_weights`` when a newer weights version
arrives (a cheap in-place copy) and ``step`` in its loop, and encodes every returned
``wire.TransitionBatch``. The envs are one gymnasium vector env (``env.vector``: sync, or
async with a worker process per env; ``services.actor.vector``), each seeded from (run seed,
actor id, env index) once; later resets draw from each env's own seeded generator, so an
actor's stream is reproducible and the same either way. The
behaviour policy is Thompson sampling or epsilon-greedy (annealed on the run's global step estimate
``local env steps x num_actors``, or a fixed Ape-X epsilon per actor).

Transitions are TensorDicts [N] (N = envs x steps; with the numpy network, the same columns
flat, ``adfq.batches.transition_columns``) in the one layout the replay stores and the
loss reads (``services.plumbing.wire.TRANSITION_COLUMNS``): ``observation`` (float32, or uint8 for
images),
``action`` int64, ``next`` with ``observation`` (the true next observation, also at an episode
end), ``reward`` [N, 1] float32, ``done`` / ``terminated`` / ``truncated`` [N, 1] bool, and
``weights_version`` int64 (the version that chose the action; -1 before any weights arrived).
"""

from __future__ import annotations

import os
import time
from collections import deque
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Literal

import gymnasium as gym
import numpy as np

from adfq.actions import LinearSchedule, Policy, apex_epsilon, rho_bounds
from adfq.batches import transition_columns, transition_rows
from adfq.config import EnvConfig, RunConfig, derive_seed
from adfq.nstep import NStepWindow
from adfq.numpy_nets import NumpyNetwork
from adfq.policies import build_acting_network, network_outputs
from envs import env_factory
from services.actor import vector
from services.plumbing import wire

if TYPE_CHECKING:
    from tensordict import TensorDict

__all__ = ["ActorCore", "make_env_factory"]


def make_env_factory(env_cfg: EnvConfig) -> Callable[[], gym.Env]:
    """A zero-argument constructor of the configured env (see ``envs.env_factory``)."""
    return env_factory(env_cfg.id, env_cfg.kwargs)


class ActorCore:
    """Steps ``cfg.env.num_envs`` environments with the latest weights it was given.

    Args:
        cfg: the run config.
        actor_id: 0 .. num_actors - 1 (seeds and the Ape-X epsilon depend on it).
        env_factory: builds one env (``make_env_factory(cfg.env)`` by default); with
            ``env.vector = "async"`` it must pickle.
        incarnation: identifies this start of the actor; a fresh random value by default so a
            restarted actor is told apart from the old one by replay.
        network: "torch" acts with the run's torch network (seeded initial weights until the
            first ``set_weights``; transitions are TensorDicts); "numpy" with its numpy twin
            (``adfq.numpy_nets``), which never imports torch: uniformly random actions until
            the first weights, transitions as flat numpy columns (``actor.network``).

    Raises:
        ValueError: when the env's action space is not Discrete.
    """

    def __init__(
        self,
        cfg: RunConfig,
        actor_id: int = 0,
        env_factory: Callable[[], gym.Env] | None = None,
        *,
        incarnation: int | None = None,
        network: Literal["torch", "numpy"] = "torch",
    ) -> None:
        self.cfg = cfg
        self.network = network
        self.actor_id = actor_id
        self.incarnation = (
            incarnation if incarnation is not None else int.from_bytes(os.urandom(6), "little")
        )
        self.version = -1
        schedule = LinearSchedule(
            cfg.algo.eps_start, cfg.algo.eps_end, cfg.algo.eps_fraction, cfg.learner.total_steps
        )
        fixed = (
            apex_epsilon(
                actor_id, cfg.actor.num_actors, cfg.actor.apex_eps_base, cfg.actor.apex_eps_alpha
            )
            if cfg.actor.apex_eps
            else None
        )
        self.policy = Policy(
            cfg.algo.policy,
            seed=derive_seed(cfg.seed, "actor-policy", actor_id),
            schedule=schedule,
            fixed_eps=fixed,
            thompson_draw=cfg.algo.thompson_draw,
            rho_bounds=rho_bounds(cfg.algo.var_floor, cfg.algo.var_ceiling),
        )
        self.num_envs = cfg.env.num_envs
        self.envs = vector.make_vector_env(
            env_factory or make_env_factory(cfg.env), self.num_envs, cfg.env.vector
        )
        try:
            self._build(cfg, actor_id)
        except BaseException:
            self.envs.close()  # an async pool's workers would outlive a failed start
            raise
        self._ep_return = [0.0] * self.num_envs
        self._ep_length = [0] * self.num_envs
        self.env_steps = 0
        self.episodes = 0
        self.recent_returns: deque[float] = deque(maxlen=100)
        self.recent_found: deque[float] = deque(maxlen=100)
        self._finished: list[dict[str, Any]] = []
        self._pending: list[_Step] = []
        self._pending_count = 0
        self._window = (
            NStepWindow(cfg.algo.n_step, cfg.algo.gamma, self.num_envs)
            if cfg.algo.n_step > 1
            else None
        )
        self.seq = 0
        self._rate_t0 = time.perf_counter()
        self._rate_steps0 = 0

    def _build(self, cfg: RunConfig, actor_id: int) -> None:
        """The network that fits the envs' spaces, and the envs' first, seeded observations."""
        space = self.envs.single_action_space
        if not isinstance(space, gym.spaces.Discrete):
            raise ValueError(f"env {cfg.env.id}: needs a Discrete action space, got {space}")
        self.num_actions = int(space.n)
        self.observation_space = self.envs.single_observation_space
        seed = derive_seed(cfg.seed, "actor-net", actor_id)
        self.net = build_acting_network(
            cfg, self.observation_space, self.num_actions, self.network, seed
        )
        self._obs = vector.reset(
            self.envs, [derive_seed(cfg.seed, "env", actor_id, i) for i in range(self.num_envs)]
        )

    @property
    def global_step(self) -> int:
        """Estimate of the run's total env steps: this actor's steps x the number of actors."""
        return self.env_steps * self.cfg.actor.num_actors

    def set_weights(self, state_dict: dict[str, Any], version: int) -> bool:
        """Adopt weights (tensors, or numpy arrays for the numpy network) if ``version`` is
        newer than the current one.

        Returns:
            True if swapped, False if the version was not newer (stale or repeated message).

        Raises:
            RuntimeError: when the state dict does not fit the network (missing keys, shapes).
        """
        if version <= self.version:
            return False
        self.net.load_state_dict(state_dict)
        self.version = version
        return True

    def step_envs(self) -> TensorDict | dict[str, np.ndarray]:
        """Act once in every env; the transitions of this step, [E] (layout in module doc)."""
        return self._rows([self._act()])

    def act(self) -> None:
        """Act once in every env and keep the transitions for the next ``take``: many steps
        become one TensorDict (one replay insert) instead of one each."""
        step = self._act()
        self._pending.append(step)
        self._pending_count += len(step[1])

    def take(self) -> TensorDict | dict[str, np.ndarray] | None:
        """The transitions of every ``act`` since the last ``take``/``flush``, [N] in step
        order, or None if there are none."""
        if not self._pending_count:  # nothing yet, or n-step steps that completed nothing
            self._pending = []
            return None
        data = self._rows(self._pending)
        self._pending = []
        self._pending_count = 0
        return data

    def _act(self) -> _Step:
        """Act once in every env: the transitions this step completes (one per env, or with
        ``algo.n_step`` > 1 the n-step ones of ``adfq.nstep``), as numpy arrays and Python
        lists (the tensors are made once per TensorDict, in ``_rows``)."""
        obs = self._obs
        chosen = self._choose(obs)
        next_obs, reward, term, trunc, self._obs, summaries = vector.step(self.envs, chosen)
        actions, rewards = chosen.tolist(), reward.tolist()
        terms, truncs = term.tolist(), trunc.tolist()
        for i in range(self.num_envs):
            self._ep_return[i] += rewards[i]
            self._ep_length[i] += 1
            if terms[i] or truncs[i]:
                self._end_episode(i, truncs[i] and not terms[i], summaries.get(i))
        self.env_steps += self.num_envs
        if self._window is not None:
            return self._window.push(obs, actions, rewards, next_obs, terms, truncs, self.version)
        return obs, actions, rewards, next_obs, terms, truncs, self.version

    def _choose(self, obs: np.ndarray) -> np.ndarray:
        """[E] int64 actions of the behaviour policy for observations [E, *obs]."""
        if isinstance(self.net, NumpyNetwork) and not self.net.loaded:
            return self.policy.uniform(self.num_envs, self.num_actions)
        return self.policy(network_outputs(self.net, obs), self.global_step)

    def _rows(self, steps: list[_Step]) -> TensorDict | dict[str, np.ndarray]:
        """The transitions [N] (N = steps x envs, in step order) of some ``_act`` results: a
        TensorDict, or flat numpy columns for the numpy network."""
        columns = _columns(steps)
        build = transition_columns if self.network == "numpy" else transition_rows
        return build(*columns)

    def _end_episode(self, i: int, truncated: bool, summary: dict | None) -> None:
        self.episodes += 1
        self.recent_returns.append(self._ep_return[i])
        record = {
            "env": i,
            "return": self._ep_return[i],
            "length": self._ep_length[i],
            "truncated": truncated,
            "env_steps": self.env_steps + self.num_envs,
            "version": self.version,
        }
        if summary is not None:
            record["summary"] = summary
            if "found" in summary:
                self.recent_found.append(summary["found"])
        self._finished.append(record)
        self._ep_return[i] = 0.0
        self._ep_length[i] = 0

    def step(self) -> wire.TransitionBatch | None:
        """``step_envs`` and buffer; a batch once ``transitions_per_message`` are ready."""
        self.act()
        if self._pending_count >= self.cfg.actor.transitions_per_message:
            return self.flush()
        return None

    def flush(self) -> wire.TransitionBatch | None:
        """The buffered transitions as one batch, stamped with this actor's id, incarnation,
        next sequence number and oldest weights version (None if nothing is buffered)."""
        # One TensorDict per message, not per step: the steps' columns are joined first.
        data = self.take()
        if data is None:
            return None
        batch = wire.TransitionBatch(
            actor_id=str(self.actor_id),
            incarnation=str(self.incarnation),
            seq=self.seq,
            weights_version=int(data["weights_version"].min()),
            env_id=self.cfg.env.id,
            data=data,
        )
        self.seq += 1
        return batch

    def close(self) -> None:
        """Close the envs (and, with ``env.vector = "async"``, end their worker processes)."""
        self.envs.close()

    def pop_episodes(self) -> list[dict[str, Any]]:
        """Episodes finished since the last call: env, return, length, truncated, version, and
        ``summary`` where the env describes its episodes (``vector.SUMMARY_KEY``)."""
        out, self._finished = self._finished, []
        return out

    def stats(self) -> dict[str, Any]:
        """Throughput and episode statistics; the steps/s window restarts at every call."""
        now = time.perf_counter()
        elapsed = max(now - self._rate_t0, 1e-9)
        rate = (self.env_steps - self._rate_steps0) / elapsed
        self._rate_t0, self._rate_steps0 = now, self.env_steps
        returns = list(self.recent_returns)
        return {
            "actor_id": self.actor_id,
            "incarnation": self.incarnation,
            "env_steps": self.env_steps,
            "episodes": self.episodes,
            "steps_per_s": rate,
            "version": self.version,
            "seq": self.seq,
            "epsilon": self.policy.epsilon(self.global_step),
            "return_mean_100": float(np.mean(returns)) if returns else None,
            "last_return": returns[-1] if returns else None,
            "found_mean_100": float(np.mean(self.recent_found)) if self.recent_found else None,
        }


_Step = tuple[
    np.ndarray, list[int], list[float], np.ndarray, list[bool], list[bool], int | list[int]
]
"""One ``_act``: obs [M, *obs], actions, rewards, next obs [M, *obs], terminated, truncated,
and the weights version (one for the step, or one per row for n-step transitions)."""


def _columns(steps: list[_Step]) -> tuple[np.ndarray, ...]:
    """obs, actions, rewards, next obs, terminated, truncated, versions of some ``_act``
    results, each [N] (or [N, *obs]) in step order."""
    columns = list(zip(*steps, strict=True))
    if len(steps) == 1:
        obs, next_obs = columns[0][0], columns[3][0]
    else:
        obs, next_obs = np.concatenate(columns[0]), np.concatenate(columns[3])
    actions, rewards, terms, truncs = (
        [x for step in column for x in step]
        for column in (columns[1], columns[2], columns[4], columns[5])
    )
    versions = [
        x
        for v, step in zip(columns[6], columns[1], strict=True)
        for x in (v if isinstance(v, list) else [v] * len(step))
    ]
    return (
        obs,
        np.asarray(actions, dtype=np.int64),
        np.asarray(rewards, dtype=np.float32),
        next_obs,
        np.asarray(terms, dtype=bool),
        np.asarray(truncs, dtype=bool),
        np.asarray(versions, dtype=np.int64),
    )
