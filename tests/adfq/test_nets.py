"""Q-belief / Q networks: appendix E initialisation, shapes of every body."""

from __future__ import annotations

import math

import gymnasium as gym
import pytest
import torch

from adfq.config import load_config
from adfq.nets import ATTN_MAP_SHAPE, QBeliefNet, QNet, build_network


def _box(*shape):
    return gym.spaces.Box(-1.0, 1.0, shape=shape)


def test_adfq_head_starts_at_prior_belief():
    cfg = load_config(None, ["algo.mu0=1.5", "algo.sigma0=30", "net.hidden=[64]"])
    torch.manual_seed(0)
    net = build_network(cfg, _box(4), 3)
    assert isinstance(net, QBeliefNet)
    assert torch.count_nonzero(net.head.weight) == 0
    assert torch.allclose(net.head.bias[:3], torch.full((3,), 1.5))
    assert torch.allclose(net.head.bias[3:], torch.full((3,), -math.log(30.0)))
    mu, rho = net(torch.randn(7, 4) * 5)
    assert mu.shape == rho.shape == (7, 3)
    assert torch.allclose(mu, torch.full_like(mu, 1.5))
    assert torch.allclose(torch.exp(-rho), torch.full_like(rho, 30.0))


@pytest.mark.parametrize("kind", ["adfq", "dqn"])
def test_body_is_xavier_with_zero_bias(kind):
    cfg = load_config(None, [f"algo.kind={kind}", "net.hidden=[256, 256]"])
    torch.manual_seed(0)
    net = build_network(cfg, _box(40), 5)
    for layer in [m for m in net.body.modules() if isinstance(m, torch.nn.Linear)]:
        fan_out, fan_in = layer.weight.shape
        bound = math.sqrt(6.0 / (fan_in + fan_out))
        w = layer.weight.detach()
        assert float(w.abs().max()) <= bound + 1e-6
        # A uniform(-b, b) has std b / sqrt(3): a default (Kaiming) init would be far off.
        assert abs(float(w.std()) - bound / math.sqrt(3)) < 0.1 * bound
        assert torch.count_nonzero(layer.bias) == 0
    if kind == "dqn":
        assert isinstance(net, QNet)
        assert torch.count_nonzero(net.head.bias) == 0
        assert torch.count_nonzero(net.head.weight) > 0


def test_attn_network_layout():
    features = 9
    cfg = load_config(None, ["net.body=attn", "net.hidden=[512, 512, 512]"])
    net = build_network(cfg, _box(math.prod(ATTN_MAP_SHAPE) + features), 12)
    convs = [m for m in net.body.modules() if isinstance(m, torch.nn.Conv2d)]
    assert [(c.out_channels, c.kernel_size, c.stride) for c in convs] == [
        (20, (4, 4), (3, 3)),
        (40, (3, 3), (2, 2)),
    ]
    first = net.body.layers[0]
    assert first.in_features == 40 * 3 * 3 + features
    mu, rho = net(torch.randn(2, math.prod(ATTN_MAP_SHAPE) + features))
    assert mu.shape == (2, 12)
    # The map part must actually matter (not silently ignored).
    torch.nn.init.normal_(net.head.weight)
    x = torch.zeros(1, math.prod(ATTN_MAP_SHAPE) + features)
    y = x.clone()
    y[0, :100] = 1.0
    assert not torch.allclose(net(x)[0], net(y)[0])
    with pytest.raises(ValueError, match="map plus features"):
        build_network(cfg, _box(100), 12)


def test_nature_cnn_takes_uint8_frames():
    cfg = load_config(None, ["net.body=nature_cnn", "net.hidden=[256]", "algo.kind=double_dqn"])
    net = build_network(cfg, gym.spaces.Box(0, 255, (4, 84, 84), dtype="uint8"), 4)
    q = net(torch.randint(0, 256, (2, 4, 84, 84), dtype=torch.uint8))
    assert q.shape == (2, 4)
    assert net.body.layers[0].in_features == 64 * 7 * 7


def test_attn_same_padding_gives_tensorflows_feature_map():
    """``net.conv_padding = "same"``: TF's SAME (25 -> 9 -> 5), 5 x 5 x 40 = 1000 features, and
    the border cells of the map reach the convolutions (VALID drops the last row/column)."""
    features = 8
    size = math.prod(ATTN_MAP_SHAPE) + features
    cfg = load_config(None, ["net.body=attn", "net.hidden=[16]", "net.conv_padding=same"])
    net = build_network(cfg, _box(size), 12)
    assert net.body.layers[0].in_features == 40 * 5 * 5 + features
    maps = net.body.convs(torch.zeros(1, *ATTN_MAP_SHAPE))
    assert maps.shape == (1, 1000)
    valid = build_network(load_config(None, ["net.body=attn", "net.hidden=[16]"]), _box(size), 12)
    assert [k for k in valid.state_dict() if k.startswith("body.convs")][0] == "body.convs.0.weight"
    corner = torch.zeros(1, *ATTN_MAP_SHAPE)
    # The far corner cell: VALID's conv1 sees it only in its 8th output column, which conv2's
    # three windows (0-2, 2-4, 4-6) never read.
    corner[0, :, -1, -1] = 1.0
    for body, sees in ((net.body, True), (valid.body, False)):
        moved = not torch.equal(body.convs(corner), body.convs(torch.zeros_like(corner)))
        assert moved == sees
    with pytest.raises(ValueError, match="conv_padding"):
        load_config(None, ["net.conv_padding=full"])
