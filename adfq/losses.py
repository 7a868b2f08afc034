"""Deep ADFQ loss and the DQN / Double DQN baselines as TorchRL loss modules (thesis 5.2-5.3).

``ADFQLoss`` (thesis 5.3, Fig 5.1): for every minibatch sample the target network's beliefs at
(s, a) (the prior) and at every (s', b) go through the ADFQ posterior update
(``adfq.core.adfq_rho_update``, Eq 4.16-4.22 on the network's (mu, rho), one batched call),
giving the desired mean mu^ADFQ and standard deviation sigma^ADFQ; the online network is
fitted with a Huber loss on the mean plus a Huber loss on rho = -log sigma (what the published
experiments used) or, optionally, on sigma itself (as the text of 5.3 writes it). Only
``terminated`` ends the bootstrap: a time-limit truncation is not terminal. Per-sample
priorities |mu - mu^ADFQ| + |log sigma - log sigma^ADFQ| feed prioritised replay. The side
without gradients (targets, priorities, metric means) is computed on the host, the update in a
compiled loop and the rest in numpy: small arrays, where torch's per-operation overhead is most
of the cost.
DQN (Eq 5.1) and Double DQN (Eq 5.2) are TorchRL's ``DQNLoss`` (``LeanDQNLoss``: the same
loss, computed without its per-call TensorDict bookkeeping). Both call the target network
through a copy bound to the target parameters (``_TargetNet``). Each loss computes itself on
plain tensors in ``terms`` (``forward`` reads the TensorDict and wraps the results), which
``compile_terms`` (``learner.compile``) runs through ``torch.compile`` as one graph.

Batch layout (``transition_tensordict`` builds it from the flat replay batch): ``observation``
[B, *obs], ``action`` [B] int64, ``priority_weight`` [B] (optional importance weights), and under
``next``: ``observation``, ``reward`` [B, 1], ``done`` [B, 1], ``terminated`` [B, 1] bool.
"""

from __future__ import annotations

import copy
import functools
import logging
import math
import types
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import nn
from torchrl.data import Categorical
from torchrl.modules import QValueActor
from torchrl.objectives import DQNLoss, HardUpdate, LossModule, SoftUpdate

from adfq.core import adfq_rho_update

if TYPE_CHECKING:
    from adfq.config import RunConfig

__all__ = [
    "ADFQLoss",
    "LeanDQNLoss",
    "build_loss",
    "compute_loss",
    "loss_terms",
    "make_target_updater",
    "transition_tensordict",
]

_log = logging.getLogger(__name__)


@torch.library.custom_op("adfq::rho_update", mutates_args=())
def _posterior(
    prior: torch.Tensor,
    next_beliefs: torch.Tensor,
    reward: torch.Tensor,
    gamma: float,
    terminated: torch.Tensor,
    noise_var: float,
    var_floor: float,
    noise_in_competitors: bool,
    select_beliefs: torch.Tensor | None,
) -> torch.Tensor:
    """``adfq_rho_update`` as a torch operator: the posterior is a numba loop, which Dynamo
    cannot trace, so a compiled loss holds it as one opaque call in its graph."""
    return adfq_rho_update(
        prior, next_beliefs, reward, gamma, terminated, noise_var, var_floor=var_floor,
        noise_in_competitors=noise_in_competitors, select_beliefs=select_beliefs,
    )  # fmt: skip


@_posterior.register_fake
def _(
    prior, next_beliefs, reward, gamma, terminated, noise_var, var_floor, noise_in_competitors,
    select_beliefs,
) -> torch.Tensor:  # fmt: skip
    return prior.new_empty((prior.shape[0], 3))


