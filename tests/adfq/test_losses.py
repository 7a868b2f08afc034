"""ADFQ loss against adfq_update, gradient routing, terminal semantics, priorities; DQN wiring."""

from __future__ import annotations

import copy
import math

import gymnasium as gym
import pytest
import torch
import torch.nn.functional as F
from torchrl.objectives import DQNLoss, HardUpdate

from adfq.config import load_config
from adfq.core import adfq_rho_update, adfq_update
from adfq.losses import (
    ADFQLoss,
    build_loss,
    compute_loss,
    large_margin_loss,
    make_target_updater,
    transition_tensordict,
)
from adfq.nets import build_network

B, D, A = 6, 4, 3


def _batch(seed=0, terminated=None, truncated=None):
    g = torch.Generator().manual_seed(seed)
    return {
        "observation": torch.randn(B, D, generator=g),
        "action": torch.randint(0, A, (B,), generator=g),
        "reward": torch.randn(B, generator=g),
        "next_observation": torch.randn(B, D, generator=g),
        "terminated": torch.zeros(B, dtype=torch.bool) if terminated is None else terminated,
        "truncated": torch.zeros(B, dtype=torch.bool) if truncated is None else truncated,
    }


def _setup(kind="adfq", extra=()):
    cfg = load_config(None, [f"algo.kind={kind}", "algo.sigma0=2.0", "algo.mu0=1.0", *extra])
    torch.manual_seed(0)
    net = build_network(cfg, gym.spaces.Box(-1, 1, (D,)), A)
    loss = build_loss(cfg, net, A)
    updater = make_target_updater(loss, cfg)
    return cfg, net, loss, updater


def test_target_at_init_equals_adfq_update_on_hand_batch():
    cfg, _, loss, _ = _setup()
    batch = _batch()
    batch["terminated"][0] = True
    out = loss(transition_tensordict(batch))
    # At initialisation every belief is N(mu0 = 1, sigma0^2 = 4), whatever the state.
    post_mean, post_var = adfq_update(
        torch.ones(B),
        torch.full((B,), 4.0),
        torch.ones(B, A),
        torch.full((B, A), 4.0),
        batch["reward"],
        0.99,
        batch["terminated"],
        0.0,
    )
    assert torch.allclose(out["target_mean"], post_mean.mean())
    assert torch.allclose(out["target_sigma_mean"], post_var.sqrt().mean())
    expected_mean = F.huber_loss(torch.ones(B), post_mean, reduction="mean")
    expected_std = F.huber_loss(
        torch.full((B,), -torch.log(torch.tensor(2.0)).item()), -0.5 * torch.log(post_var)
    )
    assert torch.allclose(out["loss_mean"], expected_mean, atol=1e-6)
    assert torch.allclose(out["loss_std"], expected_std, atol=1e-6)


def test_target_uses_target_network_after_online_moves():
    cfg, net, loss, _ = _setup()
    torch.nn.init.normal_(net.head.weight, std=0.5)
    loss.target_value_network_params.apply(lambda t: t.data.add_(0.05 * torch.ones_like(t)))
    batch = _batch(1)
    td = transition_tensordict(batch)
    out = loss(td)
    with torch.no_grad(), loss.target_value_network_params.to_module(loss.value_network):
        t_mu, t_rho = loss.value_network.module(
            torch.cat([batch["observation"], batch["next_observation"]])
        )
    a = batch["action"].unsqueeze(1)
    t_var = torch.exp(-2 * t_rho)
    post_mean, post_var = adfq_update(
        t_mu[:B].gather(1, a).squeeze(1),
        t_var[:B].gather(1, a).squeeze(1),
        t_mu[B:],
        t_var[B:],
        batch["reward"],
        0.99,
        batch["terminated"],
    )
    mu, rho = net(batch["observation"])
    mu_sa, rho_sa = mu.gather(1, a).squeeze(1), rho.gather(1, a).squeeze(1)
    assert torch.allclose(out["target_mean"], post_mean.mean(), atol=1e-5)
    expected_prio = (mu_sa - post_mean).abs() + (rho_sa + 0.5 * torch.log(post_var)).abs()
    assert td["td_error"].shape == (B,)
    assert torch.allclose(td["td_error"], expected_prio, atol=1e-5)
    assert bool((td["td_error"] > 0).all())


