"""Q-belief networks for Deep ADFQ and plain Q networks for DQN / Double DQN (thesis 5.3,
Fig 5.1, appendix E; ATTN network of thesis 7.3).

A Q-belief network outputs, for every action a, the mean mu(s, a) and rho(s, a) = -log sigma(s, a)
of the Gaussian belief over Q(s, a); predicting -log sigma keeps the variance positive. All
bodies share appendix E's initialisation: Xavier-uniform weights and zero biases; for ADFQ the
final layer's weights start at 0 and its biases at [mu0, ..., mu0, -log sigma0, ..., -log sigma0]
so that every belief starts at N(mu0, sigma0^2).

Bodies:
    ``mlp``: fully connected ReLU layers (CartPole: one layer of 64; tracking: 3 x 128 / 3 x 256).
    ``attn``: the ATTN network. Its observation is a flat float vector
        ``[B, 5*25*25 + F]``: the first 3125 entries are the egocentric 25 x 25 map with 5
        channels in channels-first (C, H, W) order, the remaining F entries the feature vector.
        Two convolutions (20 filters 4x4 stride 3, then 40 filters 3x3 stride 2) over the map,
        flattened and concatenated with the features, then the hidden layers (3 x 512).
    ``nature_cnn``: the Nature DQN Atari network over [B, 4, 84, 84] frames (uint8 0..255 or
        float), 32 8x8/4, 64 4x4/2, 64 3x3/1, then the hidden layers (256).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import torch
from torch import nn

from adfq.numpy_nets import ATTN_MAP_SHAPE, ATTN_PADDING

if TYPE_CHECKING:
    import gymnasium

    from adfq.config import RunConfig

__all__ = [
    "ATTN_MAP_SHAPE",
    "ATTNBody",
    "MLPBody",
    "NatureCNNBody",
    "QBeliefNet",
    "QNet",
    "build_network",
    "make_body",
]

_ATTN_MAP_SIZE = math.prod(ATTN_MAP_SHAPE)


def _xavier_init(module: nn.Module) -> None:
    """Appendix E: Xavier weights, zero biases, for every linear and conv layer."""
    for m in module.modules():
        if isinstance(m, nn.Linear | nn.Conv2d):
            nn.init.xavier_uniform_(m.weight)
            if m.bias is not None:
                nn.init.zeros_(m.bias)


def _mlp(in_dim: int, hidden: Sequence[int]) -> tuple[nn.Sequential, int]:
    layers: list[nn.Module] = []
    for width in hidden:
        layers += [nn.Linear(in_dim, width), nn.ReLU()]
        in_dim = width
    return nn.Sequential(*layers), in_dim


class MLPBody(nn.Module):
    """ReLU MLP: [B, D] (or [B, *shape], flattened) -> [B, hidden[-1]]."""

    def __init__(self, in_dim: int, hidden: Sequence[int]) -> None:
        super().__init__()
        self.layers, self.out_dim = _mlp(in_dim, hidden)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.layers(obs.flatten(1).float())


def _conv_side(height: int, pads: tuple[tuple[int, int, int, int] | None, ...]) -> int:
    """Side of the ATTN body's last feature map (kernels 4 and 3, strides 3 and 2)."""
    for (kernel, stride), pad in zip(((4, 3), (3, 2)), pads, strict=True):
        height = (height + (pad[0] + pad[1] if pad else 0) - kernel) // stride + 1
    return height


class ATTNBody(nn.Module):
    """ATTN network body (thesis 7.3): [B, 3125 + F] -> [B, hidden[-1]] (layout in module doc)."""

    def __init__(self, in_dim: int, hidden: Sequence[int], padding: str = "valid") -> None:
        super().__init__()
        if padding not in ATTN_PADDING:
            raise ValueError(f"net.conv_padding: must be one of {sorted(ATTN_PADDING)}")
        if in_dim <= _ATTN_MAP_SIZE:
            raise ValueError(
                f"ATTN observation must hold the {ATTN_MAP_SHAPE} map plus features: "
                f"need more than {_ATTN_MAP_SIZE} entries, got {in_dim}"
            )
        self.num_features = in_dim - _ATTN_MAP_SIZE
        channels, height, _ = ATTN_MAP_SHAPE
        pads = ATTN_PADDING[padding]
        layers: list[nn.Module] = []
        for pad, conv in zip(
            pads,
            (nn.Conv2d(channels, 20, kernel_size=4, stride=3), nn.Conv2d(20, 40, 3, stride=2)),
            strict=True,
        ):
            # "valid" adds no padding module, so its parameter names stay convs.0 / convs.2.
            layers += [nn.ZeroPad2d(pad), conv, nn.ReLU()] if pad else [conv, nn.ReLU()]
        self.convs = nn.Sequential(*layers, nn.Flatten())
        side = _conv_side(height, pads)
        self.layers, self.out_dim = _mlp(40 * side * side + self.num_features, hidden)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        obs = obs.flatten(1).float()
        maps = obs[:, :_ATTN_MAP_SIZE].reshape(-1, *ATTN_MAP_SHAPE)
        return self.layers(torch.cat([self.convs(maps), obs[:, _ATTN_MAP_SIZE:]], dim=1))


