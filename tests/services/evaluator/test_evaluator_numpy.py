"""The torch-free evaluator (``evaluator.network = "numpy"``): its process never loads torch,
it scores weights exactly as the torch evaluator does, and its best checkpoint is the same
file."""

from __future__ import annotations

import logging
import subprocess
import sys

import torch
from safetensors.torch import load_file

from adfq.config import load_config
from services.evaluator.best import BestCheckpoint
from services.evaluator.core import EvaluatorCore

_NO_TORCH = """
import sys
import numpy as np
from services.evaluator.service import EvaluatorService
from services.evaluator.core import EvaluatorCore
from adfq.config import load_config
cfg = load_config(None, ["seed=0", "evaluator.episodes=1", "evaluator.protocol_episodes=1"],
                  base="attn")
core = EvaluatorCore(cfg, network="numpy")
rng = np.random.default_rng(0)
weights = {k: rng.normal(0, 0.05, s).astype(np.float32) for k, s in core.net.shapes.items()}
result = core.evaluate(weights, 1, 10)
print(result["protocol"], "torch" in sys.modules, "tensordict" in sys.modules)
"""


def test_the_numpy_evaluator_never_imports_torch():
    out = subprocess.run(
        [sys.executable, "-c", _NO_TORCH], capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["tracking", "False", "False"]


def _weights(core: EvaluatorCore) -> dict[str, torch.Tensor]:
    torch.manual_seed(0)
    with torch.no_grad():
        for p in core.net.parameters():
            p.normal_(0.0, 0.3)
    return core.net.state_dict()


def test_numpy_and_torch_evaluators_score_the_same_weights_alike(tmp_path):
    cfg = load_config(None, ["seed=2", "evaluator.episodes=4"], base="cartpole")
    torch_core = EvaluatorCore(cfg)
    numpy_core = EvaluatorCore(cfg, network="numpy")
    weights = _weights(torch_core)
    want = torch_core.evaluate(weights, 3, 100)
    got = numpy_core.evaluate({k: v.numpy() for k, v in weights.items()}, 3, 100)
    assert got["return_mean"] == want["return_mean"] and got["length_mean"] == want["length_mean"]
    assert abs(got["q_mean"] - want["q_mean"]) < 1e-4

    best = BestCheckpoint(tmp_path / "best.safetensors", logging.getLogger("test"))
    assert best.offer(got, {k: v.numpy() for k, v in weights.items()})
    saved = load_file(str(tmp_path / "best.safetensors"))
    assert saved.keys() == {f"net.{k}" for k in weights}
    for k, v in weights.items():
        assert torch.equal(saved[f"net.{k}"], v), k
    again = BestCheckpoint(tmp_path / "best.safetensors", logging.getLogger("test"))
    assert again.version == 3 and again.score == got["return_mean"]
    assert not again.offer(got, weights), "a tie keeps the earlier best"
