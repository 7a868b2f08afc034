"""Learner core: one generic learner for Deep ADFQ, DQN and Double DQN (thesis 5.2-5.3).

It owns the online network, the loss module (which holds the target copy), the Adam optimiser,
gradient-norm clipping and the target updater (hard copy every N updates or Polyak tau); the
loss itself lives in ``adfq.losses`` so changing it never touches this file. ``update(batch)``
takes a flat replay batch and returns metrics and per-sample priorities; ``version`` increases
by one every ``publish_every`` updates and is what actors see; ``policy_lag`` in the metrics is
``version - weights_version`` of the sampled transitions. Checkpoints hold the online and target
weights, the optimiser state, step, version and the target updater's phase (safetensors + JSON
metadata, written durably with the previous one kept), so a resumed learner continues exactly
and versions only grow. With ``learner.compile`` the loss runs through ``torch.compile``
(``compile_terms`` in ``adfq.losses``); the default path is the eager one, exactly reproducible.

No sockets, no threads; the Zenoh learner service wraps it.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import torch
from safetensors import safe_open
from safetensors.torch import load_file, save_file
from tensordict import TensorDictBase
from torch.optim.adam import adam
from torchrl.objectives import HardUpdate

from adfq.config import RunConfig, derive_seed
from adfq.losses import build_loss, loss_terms, make_target_updater, transition_tensordict
from adfq.nets import build_network
from services.plumbing.atomic import write_durably

__all__ = ["CHECKPOINT_SCHEMA", "LearnerCore", "TrainingDiverged"]

CHECKPOINT_SCHEMA = "adfq.learner.checkpoint/1"


class TrainingDiverged(FloatingPointError):
    """The loss of an update is not finite: the network has diverged (the step is not applied).

    The message names the update, the loss terms and the config keys to look at.
    """

    def __init__(self, step: int, metrics: dict[str, Any], kind: str) -> None:
        self.step = step
        terms = ", ".join(f"{k}={v:.4g}" for k, v in metrics.items() if k.startswith("loss"))
        keys = "learner.lr, learner.grad_clip, learner.target_update_every"
        if kind == "adfq":
            keys += ", algo.noise_var, algo.var_floor, algo.var_ceiling"
        super().__init__(
            f"non-finite loss at learner update {step} ({terms}): the network diverged; "
            f"look at {keys}"
        )


class LearnerCore:
    """Optimises the configured loss on replay batches.

    Args:
        cfg: the run config (``algo``, ``net``, ``learner`` are read).
        obs_space: the env's observation space.
        num_actions: |A|.
    """

    def __init__(self, cfg: RunConfig, obs_space: gym.spaces.Space, num_actions: int) -> None:
        self.cfg = cfg
        self.num_actions = num_actions
        self.device = torch.device(cfg.learner.device)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(derive_seed(cfg.seed, "learner-net"))
            self.net = build_network(cfg, obs_space, num_actions)
        self.net.to(self.device)
        self.loss = build_loss(cfg, self.net, num_actions).to(self.device)
        self.target_updater = make_target_updater(self.loss, cfg)
        self.params = [p for p in self.loss.parameters() if p.requires_grad]
        # The fused kernel is ~4x faster than the per-tensor loop on CPU (bench/learner_step.py)
        # and deterministic, so inline runs stay exactly reproducible.
        self.optimizer = torch.optim.Adam(self.params, lr=cfg.learner.lr, fused=True)
        # Importance weights only where the replay makes them (uniform replay's are all ones).
        self.loss.use_prioritized_weights = cfg.replay.prioritized
        if cfg.learner.compile:
            self.loss.compile_terms()
        self.auxiliary_loss: Callable[[], torch.Tensor] | None = None
        """Added to every update's loss when set (a warm start's supervised term)."""
        self.step = 0
        self.version = 0

    def update(
        self, batch: dict[str, torch.Tensor] | TensorDictBase
    ) -> tuple[dict[str, Any], torch.Tensor]:
        """One optimisation step on a replay batch.

        Args:
            batch: flat replay batch (see ``adfq.losses.transition_tensordict``) or a TensorDict
                already in the loss's layout (with ``next``), optionally with
                ``priority_weight`` [B] and ``weights_version`` [B].

        Returns:
            (metrics: loss terms, grad_norm, step, version, policy_lag_mean/max;
             priorities [B] float32 on the CPU).

        Raises:
            TrainingDiverged: (a FloatingPointError) when the loss is not finite; the step is
                not applied.
        """
        td = batch if isinstance(batch, TensorDictBase) else transition_tensordict(batch)
        if td.device != self.device and not (td.device is None and self.device.type == "cpu"):
            td = td.to(self.device)  # replay batches are CPU tensors
        total, terms, priorities = loss_terms(self.loss, td)
        if self.auxiliary_loss is not None:
            auxiliary = self.auxiliary_loss()
            total = total + auxiliary
            terms["loss_auxiliary"] = auxiliary.detach()
        for p in self.params:
            p.grad = None
        total.backward()
        names = list(terms)
        values = list(terms.values())
        clip = self.cfg.learner.grad_clip
        if clip > 0:
            grads = [p.grad for p in self.params if p.grad is not None]
            norm, scale = _clip_scale(grads, clip)
            names += ["grad_norm", "_clip_scale"]
            values += [norm, scale]
        versions = batch.get("weights_version", None)
        if versions is not None:
            names += ["_version_sum", "_version_min"]
            values += [versions.sum().double(), versions.min().double()]
        # One copy to floats for all of them (float64 keeps the float32 bits; the version sum
        # and min are exact integers); the loss is checked before the step is applied.
        metrics: dict[str, Any] = dict(zip(names, torch.stack(values).tolist(), strict=True))
        loss = metrics["loss"]
        if not math.isfinite(loss):
            raise TrainingDiverged(self.step, metrics, self.cfg.algo.kind)
        # Multiplying by exactly 1 leaves every gradient as it is: the pass over them (about
        # 0.3 ms of a 12 ms ATTN update) is made only when the norm is clipped.
        if clip > 0 and metrics.pop("_clip_scale") != 1.0:
            torch._foreach_mul_(grads, scale)
        self.optimizer.param_groups[0]["lr"] = self.learning_rate()
        self._adam_step()
        self.target_updater.step()
        if versions is not None:
            # Lag of the data behind the weights this update started from.
            metrics["policy_lag_mean"] = self.version - metrics.pop("_version_sum") / len(versions)
            metrics["policy_lag_max"] = self.version - metrics.pop("_version_min")
        self.step += 1
        if self.step % self.cfg.learner.publish_every == 0:
            self.version += 1
        metrics["step"] = self.step
        metrics["version"] = self.version
        return metrics, priorities.float().cpu()

    def learning_rate(self) -> float:
        """The Adam step of the next update: ``learner.lr``, or with ``learner.lr_end`` the
        linear fall from lr to lr_end over ``learner.lr_decay_updates`` updates."""
        learner = self.cfg.learner
        if learner.lr_end is None:
            return learner.lr
        done = min(self.step / learner.lr_decay_updates, 1.0)
        return learner.lr + done * (learner.lr_end - learner.lr)

    def _adam_step(self) -> None:
        """``self.optimizer.step()`` through torch's functional Adam on the optimiser's own
        state: the same fused kernel and result, without the step wrapper's profiling hooks
        and state checks (about 25 us of a CartPole update). The first step, which creates
        the state, and any group whose settings this call does not pass go through ``step``."""
        state = self.optimizer.state
        (group,) = self.optimizer.param_groups
        if (
            len(state) < len(self.params)
            or group["amsgrad"]
            or group["capturable"]
            or group["differentiable"]
        ):
            self.optimizer.step()
            return
        states = [state[p] for p in self.params]
        beta1, beta2 = group["betas"]
        adam(
            self.params,
            [p.grad for p in self.params],
            [s["exp_avg"] for s in states],
            [s["exp_avg_sq"] for s in states],
            [],
            [s["step"] for s in states],
            foreach=group["foreach"],
            fused=group["fused"],
            decoupled_weight_decay=group["decoupled_weight_decay"],
            amsgrad=False,
            beta1=beta1,
            beta2=beta2,
            lr=group["lr"],
            weight_decay=group["weight_decay"],
            eps=group["eps"],
            maximize=group["maximize"],
        )

    def state_dict(self) -> dict[str, torch.Tensor]:
        """CPU copy of the online network's weights, for publishing to actors / the evaluator."""
        return {k: v.detach().to("cpu", copy=True) for k, v in self.net.state_dict().items()}

    def _target_tensors(self) -> dict[str, torch.Tensor]:
        flat = self.loss.target_value_network_params.flatten_keys(".")
        return {k: v.detach().cpu().contiguous() for k, v in flat.items()}

    def checkpoint(self, path: str | Path) -> Path:
        """Write weights, target, optimiser, step and version to ``path`` (``write_durably``:
        fsynced temp file renamed into place, the previous checkpoint kept beside it)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tensors: dict[str, torch.Tensor] = {
            f"net.{k}": v.contiguous() for k, v in self.state_dict().items()
        }
        tensors.update({f"target.{k}": v for k, v in self._target_tensors().items()})
        optim = self.optimizer.state_dict()
        for pid, state in optim["state"].items():
            for name, value in state.items():
                tensors[f"optim.{pid}.{name}"] = torch.as_tensor(value).detach().cpu().contiguous()
        meta = {
            "schema": CHECKPOINT_SCHEMA,
            "algo": self.cfg.algo.kind,
            "step": self.step,
            "version": self.version,
            "param_groups": optim["param_groups"],
            "target_counter": getattr(self.target_updater, "counter", 0),
        }
        metadata = {"meta": json.dumps(meta)}
        write_durably(path, lambda tmp: save_file(tensors, str(tmp), metadata=metadata))
        return path

    def restore(self, path: str | Path) -> None:
        """Load a checkpoint written by ``checkpoint`` (same algo and network).

        Raises:
            FileNotFoundError: no such file.
            ValueError: not a learner checkpoint, or one of another algorithm.
            RuntimeError: weights that do not fit the network.
        """
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(path)
        with safe_open(str(path), framework="pt") as f:
            raw = (f.metadata() or {}).get("meta")
        if raw is None:
            raise ValueError(f"{path}: not a learner checkpoint (no metadata)")
        meta = json.loads(raw)
        if meta.get("schema") != CHECKPOINT_SCHEMA:
            raise ValueError(f"{path}: schema {meta.get('schema')!r} != {CHECKPOINT_SCHEMA}")
        if meta["algo"] != self.cfg.algo.kind:
            raise ValueError(
                f"{path}: checkpoint of {meta['algo']!r}, config is {self.cfg.algo.kind!r}"
            )
        tensors = load_file(str(path))
        self.net.load_state_dict(
            {k.removeprefix("net."): v for k, v in tensors.items() if k.startswith("net.")}
        )
        target = self.loss.target_value_network_params.flatten_keys(".")
        for key in list(target.keys()):
            target[key].data.copy_(tensors[f"target.{key}"])
        state: dict[int, dict[str, torch.Tensor]] = {}
        for key, value in tensors.items():
            if key.startswith("optim."):
                _, pid, name = key.split(".", 2)
                state.setdefault(int(pid), {})[name] = value
        self.optimizer.load_state_dict({"state": state, "param_groups": meta["param_groups"]})
        if isinstance(self.target_updater, HardUpdate):
            self.target_updater.counter = int(meta["target_counter"])
        self.step = int(meta["step"])
        self.version = int(meta["version"])


def _clip_scale(grads: list[torch.Tensor], max_norm: float) -> tuple[torch.Tensor, torch.Tensor]:
    """The total L2 norm of ``grads`` and the factor ``torch.nn.utils.clip_grad_norm_(params,
    max_norm)`` multiplies them by (every gradient on one device), 0-d each, in three tensor
    ops without its per-call device grouping; the caller multiplies, only when the factor is
    not 1."""
    norm = torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads)))
    return norm, (max_norm / (norm + 1e-6)).clamp(max=1.0)
