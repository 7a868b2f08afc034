"""Inline trainer: bit-for-bit reproducibility, learning on CartPole, reproduce smoke run."""

from __future__ import annotations

import json

import pytest
import torch

from adfq.config import load_config
from reproduce.cartpole import run, summarise
from services.evaluator.core import EvaluatorCore
from services.learner.core import LearnerCore
from services.runners.inline import train


def _cfg(*extra: str):
    return load_config(
        None,
        [
            "learner.total_steps=1200",
            "learner.learning_starts=200",
            "evaluator.every_steps=600",
            "evaluator.episodes=2",
            *extra,
        ],
        base="cartpole",
    )


@pytest.mark.parametrize(
    "extra",
    [
        ("algo.policy=thompson", "replay.prioritized=true"),
        ("algo.kind=double_dqn", "env.num_envs=2", "learner.publish_every=5"),
        ("algo.policy=thompson", "algo.n_step=3", "env.num_envs=2"),
    ],
)
def test_same_seed_same_curve_bit_for_bit(extra):
    a = train(_cfg(*extra), progress=False)
    b = train(_cfg(*extra), progress=False)
    assert a.evals == b.evals and len(a.evals) == 2
    assert a.train == b.train
    assert a.updates == b.updates > 0
    for key, value in a.final_weights.items():
        assert torch.equal(value, b.final_weights[key]), key
    c = train(_cfg(*extra, "seed=1"), progress=False)
    assert any(not torch.equal(v, c.final_weights[k]) for k, v in a.final_weights.items())


def test_updates_per_step_multiplies_the_learner_updates():
    """Three updates per due env step (the replay ratio): three times the updates of the same
    run, its train log still every 100th update, and still bit-reproducible."""
    once = train(_cfg("learner.train_freq=2"), progress=False)
    thrice = train(_cfg("learner.train_freq=2", "learner.updates_per_step=3"), progress=False)
    assert once.updates > 0 and thrice.updates == 3 * once.updates
    assert len(thrice.train) == thrice.updates // 100
    again = train(_cfg("learner.train_freq=2", "learner.updates_per_step=3"), progress=False)
    assert again.train == thrice.train


@pytest.mark.slow
def test_adfq_learns_cartpole_within_a_small_budget():
    # A random policy averages ~22 on CartPole and the untrained greedy one ~9. At 6 000 steps
    # every seed tried (0-3) passed 100 by a margin (best 166-200); at 4 000 one of four did not.
    cfg = load_config(
        None,
        [
            "env.id=adfq/CartPole-v0",
            "learner.lr=3e-3",
            "learner.target_update_every=100",
            "learner.learning_starts=500",
            "learner.total_steps=6000",
            "algo.eps_fraction=0.3",
            "evaluator.every_steps=1000",
        ],
        base="cartpole",
    )
    evaluator = EvaluatorCore(cfg)
    untrained = LearnerCore(cfg, evaluator.env.observation_space, evaluator.num_actions)
    before = evaluator.evaluate(untrained.state_dict(), 0)["return_mean"]
    history = train(cfg, progress=False)
    returns = [e["return_mean"] for e in history.evals]
    assert before < 30
    assert max(returns) > 100, returns
    assert sum(returns) / len(returns) > 2 * before, returns
    # The beliefs move from their prior N(0, 30^2) toward the returns actually collected.
    assert history.evals[-1]["q_mean"] > 5.0
    assert history.train[-1]["sigma_mean"] < 30.0


def test_reproduce_cartpole_quick_smoke(tmp_path):
    out = run(
        quick=True,
        steps=1000,
        run_dir=tmp_path / "cp",
        algos=["adfq-ts", "dqn"],
        envs=["stochastic"],
        progress=False,
    )
    for name in ("fig5_3_cartpole.png", "fig5_6_overestimation.png", "results.md", "results.json"):
        assert (out / name).stat().st_size > 0, name
    runs = json.loads((out / "results.json").read_text())
    assert {(r["algo"], r["seed"]) for r in runs} == {("adfq-ts", 0), ("dqn", 0)}
    assert all(len(r["evals"]) == 2 for r in runs)
    text = (out / "results.md").read_text()
    assert "ADFQ-TS" in text and "DQN" in text and "Hyperparameters" in text
    assert (out / "config-stochastic-adfq-ts.toml").exists()
    with pytest.raises(ValueError, match="unknown"):
        run(quick=True, algos=["sarsa"], run_dir=tmp_path / "x", progress=False)


def test_summary_statistics():
    evals = [
        {"step": s, "return_mean": m} for s, m in [(2, 50.0), (4, 200.0), (6, 150.0), (8, 200.0)]
    ]
    never = [{"step": 2, "return_mean": 20.0}]
    s = summarise(
        [
            {"env": "e", "algo": "dqn", "evals": evals},
            {"env": "e", "algo": "dqn", "evals": never},
        ]
    )[("e", "dqn")]
    assert s["first"] == [4, None]
    assert s["stay"][0] == pytest.approx(2 / 3)
    assert s["final"] == [200.0, 20.0]


def test_prefilled_transitions_are_what_the_learner_samples():
    """``train(prefill=)`` puts the transitions into the replay before the first step: a prefill
    of terminal transitions with reward 100 (many times what CartPole pays) pulls the learned
    values up, and the same run without it stays at CartPole's scale."""
    from adfq.batches import transition_rows

    cfg = _cfg("learner.total_steps=600", "evaluator.every_steps=600")
    n = 5_000
    obs = torch.zeros(n, 4)
    prefill = transition_rows(
        obs,
        torch.zeros(n, dtype=torch.int64),
        torch.full((n,), 100.0),
        obs,
        torch.ones(n, dtype=torch.bool),
        torch.zeros(n, dtype=torch.bool),
        -1,
    )
    plain = train(cfg, progress=False)
    filled = train(cfg, progress=False, prefill=prefill)
    assert plain.train and filled.train
    assert filled.train[-1]["q_mean"] > 10 * max(1.0, plain.train[-1]["q_mean"])
