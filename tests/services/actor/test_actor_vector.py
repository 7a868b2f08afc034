"""The actor's vector envs (``services.actor.vector``): for a fixed seed, the transitions are the
ones the envs give stepped one by one in a list, across episode ends (true last observation, not
the reset one), for every env id the project registers; the async pool gives the sync ones."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import envs
from adfq.config import derive_seed, load_config
from envs.atari import ale_available
from services.actor import vector
from services.actor.core import ActorCore

LIMIT = 3
"""A short TimeLimit: every episode ends (truncated, or terminated earlier) within 3 steps."""
STEPS = LIMIT + 2
"""Enough for each env to end an episode and act once from its reset observation."""
SLOW = {"adfq/ATTN-v0", "adfq/StandupPose-v0", "adfq/Standup-v0", "ale:Breakout"}
ENV_IDS = [*envs._REGISTRY, *(["ale:Breakout"] if ale_available() else [])]


def _one_by_one(factory, seeds: list[int], actions: np.ndarray) -> list[tuple]:
    """What the actor did before vector envs: a list of envs, stepped and reset in turn."""
    singles = [factory() for _ in seeds]
    obs = [env.reset(seed=seed)[0] for env, seed in zip(singles, seeds, strict=True)]
    rows = []
    for step_actions in actions:
        for i, env in enumerate(singles):
            o, r, term, trunc, _ = env.step(int(step_actions[i]))
            rows.append((obs[i], int(step_actions[i]), float(r), o, bool(term), bool(trunc)))
            obs[i] = env.reset()[0] if term or trunc else o
    for env in singles:
        env.close()
    return rows


def _assert_same_rows(got: list[tuple], want: list[tuple]) -> None:
    assert len(got) == len(want)
    for n, (a, b) in enumerate(zip(got, want, strict=True)):
        np.testing.assert_array_equal(a[0], np.asarray(b[0], dtype=a[0].dtype), f"obs {n}")
        assert a[1:3] == b[1:3], f"action, reward {n}"
        np.testing.assert_array_equal(a[3], np.asarray(b[3], dtype=a[3].dtype), f"next obs {n}")
        assert a[4:] == b[4:], f"terminated, truncated {n}"


@pytest.mark.parametrize(
    "env_id", [pytest.param(i, marks=pytest.mark.slow) if i in SLOW else i for i in ENV_IDS]
)
def test_vector_step_gives_the_transitions_of_envs_stepped_one_by_one(env_id):
    kwargs = {"max_episode_steps": LIMIT}
    factory = envs.env_factory(env_id, kwargs)
    seeds = [11, 12]
    vec = vector.make_vector_env(factory, len(seeds), "sync")
    actions = np.random.default_rng(0).integers(vec.single_action_space.n, size=(STEPS, len(seeds)))
    obs = vector.reset(vec, seeds)
    rows = []
    for step_actions in actions:
        next_obs, reward, term, trunc, now, _ = vector.step(vec, step_actions)
        for i in range(len(seeds)):
            rows.append(
                (obs[i], int(step_actions[i]), float(reward[i]), next_obs[i], term[i], trunc[i])
            )
        obs = now
    vec.close()
    assert sum(r[4] or r[5] for r in rows) >= len(seeds)  # every env ended an episode
    _assert_same_rows(rows, _one_by_one(factory, seeds, actions))


def _cfg(*extra: str):
    return load_config(
        None,
        [
            "env.id=adfq/CartPole-v0",
            "env.num_envs=3",
            f"env.kwargs={{max_episode_steps = {LIMIT + 2}}}",
            "actor.transitions_per_message=1000",
            *extra,
        ],
    )


def _stream(actor: ActorCore, steps: int):
    for _ in range(steps):
        actor.act()
    return actor.take()


def test_actor_transitions_are_those_of_its_envs_stepped_one_by_one():
    """The actor's stored columns (obs, action, reward, next obs, terminated, truncated) equal a
    plain loop over the same seeded envs playing the same actions, across episode ends."""
    cfg = _cfg()
    actor = ActorCore(cfg, 2, incarnation=0)
    data = _stream(actor, 3 * (LIMIT + 2))
    seeds = [derive_seed(cfg.seed, "env", 2, i) for i in range(3)]
    actions = data["action"].view(-1, 3).numpy()
    want = _one_by_one(envs.env_factory(cfg.env.id, cfg.env.kwargs), seeds, actions)
    got = [
        (
            data["observation"][n].numpy(),
            int(data["action"][n]),
            float(data["next", "reward"][n]),
            data["next", "observation"][n].numpy(),
            bool(data["next", "terminated"][n]),
            bool(data["next", "truncated"][n]),
        )
        for n in range(len(data))
    ]
    # Rewards travel as float32; CartPole's are 1.0, exact either way.
    _assert_same_rows(got, want)
    ends = data["next", "done"].sum().item()
    assert ends >= 3 and len(actor.pop_episodes()) == ends
    assert actor.stats()["found_mean_100"] is None  # CartPole describes no target
    actor.close()


@pytest.mark.slow
def test_async_pool_runs_in_worker_processes_and_gives_the_sync_transitions():
    sync = ActorCore(_cfg(), 1, incarnation=0)
    pool = ActorCore(_cfg("env.vector=async"), 1, incarnation=0)
    workers = pool.envs.processes
    assert len(workers) == 3 and all(p.is_alive() for p in workers)
    a, b = _stream(sync, 12), _stream(pool, 12)
    assert a["next", "done"].any()
    for key, value in a.flatten_keys(".").items():
        assert torch.equal(b.flatten_keys(".")[key], value), key
    pool.close()
    sync.close()
    assert not any(p.is_alive() for p in workers)


def test_a_bad_vector_kind_names_the_field():
    with pytest.raises(ValueError, match="env.vector"):
        load_config(None, ["env.vector=fast"])


@pytest.mark.parametrize("kind", ["sync", pytest.param("async", marks=pytest.mark.slow)])
def test_an_episode_record_carries_the_envs_own_summary(kind):
    """A tracking env's last-step ``episode_summary`` reaches the actor's episode record, for
    the env it came from (the same as the env played alone with the same actions)."""
    cfg = load_config(
        None,
        [
            "env.id=adfq/TargetTracking-v1",
            "env.num_envs=2",
            "env.kwargs={episode_len = 4}",
            f"env.vector={kind}",
            "net.hidden=[16]",
            "actor.transitions_per_message=1000",
        ],
    )
    actor = ActorCore(cfg, 1, incarnation=0)
    data = _stream(actor, 9)
    episodes = actor.pop_episodes()
    found_mean = actor.stats()["found_mean_100"]
    actor.close()
    seeds = [derive_seed(cfg.seed, "env", 1, i) for i in range(2)]
    actions = data["action"].view(-1, 2).numpy()
    singles = [envs.env_factory(cfg.env.id, cfg.env.kwargs)() for _ in seeds]
    for env, seed in zip(singles, seeds, strict=True):
        env.reset(seed=seed)
    want = []
    for step_actions in actions:
        for i, env in enumerate(singles):
            *_, truncated, info = env.step(int(step_actions[i]))
            if truncated:
                want.append((i, info["episode_summary"]))
                env.reset()
    assert len(episodes) == len(want) == 4
    assert [(e["env"], e["summary"]) for e in episodes] == want
    assert found_mean == pytest.approx(np.mean([w[1]["found"] for w in want]))