def test_gradients_reach_only_the_online_network():
    _, net, loss, _ = _setup()
    total, _, _ = compute_loss(loss, transition_tensordict(_batch()))
    total.backward()
    online = list(loss.value_network_params.values(True, True))
    target = list(loss.target_value_network_params.values(True, True))
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in online)
    assert all(getattr(t, "grad", None) is None for t in target)
    before = [t.clone() for t in target]
    torch.optim.Adam([p for p in loss.parameters() if p.requires_grad], lr=0.1).step()
    assert all(torch.equal(b, t) for b, t in zip(before, target, strict=True))
    assert not torch.equal(
        net.head.bias, loss.target_value_network_params.flatten_keys(".")["module.head.bias"]
    )


@pytest.mark.parametrize("kind", ["adfq", "dqn", "double_dqn"])
def test_truncation_is_not_terminal(kind):
    _, net, loss, _ = _setup(kind)
    torch.nn.init.normal_(net.head.weight, std=0.5)
    flags = torch.zeros(B, dtype=torch.bool)
    flags[:3] = True
    plain = compute_loss(loss, transition_tensordict(_batch(2)))[2]
    truncated = compute_loss(loss, transition_tensordict(_batch(2, truncated=flags.clone())))[2]
    terminated = compute_loss(loss, transition_tensordict(_batch(2, terminated=flags.clone())))[2]
    assert torch.allclose(plain, truncated)
    assert not torch.allclose(plain[:3], terminated[:3])
    assert torch.allclose(plain[3:], terminated[3:])


def test_sigma_option_and_importance_weights():
    _, _, loss_rho, _ = _setup()
    _, _, loss_sigma, _ = _setup(extra=["algo.loss_on=sigma"])
    batch = _batch(3)
    a = loss_rho(transition_tensordict(batch))["loss_std"]
    b = loss_sigma(transition_tensordict(batch))["loss_std"]
    assert not torch.allclose(a, b)
    weights = torch.zeros(B)
    weights[0] = 1.0
    weighted = loss_rho(transition_tensordict({**batch, "priority_weight": weights}))
    single = {k: v[:1] for k, v in batch.items()}
    only_first = loss_rho(transition_tensordict(single))
    assert torch.allclose(weighted["loss_mean"], only_first["loss_mean"], atol=1e-6)
    with pytest.raises(ValueError, match="loss_on"):
        ADFQLoss(torch.nn.Linear(2, 2), gamma=0.9, loss_on="var")


@pytest.mark.parametrize(("kind", "double"), [("dqn", False), ("double_dqn", True)])
def test_dqn_baselines_use_torchrl(kind, double):
    _, _, loss, _ = _setup(kind)
    assert isinstance(loss, DQNLoss)
    assert loss.double_dqn is double
    total, metrics, prio = compute_loss(loss, transition_tensordict(_batch()))
    assert prio.shape == (B,) and bool((prio >= 0).all())
    assert metrics["loss"] == pytest.approx(float(total.detach()))


def test_target_updaters():
    _, net, loss, updater = _setup(extra=["learner.target_update_every=3"])
    key = "module.head.bias"
    with torch.no_grad():
        net.head.bias.add_(1.0)
    target = loss.target_value_network_params.flatten_keys(".")
    updater.step()
    updater.step()
    assert not torch.allclose(target[key], net.head.bias)
    updater.step()
    assert torch.allclose(target[key], net.head.bias)

    # The same copies at the same updates as TorchRL's own HardUpdate, counter included.
    _, net, loss, updater = _setup(extra=["learner.target_update_every=3"])
    _, twin_net, twin_loss, _ = _setup(extra=["learner.target_update_every=3"])
    twin = HardUpdate(twin_loss, value_network_update_interval=3)
    mine = loss.target_value_network_params.flatten_keys(".")
    theirs = twin_loss.target_value_network_params.flatten_keys(".")
    for _ in range(8):
        with torch.no_grad():
            net.head.bias.add_(1.0)
            twin_net.head.bias.add_(1.0)
        updater.step()
        twin.step()
        assert updater.counter == twin.counter
        assert torch.equal(mine[key], theirs[key])

    _, net, loss, soft = _setup(extra=["learner.target_update=soft", "learner.tau=0.25"])
    target = loss.target_value_network_params.flatten_keys(".")
    old = target[key].clone()
    with torch.no_grad():
        net.head.bias.add_(4.0)
    soft.step()
    assert torch.allclose(target[key], old + 1.0)


