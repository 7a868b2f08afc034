"""The torch-free actor (``actor.network = "numpy"``): its process never loads torch, it acts
as the torch actor does with the same weights, and its flat columns go over the wire as the
torch actor's TensorDicts do."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch

from adfq.config import load_config
from services.actor.core import ActorCore
from services.plumbing import wire

_NO_TORCH = """
import sys
from services.actor.service import ActorService
from services.actor.core import ActorCore
from adfq.config import load_config
from services.plumbing import wire
cfg = load_config(None, ["seed=3"], base={preset!r})
core = ActorCore(cfg, 0, network="numpy")
for _ in range(5):
    core.act()
print(len(core.take()["action"]), "torch" in sys.modules, "tensordict" in sys.modules)
"""


@pytest.mark.parametrize("preset", ["cartpole", "attn"])
def test_the_numpy_actor_never_imports_torch(preset):
    """A top-level ``import torch`` anywhere on the actor's import path fails this."""
    out = subprocess.run(
        [sys.executable, "-c", _NO_TORCH.format(preset=preset)],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    assert out.stdout.split() == ["5", "False", "False"], out.stderr[-2000:]


@pytest.mark.parametrize(
    "overrides",
    [["algo.policy=thompson"], ["algo.kind=dqn", "algo.policy=egreedy"]],
)
def test_numpy_and_torch_actors_act_alike_with_the_same_weights(overrides):
    cfg = load_config(None, ["seed=5", *overrides], base="cartpole")
    twins = [ActorCore(cfg, 1, incarnation=0, network=n) for n in ("torch", "numpy")]
    torch_actor, numpy_actor = twins
    with torch.no_grad():
        for p in torch_actor.net.parameters():
            p.normal_(0.0, 0.5)
    weights = torch_actor.net.state_dict()
    torch_actor.set_weights(weights, 4)
    assert numpy_actor.set_weights({k: v.numpy() for k, v in weights.items()}, 4)
    assert not numpy_actor.set_weights({}, 4), "a version not newer must be ignored"
    for _ in range(300):
        torch_actor.act()
        numpy_actor.act()
    rows, columns = torch_actor.take(), numpy_actor.take()
    assert isinstance(columns, dict) and set(columns) == set(rows.flatten_keys(".").keys())
    for key, value in rows.flatten_keys(".").items():
        assert columns[key].dtype == value.numpy().dtype, key
        np.testing.assert_array_equal(columns[key], value.numpy(), err_msg=key)
    assert len(np.unique(columns["action"])) == 2, "the policy never explored"


def test_the_numpy_actor_acts_uniformly_until_its_first_weights():
    cfg = load_config(None, ["seed=0", "env.num_envs=4"], base="cartpole")
    actor = ActorCore(cfg, 0, incarnation=0, network="numpy")
    for _ in range(250):
        actor.act()
    columns = actor.take()
    assert (columns["weights_version"] == -1).all()
    share = np.bincount(columns["action"], minlength=2) / len(columns["action"])
    assert abs(share[0] - 0.5) < 0.06


def test_numpy_columns_round_trip_the_wire_as_a_tensordict():
    cfg = load_config(None, ["seed=0"], base="cartpole")
    actor = ActorCore(cfg, 0, incarnation=0, network="numpy")
    actor.set_weights({k: v.numpy() for k, v in _torch_weights(cfg).items()}, 0)
    for _ in range(cfg.actor.transitions_per_message):
        batch = actor.step()
    assert batch is not None and len(batch) == cfg.actor.transitions_per_message
    back = wire.decode(wire.encode(batch, "run"), wire.TransitionBatch, "run")
    assert len(back) == len(batch)
    assert torch.equal(
        back.data["next", "reward"].flatten(), torch.from_numpy(batch.data["next.reward"]).flatten()
    )
    assert back.data["next", "done"].dtype == torch.bool
    weights = wire.decode(
        wire.encode(wire.Weights(1, 1, _torch_weights(cfg)), "run"),
        wire.Weights,
        "run",
        numpy_tensors=True,
    )
    assert all(isinstance(v, np.ndarray) for v in weights.state_dict.values())
    payload = wire.encode(wire.Weights(2, 2, _torch_weights(cfg)), "run")
    # The first stored float32 1.0 (mu0 in the head's bias) becomes a NaN.
    nan_payload = payload.replace(np.float32(1.0).tobytes(), np.float32("nan").tobytes(), 1)
    with pytest.raises(wire.WireError, match="NaN"):
        wire.decode(nan_payload, wire.Weights, "run", numpy_tensors=True)


def _torch_weights(cfg):
    return ActorCore(cfg, 0, incarnation=0).net.state_dict()