class NatureCNNBody(nn.Module):
    """Nature DQN body: [B, C, 84, 84] (uint8 0..255 or float in [0, 1]) -> [B, hidden[-1]]."""

    def __init__(self, obs_shape: Sequence[int], hidden: Sequence[int]) -> None:
        super().__init__()
        if len(obs_shape) != 3:
            raise ValueError(f"nature_cnn needs [C, H, W] observations, got shape {obs_shape}")
        self.convs = nn.Sequential(
            nn.Conv2d(obs_shape[0], 32, kernel_size=8, stride=4),
            nn.ReLU(),
            nn.Conv2d(32, 64, kernel_size=4, stride=2),
            nn.ReLU(),
            nn.Conv2d(64, 64, kernel_size=3, stride=1),
            nn.ReLU(),
            nn.Flatten(),
        )
        with torch.no_grad():
            flat = self.convs(torch.zeros(1, *obs_shape)).shape[1]
        self.layers, self.out_dim = _mlp(flat, hidden)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        # Frames stored as uint8 keep replay 4x smaller; scale only at the network.
        x = obs.float() / 255.0 if obs.dtype == torch.uint8 else obs.float()
        return self.layers(self.convs(x))


class QBeliefNet(nn.Module):
    """Deep ADFQ network (Fig 5.1): obs -> (mu [B, A], rho [B, A]) with rho = -log sigma."""

    def __init__(
        self, body: MLPBody | ATTNBody | NatureCNNBody, num_actions: int, mu0: float, sigma0: float
    ) -> None:
        super().__init__()
        if num_actions < 1:
            raise ValueError(f"num_actions must be >= 1, got {num_actions}")
        if sigma0 <= 0:
            raise ValueError(f"sigma0 must be > 0, got {sigma0}")
        self.body = body
        self.num_actions = num_actions
        self.head = nn.Linear(body.out_dim, 2 * num_actions)
        _xavier_init(self.body)
        # Appendix E: the last layer starts at zero weights so every belief is N(mu0, sigma0^2).
        nn.init.zeros_(self.head.weight)
        with torch.no_grad():
            self.head.bias[:num_actions] = mu0
            self.head.bias[num_actions:] = -math.log(sigma0)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.packed(obs)
        return out[:, : self.num_actions], out[:, self.num_actions :]

    def packed(self, obs: torch.Tensor) -> torch.Tensor:
        """[mu | rho] as one [B, 2A] tensor: the loss gathers (mu, rho)(s, a) in one op."""
        return self.head(self.body(obs))


class QNet(nn.Module):
    """DQN / Double DQN network: obs -> Q values [B, A]."""

    def __init__(self, body: MLPBody | ATTNBody | NatureCNNBody, num_actions: int) -> None:
        super().__init__()
        if num_actions < 1:
            raise ValueError(f"num_actions must be >= 1, got {num_actions}")
        self.body = body
        self.num_actions = num_actions
        self.head = nn.Linear(body.out_dim, num_actions)
        _xavier_init(self)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.head(self.body(obs))


def make_body(
    body: str, obs_shape: Sequence[int], hidden: Sequence[int], conv_padding: str = "valid"
) -> MLPBody | ATTNBody | NatureCNNBody:
    """A network body with an ``out_dim`` attribute.

    Args:
        body: "mlp", "attn" or "nature_cnn".
        obs_shape: shape of one observation (without the batch dimension).
        hidden: hidden layer widths of the MLP part.
        conv_padding: ATTN only: "valid" or "same" (see ``ATTN_PADDING``).

    Returns:
        The body module mapping [B, *obs_shape] to [B, out_dim].

    Raises:
        ValueError: unknown body or an observation shape the body cannot take.
    """
    in_dim = math.prod(obs_shape)
    if body == "mlp":
        return MLPBody(in_dim, hidden)
    if body == "attn":
        return ATTNBody(in_dim, hidden, conv_padding)
    if body == "nature_cnn":
        return NatureCNNBody(obs_shape, hidden)
    raise ValueError(f"net.body: unknown body {body!r}")


def build_network(
    cfg: RunConfig, obs_space: gymnasium.spaces.Space, num_actions: int
) -> QBeliefNet | QNet:
    """The online network of a run: a QBeliefNet for ADFQ, a QNet for DQN / Double DQN.

    Args:
        cfg: the run config (``net`` and ``algo`` sections are read).
        obs_space: the env's observation space (a Box; its shape sizes the input).
        num_actions: |A| of the Discrete action space.

    Returns:
        A freshly initialised network (appendix E); seed torch before calling for determinism.

    Raises:
        ValueError: when the observation space has no shape.
    """
    shape = getattr(obs_space, "shape", None)
    if not shape:
        raise ValueError(f"observation space {obs_space} has no shape; use a Box space")
    body = make_body(cfg.net.body, tuple(shape), cfg.net.hidden, cfg.net.conv_padding)
    if cfg.algo.kind == "adfq":
        return QBeliefNet(body, num_actions, mu0=cfg.algo.mu0, sigma0=cfg.algo.sigma0)
    return QNet(body, num_actions)