def test_var_floor_clips_the_target_sigma_and_the_posterior():
    """algo.var_floor (the author's varth): sigma is clipped before the update, var floored."""
    tiny = ["algo.sigma0=1e-6"]  # every belief starts far below the floor
    _, _, free, _ = _setup(extra=tiny)
    _, _, floored, _ = _setup(extra=[*tiny, "algo.var_floor=1e-2"])
    assert floored.var_floor == 1e-2
    batch = _batch(3)
    low = free(transition_tensordict(batch))["target_sigma_mean"]
    high = floored(transition_tensordict(batch))["target_sigma_mean"]
    assert float(low) < 1e-3 and float(high) >= 0.1 - 1e-6
    batch["terminated"][:] = False
    post_mean, post_var = adfq_update(
        torch.ones(B),
        torch.full((B,), 1e-2),
        torch.ones(B, A),
        torch.full((B, A), 1e-2),
        batch["reward"],
        0.99,
        batch["terminated"],
        0.0,
        var_floor=1e-2,
    )
    out = floored(transition_tensordict(batch))
    assert torch.allclose(out["target_mean"], post_mean.mean(), atol=1e-5)
    assert torch.allclose(out["target_sigma_mean"], post_var.sqrt().mean(), atol=1e-5)


@pytest.mark.parametrize("kind", ["dqn", "double_dqn"])
def test_lean_dqn_forward_equals_torchrl_dqn_forward(kind):
    """LeanDQNLoss computes TorchRL's DQNLoss.forward (loss and priorities), bit for bit, with a
    target network apart from the online one and importance weights."""
    _, _, loss, _ = _setup(kind)
    loss.target_value_network_params.apply(lambda t: t.data.add_(0.05 * torch.randn_like(t)))
    flags = torch.tensor([True, False, False, True, False, False])
    weights = torch.linspace(0.2, 1.0, B)
    batch = {**_batch(4, terminated=flags), "priority_weight": weights}
    lean_td, ref_td = transition_tensordict(batch), transition_tensordict(batch)
    lean = loss(lean_td)["loss"]
    ref = DQNLoss.forward(loss, ref_td)["loss"]
    assert torch.equal(lean, ref)
    assert torch.equal(lean_td["td_error"], ref_td["td_error"])
    lean.backward()
    assert all(p.grad is not None for p in loss.value_network_params.values(True, True))