class _TargetNet:
    """A copy of the loss's network whose parameters are the loss's target parameters.

    TorchRL keeps the target copy as parameters apart from any module and swaps them into the
    value network for every target forward (``to_module``: eight swaps in and out per call for a
    two-layer MLP). This copy holds the very target tensors instead, bound once, so a target
    forward is a plain module call; the target updaters and ``LearnerCore.restore`` write those
    tensors in place, which the copy sees. If the tensors are replaced (``loss.to(device)``),
    the copy is bound again on its next call. Not an ``nn.Module`` attribute of the loss, so
    ``parameters()``, ``state_dict()`` and ``.to()`` never see it twice.
    """

    def __init__(self, loss: LossModule, network: nn.Module) -> None:
        memo: dict[int, object] = {}
        self._value_network = copy.deepcopy(loss.value_network, memo)
        self.net: nn.Module = memo[id(network)]  # type: ignore[assignment]
        self._loss = loss
        self._key: object = None
        self._bound: torch.Tensor | None = None

    def __call__(self, obs: torch.Tensor):
        """The target network's output for ``obs`` (what ``net(obs)`` returns), no grad."""
        with torch.no_grad():
            return self.bound()(obs)

    def packed(self, obs: torch.Tensor) -> torch.Tensor:
        """The target beliefs for ``obs`` as one [B, 2A] tensor (``packed_beliefs``), no grad."""
        with torch.no_grad():
            return packed_beliefs(self.bound(), obs)

    def bound(self) -> nn.Module:
        """The copy, bound to the current target tensors: what the losses' ``terms`` take (the
        binding, TensorDict work, stays out of the code ``torch.compile`` traces)."""
        self._bind()
        return self.net

    def _bind(self) -> None:
        params = self._loss.target_value_network_params
        if self._key is None:
            self._key = next(iter(params.keys(True, True)))
        first = params.get(self._key)
        if first is not self._bound:
            params.to_module(self._value_network)
            self._bound = first


class _CompiledTerms:
    """A loss's ``terms`` through ``torch.compile`` (inductor), one graph of fixed shapes, with
    the eager method as the fallback: when ``torch.compile`` is unavailable, or compiling or
    running the compiled code raises a TorchDynamo error (no C++ compiler, an unsupported
    platform or construct), it logs one warning and runs eagerly from then on.

    The graph holds the whole loss, the ADFQ posterior as one opaque operator (``_posterior``,
    a numba loop); its other small operations become a few fused kernels; matmuls stay the same
    MKL calls, convolutions become channels-last oneDNN ones.

    Dynamo keeps its graphs per code object, so each loss compiles a copy of the code of
    ``terms`` of its own: no other loss in the process (another network, other
    hyperparameters) runs through its graphs, which lets the guards checked before each call
    leave out the hundreds on the modules' attributes and structure, fixed once a loss is
    built (``_guards_to_keep``).
    """

    def __init__(self, method: types.MethodType) -> None:
        self._eager = method
        self._compiled: Callable[..., Any] | None = None
        self._traced = False
        func = method.__func__
        own = types.FunctionType(
            func.__code__.replace(), func.__globals__, func.__name__, func.__defaults__
        )
        try:
            self._compiled = torch.compile(
                types.MethodType(own, method.__self__),
                fullgraph=True,
                dynamic=False,
                options={"guard_filter_fn": _guards_to_keep},
            )
        except RuntimeError as exc:  # e.g. a Python version torch.compile does not support
            _warn_eager(exc)

    def __call__(self, *args: Any) -> Any:
        compiled = self._compiled
        if compiled is None:
            return self._eager(*args)
        try:
            if self._traced:
                return compiled(*args)
            # The backward graph is compiled with the forward (not at the first backward,
            # where a failure would escape this fallback).
            lowering = torch._functorch.config.patch(force_non_lazy_backward_lowering=True)
            with warnings.catch_warnings(), lowering:
                # Dynamo traces through the lru_cache-wrapped constant builders (the ADFQ
                # masks and head offsets: constants per |A|) and warns once that it does.
                warnings.filterwarnings("ignore", "Dynamo detected a call to a `functools.lru")
                out = compiled(*args)
            self._traced = True
            return out
        except torch._dynamo.exc.TorchDynamoException as exc:
            _warn_eager(exc)
            self._compiled = None
            return self._eager(*args)


def _warn_eager(exc: Exception) -> None:
    """The one warning of a loss that falls back to eager (the first line of the reason)."""
    reason = (str(exc).strip().splitlines() or [""])[0]
    _log.warning(
        "learner.compile: torch.compile failed (%s: %s); running eagerly",
        type(exc).__name__,
        reason,
    )


