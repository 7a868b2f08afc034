"""Tests of adfq.core: exact oracle, Theorem 3, contraction, worked examples, stability."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from adfq import core
from adfq.core import VAR_FLOOR, adfq_mixture, adfq_rho_update, adfq_update, fast_adfq_update

from .oracle import posterior_moments

F64 = torch.float64


def _one(x) -> torch.Tensor:
    return torch.tensor(np.asarray([x], dtype=np.float64))


def _update(fn, pm, pv, nm, nv, r, gamma, noise=0.0, terminal=False):
    mean, var = fn(
        _one(pm), _one(pv), _one(nm), _one(nv), _one(r), gamma, torch.tensor([terminal]), noise
    )
    return mean.item(), var.item()


def _random_case(rng: np.random.Generator, scale: float):
    num_actions = int(rng.integers(2, 6))
    return (
        rng.normal(),
        rng.uniform(0.5, 2.0) * scale,
        rng.normal(0.0, 2.0, num_actions),
        rng.uniform(0.5, 2.0, num_actions) * scale,
        rng.normal(),
    )


def _oracle_errors(scale: float, noise_ratio: float, cases: int = 12) -> np.ndarray:
    """Mean over random cases of |mean error| / posterior std and |var error| / var."""
    rng = np.random.default_rng(7)
    errors = []
    for _ in range(cases):
        pm, pv, nm, nv, r = _random_case(rng, scale)
        noise = noise_ratio * scale
        true_mean, true_var = posterior_moments(pm, pv, nm, nv, r, 0.9, noise, points=8001)
        mean, var = _update(adfq_update, pm, pv, nm, nv, r, 0.9, noise)
        errors.append((abs(mean - true_mean) / math.sqrt(true_var), abs(var - true_var) / true_var))
    return np.mean(errors, axis=0)


def test_oracle_matches_gaussian_product_for_one_action():
    mean, var = posterior_moments(0.0, 1e-4, np.array([1.0]), np.array([1e-4]), 0.0, 0.9, 3e-5)
    exact_var = 1e-4 * (0.81e-4 + 3e-5) / (1e-4 + 0.81e-4 + 3e-5)
    assert var == pytest.approx(exact_var, rel=1e-6)
    assert mean == pytest.approx(exact_var * 0.9 / (0.81e-4 + 3e-5), rel=1e-6)


def test_agreement_with_exact_posterior_tightens_as_variances_shrink():
    errors = [_oracle_errors(scale, 0.0) for scale in (1.0, 1e-2, 1e-4, 1e-6)]
    mean_err = [e[0] for e in errors]
    var_err = [e[1] for e in errors]
    assert mean_err == sorted(mean_err, reverse=True)
    assert var_err == sorted(var_err, reverse=True)
    assert mean_err[-1] < 0.02 and var_err[-1] < 1e-3
    assert mean_err[0] > 5 * mean_err[-1]


def test_agreement_with_noise_when_noise_is_small_against_next_variances():
    coarse = _oracle_errors(1.0, 0.01)
    fine = _oracle_errors(1e-3, 0.01)
    assert fine[0] < coarse[0] / 5 and fine[0] < 0.1
    assert fine[1] < 0.02


def _signed_oracle_error(noise_ratio: float, competitors: bool, cases: int = 24) -> float:
    """Mean (ADFQ mean - exact posterior mean) / exact posterior std over random cases with
    next-state variances ~0.1 (the chapter-7 preset's floor) and sigma_w^2 = ratio * 0.1."""
    rng = np.random.default_rng(3)
    errors = []
    for _ in range(cases):
        num_actions = int(rng.integers(2, 13))
        pm, pv, r = rng.normal(0.0, 2.0), 0.1 * rng.uniform(0.5, 2.0), rng.normal()
        nm, nv = rng.normal(0.0, 1.0, num_actions), 0.1 * rng.uniform(0.5, 2.0, num_actions)
        noise = noise_ratio * 0.1
        true_mean, true_var = posterior_moments(pm, pv, nm, nv, r, 0.9, noise, points=4001)
        mean, _ = adfq_update(
            _one(pm), _one(pv), _one(nm), _one(nv), _one(r), 0.9, torch.tensor([False]), noise,
            noise_in_competitors=competitors,
        )  # fmt: skip
        errors.append((mean.item() - true_mean) / math.sqrt(true_var))
    return float(np.mean(errors))


def test_noise_in_competitors_is_nearer_the_exact_posterior_when_noise_dominates():
    """Eq 4.24-4.26 are the limit sigma_w << gamma sigma'. Where sigma_w^2 is ten times
    gamma^2 var' (the chapter-7 preset: sigma_w^2 = 1, var' near the 0.1 floor) their mean sits
    well above the exact posterior's; with sigma_w^2 in the competing terms too it is nearer.
    Where sigma_w is small the two agree."""
    thesis, competitors = (_signed_oracle_error(10.0, flag) for flag in (False, True))
    assert thesis > 1.5  # about 2.3 posterior standard deviations too high
    assert abs(competitors) < 0.5 * thesis
    small = [_signed_oracle_error(1e-3, flag, cases=8) for flag in (False, True)]
    assert small[0] == pytest.approx(small[1], abs=0.02)


@pytest.mark.parametrize("num_actions", [2, 12, 18])
def test_noise_in_competitors_is_the_update_with_noise_moved_into_the_next_variances(num_actions):
    """The option puts sigma_w^2 into every next action's term: the same as the update without
    noise on next variances var' + sigma_w^2 / gamma^2. A terminal row has no next actions and
    keeps its N(r, terminal_var + sigma_w^2) likelihood."""
    g = torch.Generator().manual_seed(num_actions)
    batch, gamma, noise = 200, 0.95, 0.7
    args = (
        torch.randn(batch, dtype=F64, generator=g) * 10,
        10 ** (torch.rand(batch, dtype=F64, generator=g) * 14 - 10),
        torch.randn(batch, num_actions, dtype=F64, generator=g) * 10,
        10 ** (torch.rand(batch, num_actions, dtype=F64, generator=g) * 14 - 10),
        torch.randn(batch, dtype=F64, generator=g),
        gamma,
    )
    terminal = torch.rand(batch, generator=g) < 0.2
    mean, var = adfq_update(*args, terminal, noise, noise_in_competitors=True)
    moved = (*args[:3], args[3].clamp_min(VAR_FLOOR) + noise / gamma**2, *args[4:])
    want_mean, want_var = adfq_update(*moved, terminal, 0.0)
    keep = ~terminal
    torch.testing.assert_close(mean[keep], want_mean[keep], rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(var[keep], want_var[keep], rtol=1e-9, atol=1e-12)
    plain_mean, plain_var = adfq_update(*args, terminal, noise)
    torch.testing.assert_close(mean[terminal], plain_mean[terminal], rtol=0, atol=0)
    assert not torch.allclose(mean[keep], plain_mean[keep])
    components = adfq_mixture(*args[:5], gamma, noise, noise_in_competitors=True)
    moments = (components[2] * components[0]).sum(dim=1)
    torch.testing.assert_close(moments[keep], mean[keep], rtol=1e-9, atol=1e-9)
    rho = adfq_rho_update(
        torch.stack((args[0], -0.5 * args[1].log()), dim=1),
        torch.cat((args[2], -0.5 * args[3].log()), dim=1),
        args[4], gamma, terminal, noise, noise_in_competitors=True,
    )  # fmt: skip
    torch.testing.assert_close(rho[:, 0], mean, rtol=1e-9, atol=1e-9)


def _theorem3_batch(num_actions: int, noise_ratio: float, seed: int = 0):
    """Small-variance transitions with equal next variances and the prior above the 2nd target."""
    g = torch.Generator().manual_seed(seed)
    batch, scale = 4000, 1e-8
    pm = torch.randn(batch, dtype=F64, generator=g) * 3
    pv = (torch.rand(batch, dtype=F64, generator=g) + 0.1) * scale
    nm = torch.randn(batch, num_actions, dtype=F64, generator=g) * 3
    nv = ((torch.rand(batch, 1, dtype=F64, generator=g) + 0.1) * scale).expand(batch, num_actions)
    r = torch.randn(batch, dtype=F64, generator=g)
    targets = r[:, None] + 0.9 * nm
    keep = pm > targets.topk(2, dim=1).values[:, 1]
    args = [x[keep] for x in (pm, pv, nm, nv, r)]
    return args, noise_ratio * scale


@pytest.mark.parametrize("num_actions", [2, 3, 12, 18])
@pytest.mark.parametrize("noise_ratio", [0.0, 0.5])
def test_theorem3_small_variance_limit_is_q_learning(num_actions, noise_ratio):
    (pm, pv, nm, nv, r), noise = _theorem3_batch(num_actions, noise_ratio)
    terminal = torch.zeros_like(pm, dtype=torch.bool)
    mean, var = adfq_update(pm, pv, nm, nv, r, 0.9, terminal, noise)
    best = nm.argmax(dim=1, keepdim=True)
    alpha = pv / (pv + 0.81 * nv.gather(1, best).squeeze(1) + noise)
    q_target = r + 0.9 * nm.max(dim=1).values
    q_learning = (1 - alpha) * pm + alpha * q_target
    assert pm.numel() > 300
    torch.testing.assert_close(mean, q_learning, rtol=0, atol=1e-9)
    assert bool((var < pv).all())


def test_fast_adfq_is_q_learning_in_the_small_variance_limit_above_all_targets():
    (pm, pv, nm, nv, r), noise = _theorem3_batch(5, 0.0, seed=3)
    above = pm > r + 0.9 * nm.max(dim=1).values
    pm, pv, nm, nv, r = (x[above] for x in (pm, pv, nm, nv, r))
    terminal = torch.zeros_like(pm, dtype=torch.bool)
    fast_mean, _ = fast_adfq_update(pm, pv, nm, nv, r, 0.9, terminal)
    mean, _ = adfq_update(pm, pv, nm, nv, r, 0.9, terminal)
    assert pm.numel() > 100
    torch.testing.assert_close(fast_mean, mean, rtol=0, atol=1e-9)


@pytest.mark.parametrize("gap", [-4.0, -1.0, 0.0, 1.0, 4.0])
@pytest.mark.parametrize("ratio", [0.1, 0.3, 1.0, 3.0, 10.0])
def test_variance_contracts_for_two_actions(gap, ratio):
    """Fig 4.2: the updated variance is below the prior variance across a parameter grid.

    At var'_1 / var'_2 = 10 with the lower-variance target 2-5 prior std below the
    other, the Laplace approximation overshoots (the exact posterior contracts,
    the estimate grows by up to ~12%, see the oracle); that band is left out there.
    """
    prior_var = torch.logspace(-3, 2, 40, dtype=F64)
    batch = prior_var.numel()
    next_means = torch.tensor([[0.0, gap]], dtype=F64).expand(batch, 2)
    next_vars = torch.tensor([[ratio, 1.0]], dtype=F64).expand(batch, 2) * prior_var[:, None]
    zeros = torch.zeros(batch, dtype=F64)
    _, post_var = adfq_update(zeros, prior_var, next_means, next_vars, zeros, 0.9, zeros.bool())
    in_band = (prior_var.sqrt() / abs(gap) > 0.2) & (prior_var.sqrt() / abs(gap) < 0.5)
    checked = ~in_band if ratio > 3 and gap < 0 else torch.ones_like(in_band)
    assert bool((post_var < prior_var)[checked].all()), (post_var / prior_var).max()


def test_worked_example_of_fig_4_1():
    """|A| = 3, r = 0, gamma = 0.9, prior N(0, 1); next beliefs as in the caption."""
    nm, nv = np.array([-2.0, -2.0, 4.5]), np.array([2.0, 0.5, 0.5])
    mu_star, var_star, weight = adfq_mixture(
        _one(0.0), _one(1.0), _one(nm), _one(nv), _one(0.0), 0.9
    )
    mubar = np.array([1 / (1 + 1 / (0.81 * v)) * (-1.8 / (0.81 * v)) for v in nv[:2]])
    assert weight[0, 2] > 0.99
    assert weight[0, 0] > weight[0, 1]
    assert bool((mu_star[0, :2] > torch.tensor(mubar)).all())
    assert bool((var_star < 1.0).all())
    mean, var = _update(adfq_update, 0.0, 1.0, nm, nv, 0.0, 0.9)
    true_mean, true_var = posterior_moments(0.0, 1.0, nm, nv, 0.0, 0.9)
    assert abs(mean - true_mean) < 0.1 * math.sqrt(true_var)
    assert var == pytest.approx(true_var, rel=0.05)


def _simple_mdp_beliefs(last_reward: float):
    """Section 4.6: three r = 5 visits of (s1, a1), then r_t; beliefs as a 2-state table."""
    mean = torch.zeros(2, 2, dtype=F64)
    var = torch.full((2, 2), 100.0, dtype=F64)

    def visit(s, a, r, s_next, terminal):
        nxt = s_next if s_next is not None else 0
        m, v = adfq_update(
            mean[s, a : a + 1],
            var[s, a : a + 1],
            mean[nxt][None],
            var[nxt][None],
            torch.tensor([r], dtype=F64),
            0.9,
            torch.tensor([terminal]),
        )
        mean[s, a], var[s, a] = m[0], v[0]

    for r in (5.0, 5.0, 5.0, last_reward):
        visit(0, 0, 0.0, 1, False)
        visit(1, 1, r, None, True)
    return mean, var


def test_simple_mdp_example_of_fig_4_4():
    """A surprising r_t = -5 lowers the weight of b = a1 in the next update of Q(s0, a0)."""
    weights = {}
    for r_t in (5.0, -5.0):
        mean, var = _simple_mdp_beliefs(r_t)
        _, _, w = adfq_mixture(
            mean[0, :1], var[0, :1], mean[1][None], var[1][None], torch.zeros(1, dtype=F64), 0.9
        )
        weights[r_t] = w[0, 1].item()
    assert weights[-5.0] < weights[5.0]
    assert weights[5.0] > 0.5


def test_terminal_is_gaussian_product_with_reward():
    mean, var = adfq_update(
        _one(1.0),
        _one(2.0),
        _one([5.0, 6.0]),
        _one([1.0, 1.0]),
        _one(3.0),
        0.9,
        torch.tensor([True]),
        0.5,
        terminal_var=0.25,
    )
    obs_var = 0.75
    assert var.item() == pytest.approx(2.0 * obs_var / 2.75)
    assert mean.item() == pytest.approx(var.item() * (1.0 / 2.0 + 3.0 / obs_var))


def test_batched_equals_per_sample_and_keeps_dtype():
    g = torch.Generator().manual_seed(1)
    batch, num_actions = 64, 6
    pm = torch.randn(batch, generator=g)
    pv = torch.rand(batch, generator=g) + 0.01
    nm = torch.randn(batch, num_actions, generator=g)
    nv = torch.rand(batch, num_actions, generator=g) + 0.01
    r = torch.randn(batch, generator=g)
    terminal = torch.rand(batch, generator=g) < 0.2
    gamma = torch.rand(batch, generator=g) * 0.5 + 0.5
    for fn in (adfq_update, fast_adfq_update):
        mean, var = fn(pm, pv, nm, nv, r, gamma, terminal, 0.1)
        assert mean.dtype == torch.float32 and var.shape == (batch,)
        for i in range(batch):
            m, v = fn(
                pm[i : i + 1],
                pv[i : i + 1],
                nm[i : i + 1],
                nv[i : i + 1],
                r[i : i + 1],
                float(gamma[i]),
                terminal[i : i + 1],
                0.1,
            )
            assert m.item() == pytest.approx(mean[i].item(), rel=1e-5, abs=1e-6)
            assert v.item() == pytest.approx(var[i].item(), rel=1e-5, abs=1e-6)


@pytest.mark.parametrize(
    "change, message",
    [
        ({"prior_var": torch.ones(3)}, "prior_var"),
        ({"next_vars": torch.ones(4, 3)}, "next_vars"),
        ({"next_means": torch.ones(4)}, "next_means"),
        ({"terminal": torch.zeros(4)}, "terminal"),
        ({"gamma": torch.ones(3)}, "gamma"),
    ],
)
def test_shape_and_dtype_errors_name_the_argument(change, message):
    args = {
        "prior_mean": torch.zeros(4),
        "prior_var": torch.ones(4),
        "next_means": torch.zeros(4, 2),
        "next_vars": torch.ones(4, 2),
        "reward": torch.zeros(4),
        "gamma": 0.9,
        "terminal": torch.zeros(4, dtype=torch.bool),
    }
    args.update(change)
    with pytest.raises(ValueError, match=message):
        adfq_update(**args)


def test_fast_adfq_weights_stay_finite_when_every_nu_is_eps():
    """Prior far below both targets: every nu_b is eps, which must cancel, not underflow."""
    args = (
        _one(-50.0),
        _one(1e-10),
        _one([10.0, 10.5]),
        _one([1e-10, 1e-10]),
        _one(0.0),
        0.9,
        torch.tensor([False]),
    )
    tiny_mean, _ = fast_adfq_update(*args, eps=1e-300)
    mean, _ = fast_adfq_update(*args, eps=0.5)
    assert math.isfinite(tiny_mean.item())
    assert tiny_mean.item() == pytest.approx(mean.item(), rel=1e-9)
    limit_mean, _ = fast_adfq_update(*args, eps=0.0)
    assert limit_mean.item() == pytest.approx(mean.item(), rel=1e-9)
    with pytest.raises(ValueError, match="eps"):
        fast_adfq_update(*args, eps=-0.1)


def test_fast_adfq_eps_zero_is_the_limit_of_small_eps():
    g = torch.Generator().manual_seed(5)
    pm, pv = torch.randn(256, dtype=F64, generator=g), torch.rand(256, dtype=F64, generator=g) + 1
    nm = torch.randn(256, 4, dtype=F64, generator=g)
    nv = torch.rand(256, 4, dtype=F64, generator=g) + 1
    r, terminal = torch.randn(256, dtype=F64, generator=g), torch.zeros(256, dtype=torch.bool)
    limit = fast_adfq_update(pm, pv, nm, nv, r, 0.9, terminal, eps=0.0)
    near = fast_adfq_update(pm, pv, nm, nv, r, 0.9, terminal, eps=1e-12)
    coarse = fast_adfq_update(pm, pv, nm, nv, r, 0.9, terminal, eps=0.3)
    torch.testing.assert_close(near, limit, rtol=1e-9, atol=1e-9)
    assert (coarse[0] - limit[0]).abs().max() > 1e-3


log_var = st.floats(min_value=-10.0, max_value=4.0)


@st.composite
def transitions(draw):
    num_actions = draw(st.integers(2, 18))
    batch = draw(st.integers(1, 8))
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    lo, hi = sorted((draw(log_var), draw(log_var)))
    td_scale = draw(st.sampled_from([0.0, 1.0, 1e2, 1e3]))

    def variances(*shape):
        return torch.tensor(10.0 ** rng.uniform(lo, hi, shape))

    return {
        "prior_mean": torch.tensor(rng.uniform(-td_scale, td_scale, batch)),
        "prior_var": variances(batch),
        "next_means": torch.tensor(rng.uniform(-td_scale, td_scale, (batch, num_actions))),
        "next_vars": variances(batch, num_actions),
        "reward": torch.tensor(rng.uniform(-td_scale, td_scale, batch)),
        "gamma": float(rng.uniform(0.0, 1.0)),
        "terminal": torch.tensor(rng.random(batch) < 0.3),
        "noise_var": float(10.0 ** rng.uniform(-10, 2)) * draw(st.sampled_from([0.0, 1.0])),
        "dtype": draw(st.sampled_from([torch.float32, torch.float64])),
    }


@settings(max_examples=300, deadline=None)
@given(transitions())
def test_update_is_finite_for_extreme_inputs(case):
    dtype = case.pop("dtype")
    args = {
        k: (v.to(dtype) if torch.is_tensor(v) and v.is_floating_point() else v)
        for k, v in case.items()
    }
    competitors = functools.partial(adfq_update, noise_in_competitors=True)
    for fn in (adfq_update, fast_adfq_update, competitors):
        mean, var = fn(**args)
        assert mean.dtype == dtype
        assert bool(torch.isfinite(mean).all()) and bool(torch.isfinite(var).all())
        assert bool((var >= VAR_FLOOR * 0.999).all())


def test_var_floor_bounds_stored_variances_not_the_scaled_next_variance():
    """With next variances at the floor, gamma^2 var' sits below it; the update must use it as
    is (the author floors the output only), so the mean equals the one under a lower floor."""
    args = (
        _one(1.0),
        _one(1e-5),
        _one([1.0, 1.0 + 2e-3]),
        _one([1e-5, 1e-5]),
        _one(0.05),
        0.95,
        torch.tensor([False]),
    )
    for fn in (adfq_update, fast_adfq_update):
        mean, var = fn(*args, var_floor=1e-5)
        low_mean, low_var = fn(*args, var_floor=1e-12)
        assert mean.item() == low_mean.item()
        assert var.item() == max(1e-5, low_var.item()) and low_var.item() < 1e-5
        # Flooring gamma^2 var' at 1e-5 (var' = 1e-5 / 0.9025) would move the mean.
        clamped = (*args[:3], _one([1e-5 / 0.9025] * 2), *args[4:])
        assert abs(fn(*clamped, var_floor=1e-5)[0].item() - mean.item()) > 1e-7


def test_zero_discount_and_tiny_next_variances_stay_finite():
    for gamma in (0.0, 1e-8):
        mean, var = adfq_update(
            _one(0.0), _one(1e-10), _one([1.0, 5.0]), _one([1e-10, 1e-10]), _one(2.0),
            gamma, torch.tensor([False]),
        )  # fmt: skip
        assert math.isfinite(mean.item()) and var.item() >= VAR_FLOOR
        assert mean.item() == pytest.approx(2.0, abs=1e-6)  # the exact target r dominates


@pytest.mark.parametrize("num_actions", [1, 2, 3, 12, 18])
def test_compiled_rows_agree_with_the_vectorised_update_to_rounding(num_actions):
    """The compiled row loop against the vectorised numpy/torch update it replaced, on
    variances from 1e-10 to 1e4, tied targets, terminal rows and per-row gamma and noise:
    the same arithmetic, so only the order of a few sums may move the last bits."""
    from . import vectorised_core as reference

    g = torch.Generator().manual_seed(11 + num_actions)
    batch = 300
    next_means = torch.randn(batch, num_actions, dtype=F64, generator=g) * 10
    if num_actions > 1:
        next_means[:40, 1] = next_means[:40, 0]  # tied targets
    args = (
        torch.randn(batch, dtype=F64, generator=g) * 10,
        10 ** (torch.rand(batch, dtype=F64, generator=g) * 14 - 10),
        next_means,
        10 ** (torch.rand(batch, num_actions, dtype=F64, generator=g) * 14 - 10),
        torch.randn(batch, dtype=F64, generator=g),
        torch.rand(batch, dtype=F64, generator=g),
        torch.rand(batch, generator=g) < 0.2,
        torch.rand(batch, dtype=F64, generator=g) * 1e-2,
    )
    calls = (("adfq_update", {}), ("fast_adfq_update", {}), ("fast_adfq_update", {"eps": 0.1}))
    for name, kwargs in calls:
        (mean, var), (want_mean, want_var) = (
            getattr(module, name)(*args, **kwargs) for module in (core, reference)
        )
        np.testing.assert_allclose(mean, want_mean, rtol=1e-12, atol=1e-12, err_msg=name)
        np.testing.assert_allclose(var, want_var, rtol=1e-12, atol=0, err_msg=name)
    for got, want in zip(
        adfq_mixture(*args[:6], args[7]), reference.adfq_mixture(*args[:6], args[7]), strict=True
    ):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    beliefs = torch.stack((args[0], -0.5 * args[1].log()), dim=1)
    next_beliefs = torch.cat((args[2], -0.5 * args[3].log()), dim=1)
    rho_args = (beliefs, next_beliefs, *args[4:])
    np.testing.assert_allclose(
        adfq_rho_update(*rho_args), reference.adfq_rho_update(*rho_args), rtol=1e-12, atol=1e-12
    )


@pytest.mark.parametrize("num_actions", [2, 7])
@pytest.mark.parametrize("dtype", [torch.float32, F64])
def test_rho_update_is_the_update_on_exp_minus_two_rho(num_actions, dtype):
    """`adfq_rho_update` on packed (mu, rho) beliefs gives `adfq_update`'s posterior on the
    variances exp(-2 rho), as (mean, -log sigma, sigma) in one [B, 3] tensor of the input's
    dtype."""

    g = torch.Generator().manual_seed(13)
    batch = 64
    prior = torch.stack(
        (
            torch.randn(batch, dtype=F64, generator=g) * 10,
            torch.rand(batch, dtype=F64, generator=g) * 14 - 2,  # variances 1e-12 .. 1e2
        ),
        dim=1,
    ).to(dtype)
    next_beliefs = torch.cat(
        (
            torch.randn(batch, num_actions, dtype=F64, generator=g) * 10,
            torch.rand(batch, num_actions, dtype=F64, generator=g) * 14 - 2,
        ),
        dim=1,
    ).to(dtype)
    reward = torch.randn(batch, dtype=F64, generator=g).to(dtype)
    terminal = torch.rand(batch, generator=g) < 0.2
    post = adfq_rho_update(prior, next_beliefs, reward, 0.99, terminal, 1e-3)
    p, nb = prior.double(), next_beliefs.double()
    mean, var = adfq_update(
        p[:, 0], torch.exp(-2 * p[:, 1]), nb[:, :num_actions], torch.exp(-2 * nb[:, num_actions:]),
        reward.double(), 0.99, terminal, 1e-3,
    )  # fmt: skip
    assert post.shape == (batch, 3) and post.dtype == dtype
    assert torch.isfinite(post).all() and (post[:, 2] > 0).all()
    want = torch.stack((mean, -0.5 * torch.log(var), torch.sqrt(var)), dim=1).to(dtype)
    torch.testing.assert_close(post, want, rtol=1e-12 if dtype == F64 else 1e-6, atol=0)
    with pytest.raises(ValueError, match="next_beliefs"):
        adfq_rho_update(prior, next_beliefs[:, :-1], reward, 0.99, terminal)


def _rho_case(num_actions: int, batch: int, seed: int, log_var: tuple[float, float]):
    """(prior [B, 2], target beliefs [B, 2A], online beliefs [B, 2A], reward, terminal) with
    variances 10^log_var, rho = -log sigma."""
    rng = np.random.default_rng(seed)

    def beliefs(*shape):
        mean = rng.normal(0.0, 10.0, shape)
        rho = -0.5 * np.log(10.0 ** rng.uniform(*log_var, shape))
        return torch.tensor(np.concatenate((mean, rho), axis=-1))

    prior = beliefs(batch, 1)
    terminal = torch.tensor(rng.random(batch) < 0.25)
    return (prior, beliefs(batch, num_actions), beliefs(batch, num_actions),
            torch.tensor(rng.normal(0.0, 3.0, batch)), terminal)  # fmt: skip


@pytest.mark.parametrize("num_actions", [2, 7, 18])
def test_double_estimator_weights_each_actions_own_value_by_the_online_mixture(num_actions):
    """The posterior is the moment match of each next action's value under the target
    network alone, the Gaussian product of the prior with N(r + gamma mu_b, gamma^2 var_b +
    sigma_w^2) (Eq 4.25-4.26), weighted by the online network's w*_b (``adfq_mixture``,
    Eq 4.20); a terminal row is the plain terminal update."""
    prior, target, online, reward, terminal = _rho_case(num_actions, 48, 5, (-3.0, 2.0))
    gamma, noise, a = 0.99, 0.5, num_actions
    post = adfq_rho_update(
        prior, target, reward, gamma, terminal, noise, select_beliefs=online
    )  # fmt: skip
    prior_var = torch.exp(-2 * prior[:, 1:])
    target_var = gamma**2 * torch.exp(-2 * target[:, a:]) + noise
    own_var = prior_var * target_var / (prior_var + target_var)
    td_target = reward[:, None] + gamma * target[:, :a]
    own_mean = own_var * (prior[:, :1] / prior_var + td_target / target_var)
    _, _, weight = adfq_mixture(
        prior[:, 0], prior_var[:, 0], online[:, :a], torch.exp(-2 * online[:, a:]), reward,
        gamma, noise,
    )  # fmt: skip
    mean = (weight * own_mean).sum(1)
    var = (weight * (own_var + (own_mean - mean[:, None]) ** 2)).sum(1)
    plain = adfq_rho_update(prior, target, reward, gamma, terminal, noise)
    live = ~terminal
    torch.testing.assert_close(post[live, 0], mean[live], rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(post[live, 2], var[live].sqrt(), rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(post[terminal], plain[terminal], rtol=0, atol=0)
    assert not torch.allclose(post[live], plain[live])


def test_double_estimator_takes_the_value_of_the_action_the_online_network_picks():
    """Double DQN's decomposition: the target network rates action 0 ten above action 1, the
    online network (confident) the reverse; the posterior follows the target's value of
    action 1, ten below the plain update's, which follows the target's max."""
    sure = -0.5 * math.log(1e-4)
    prior = torch.tensor([[0.0, -0.5 * math.log(100.0)]], dtype=F64)
    target = torch.tensor([[10.0, 0.0, sure, sure]], dtype=F64)
    online = torch.tensor([[0.0, 10.0, sure, sure]], dtype=F64)
    args = (prior, target, torch.zeros(1, dtype=F64), 1.0, torch.tensor([False]), 0.0)
    plain = adfq_rho_update(*args)
    double = adfq_rho_update(*args, select_beliefs=online)
    assert plain[0, 0] == pytest.approx(10.0, abs=0.01)
    assert double[0, 0] == pytest.approx(0.0, abs=0.01)
    with pytest.raises(ValueError, match="select_beliefs"):
        adfq_rho_update(*args, select_beliefs=online[:, :3])


@pytest.mark.parametrize("num_actions", [2, 12, 18])
def test_double_estimator_small_variance_limit_is_double_q_learning(num_actions):
    """With tiny next-state variances and a wide prior the target is Double Q-learning's,
    r + gamma mu_target(s', argmax_b mu_online(s', b)) (Eq 5.2), where the plain update is
    Q-learning's max over the target network (Theorem 3)."""
    g = torch.Generator().manual_seed(7)
    batch, gamma, a = 32, 0.9, num_actions
    tiny = -0.5 * math.log(1e-8)
    target = torch.cat((torch.randn(batch, a, dtype=F64, generator=g) * 5,
                        torch.full((batch, a), tiny, dtype=F64)), dim=1)  # fmt: skip
    online = torch.cat((torch.randn(batch, a, dtype=F64, generator=g) * 5,
                        torch.full((batch, a), tiny, dtype=F64)), dim=1)  # fmt: skip
    prior = torch.stack((torch.zeros(batch, dtype=F64),
                         torch.full((batch,), -0.5 * math.log(1e6), dtype=F64)), dim=1)  # fmt: skip
    reward = torch.randn(batch, dtype=F64, generator=g)
    terminal = torch.zeros(batch, dtype=torch.bool)
    double = adfq_rho_update(prior, target, reward, gamma, terminal, select_beliefs=online)
    plain = adfq_rho_update(prior, target, reward, gamma, terminal)
    picked = target[:, :a].gather(1, online[:, :a].argmax(1, keepdim=True))[:, 0]
    torch.testing.assert_close(double[:, 0], reward + gamma * picked, rtol=0, atol=1e-4)
    torch.testing.assert_close(
        plain[:, 0], reward + gamma * target[:, :a].max(1).values, rtol=0, atol=1e-4
    )


@settings(max_examples=200, deadline=None)
@given(
    st.integers(2, 18), st.integers(1, 8), st.integers(0, 2**31 - 1),
    st.tuples(log_var, log_var).map(sorted),
)  # fmt: skip
def test_double_estimator_is_finite_for_extreme_inputs(num_actions, batch, seed, log_vars):
    """Variances 1e-10 .. 1e4 in both networks, 2 to 18 actions, terminal rows: finite, and
    the posterior variance at or above the floor."""
    prior, target, online, reward, terminal = _rho_case(num_actions, batch, seed, log_vars)
    post = adfq_rho_update(prior, target, reward, 0.99, terminal, 1.0, select_beliefs=online)
    assert torch.isfinite(post).all()
    assert (post[:, 2] ** 2 >= VAR_FLOOR * 0.999).all()
