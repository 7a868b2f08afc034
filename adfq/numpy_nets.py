"""The forward pass of ``adfq.nets``'s networks in numpy, from their state dicts: what an
actor needs to act, without importing torch (torch's CUDA build alone holds ~500 MB per process).

``NumpyNetwork`` reads the same ``state_dict`` keys the torch modules write (``body.layers.*``,
``body.convs.*``, ``head.*``) and computes the same outputs to float32 rounding: ``(mu, rho)``
[E, A] for ADFQ's Q-belief network, Q [E, A] for DQN. Convolutions are an im2col gather and
one matmul; the observation layouts are those in ``adfq.nets``'s module doc.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

__all__ = ["ATTN_MAP_SHAPE", "ATTN_PADDING", "NumpyNetwork"]

ATTN_MAP_SHAPE: tuple[int, int, int] = (5, 25, 25)
"""(channels, height, width) of the ATTN egocentric map at the front of its observation."""

_ATTN_CONVS = ((4, 3), (3, 2))
"""(kernel, stride) of the ATTN body's two convolutions."""
ATTN_PADDING: dict[str, tuple[tuple[int, int, int, int] | None, ...]] = {
    # (left, right, top, bottom) zero padding before each of the two convs.
    "valid": (None, None),
    # TensorFlow's SAME: out = ceil(in / stride), the extra padding row/column at the end:
    # 25 -> 9 (pad 3 = 1 + 2), 9 -> 5 (pad 2 = 1 + 1).
    "same": ((1, 2, 1, 2), (1, 1, 1, 1)),
}
"""The ATTN body's ``net.conv_padding`` choices (``adfq.nets`` builds its modules from it)."""
_NATURE_CONVS = ((8, 4), (4, 2), (3, 1))


def _conv_relu(x: np.ndarray, weight: np.ndarray, bias: np.ndarray, stride: int) -> np.ndarray:
    """ReLU(conv2d): x [B, C, H, W], weight [O, C, k, k] -> [B, O, H', W'] (no padding)."""
    batch, channels, height, width = x.shape
    out_ch, _, k, _ = weight.shape
    oh, ow = (height - k) // stride + 1, (width - k) // stride + 1
    sb, sc, sh, sw = x.strides
    patches = np.lib.stride_tricks.as_strided(
        x, (batch, oh, ow, channels, k, k), (sb, sh * stride, sw * stride, sc, sh, sw)
    ).reshape(batch * oh * ow, channels * k * k)
    out = patches @ weight.reshape(out_ch, -1).T + bias
    np.maximum(out, 0.0, out=out)
    return out.reshape(batch, oh, ow, out_ch).transpose(0, 3, 1, 2)