def _guards_to_keep(entries: list[Any]) -> list[bool]:
    """The guards a ``_CompiledTerms`` checks before each call: those on tensors (parameters
    included: device, dtype, shape), on the arguments (weights or None) and on global state
    (grad mode, the functions the loss calls), not those on the modules' attributes and
    structure (checking all of them costs about 7 % of a CartPole update)."""
    return [
        entry.guard_type == "TENSOR_MATCH"
        or not entry.orig_guard.source.is_unspecialized_nn_module()
        for entry in entries
    ]


class _TensorTerms:
    """Mixin of the losses: ``forward`` calls ``terms`` (the loss on plain tensors) eagerly, or
    compiled after ``compile_terms``."""

    _compiled_terms: _CompiledTerms | None = None

    def compile_terms(self) -> None:
        """Compile ``terms`` from the next call on (``learner.compile``, ``_CompiledTerms``)."""
        object.__setattr__(self, "_compiled_terms", _CompiledTerms(self.terms))  # type: ignore[attr-defined]

    def _terms(self, *args: Any) -> Any:
        compiled = self._compiled_terms
        return self.terms(*args) if compiled is None else compiled(*args)  # type: ignore[attr-defined]


def packed_beliefs(net: Callable[..., Any], obs: torch.Tensor) -> torch.Tensor:
    """[mu | rho] [B, 2A] of a network mapping obs to (mu, rho): its ``packed`` output if it
    has one (``QBeliefNet``), else the two concatenated."""
    packed = getattr(net, "packed", None)
    return packed(obs) if packed is not None else torch.cat(net(obs), dim=1)


