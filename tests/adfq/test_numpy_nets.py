"""The numpy forward pass agrees with the torch networks it mirrors, from their state dicts."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from adfq.nets import QBeliefNet, QNet, make_body
from adfq.numpy_nets import NumpyNetwork

CASES = [
    ("mlp", (4,), (64,), "valid"),
    ("mlp", (2, 6), (32, 16), "valid"),
    ("attn", (5 * 25 * 25 + 13,), (64, 32), "valid"),
    ("attn", (5 * 25 * 25 + 13,), (64, 32), "same"),
    ("nature_cnn", (4, 84, 84), (32,), "valid"),
]


def _trained_looking(net: torch.nn.Module) -> torch.nn.Module:
    """Every parameter random, so a zeroed head or bias cannot hide a wrong layer."""
    torch.manual_seed(0)
    with torch.no_grad():
        for p in net.parameters():
            p.normal_(0.0, 0.2)
    return net.eval()


@pytest.mark.parametrize("belief", [True, False])
@pytest.mark.parametrize(("body", "shape", "hidden", "padding"), CASES)
def test_numpy_forward_matches_torch(body, shape, hidden, padding, belief):
    torch_body = make_body(body, shape, hidden, padding)
    net = QBeliefNet(torch_body, 7, 1.0, 10.0) if belief else QNet(torch_body, 7)
    net = _trained_looking(net)
    twin = NumpyNetwork(body, shape, hidden, 7, belief=belief, conv_padding=padding)
    twin.load_state_dict({k: v.numpy() for k, v in net.state_dict().items()})
    rng = np.random.default_rng(1)
    dtype = np.uint8 if body == "nature_cnn" else np.float32
    obs = (rng.random((3, *shape)) * (255 if body == "nature_cnn" else 2)).astype(dtype)
    with torch.no_grad():
        expected = net(torch.from_numpy(obs))
    got = twin(obs)
    pairs = zip(expected, got, strict=True) if belief else [(expected, got)]
    for want, have in pairs:
        assert have.shape == (3, 7) and have.dtype == np.float32
        np.testing.assert_allclose(have, want.numpy(), rtol=1e-4, atol=1e-4)


def test_weights_that_do_not_fit_are_refused_by_name():
    twin = NumpyNetwork("mlp", (4,), (8,), 2, belief=True)
    net = QBeliefNet(make_body("mlp", (4,), (8,)), 2, 1.0, 10.0)
    weights = {k: v.numpy() for k, v in net.state_dict().items()}
    with pytest.raises(RuntimeError, match="missing \\['head.bias'\\]"):
        twin.load_state_dict({k: v for k, v in weights.items() if k != "head.bias"})
    with pytest.raises(RuntimeError, match="head.weight: shape"):
        twin.load_state_dict(weights | {"head.weight": np.zeros((4, 9), np.float32)})
    with pytest.raises(RuntimeError, match="no weights"):
        twin(np.zeros((1, 4), np.float32))
    assert not twin.loaded
    twin.load_state_dict(weights)
    mu, rho = twin(np.zeros((1, 4), np.float32))
    np.testing.assert_allclose(mu, 1.0)
    np.testing.assert_allclose(rho, -np.log(10.0), rtol=1e-6)


def test_the_evaluation_policy_feeds_uint8_frames_as_the_learner_does():
    """Atari frames reach the network as uint8, which it scales by 1/255, as in training."""
    from adfq.policies import NetworkPolicy

    net = _trained_looking(QNet(make_body("nature_cnn", (4, 84, 84), (32,)), 3))
    twin = NumpyNetwork("nature_cnn", (4, 84, 84), (32,), 3, belief=False)
    twin.load_state_dict({k: v.numpy() for k, v in net.state_dict().items()})
    frames = np.random.default_rng(2).integers(0, 256, (4, 84, 84), dtype=np.uint8)
    with torch.no_grad():
        q = net(torch.from_numpy(frames[None]))[0]
    for model in (net, twin):
        policy = NetworkPolicy(model, eps=0.0)
        assert policy.act(frames) == int(q.argmax())
        assert policy.last_value == pytest.approx(float(q.max()), rel=1e-4)
