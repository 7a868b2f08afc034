"""Batched tabular agents: they learn, they batch exactly, and they use the shared core."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from adfq.core import adfq_update
from adfq.tabular import exploration
from adfq.tabular.agents import ADFQAgent, DoubleQAgent, QLearningAgent
from adfq.tabular.initial import first_reward_init
from adfq.tabular.ktd import KTDQAgent
from adfq.tabular.loops import (
    SeedStreams,
    initial_means,
    learn_on_trajectory,
    learn_online,
    make_agent,
    make_domain,
    random_trajectory,
)
from envs.classic.loop import loop_model
from reproduce.tabular import TabularSettings

SEEDS = [0, 1, 2]


@pytest.fixture(scope="module")
def loop_det():
    model = loop_model(False)
    dom = make_domain("loop-det", "Loop", model, model, 2000)
    return dom, random_trajectory(model, SEEDS, 2000)


def _rmse_curve(agent, dom, traj) -> np.ndarray:
    out = learn_on_trajectory(agent, traj, SEEDS, 500, dom.q_star, dom.eval_mask)
    return out["rmse"].mean(1)


@pytest.mark.parametrize(
    ("factory", "fraction"),
    [
        (lambda: ADFQAgent(3, 9, 2, 0.95), 0.3),
        (lambda: QLearningAgent(3, 9, 2, 0.95), 0.45),
        (lambda: DoubleQAgent(3, 9, 2, 0.95), 0.75),
        (lambda: KTDQAgent(3, 9, 2, 0.95), 0.6),
    ],
    ids=["adfq", "q-learning", "double-q", "ktd-q"],
)
def test_rmse_to_q_star_drops_on_deterministic_loop(loop_det, factory, fraction) -> None:
    dom, traj = loop_det
    curve = _rmse_curve(factory(), dom, traj)
    assert curve[-1] < fraction * curve[0], curve
    assert np.isfinite(curve).all()


def test_adfq_beats_q_learning_on_deterministic_loop(loop_det) -> None:
    dom, traj = loop_det
    adfq = _rmse_curve(ADFQAgent(3, 9, 2, 0.95), dom, traj)
    ql = _rmse_curve(QLearningAgent(3, 9, 2, 0.95), dom, traj)
    assert adfq[-1] < ql[-1] and adfq.mean() < ql.mean()


def test_fast_adfq_learns_deterministic_loop(loop_det) -> None:
    dom, traj = loop_det
    curve = _rmse_curve(ADFQAgent(3, 9, 2, 0.95, fast=True), dom, traj)
    assert curve[-1] < 0.3 * curve[0], curve


def test_adfq_update_is_the_core_function() -> None:
    agent = ADFQAgent(2, 3, 2, 0.9)
    agent.means[:, 1] = torch.tensor([[1.0, 2.0], [0.5, -1.0]], dtype=torch.float64)
    agent.variances[:, 1] = torch.tensor([[0.3, 4.0], [2.0, 0.1]], dtype=torch.float64)
    s, a = torch.tensor([0, 2]), torch.tensor([1, 0])
    r, s2 = torch.tensor([1.5, -0.5], dtype=torch.float64), torch.tensor([1, 1])
    term = torch.tensor([False, True])
    want_m, want_v = adfq_update(
        agent.means[[0, 1], s, a].clone(),
        agent.variances[[0, 1], s, a].clone(),
        agent.means[[0, 1], s2].clone(),
        agent.variances[[0, 1], s2].clone(),
        r,
        0.9,
        term,
        var_floor=1e-5,
    )
    agent.update(s, a, r, s2, term)
    torch.testing.assert_close(agent.means[[0, 1], s, a], want_m)
    torch.testing.assert_close(agent.variances[[0, 1], s, a], want_v)
    assert agent.variances.min() >= 1e-5 and float(agent.variances[0, 1, 0]) == 0.3


def test_q_learning_rate_schedule() -> None:
    agent = QLearningAgent(1, 2, 2, 0.9, n0=10.0, init_value=0.0)
    one = torch.ones(1, dtype=torch.float64)
    zero, yes = torch.zeros(1, dtype=torch.long), torch.ones(1, dtype=torch.bool)
    agent.update(zero, zero, one, zero, yes)
    assert float(agent.q[0, 0, 0]) == pytest.approx(0.5)  # alpha_1 = alpha0
    agent.update(zero, zero, one, zero, yes)
    alpha2 = 0.5 * 11 / 12
    assert float(agent.q[0, 0, 0]) == pytest.approx(0.5 + alpha2 * 0.5)


def test_double_q_updates_one_table_per_coin() -> None:
    agent = DoubleQAgent(2, 2, 2, 0.9, init_value=0.0)
    s = torch.zeros(2, dtype=torch.long)
    r = torch.ones(2, dtype=torch.float64)
    agent.update(s, s, r, s + 1, torch.zeros(2, dtype=torch.bool), torch.tensor([0.1, 0.9]))
    assert float(agent.q[0, 0, 0]) == 0.5 and float(agent.q_b[0, 0, 0]) == 0.0
    assert float(agent.q[1, 0, 0]) == 0.0 and float(agent.q_b[1, 0, 0]) == 0.5
    with pytest.raises(ValueError, match="u"):
        agent.update(s, s, r, s, torch.zeros(2, dtype=torch.bool))


def test_ktd_terminal_updates_are_an_exact_kalman_filter() -> None:
    # With terminal transitions g(theta) = theta[s, a] is linear, the unscented transform is
    # exact, and KTD-Q is the Kalman filter of a constant: mean = sum r / (n + P_n / P_0).
    agent = KTDQAgent(2, 4, 3, 0.9, init_var=10.0, obs_noise=1.0)
    gen = torch.Generator().manual_seed(0)
    rewards = torch.randn(40, 2, generator=gen, dtype=torch.float64) + 3.0
    idx = torch.tensor([2, 2])
    act = torch.tensor([1, 1])
    for r in rewards:
        agent.update(idx, act, r, idx, torch.ones(2, dtype=torch.bool))
    n = rewards.shape[0]
    torch.testing.assert_close(agent.q_means()[:, 2, 1], rewards.sum(0) / (n + 0.1))
    torch.testing.assert_close(
        agent.q_variances()[:, 2, 1], torch.full((2,), 1 / (0.1 + n), dtype=torch.float64)
    )
    assert float(agent.q_means()[:, 0].abs().max()) == 0.0  # uncorrelated entries stay put


def _naive_ktd_step(theta, cov, s, a, r, s2, terminal, gamma, n_a, obs_noise, kappa):
    """Textbook unscented KTD-Q step: full p x p Cholesky with z = (s, a), (s', .) first."""
    p = theta.shape[0]
    i = s * n_a + a
    nxt = [s2 * n_a + b for b in range(n_a)]
    z = [i] + [j for j in nxt if j != i]
    order = z + [k for k in range(p) if k not in z]
    inv = np.argsort(order)
    chol = np.linalg.cholesky(cov[np.ix_(order, order)])[inv]  # rows back to theta order
    c = np.sqrt(p + kappa)
    points = (
        [theta]
        + [theta + c * chol[:, j] for j in range(p)]
        + [theta - c * chol[:, j] for j in range(p)]
    )
    weights = np.array([kappa / (p + kappa)] + [1 / (2 * (p + kappa))] * (2 * p))
    g_eff = 0.0 if terminal else gamma
    g = np.array([x[i] - g_eff * max(x[j] for j in nxt) for x in points])
    r_hat = weights @ g
    dev = np.stack(points) - theta
    p_thr = (weights * (g - r_hat)) @ dev
    p_r = weights @ (g - r_hat) ** 2 + obs_noise
    gain = p_thr / p_r
    return theta + gain * (r - r_hat), cov - np.outer(gain, gain) * p_r


def test_ktd_matches_textbook_unscented_transform_including_self_loops() -> None:
    n_s, n_a, gamma = 3, 2, 0.9
    agent = KTDQAgent(1, n_s, n_a, gamma, init_var=5.0, obs_noise=0.5, kappa=1.0)
    theta = np.zeros(n_s * n_a)
    cov = 5.0 * np.eye(n_s * n_a)
    rng = np.random.default_rng(0)
    for step in range(40):
        s, a = int(rng.integers(n_s)), int(rng.integers(n_a))
        s2 = s if step % 3 == 0 else int(rng.integers(n_s))  # every third step a self-loop
        r, term = float(rng.normal()), bool(step % 7 == 6)
        theta, cov = _naive_ktd_step(theta, cov, s, a, r, s2, term, gamma, n_a, 0.5, 1.0)
        agent.update(
            torch.tensor([s]), torch.tensor([a]), torch.tensor([r], dtype=torch.float64),
            torch.tensor([s2]), torch.tensor([term]),
        )  # fmt: skip
    np.testing.assert_allclose(agent.theta[0].numpy(), theta, atol=1e-9)
    np.testing.assert_allclose(agent.cov[0].numpy(), cov, atol=1e-9)


@pytest.mark.parametrize(
    "algo",
    ["ADFQ-TS", "ADFQ-eps", "Q-learning-Boltzmann", "Double Q-eps", "KTD-Q-active", "KTD-Q-eps"],
)
def test_batch_of_seeds_equals_seeds_one_at_a_time(algo: str) -> None:
    model = loop_model(True)
    dom = make_domain("loop-stoch", "Loop", model, loop_model(False), 200)
    init = np.array([20.0, 40.0, 20.0])
    options = TabularSettings.full().agent_options(10_000, stochastic=True)
    batched = learn_online(make_agent(algo, 3, model, init=init, **options), dom, SEEDS, 200, 50, 2)
    for b, seed in enumerate(SEEDS):
        one = make_agent(algo, 1, model, init=init[b : b + 1], **options)
        single = learn_online(one, dom, [seed], 200, 50, 2)
        np.testing.assert_allclose(single["eval_return"][:, 0], batched["eval_return"][:, b])
        np.testing.assert_array_equal(single["optimal"][:, 0], batched["optimal"][:, b])


def test_batched_trajectory_learning_equals_single_seed() -> None:
    model = loop_model(True)
    dom = make_domain("loop-stoch", "Loop", model, loop_model(False), 300)
    traj = random_trajectory(model, SEEDS, 300)
    batched = learn_on_trajectory(
        ADFQAgent(3, 9, 2, 0.95), traj, SEEDS, 100, dom.q_star, dom.eval_mask
    )
    for b, seed in enumerate(SEEDS):
        one = random_trajectory(model, [seed], 300)
        np.testing.assert_array_equal(one["state"][:, 0], traj["state"][:, b])
        single = learn_on_trajectory(
            ADFQAgent(1, 9, 2, 0.95), one, [seed], 100, dom.q_star, dom.eval_mask
        )
        np.testing.assert_allclose(single["rmse"][:, 0], batched["rmse"][:, b], rtol=1e-12)


def test_seed_streams_do_not_depend_on_batch() -> None:
    both = SeedStreams([4, 9], 1, 3, chunk=5)
    alone = SeedStreams([9], 1, 3, chunk=7)
    for _ in range(12):
        np.testing.assert_array_equal(both.next()[1], alone.next()[0])


def test_exploration_rule_frequencies() -> None:
    n = 40_000
    gen = torch.Generator().manual_seed(1)
    u = torch.rand(n, 4, generator=gen, dtype=torch.float64)
    values = torch.tensor([[0.0, 1.0, 0.5]], dtype=torch.float64).expand(n, 3)
    eps = exploration.epsilon_greedy(values, u, 0.3)
    assert abs((eps == 1).double().mean().item() - (0.7 + 0.1)) < 0.01
    boltz = exploration.boltzmann(values, u, 0.5)
    probs = torch.softmax(values[0] / 0.5, 0)
    freq = torch.bincount(boltz, minlength=3).double() / n
    torch.testing.assert_close(freq, probs, atol=0.01, rtol=0)
    prop = exploration.proportional(torch.tensor([[1.0, 3.0, 0.0]]).expand(n, 3), u)
    freq = torch.bincount(prop, minlength=3).double() / n
    torch.testing.assert_close(
        freq, torch.tensor([0.25, 0.75, 0.0], dtype=torch.float64), atol=0.01, rtol=0
    )
    var = torch.tensor([[1.0, 1e-12, 1.0]], dtype=torch.float64).expand(n, 3)
    ts = exploration.thompson(values, var, u)
    # P(action 1 wins) = P(max of two N(0,1), N(0.5,1) < 1): both below 1.
    from scipy.stats import norm

    want = norm.cdf(1.0) * norm.cdf(0.5)
    assert abs((ts == 1).double().mean().item() - want) < 0.01
    ties = exploration.greedy(torch.zeros(n, 3, dtype=torch.float64), u)
    assert torch.bincount(ties, minlength=3).min() > n / 3 - 600


def test_bad_arguments_raise() -> None:
    with pytest.raises(ValueError, match="exploration"):
        ADFQAgent(1, 2, 2, 0.9, exploration="boltzmann")
    with pytest.raises(ValueError, match="gamma"):
        QLearningAgent(1, 2, 2, 1.0)
    with pytest.raises(ValueError, match="state"):
        QLearningAgent(2, 2, 2, 0.9).act(torch.zeros(3, dtype=torch.long), torch.rand(3, 3))
    with pytest.raises(ValueError, match="obs_noise"):
        KTDQAgent(1, 2, 2, 0.9, obs_noise=0.0)


def test_first_reward_rule() -> None:
    r = np.array([[0.0, 0.0, 0.0, 0.0], [0.0, 2.0, 0.0, 0.0], [1.0, 5.0, 3.0, 0.0]])
    term = np.array([[False, False, False, False], [False, False, True, False], [True] * 4])
    # Seed 0: r = 1 on the step that ends the episode; 1: first r = 2; 2: the episode ends
    # first; 3: nothing within T.
    np.testing.assert_allclose(first_reward_init(r, term, 0.9, episodic=True), [1.0, 2.0, 0, 0])
    continuing = first_reward_init(r, np.zeros_like(term), 0.9, episodic=False)
    np.testing.assert_allclose(continuing, [10.0, 20.0, 30.0, 0.0])
    with pytest.raises(ValueError, match="gamma"):
        first_reward_init(r, term, 1.0, episodic=True)


def test_initial_means_per_domain_and_terminal_states_at_zero() -> None:
    from envs.classic.maze import maze_model

    options = TabularSettings.quick().agent_options(10_000, stochastic=False)
    loop_init = initial_means(loop_model(False), SEEDS, None)
    assert np.isin(loop_init.round(9), [20.0, 40.0]).all()  # r in {1, 2}, r / (1 - 0.95)
    maze = maze_model(False)
    maze_init = initial_means(maze, SEEDS, None)
    assert set(maze_init.tolist()) <= {0.0, 1.0, 2.0, 3.0}  # episodic: r itself (flags)
    maze_init[:] = (1.0, 2.0, 3.0)
    for algo in ("ADFQ-TS", "Q-learning-eps", "Double Q-eps"):
        q = make_agent(algo, 3, maze, init=maze_init, **options).q_means()
        assert float(q[:, maze.terminal].abs().max()) == 0.0
        torch.testing.assert_close(q[:, maze.initial_state, 0], torch.tensor(maze_init))
    assert (initial_means(maze, SEEDS, 0.001) == 0.001).all()


def test_td_noise_decays_with_visits() -> None:
    agent = ADFQAgent(1, 2, 2, 0.9, noise_var=0.001, init_mean=0.0)
    s, a = torch.zeros(1, dtype=torch.long), torch.ones(1, dtype=torch.long)
    r, no = torch.ones(1, dtype=torch.float64), torch.zeros(1, dtype=torch.bool)
    for visit in (1, 2, 3):
        args = (agent.means[0, 0, 1:2].clone(), agent.variances[0, 0, 1:2].clone())
        nxt = (agent.means[0, 0][None].clone(), agent.variances[0, 0][None].clone())
        want = adfq_update(*args, *nxt, r, 0.9, no, 0.001 / (1 + visit), var_floor=1e-5)
        agent.update(s, a, r, s, no)
        torch.testing.assert_close(agent.means[0, 0, 1:2], want[0], rtol=1e-12, atol=0)
        torch.testing.assert_close(agent.variances[0, 0, 1:2], want[1], rtol=1e-12, atol=0)
    torch.testing.assert_close(
        agent.td_noise(torch.tensor([0.0, 9.0])), torch.tensor([0.001, 0.0001])
    )
    flat = ADFQAgent(1, 2, 2, 0.9, noise_var=0.001, noise_decay=False)
    torch.testing.assert_close(flat.td_noise(torch.tensor([9.0])), torch.tensor([0.001]))


def test_replay_averages_posteriors_of_the_current_pair() -> None:
    """Each update draws K stored transitions of the current (s, a) and averages K posteriors
    computed from the same prior; the memory keeps the last `replay_size` transitions."""
    k, size = 20, 3
    agent = ADFQAgent(2, 3, 2, 0.9, init_mean=0.0, replay_size=size, replay_batch=k)
    agent.means[:, 1] = torch.tensor([1.0, 3.0], dtype=torch.float64)
    agent.means[:, 2] = torch.tensor([-2.0, 0.5], dtype=torch.float64)
    agent.variances[:, 2] = 0.5
    s, a = torch.zeros(2, dtype=torch.long), torch.ones(2, dtype=torch.long)
    no = torch.zeros(2, dtype=torch.bool)
    gen = torch.Generator().manual_seed(0)
    history = [(0.0, 1, False), (5.0, 2, False), (-1.0, 1, True), (2.0, 2, False)]
    for step, (rew, nxt, term) in enumerate(history):
        u = torch.rand(2, k, generator=gen, dtype=torch.float64)
        prior = (agent.means[:, 0, 1].clone(), agent.variances[:, 0, 1].clone())
        # Ring buffer: slot j holds the latest transition whose index is j modulo `size`.
        seen = history[: step + 1]
        stored = [
            seen[j + size * ((len(seen) - 1 - j) // size)] for j in range(min(size, len(seen)))
        ]
        idx = (u * len(stored)).long()
        rewards = torch.tensor([[stored[i][0] for i in row] for row in idx.tolist()])
        nexts = torch.tensor([[stored[i][1] for i in row] for row in idx.tolist()])
        terms = torch.tensor([[stored[i][2] for i in row] for row in idx.tolist()])
        rows = torch.arange(2)[:, None].expand(2, k)
        want_m, want_v = adfq_update(
            prior[0].repeat_interleave(k),
            prior[1].repeat_interleave(k),
            agent.means[rows, nexts].reshape(-1, 2),
            agent.variances[rows, nexts].reshape(-1, 2),
            rewards.reshape(-1).double(),
            0.9,
            terms.reshape(-1),
            var_floor=1e-5,
        )
        agent.update(
            s, a, torch.full((2,), rew, dtype=torch.float64), torch.full((2,), nxt), no | term, u
        )
        torch.testing.assert_close(agent.means[:, 0, 1], want_m.view(2, k).mean(1))
        torch.testing.assert_close(agent.variances[:, 0, 1], want_v.view(2, k).mean(1))
    assert agent.update_noise_width == k
    with pytest.raises(ValueError, match="replay_batch"):
        agent.update(s, a, torch.zeros(2, dtype=torch.float64), s, no, torch.rand(2, 3))


def test_variance_floor_holds_on_stored_variances() -> None:
    agent = ADFQAgent(1, 2, 2, 0.9, var_floor=1e-5, init_mean=0.0)
    zero, r = torch.zeros(1, dtype=torch.long), torch.ones(1, dtype=torch.float64)
    for _ in range(200):
        agent.update(zero, zero, r, zero + 1, torch.ones(1, dtype=torch.bool))
    assert float(agent.variances[0, 0, 0]) == 1e-5


def test_thompson_is_uniform_when_means_tie() -> None:
    n = 20_000
    u = torch.rand(n, 3, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    means = torch.full((n, 2), 4.0, dtype=torch.float64)
    variances = torch.tensor([[1e-12, 100.0]], dtype=torch.float64).expand(n, 2)
    freq = torch.bincount(exploration.thompson(means, variances, u), minlength=2) / n
    torch.testing.assert_close(freq, torch.tensor([0.5, 0.5]), atol=0.015, rtol=0)
