"""n-step transitions: a brute-force reference over whole episodes, episode ends, n = 1."""

from __future__ import annotations

import numpy as np
import pytest

from adfq.nstep import NStepWindow


def _episodes(rng: np.random.Generator, num_envs: int, steps: int):
    """Lockstep one-step data of `num_envs` envs: per step (obs [E, 1], actions, rewards,
    next obs, terms, truncs); obs are unique step ids so transitions can be matched."""
    data, counter = [], 0
    obs = np.arange(num_envs, dtype=np.float64)[:, None]
    for _ in range(steps):
        counter += num_envs
        nxt = (counter + np.arange(num_envs, dtype=np.float64))[:, None]
        end = rng.random(num_envs)
        terms, truncs = (end < 0.08).tolist(), ((end >= 0.08) & (end < 0.15)).tolist()
        data.append((obs, rng.integers(0, 5, num_envs).tolist(), rng.normal(size=num_envs).tolist(),
                     nxt, terms, truncs))  # fmt: skip
        obs = nxt + 0.5  # a reset (or the next step) gives a new observation
    return data


def _reference(data, n: int, gamma: float, num_envs: int) -> set[tuple]:
    """Every n-step transition, written out per env from the whole one-step stream."""
    out = set()
    for i in range(num_envs):
        rows = [(s[0][i, 0], s[1][i], s[2][i], s[3][i, 0], s[4][i], s[5][i]) for s in data]
        for t, (obs, action, *_rest) in enumerate(rows):
            total, k = 0.0, 0
            while True:
                _, _, reward, nxt, term, trunc = rows[t + k]
                total += gamma**k * reward
                k += 1
                if term:
                    out.add((obs, action, round(total, 9), nxt, True, False))
                    break
                if k == n:
                    out.add((obs, action, round(total, 9), nxt, False, trunc))
                    break
                if trunc or t + k == len(rows):
                    break  # shorter than n at a time limit (or the stream's end): dropped
    return out


@pytest.mark.parametrize("n", [1, 2, 3, 5])
def test_windows_give_every_n_step_transition_of_the_stream(n):
    rng = np.random.default_rng(n)
    num_envs, gamma = 3, 0.9
    data = _episodes(rng, num_envs, 300)
    window = NStepWindow(n, gamma, num_envs)
    got = []
    for version, step in enumerate(data):
        obs, act, rew, nxt, term, trunc, ver = window.push(*step, version)
        assert len(ver) == len(act) == len(rew) == obs.shape[0] == nxt.shape[0]
        got += [(o, a, round(r, 9), x, te, tr) for o, a, r, x, te, tr in
                zip(obs[:, 0], act, rew, nxt[:, 0], term, trunc, strict=True)]  # fmt: skip
    want = _reference(data, n, gamma, num_envs)
    assert len(got) == len(set(got))
    # The last n - 1 steps of the stream are still open in the windows, not yet emitted.
    assert set(got) <= want and len(want - set(got)) <= num_envs * (n - 1)
    truncations = sum(sum(s[5]) for s in data)
    assert window.dropped <= truncations * (n - 1)
    if n > 1:
        assert window.dropped > 0


def test_one_step_windows_pass_every_transition_through():
    data = _episodes(np.random.default_rng(0), 2, 50)
    window = NStepWindow(1, 0.99, 2)
    for step in data:
        obs, act, rew, nxt, term, trunc, ver = window.push(*step, 4)
        np.testing.assert_array_equal(obs, step[0])
        np.testing.assert_array_equal(nxt, step[3])
        assert (act, rew, term, trunc, ver) == (step[1], step[2], step[4], step[5], [4, 4])
    assert window.dropped == 0


def test_a_termination_closes_the_window_and_a_truncation_drops_the_short_tail():
    window = NStepWindow(3, 0.5, 1)
    o = lambda t: np.array([[float(t)]])  # noqa: E731
    assert window.push(o(0), [0], [1.0], o(1), [False], [False], 7)[1] == []
    assert window.push(o(1), [1], [2.0], o(2), [False], [False], 8)[1] == []
    obs, act, rew, nxt, term, trunc, ver = window.push(o(2), [2], [4.0], o(3), [True], [False], 9)
    assert act == [0, 1, 2] and ver == [7, 8, 9] and term == [True] * 3
    assert rew == [1 + 0.5 * 2 + 0.25 * 4, 2 + 0.5 * 4, 4.0]
    assert nxt[:, 0].tolist() == [3.0] * 3 and window.dropped == 0
    for t in range(4, 7):
        out = window.push(o(t), [t], [1.0], o(t + 1), [False], [t == 6], t)
    assert out[1] == [4] and out[5] == [True] and out[3][0, 0] == 7.0
    assert window.dropped == 2


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="n_step"):
        NStepWindow(0, 0.9, 1)
    with pytest.raises(ValueError, match="gamma"):
        NStepWindow(2, 0.0, 1)