def _reference_adfq_terms(loss, net, batch, weights):
    """Thesis 5.3 written out term by term: the online (mu, rho)(s, a), the ADFQ target from
    the target network's beliefs (variances clipped to [var_floor, var_ceiling]), one Huber
    loss per head, priorities |d mu| + |d rho|."""
    var_bounds = (loss.var_floor, math.exp(-2 * loss.rho_low))
    target_net = copy.deepcopy(net)
    target_net.load_state_dict(
        {k.removeprefix("module."): v for k, v in
         loss.target_value_network_params.flatten_keys(".").items()}
    )  # fmt: skip
    action = batch["action"][:, None]
    mu, rho = net(batch["observation"])
    mu_sa, rho_sa = mu.gather(1, action)[:, 0], rho.gather(1, action)[:, 0]
    with torch.no_grad():
        t_mu, t_rho = target_net(batch["observation"])
        n_mu, n_rho = target_net(batch["next_observation"])
        post_mean, post_var = adfq_update(
            t_mu.gather(1, action)[:, 0],
            torch.exp(-2 * t_rho.gather(1, action)[:, 0]).clamp(*var_bounds),
            n_mu,
            torch.exp(-2 * n_rho).clamp(*var_bounds),
            batch["reward"],
            loss.gamma,
            batch["terminated"],
            loss.noise_var,
            var_floor=loss.var_floor,
            noise_in_competitors=loss.noise_in_competitors,
        )
    if loss.loss_on == "rho":
        std_term = F.huber_loss(rho_sa, -0.5 * torch.log(post_var), reduction="none")
    else:
        sigma_sa = torch.exp(-rho_sa.clamp(loss.rho_low, loss.rho_high))
        std_term = F.huber_loss(sigma_sa, post_var.sqrt(), reduction="none")
    mean_term = F.huber_loss(mu_sa, post_mean, reduction="none")
    w = torch.ones(B) if weights is None else weights  # TorchRL's weighted mean
    priority = (mu_sa - post_mean).abs() + (rho_sa + 0.5 * torch.log(post_var)).abs()
    return (mean_term * w).sum() / w.sum(), (std_term * w).sum() / w.sum(), priority.detach()


@pytest.mark.parametrize(
    ("loss_on", "weighted", "competitors"),
    [("rho", False, False), ("rho", True, False), ("sigma", False, False),
     ("sigma", True, False), ("rho", True, True)],
)  # fmt: skip
def test_packed_forward_equals_the_loss_written_out(loss_on, weighted, competitors):
    """The one-gather, one-Huber forward gives the thesis's two terms, priorities and grads;
    also with sigma_w^2 in the competing-target terms (``algo.noise_in_competitors``)."""
    extra = [f"algo.loss_on={loss_on}", f"replay.prioritized={str(weighted).lower()}"]
    if competitors:
        extra += ["algo.noise_var=1.0", "algo.noise_in_competitors=true"]
    _, net, loss, _ = _setup(extra=extra)
    assert loss.noise_in_competitors is competitors
    loss.use_prioritized_weights = weighted
    g = torch.Generator().manual_seed(5)
    for p in net.parameters():
        p.data.normal_(0.0, 0.5, generator=g)
    batch = _batch(4, terminated=torch.rand(B, generator=g) < 0.3)
    weights = torch.rand(B, generator=g) + 0.5 if weighted else None
    extra_keys = {"priority_weight": weights} if weighted else {}
    td = transition_tensordict({**batch, **extra_keys})
    out = loss(td)
    got = torch.autograd.grad(out["loss_mean"] + out["loss_std"], list(net.parameters()))
    want_mean, want_std, want_priority = _reference_adfq_terms(loss, net, batch, weights)
    want = torch.autograd.grad(want_mean + want_std, list(net.parameters()))
    torch.testing.assert_close(out["loss_mean"], want_mean)
    torch.testing.assert_close(out["loss_std"], want_std)
    torch.testing.assert_close(td["td_error"], want_priority)
    for a, b in zip(got, want, strict=True):
        torch.testing.assert_close(a, b)


@pytest.mark.parametrize("rho_bias", [-1e3, 1e3])
def test_a_diverged_sigma_head_is_clipped_to_the_variance_bounds(rho_bias):
    """The target's rho driven far past both bounds (sigma = e^1000 or e^-1000): the ADFQ
    target stays finite and its sigma within [sqrt(var_floor), sqrt(var_ceiling)]."""
    _, net, loss, _ = _setup(extra=["algo.var_floor=1e-2", "algo.var_ceiling=1e2"])
    with torch.no_grad():
        net.head.bias[A:] = rho_bias
    loss.target_value_network_params.update(loss.value_network_params.clone())
    out = loss(transition_tensordict(_batch(4)))
    for key in ("loss_mean", "loss_std", "q_mean", "sigma_mean", "target_mean"):
        assert torch.isfinite(out[key]), key
    # A terminal-free batch bootstraps from the clipped beliefs alone: at the ceiling every
    # sigma is 10, at the floor 0.1 (the posterior variance is floored there too).
    sigma = float(out["target_sigma_mean"])
    assert 0.1 - 1e-6 <= sigma <= 10.0 + 1e-5
    if rho_bias > 0:
        assert sigma == pytest.approx(0.1, rel=1e-3)
    else:
        assert sigma > 5.0
    with pytest.raises(ValueError, match="var_ceiling"):
        _setup(extra=["algo.var_floor=1e-2", "algo.var_ceiling=1e-3"])