class NumpyNetwork:
    """A network of ``adfq.nets`` evaluated in numpy.

    Args:
        body: "mlp", "attn" or "nature_cnn" (``net.body``).
        obs_shape: one observation's shape.
        hidden: the hidden widths (``net.hidden``).
        num_actions: |A|.
        belief: True for ADFQ's (mu, rho) output, False for Q values.
        conv_padding: ATTN only, "valid" or "same".

    Call it with [E, *obs_shape] observations after ``load_state_dict``.
    """

    def __init__(
        self,
        body: str,
        obs_shape: Sequence[int],
        hidden: Sequence[int],
        num_actions: int,
        *,
        belief: bool,
        conv_padding: str = "valid",
    ) -> None:
        if body not in ("mlp", "attn", "nature_cnn"):
            raise ValueError(f"net.body: unknown body {body!r}")
        if conv_padding not in ATTN_PADDING:
            raise ValueError(f"net.conv_padding: must be one of {sorted(ATTN_PADDING)}")
        self.body = body
        self.obs_shape = tuple(obs_shape)
        self.num_actions = num_actions
        self.belief = belief
        self.pads = ATTN_PADDING[conv_padding]
        self.shapes = self._shapes(hidden)
        self.params: dict[str, np.ndarray] | None = None

    @classmethod
    def from_config(cls, cfg: Any, obs_shape: Sequence[int], num_actions: int) -> NumpyNetwork:
        """The numpy twin of ``adfq.nets.build_network(cfg, ...)``."""
        return cls(
            cfg.net.body,
            obs_shape,
            cfg.net.hidden,
            num_actions,
            belief=cfg.algo.kind == "adfq",
            conv_padding=cfg.net.conv_padding,
        )

    def _conv_keys(self) -> list[str]:
        """State-dict prefixes of the conv layers (ZeroPad2d modules shift the indices)."""
        if self.body == "nature_cnn":
            return ["body.convs.0", "body.convs.2", "body.convs.4"]
        if self.pads[0] is None:
            return ["body.convs.0", "body.convs.2"]
        return ["body.convs.1", "body.convs.4"]

    def _shapes(self, hidden: Sequence[int]) -> dict[str, tuple[int, ...]]:
        """Every parameter's name and shape, as the torch module's state dict has them."""
        shapes: dict[str, tuple[int, ...]] = {}
        if self.body == "mlp":
            width = math.prod(self.obs_shape)
        else:
            if self.body == "attn":
                channels, side, _ = ATTN_MAP_SHAPE
                layers = [(20, *_ATTN_CONVS[0]), (40, *_ATTN_CONVS[1])]
                pads = self.pads
            else:
                channels, side = self.obs_shape[0], self.obs_shape[1]
                layers = [(32, *_NATURE_CONVS[0]), (64, *_NATURE_CONVS[1]), (64, *_NATURE_CONVS[2])]
                pads = (None,) * 3
            for key, (out_ch, k, stride), pad in zip(self._conv_keys(), layers, pads, strict=True):
                shapes[f"{key}.weight"], shapes[f"{key}.bias"] = (out_ch, channels, k, k), (out_ch,)
                side = (side + (pad[0] + pad[1] if pad else 0) - k) // stride + 1
                channels = out_ch
            width = channels * side * side
            if self.body == "attn":
                width += math.prod(self.obs_shape) - math.prod(ATTN_MAP_SHAPE)
        for i, out in enumerate(hidden):
            shapes[f"body.layers.{2 * i}.weight"] = (out, width)
            shapes[f"body.layers.{2 * i}.bias"] = (out,)
            width = out
        outputs = 2 * self.num_actions if self.belief else self.num_actions
        shapes["head.weight"], shapes["head.bias"] = (outputs, width), (outputs,)
        return shapes

    @property
    def loaded(self) -> bool:
        """Whether weights have been loaded (an actor acts uniformly at random before)."""
        return self.params is not None

    def load_state_dict(self, state_dict: Mapping[str, Any]) -> None:
        """Adopt the weights of the torch network's ``state_dict`` (numpy arrays or tensors).

        Raises:
            RuntimeError: missing or unexpected keys, or a shape that does not fit, as
                ``torch.nn.Module.load_state_dict`` does.
        """
        missing = sorted(set(self.shapes) - set(state_dict))
        unexpected = sorted(set(state_dict) - set(self.shapes))
        if missing or unexpected:
            raise RuntimeError(
                f"weights do not fit the network: missing {missing}, unexpected {unexpected}"
            )
        params = {}
        for name, shape in self.shapes.items():
            value = np.asarray(state_dict[name], dtype=np.float32)
            if value.shape != shape:
                raise RuntimeError(f"weights {name}: shape {value.shape}, the network has {shape}")
            params[name] = value.T.copy() if name.endswith("weight") and value.ndim == 2 else value
        self.params = params

    def __call__(self, obs: np.ndarray) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """[E, *obs_shape] -> (mu, rho) [E, A] each (ADFQ) or Q [E, A] (DQN), float32."""
        if self.params is None:
            raise RuntimeError("no weights loaded yet")
        p = self.params
        x = np.asarray(obs).reshape(len(obs), -1)
        if self.body == "nature_cnn":
            frames = obs.astype(np.float32) / 255.0 if obs.dtype == np.uint8 else obs
            x = self._convs(np.asarray(frames, dtype=np.float32).reshape(-1, *self.obs_shape))
        elif self.body == "attn":
            x = x.astype(np.float32, copy=False)
            split = math.prod(ATTN_MAP_SHAPE)
            maps = x[:, :split].reshape(-1, *ATTN_MAP_SHAPE)
            x = np.concatenate([self._convs(maps), x[:, split:]], axis=1)
        else:
            x = x.astype(np.float32, copy=False)
        i = 0
        while f"body.layers.{i}.weight" in p:
            x = x @ p[f"body.layers.{i}.weight"] + p[f"body.layers.{i}.bias"]
            np.maximum(x, 0.0, out=x)
            i += 2
        out = x @ p["head.weight"] + p["head.bias"]
        if self.belief:
            return out[:, : self.num_actions], out[:, self.num_actions :]
        return out

    def _convs(self, x: np.ndarray) -> np.ndarray:
        """The conv stack, flattened channels-first as ``nn.Flatten`` does: [B, C*H*W]."""
        assert self.params is not None
        strides = _ATTN_CONVS if self.body == "attn" else _NATURE_CONVS
        pads = self.pads if self.body == "attn" else (None,) * 3
        for key, (_, stride), pad in zip(self._conv_keys(), strides, pads, strict=True):
            if pad is not None:
                left, right, top, bottom = pad
                x = np.pad(x, ((0, 0), (0, 0), (top, bottom), (left, right)))
            x = _conv_relu(
                np.ascontiguousarray(x),
                self.params[f"{key}.weight"],
                self.params[f"{key}.bias"],
                stride,
            )
        return x.reshape(len(x), -1)
