"""The protocol registry of ``envs.protocols``: one protocol per env family, seeded episodes
that repeat exactly, and the section 5.4.1 CartPole settings."""

from __future__ import annotations

import pytest
import torch

import envs.protocols as protocols
from adfq.config import load_config
from envs.protocols import EvalProtocol, lookup, register, return_episodes
from services.evaluator.core import EvalSchedule, EvaluatorCore
from services.learner.core import LearnerCore


def test_registry_picks_one_protocol_per_family():
    assert lookup("adfq/ATTN-v0").name == "tracking"
    assert lookup("adfq/TargetTracking-v1").name == "tracking"
    assert lookup("adfq/ATTN-v0").headline == "protocol_J_bar"
    assert "planner" in lookup("adfq/ATTN-v0").baselines
    for cartpole in ("adfq/CartPole-v0", "adfq/StochasticCartPole-v0", "CartPole-v1"):
        assert lookup(cartpole).name == "cartpole"
    assert lookup("ale:Breakout").name == "atari"
    assert lookup("ale:Pong").name == "atari"
    assert lookup("adfq/Maze-v0").name == "tabular"
    assert lookup("adfq/Loop-v0").name == "tabular"
    assert lookup("Acrobot-v1") is protocols.DEFAULT
    assert lookup("adfq/CartPole-v0").baselines == {}


def test_register_exact_ids_and_longest_prefix(monkeypatch):
    monkeypatch.setattr(protocols, "_PROTOCOLS", protocols.registered())
    wide = EvalProtocol("wide", "return_mean", protocols._returns)
    narrow = EvalProtocol("narrow", "return_mean", protocols._returns)
    exact = EvalProtocol("exact", "return_mean", protocols._returns)
    register("test:", wide)
    register("test:Game*", narrow)
    register("test:GameTwo", exact)
    assert lookup("test:Other").name == "wide"
    assert lookup("test:GameOne").name == "narrow"
    assert lookup("test:GameTwo").name == "exact"
    register("test:", wide)  # the same entry again is fine
    with pytest.raises(ValueError, match="already registered"):
        register("test:", narrow)
    with pytest.raises(ValueError, match="must name"):
        register("*", wide)


def _weights(cfg, evaluator):
    learner = LearnerCore(cfg, evaluator.env.observation_space, evaluator.num_actions)
    return learner.state_dict()


def test_same_weights_same_numbers_in_every_evaluation_and_every_run():
    """The episode seeds belong to the protocol: runs with other seeds replay the same ones."""
    cfg = load_config(None, ["seed=1"], base="cartpole")
    first = EvaluatorCore(cfg)
    weights = _weights(cfg, first)
    a = first.evaluate(weights, version=3, step=100)
    assert first.evaluate(weights, version=3, step=100) == a
    other_run = EvaluatorCore(load_config(None, ["seed=7"], base="cartpole"))
    assert other_run.evaluate(weights, version=3, step=100) == a
    perturbed = {k: v + 0.5 * torch.randn_like(v) for k, v in weights.items()}
    b = first.evaluate(perturbed, version=4, step=200)
    assert (b["q_mean"], b["discounted_return_mean"]) != (a["q_mean"], a["discounted_return_mean"])


def test_cartpole_plays_five_episodes_at_eps_005_and_atari_takes_eps_from_config():
    cfg = load_config(None, ["evaluator.eps=0.5"], base="cartpole")
    result = EvaluatorCore(cfg).evaluate(_weights(cfg, EvaluatorCore(cfg)), version=0)
    assert (result["protocol"], result["episodes"], result["eps"]) == ("cartpole", 5, 0.05)
    assert {"q_mean", "discounted_return_mean", "return_std"} <= set(result)
    # The Atari protocol on a cheap env: its epsilon and episodes are the config's.
    atari = EvaluatorCore(cfg, protocol=lookup("ale:Breakout"))
    result = atari.evaluate(_weights(cfg, atari), version=0, episodes=3)
    assert (result["protocol"], result["episodes"], result["eps"]) == ("atari", 3, 0.5)


def test_tabular_protocol_bounds_episodes_at_one_and_a_half_optimal_paths():
    """Fig 4.8's semi-greedy episodes on Maze: at most ceil(1.5 x optimal path) steps."""

    class Uniform:
        def __init__(self, seed):
            self.rng = torch.Generator().manual_seed(seed)

        def act(self, obs):
            return int(torch.randint(4, (1,), generator=self.rng))

    cfg = load_config(None, ["env.id=adfq/Maze-v0", "evaluator.episodes=3"])
    ctx = protocols.EvalContext(cfg, lambda eps, seed: Uniform(seed))
    result = protocols.run_protocol(lookup(cfg.env.id), ctx)
    assert result["protocol"] == "tabular" and result["eps"] == 0.05
    assert 0 < result["length_mean"] <= result["bound"]
    assert result == protocols.run_protocol(lookup(cfg.env.id), ctx)
    assert (
        result["length_mean"]
        == return_episodes(ctx, 0.05, 3, max_steps=result["bound"])["length_mean"]
    )


def test_schedule_is_due_at_multiples_of_every_steps_and_counts_passed_ones():
    schedule = EvalSchedule(100)
    assert not schedule.due(99) and schedule.due(100)
    assert schedule.taken(100) == 0 and schedule.next_due == 200
    assert schedule.taken(150) == 0 and schedule.next_due == 200  # not due: nothing moves
    assert schedule.taken(470) == 2 and schedule.next_due == 500
    assert schedule.skipped == 2
    resumed = EvalSchedule(100, after=1234)
    assert resumed.next_due == 1300