def test_large_margin_loss_is_zero_only_once_the_expert_action_leads_by_the_margin():
    values = torch.tensor([[1.0, 0.0, 0.0], [1.0, 0.5, 0.0], [0.0, 2.0, 1.0], [3.0, 3.0, 3.0]])
    expert = torch.tensor([0, 0, 0, 2])
    loss = large_margin_loss(values, expert, margin=0.8)
    # Row 0 leads by 1 > 0.8; row 1 by 0.5 (0.3 short); row 2 trails the best by 2; row 3 ties.
    assert torch.allclose(loss, torch.tensor([0.0, 0.3, 2.8, 0.8]))
    assert torch.equal(large_margin_loss(values, expert, margin=0.0), torch.tensor([0, 0, 2, 0.0]))


def test_large_margin_loss_raises_the_expert_action_and_lowers_the_best_other():
    values = torch.tensor([[0.0, 1.0, 0.5, -1.0]], requires_grad=True)
    large_margin_loss(values, torch.tensor([2]), margin=0.8).sum().backward()
    assert values.grad.tolist() == [[0.0, 1.0, -1.0, 0.0]]


def test_double_estimator_selects_with_the_online_network_at_the_next_state():
    """``algo.double_estimator``: the ADFQ target takes its mixture weights from the online
    network's beliefs at s' and its values from the target network's (``adfq_rho_update``'s
    ``select_beliefs``), rho clipped to the variance bounds in both."""
    _, net, loss, _ = _setup(extra=["algo.noise_var=1.0", "algo.double_estimator=true"])
    _, _, plain_loss, _ = _setup(extra=["algo.noise_var=1.0"])
    g = torch.Generator().manual_seed(9)
    for p in net.parameters():
        p.data.normal_(0.0, 0.5, generator=g)
    plain_loss.load_state_dict(loss.state_dict())
    target_net = copy.deepcopy(net)
    target_net.load_state_dict(
        {k.removeprefix("module."): v for k, v in
         loss.target_value_network_params.flatten_keys(".").items()}
    )  # fmt: skip
    batch = _batch(6, terminated=torch.rand(B, generator=g) < 0.3)
    td = transition_tensordict(batch)
    out = loss(td)
    with torch.no_grad():
        bounds = (loss.rho_low, loss.rho_high)
        beliefs = torch.cat(target_net(batch["observation"]), dim=1)
        beliefs[:, A:] = beliefs[:, A:].clamp(*bounds)
        index = batch["action"][:, None] + torch.tensor([0, A])
        next_target = torch.cat(target_net(batch["next_observation"]), dim=1)
        next_target[:, A:] = next_target[:, A:].clamp(*bounds)
        next_online = torch.cat(net(batch["next_observation"]), dim=1)
        next_online[:, A:] = next_online[:, A:].clamp(*bounds)
        post = adfq_rho_update(
            beliefs.gather(1, index), next_target, batch["reward"], loss.gamma,
            batch["terminated"], loss.noise_var, var_floor=loss.var_floor,
            select_beliefs=next_online,
        )  # fmt: skip
        pred = torch.cat(net(batch["observation"]), dim=1).gather(1, index)
    torch.testing.assert_close(out["target_mean"], post[:, 0].mean())
    torch.testing.assert_close(out["target_sigma_mean"], post[:, 2].mean())
    torch.testing.assert_close(td["td_error"], (pred - post[:, :2]).abs().sum(1))
    plain = plain_loss(transition_tensordict(batch))
    assert not torch.isclose(plain["target_mean"], out["target_mean"])
    (out["loss_mean"] + out["loss_std"]).backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in net.parameters())
