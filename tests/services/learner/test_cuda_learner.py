"""The learner on a GPU (``learner.device=cuda``) against the CPU learner on the same batch:
loss terms, priorities (handed back on the CPU, where replay keeps them) and the weights after
one Adam step, for the MLP and the ATTN network, Deep ADFQ and DQN. Skipped without CUDA."""

from __future__ import annotations

import gymnasium as gym
import pytest
import torch

from adfq.config import load_config
from services.learner.core import LearnerCore
from tests.adfq.test_fast_path import NETS, _batch

pytestmark = [
    pytest.mark.gpu,
    pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device"),
]


@pytest.mark.parametrize("net", ["mlp", "attn"])
@pytest.mark.parametrize("kind", ["adfq", "dqn"])
def test_a_cuda_update_matches_the_cpu_update(kind, net):
    obs_dim, num_actions, overrides = NETS[net]
    space = gym.spaces.Box(-1.0, 1.0, (obs_dim,))
    settings = [f"algo.kind={kind}", *overrides]
    cpu = LearnerCore(load_config(None, settings), space, num_actions)
    gpu = LearnerCore(load_config(None, [*settings, "learner.device=cuda"]), space, num_actions)
    batch = _batch(obs_dim, num_actions)
    m_cpu, p_cpu = cpu.update(batch)
    m_gpu, p_gpu = gpu.update(batch)
    assert p_gpu.device.type == "cpu"
    torch.testing.assert_close(p_gpu, p_cpu, rtol=1e-4, atol=1e-5)
    for key, value in m_cpu.items():
        assert m_gpu[key] == pytest.approx(value, rel=1e-4, abs=1e-5), key
    for key, value in cpu.state_dict().items():
        torch.testing.assert_close(gpu.state_dict()[key].cpu(), value, rtol=1e-4, atol=1e-5)
