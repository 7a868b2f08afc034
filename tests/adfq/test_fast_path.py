"""The fast path, ``learner.compile`` (the loss through ``torch.compile``), against the eager
path on the same batch: loss terms, priorities, gradients and the weights after one optimiser
step, for the MLP and the ATTN network, Deep ADFQ and DQN (thesis 5.2-5.3). Also: a compiled
loss never reuses another loss's graphs, and a failed compile falls back to eager with one
warning.
"""

from __future__ import annotations

import logging
import shutil

import gymnasium as gym
import pytest
import torch

from adfq.config import load_config
from adfq.nets import ATTN_MAP_SHAPE
from services.learner.core import LearnerCore

# obs dim, |A|, overrides: |A| = 2 takes the posterior's two-action branch, 12 the sorted one.
NETS = {
    "mlp": (4, 2, ["net.body=mlp", "net.hidden=[64]"]),
    "attn": (
        ATTN_MAP_SHAPE[0] * ATTN_MAP_SHAPE[1] * ATTN_MAP_SHAPE[2] + 8,
        12,
        ["net.body=attn", "net.hidden=[64,64]"],
    ),
}


def _compile_unavailable() -> str | None:
    """Why torch.compile cannot run on this machine, or None when it can."""
    if not torch._dynamo.is_inductor_supported():
        return "torch.compile's inductor does not support this Python or platform"
    from torch._inductor.cpp_builder import get_cpp_compiler

    try:
        compiler = get_cpp_compiler()
    except RuntimeError as exc:  # InvalidCxxCompiler: none of the configured ones exists
        return f"inductor finds no C++ compiler ({exc})"
    if shutil.which(compiler) is None:
        return f"inductor's C++ compiler ({compiler}) is not installed"
    return None


needs_compile = pytest.mark.skipif(
    _compile_unavailable() is not None, reason=str(_compile_unavailable())
)


def _batch(obs_dim: int, num_actions: int, seed: int = 0, batch: int = 32) -> dict:
    g = torch.Generator().manual_seed(seed)
    terminated = torch.rand(batch, generator=g) < 0.2
    terminated[0] = True
    return {
        "observation": torch.randn(batch, obs_dim, generator=g),
        "action": torch.randint(0, num_actions, (batch,), generator=g),
        "reward": torch.randn(batch, generator=g),
        "next_observation": torch.randn(batch, obs_dim, generator=g),
        "terminated": terminated,
        "truncated": torch.zeros(batch, dtype=torch.bool),
        "priority_weight": torch.rand(batch, generator=g) + 0.5,
    }


def _learners(kind: str, net: str, *extra: str) -> tuple[LearnerCore, LearnerCore, dict]:
    obs_dim, num_actions, overrides = NETS[net]
    space = gym.spaces.Box(-1.0, 1.0, (obs_dim,))
    settings = [f"algo.kind={kind}", *overrides, *extra]
    eager = LearnerCore(load_config(None, settings), space, num_actions)
    fast = LearnerCore(load_config(None, [*settings, "learner.compile=true"]), space, num_actions)
    return eager, fast, _batch(obs_dim, num_actions)


def _assert_same_update(eager: LearnerCore, fast: LearnerCore, batch: dict) -> None:
    """One update of each on ``batch`` gives the same results to float tolerance."""
    m_eager, p_eager = eager.update(batch)
    m_fast, p_fast = fast.update(batch)
    assert m_fast.keys() == m_eager.keys()
    for key, value in m_eager.items():
        assert m_fast[key] == pytest.approx(value, rel=1e-5, abs=1e-6), key
    torch.testing.assert_close(p_fast, p_eager, rtol=1e-5, atol=1e-6)
    for a, b in zip(eager.params, fast.params, strict=True):
        torch.testing.assert_close(b.grad, a.grad, rtol=1e-4, atol=1e-6)
    # Adam's first step moves each weight by about lr * sign(grad): equal to a few ulps.
    for key, value in eager.state_dict().items():
        torch.testing.assert_close(fast.state_dict()[key], value, rtol=1e-5, atol=1e-6)


@pytest.mark.slow
@needs_compile
@pytest.mark.parametrize("net", ["mlp", "attn"])
@pytest.mark.parametrize("kind", ["adfq", "dqn"])
def test_compiled_update_matches_eager(kind, net, caplog):
    eager, fast, batch = _learners(kind, net)
    for key, value in eager.state_dict().items():
        assert torch.equal(value, fast.state_dict()[key]), key
    with caplog.at_level(logging.WARNING):
        _assert_same_update(eager, fast, batch)
        # A second batch goes through the same graph (no recompile, no fallback).
        _assert_same_update(eager, fast, _batch(batch["observation"].shape[1], NETS[net][1], 1))
    assert not [r for r in caplog.records if "learner.compile" in r.getMessage()]


@pytest.mark.slow
@needs_compile
def test_compiled_double_estimator_matches_eager(caplog):
    """``algo.double_estimator`` (an online forward on s' without gradients, the posterior
    operator's optional selecting beliefs) compiles into the same one graph."""
    eager, fast, batch = _learners("adfq", "attn", "algo.double_estimator=true")
    with caplog.at_level(logging.WARNING):
        _assert_same_update(eager, fast, batch)
    assert not [r for r in caplog.records if "learner.compile" in r.getMessage()]


@pytest.mark.slow
@needs_compile
def test_a_compiled_loss_keeps_graphs_of_its_own(caplog):
    """Two losses of one shape but other hyperparameters: the second is not run through the
    first's graph (its guards leave the modules' attributes out)."""
    _, rho, batch = _learners("adfq", "mlp", "replay.prioritized=true")
    eager, sigma, _ = _learners("adfq", "mlp", "replay.prioritized=true", "algo.loss_on=sigma")
    rho.update(batch)
    with caplog.at_level(logging.WARNING):
        _assert_same_update(eager, sigma, batch)
    assert not [r for r in caplog.records if "learner.compile" in r.getMessage()]


def test_a_failed_compile_falls_back_to_eager_with_one_warning(monkeypatch, caplog):
    def broken(*args, **kwargs):
        def run(*args, **kwargs):
            raise torch._dynamo.exc.BackendCompilerFailed(
                lambda: None, RuntimeError("no C++ compiler"), None
            )

        return run

    monkeypatch.setattr(torch, "compile", broken)
    eager, fast, batch = _learners("adfq", "mlp")
    with caplog.at_level(logging.WARNING):
        for seed in range(3):
            m_eager, p_eager = eager.update(_batch(4, 2, seed))
            m_fast, p_fast = fast.update(_batch(4, 2, seed))
            assert m_fast == m_eager and torch.equal(p_fast, p_eager)
    warned = [r for r in caplog.records if "learner.compile" in r.getMessage()]
    assert len(warned) == 1 and "running eagerly" in warned[0].getMessage()


def test_compile_unavailable_at_construction_runs_eagerly(monkeypatch, caplog):
    def unsupported(*args, **kwargs):
        raise RuntimeError("torch.compile is not supported on this Python")

    monkeypatch.setattr(torch, "compile", unsupported)
    with caplog.at_level(logging.WARNING):
        eager, fast, batch = _learners("dqn", "mlp")
        m_eager, _ = eager.update(batch)
        m_fast, _ = fast.update(batch)
    assert m_fast == m_eager
    assert len([r for r in caplog.records if "learner.compile" in r.getMessage()]) == 1