class ADFQLoss(_TensorTerms, LossModule):
    """Deep ADFQ loss (thesis 5.3) with a delayed target network.

    Args:
        value_network: a module mapping obs [B, *obs] to (mu [B, A], rho [B, A]), e.g. a
            ``QBeliefNet``; it is wrapped in a TensorDictModule (``observation`` -> ``mu``,
            ``rho``) so TorchRL's functional target copy and updaters apply. A ``packed``
            method ([B, 2A], ``packed_beliefs``) is used where the network has one.
        gamma: discount factor.
        noise_var: TD-target noise variance sigma_w^2 of the ADFQ update.
        var_floor: the variance floor (the author's varth): the target network's sigma is
            clipped to sqrt(var_floor) before the update, whose posterior variance is floored
            at it.
        loss_on: "rho" (Huber on -log sigma) or "sigma" (Huber on sigma).
        huber_delta: Huber threshold.
        var_ceiling: the variance ceiling of the target's beliefs.
        noise_in_competitors: sigma_w^2 in the competing-target terms too
            (``adfq.core.adfq_update``).
        double_estimator: the online network's beliefs at s' give the mixture weights, the
            target network's each action's value (``adfq.core.adfq_rho_update``'s
            ``select_beliefs``): one more online forward per update, without gradients.

    ``forward(td)`` returns a TensorDict with ``loss_mean`` and ``loss_std`` (sum them to
    optimise) and the metrics ``q_mean`` (mean mu(s, a)), ``sigma_mean``, ``target_mean`` and
    ``target_sigma_mean``; it writes the priorities [B] into ``td["td_error"]``.
    """

    @dataclass
    class _AcceptedKeys:
        """Tensordict keys the loss reads and writes (TorchRL ``set_keys`` convention)."""

        observation: NestedKey = "observation"
        action: NestedKey = "action"
        reward: NestedKey = "reward"
        done: NestedKey = "done"
        terminated: NestedKey = "terminated"
        priority: NestedKey = "td_error"
        priority_weight: NestedKey = "priority_weight"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    out_keys = ["loss_mean", "loss_std"]

    value_network: TensorDictModule
    value_network_params: TensorDictParams
    target_value_network_params: TensorDictParams

    def __init__(
        self,
        value_network: nn.Module,
        *,
        gamma: float,
        noise_var: float = 0.0,
        var_floor: float = 1e-10,
        loss_on: str = "rho",
        huber_delta: float = 1.0,
        var_ceiling: float = 1e4,
        noise_in_competitors: bool = False,
        double_estimator: bool = False,
    ) -> None:
        super().__init__()
        if loss_on not in ("rho", "sigma"):
            raise ValueError(f"loss_on must be 'rho' or 'sigma', got {loss_on!r}")
        if not 0.0 < gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1], got {gamma}")
        module = TensorDictModule(value_network, in_keys=["observation"], out_keys=["mu", "rho"])
        self.convert_to_functional(module, "value_network", create_target_params=True)
        object.__setattr__(self, "_target", _TargetNet(self, value_network))
        self.gamma = gamma
        if not 0 < var_floor < var_ceiling:
            raise ValueError(f"need 0 < var_floor < var_ceiling, got {var_floor}, {var_ceiling}")
        # rho = -log sigma of the target's beliefs is clipped into the range these variances
        # imply before the update, so a diverging sigma head cannot overflow exp(-2 rho).
        self.rho_low = -0.5 * math.log(var_ceiling)
        self.rho_high = -0.5 * math.log(var_floor)
        self.noise_var = noise_var
        self.var_floor = var_floor
        self.noise_in_competitors = noise_in_competitors
        self.double_estimator = double_estimator
        self.loss_on = loss_on
        self.huber_delta = huber_delta
        self.use_prioritized_weights = "auto"
        self.reduction = "mean"
        # Replay batches carry no validity masks: none is looked for in every batch.
        self.loss_mask_key = None

    @staticmethod
    @functools.lru_cache(maxsize=8)
    def _head_offsets(num_actions: int, device: torch.device) -> torch.Tensor:
        """[0, A]: added to the action, the columns of mu(s, a) and rho(s, a) in the packed
        [B, 2A] output."""
        return torch.tensor([0, num_actions], device=device)

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        # The ADFQ target is computed in closed form; there is no value estimator to forward to.
        return None

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        """Loss terms and metrics for one minibatch (layout in the module docstring).

        Raises:
            ValueError: when the action is not a [B] (or [B, 1]) index tensor.
        """
        keys = self.tensor_keys
        obs = tensordict.get(keys.observation)
        batch = obs.shape[0]
        action = tensordict.get(keys.action)
        if action.numel() != batch:
            raise ValueError(f"action must be [B] indices, got shape {tuple(action.shape)}")
        weights = self._maybe_get_priority_weight(tensordict)
        loss_mean, loss_std, priority, metrics = self._terms(
            self._target.bound(),
            obs,
            tensordict.get(("next", keys.observation)),
            action.reshape(batch, 1).long(),
            tensordict.get(("next", keys.reward)).reshape(batch),
            tensordict.get(("next", keys.terminated)).reshape(batch).bool(),
            None if weights is None else weights.reshape(batch),
        )
        tensordict.set(keys.priority, priority)
        q_mean, sigma_mean, target_mean, target_sigma_mean = metrics.unbind()
        return TensorDict(
            {
                "loss_mean": loss_mean,
                "loss_std": loss_std,
                "q_mean": q_mean,
                "sigma_mean": sigma_mean,
                "target_mean": target_mean,
                "target_sigma_mean": target_sigma_mean,
            },
            batch_size=[],
        )

    def terms(
        self,
        target_net: nn.Module,
        obs: torch.Tensor,
        next_obs: torch.Tensor,
        action: torch.Tensor,
        reward: torch.Tensor,
        terminated: torch.Tensor,
        weights: torch.Tensor | None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """What ``forward`` computes, on plain tensors: a function of its arguments and the
        parameters alone, so that ``compile_terms`` can compile it into one graph.

        Args:
            target_net: the target copy bound to the target parameters (``_TargetNet.bound``).
            obs, next_obs: [B, *obs]. action: [B, 1] int64. reward: [B]. terminated: [B] bool.
            weights: [B] importance weights, or None.

        Returns:
            (loss_mean [], loss_std [], priorities [B] on the device of the network's output,
            metrics [4]: q_mean, sigma_mean, target_mean, target_sigma_mean).
        """
        batch = obs.shape[0]
        # The module holds the online parameters themselves (shared with
        # value_network_params), so no functional swap is needed. Both heads of (s, a) come
        # out of the packed [B, 2A] output in one gather, and both Huber terms are one
        # [B, 2] loss, which halves the autograd graph behind the network.
        beliefs = packed_beliefs(self.value_network.module, obs)
        num_actions = beliefs.shape[1] // 2
        index = action + self._head_offsets(num_actions, action.device)  # [B, 2]
        pred = beliefs.gather(1, index)  # [B, 2]: mu(s, a), rho(s, a)

        with torch.no_grad():
            # One target forward over [s; s'] keeps the cost of the target side to one pass.
            target = packed_beliefs(target_net, torch.cat([obs, next_obs], dim=0))
            target[:, num_actions:].clamp_(self.rho_low, self.rho_high)
            select = None
            if self.double_estimator:
                select = packed_beliefs(self.value_network.module, next_obs)
                select[:, num_actions:].clamp_(self.rho_low, self.rho_high)
            # [B, 3]: the posterior's mu, rho and sigma, in one call on the network's rho.
            # The operator under compile; called directly (no dispatcher overhead) in eager.
            posterior = _posterior if torch.compiler.is_compiling() else adfq_rho_update
            post = posterior(
                target[:batch].gather(1, index),
                target[batch:],
                reward,
                self.gamma,
                terminated,
                self.noise_var,
                var_floor=self.var_floor,
                noise_in_competitors=self.noise_in_competitors,
                select_beliefs=select,
            )
            wanted = post[:, :2]
            host_pred, host_post = pred.detach().cpu().numpy(), post.cpu().numpy()
            priority = torch.from_numpy(np.abs(host_pred - host_post[:, :2]).sum(axis=1))

        if self.loss_on == "rho":
            fitted = pred
        else:
            sigma = torch.exp(-pred[:, 1].clamp(self.rho_low, self.rho_high))
            fitted = torch.stack((pred[:, 0], sigma), dim=1)
            wanted = post[:, ::2]
        losses = F.huber_loss(fitted, wanted, reduction="none", delta=self.huber_delta)
        if weights is None and self.reduction == "mean":
            loss_mean, loss_std = losses.mean(dim=0).unbind()
        else:
            loss_mean = self._reduce_loss(losses[:, 0], weights=weights)
            loss_std = self._reduce_loss(losses[:, 1], weights=weights)
        # The four means as one reduction along rows (the same pairwise sums as four).
        means = np.stack(
            (
                host_pred[:, 0],
                np.exp(-np.clip(host_pred[:, 1], self.rho_low, self.rho_high)),
                host_post[:, 0],
                host_post[:, 2],
            )
        ).mean(axis=1)
        metrics = torch.from_numpy(means).to(pred.device)
        return loss_mean, loss_std, priority.to(pred.device), metrics


class LeanDQNLoss(_TensorTerms, DQNLoss):
    """TorchRL's ``DQNLoss`` (its parameters, target copy, updaters, keys and TD(0) estimator)
    with a forward of plain tensor ops: the same loss, priorities and output.

    ``DQNLoss.forward`` clones the batch, runs the ``QValueActor`` with the online parameters
    swapped in, and again with the target parameters through the value estimator (double DQN:
    twice more), about 1 ms of bookkeeping per update on CPU against a few hundred
    microseconds of arithmetic. Here the online network is called directly (it holds the online
    parameters) and the target through a ``_TargetNet``; the target is TD(0) as in
    ``td0_return_estimate``: r + gamma * not_terminated * Q_target(s', a'), a' the target's
    argmax (DQN) or the online network's (Double DQN). ``super().forward`` stays the reference
    it is tested against.
    """

    def __init__(self, network: nn.Module, num_actions: int, *, double_dqn: bool) -> None:
        actor = QValueActor(network, in_keys=["observation"], spec=Categorical(num_actions))
        super().__init__(
            actor,
            loss_function="smooth_l1",
            delay_value=True,
            double_dqn=double_dqn,
            action_space="categorical",
        )
        object.__setattr__(self, "_online", network)
        object.__setattr__(self, "_target", _TargetNet(self, network))
        # Replay batches carry no validity masks: none is looked for in every batch.
        self.loss_mask_key = None

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        """Loss ``loss`` for one minibatch; writes |TD error|^2 [B, 1] into ``td_error``."""
        keys = self.tensor_keys
        loss, td_error = self._terms(
            self._target.bound(),
            tensordict.get("observation"),
            tensordict.get(("next", "observation")),
            tensordict.get(keys.action),
            tensordict.get(("next", keys.reward)),
            tensordict.get(("next", keys.terminated)),
            self._maybe_get_priority_weight(tensordict),
        )
        tensordict.set(keys.priority, td_error, inplace=True)
        return TensorDict(loss=loss)

    def terms(
        self,
        target_net: nn.Module,
        obs: torch.Tensor,
        next_obs: torch.Tensor,
        action: torch.Tensor,
        reward: torch.Tensor,
        terminated: torch.Tensor,
        weights: torch.Tensor | None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """What ``forward`` computes, on plain tensors: a function of its arguments and the
        parameters alone, so that ``compile_terms`` can compile it into one graph.

        Args:
            target_net: the target copy bound to the target parameters (``_TargetNet.bound``).
            obs, next_obs: [B, *obs]. action: [B] int64. reward: [B, 1].
            terminated: [B, 1] bool. weights: [B] importance weights, or None.

        Returns:
            (loss [], |TD error|^2 [B, 1]).
        """
        pred = self._online(obs)
        pred = pred.gather(-1, action.unsqueeze(-1)).squeeze(-1)
        with torch.no_grad():
            next_q = target_net(next_obs)
            if self.double_dqn:
                next_action = self._online(next_obs).argmax(dim=-1, keepdim=True)
            else:
                next_action = next_q.argmax(dim=-1, keepdim=True)
            next_value = next_q.gather(-1, next_action)
            gamma = self.value_estimator.gamma
            target = (reward + gamma * (~terminated).int() * next_value).squeeze(-1)
            td_error = (pred - target).pow(2).unsqueeze(-1)
        if weights is None and self.reduction == "mean":
            # The unweighted mean in one op (one backward node fewer than none + mean).
            return F.smooth_l1_loss(pred, target), td_error
        loss = F.smooth_l1_loss(pred, target, reduction="none")
        return self._reduce_loss(loss, weights=weights), td_error


def transition_tensordict(batch: dict[str, torch.Tensor] | TensorDictBase) -> TensorDictBase:
    """The TorchRL loss layout of a flat replay batch.

    A TensorDict is already in that layout (the project's one batch type,
    ``services.plumbing.wire.TRANSITION_COLUMNS``, as the actor makes it and the replay samples it)
    and is
    returned as it is.

    Args:
        batch: a TensorDict, or a dict: ``observation`` [B, *obs], ``action`` [B], ``reward`` [B],
            ``next_observation`` [B, *obs], ``terminated`` [B] bool, and optionally
            ``truncated`` [B] bool and ``priority_weight`` [B].

    Returns:
        A TensorDict [B] with ``next`` entries; ``done`` = terminated or truncated, while only
        ``terminated`` stops the bootstrap.

    Raises:
        KeyError: a required key is missing.
    """
    if isinstance(batch, TensorDictBase):
        return batch
    missing = [
        k
        for k in ("observation", "action", "reward", "next_observation", "terminated")
        if k not in batch
    ]
    if missing:
        raise KeyError(f"transition batch lacks {missing}")
    b = batch["action"].shape[0]
    terminated = batch["terminated"].reshape(b, 1).bool()
    truncated = batch.get("truncated")
    done = terminated | truncated.reshape(b, 1).bool() if truncated is not None else terminated
    data: dict[str, object] = {
        "observation": batch["observation"],
        "action": batch["action"].reshape(b).long(),
        "next": {
            "observation": batch["next_observation"],
            "reward": batch["reward"].reshape(b, 1).float(),
            "done": done,
            "terminated": terminated,
        },
    }
    if "priority_weight" in batch:
        data["priority_weight"] = batch["priority_weight"].reshape(b).float()
    return TensorDict(data, batch_size=[b])


def build_loss(cfg: RunConfig, network: nn.Module, num_actions: int) -> LossModule:
    """The loss module of a run, owning the online parameters and the target copy.

    Args:
        cfg: the run config (``algo`` is read).
        network: from ``adfq.nets.build_network`` (a QBeliefNet for ADFQ, a QNet otherwise).
        num_actions: |A|.

    Returns:
        ``ADFQLoss`` or ``LeanDQNLoss``, a TorchRL ``DQNLoss`` (``double_dqn=True`` for Double
        DQN), Huber loss.
    """
    algo = cfg.algo
    if algo.kind == "adfq":
        return ADFQLoss(
            network,
            gamma=algo.gamma**algo.n_step,
            noise_var=algo.noise_var,
            var_floor=algo.var_floor,
            loss_on=algo.loss_on,
            huber_delta=algo.huber_delta,
            var_ceiling=algo.var_ceiling,
            noise_in_competitors=algo.noise_in_competitors,
            double_estimator=algo.double_estimator,
        )
    loss = LeanDQNLoss(network, num_actions, double_dqn=algo.kind == "double_dqn")
    loss.make_value_estimator(gamma=algo.gamma**algo.n_step)
    return loss


class IntervalHardUpdate(HardUpdate):
    """TorchRL's ``HardUpdate`` (the same copies, the same ``counter``), without its pass over
    every parameter on the updates that copy nothing (5 µs of a 0.5 ms CartPole update)."""

    def step(self) -> None:
        if self._copy_due or not self.initialized:
            super().step()
        else:
            self.counter += 1


def make_target_updater(loss: LossModule, cfg: RunConfig) -> HardUpdate | SoftUpdate:
    """TorchRL target updater: hard copy every N updates or Polyak averaging with tau.

    Call ``.step()`` after every optimiser step.
    """
    if cfg.learner.target_update == "hard":
        every = cfg.learner.target_update_every
        return IntervalHardUpdate(loss, value_network_update_interval=every)
    return SoftUpdate(loss, tau=cfg.learner.tau)


def loss_terms(
    loss: LossModule, td: TensorDictBase
) -> tuple[torch.Tensor, dict[str, torch.Tensor], torch.Tensor]:
    """``compute_loss`` without the copy to floats, for a caller that copies once for more.

    Returns:
        (total loss to backpropagate, metrics as detached 0-d tensors with ``loss`` the total,
        priorities [B] >= 0 detached).
    """
    out = loss(td)
    terms = [v for k, v in out.items() if k.startswith("loss")]
    total = terms[0]
    for term in terms[1:]:
        total = total + term
    metrics = {k: v.detach() for k, v in out.items()}
    metrics["loss"] = total.detach()
    priority = td.get("td_error").detach().reshape(td.batch_size[0])
    if isinstance(loss, DQNLoss):
        priority = priority.sqrt()
    return total, metrics, priority


def large_margin_loss(values: torch.Tensor, expert: torch.Tensor, margin: float) -> torch.Tensor:
    """DQfD's supervised term (Hester et al. 2018, Eq 2), per row: how far the expert's action
    is from beating every other action by ``margin``, ``max_a [Q(s,a) + l(a_E,a)] - Q(s,a_E)``
    with ``l = margin`` for ``a != a_E`` and 0 for ``a_E``; 0 once it does.

    Args:
        values: [B, A] action values (ADFQ: the means). expert: [B] int64 expert actions.
        margin: >= 0, in the values' units.

    Returns:
        [B] >= 0.
    """
    index = expert.reshape(-1, 1).long()
    padded = values + margin
    padded = padded.scatter(1, index, values.gather(1, index))
    return padded.max(dim=1).values - values.gather(1, index).squeeze(1)


def compute_loss(
    loss: LossModule, td: TensorDictBase
) -> tuple[torch.Tensor, dict[str, float], torch.Tensor]:
    """Run a loss module and normalise what it returns across ADFQ and DQN.

    Args:
        loss: an ``ADFQLoss`` or ``DQNLoss``.
        td: a batch in the ``transition_tensordict`` layout.

    Returns:
        (total loss to backpropagate, metrics as floats, priorities [B] >= 0 detached).
        DQN priorities are |TD error| (TorchRL writes its square).
    """
    total, metrics, priority = loss_terms(loss, td)
    # One stacked copy to floats instead of one sync per metric.
    values = torch.stack(list(metrics.values())).tolist()
    return total, dict(zip(metrics, values, strict=True)), priority
