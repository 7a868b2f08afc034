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

ATTN_PADDING: dict[str, tuple[tuple[int, int, int, int] | None, ...]] = {
    # (left, right, top, bottom) zero padding before each of the two convs.
    "valid": (None, None),
    # TensorFlow's SAME: out = ceil(in / stride), the extra padding row/column at the end:
    # 25 -> 9 (pad 3 = 1 + 2), 9 -> 5 (pad 2 = 1 + 1).
    "same": ((1, 2, 1, 2), (1, 1, 1, 1)),
}
"""The ATTN body's ``net.conv_padding`` choices (``adfq.nets`` builds its modules from it)."""
_CONVS = {"attn": ((20, 4, 3), (40, 3, 2)), "nature_cnn": ((32, 8, 4), (64, 4, 2), (64, 3, 1))}
"""(filters, kernel, stride) of each body's convolutions, as ``adfq.nets`` builds them."""


def _conv_relu(
    x: np.ndarray, columns: np.ndarray, bias: np.ndarray, k: int, stride: int
) -> np.ndarray:
    """ReLU(conv2d): x [B, C, H, W], the kernel as columns [C*k*k, O] -> [B, O, H', W']."""
    batch, channels, height, width = x.shape
    oh, ow = (height - k) // stride + 1, (width - k) // stride + 1
    sb, sc, sh, sw = x.strides
    patches = np.lib.stride_tricks.as_strided(
        x, (batch, oh, ow, channels, k, k), (sb, sh * stride, sw * stride, sc, sh, sw)
    ).reshape(batch * oh * ow, channels * k * k)
    out = patches @ columns + bias
    np.maximum(out, 0.0, out=out)
    return out.reshape(batch, oh, ow, -1).transpose(0, 3, 1, 2)


def _conv_indices(pads: tuple[Any, ...]) -> list[int]:
    """Module indices of the convs in ``body.convs``: a ReLU follows each, and a ZeroPad2d
    precedes each padded one."""
    indices, index = [], 0
    for pad in pads:
        index += pad is not None
        indices.append(index)
        index += 2
    return indices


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
        convs = _CONVS.get(body, ())
        pads = ATTN_PADDING[conv_padding] if body == "attn" else (None,) * len(convs)
        self._plan = [
            (f"body.convs.{index}", spec, pad)
            for index, spec, pad in zip(_conv_indices(pads), convs, pads, strict=True)
        ]
        self._dense_names = [f"body.layers.{2 * i}" for i in range(len(hidden))] + ["head"]
        self.shapes = self._shapes(hidden)
        self._convs: list[tuple[np.ndarray, np.ndarray, int, int, Any]] = []
        self._dense: list[tuple[np.ndarray, np.ndarray]] | None = None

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

    def _shapes(self, hidden: Sequence[int]) -> dict[str, tuple[int, ...]]:
        """Every parameter's name and shape, as the torch module's state dict has them."""
        shapes: dict[str, tuple[int, ...]] = {}
        width = math.prod(self.obs_shape)
        if self._plan:
            channels, side = (ATTN_MAP_SHAPE if self.body == "attn" else self.obs_shape)[:2]
            for key, (filters, k, stride), pad in self._plan:
                shapes[f"{key}.weight"] = (filters, channels, k, k)
                shapes[f"{key}.bias"] = (filters,)
                side = (side + (pad[0] + pad[1] if pad else 0) - k) // stride + 1
                channels = filters
            features = width - math.prod(ATTN_MAP_SHAPE) if self.body == "attn" else 0
            width = channels * side * side + features
        outputs = 2 * self.num_actions if self.belief else self.num_actions
        for name, out in zip(self._dense_names, [*hidden, outputs], strict=True):
            shapes[f"{name}.weight"], shapes[f"{name}.bias"] = (out, width), (out,)
            width = out
        return shapes

    @property
    def loaded(self) -> bool:
        """Whether weights have been loaded (an actor acts uniformly at random before)."""
        return self._dense is not None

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
            params[name] = value
        # Laid out once for the forward: kernels as [C*k*k, O] columns, dense weights as [in, out].
        self._convs = [
            (
                params[f"{key}.weight"].reshape(filters, -1).T.copy(),
                params[f"{key}.bias"],
                k,
                st,
                pad,
            )
            for key, (filters, k, st), pad in self._plan
        ]
        self._dense = [
            (params[f"{name}.weight"].T.copy(), params[f"{name}.bias"])
            for name in self._dense_names
        ]

    def __call__(self, obs: np.ndarray) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """[E, *obs_shape] -> (mu, rho) [E, A] each (ADFQ) or Q [E, A] (DQN), float32."""
        if self._dense is None:
            raise RuntimeError("no weights loaded yet")
        obs = np.asarray(obs)
        if self.body == "nature_cnn":
            frames = obs.astype(np.float32) / 255.0 if obs.dtype == np.uint8 else obs
            x = self._features(np.asarray(frames, dtype=np.float32).reshape(-1, *self.obs_shape))
        else:
            x = obs.reshape(len(obs), -1).astype(np.float32, copy=False)
            if self.body == "attn":
                split = math.prod(ATTN_MAP_SHAPE)
                maps = x[:, :split].reshape(-1, *ATTN_MAP_SHAPE)
                x = np.concatenate([self._features(maps), x[:, split:]], axis=1)
        *hidden, (head_w, head_b) = self._dense
        for weight, bias in hidden:
            x = x @ weight + bias
            np.maximum(x, 0.0, out=x)
        out = x @ head_w + head_b
        if self.belief:
            return out[:, : self.num_actions], out[:, self.num_actions :]
        return out

    def _features(self, x: np.ndarray) -> np.ndarray:
        """The conv stack, flattened channels-first as ``nn.Flatten`` does: [B, C*H*W]."""
        for columns, bias, k, stride, pad in self._convs:
            if pad is not None:
                left, right, top, bottom = pad
                x = np.pad(x, ((0, 0), (0, 0), (top, bottom), (left, right)))
            x = _conv_relu(np.ascontiguousarray(x), columns, bias, k, stride)
        return x.reshape(len(x), -1)
