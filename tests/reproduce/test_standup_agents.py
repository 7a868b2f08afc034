"""Chapter-3 learners: symmetric updates (Algorithm 6), the α of 3.5.2, Boltzmann, the prior."""

from __future__ import annotations

import math

import numpy as np
import pytest

from envs.standup.poses import STAND
from envs.standup.symmetric import build_spaces, mirror_u, pose_vector
from reproduce.standup_agents import (
    ADFQLearner,
    LearnerSettings,
    QLearner,
    boltzmann_probabilities,
    learning_rate,
    state_density,
)

SPACES = build_spaces()  # the 12 key poses: 4 of M_B are not symmetric


def _asymmetric() -> int:
    return int(np.flatnonzero(SPACES.twin >= 0)[0])


def test_spaces_mirror_the_asymmetric_poses_only():
    assert SPACES.n_s == 12 and SPACES.n_x == 4
    mirror = SPACES.mirror_actions()
    np.testing.assert_array_equal(mirror[mirror], np.arange(16))
    stand = [k.name for k in SPACES.poses].index(STAND.name)
    assert mirror[stand] == stand and SPACES.twin[stand] == -1
    i = _asymmetric()
    z = pose_vector(SPACES.poses[i])
    assert SPACES.assign(z) == (i, False)
    assert SPACES.assign(mirror_u(z)) == (i, True)
    np.testing.assert_allclose(SPACES.all_centroids[SPACES.mirror_state(i)], mirror_u(z))


def test_ls_update_from_a_mirrored_state_writes_the_canonical_pair_for_both():
    i = _asymmetric()
    z = pose_vector(SPACES.poses[i])
    learner = QLearner(SPACES, "ls", seed=0)
    mirror = SPACES.mirror_actions()
    before = learner.q.copy()
    action = int(mirror[i])  # in the mirrored state, the mirror of "go to pose i"
    up = pose_vector(STAND)
    row, col, alpha = learner.update(mirror_u(z), action, 1.0, up, terminal=True)
    assert (row, col) == (i, i)
    changed = np.argwhere(learner.q != before)
    np.testing.assert_array_equal(changed, [[i, i]])
    np.testing.assert_allclose(learner.q[i, i], before[i, i] + alpha * (1.0 - before[i, i]))
    full = learner.full_table()
    x = SPACES.mirror_state(i)
    assert full[x, action] == full[i, i] == learner.q[i, i]
    assert learner.visits[i, i] == 1 and learner.visits.sum() == 1
    # the same experience without symmetry lands in the mirrored row and column
    plain = QLearner(SPACES, "all", seed=0)
    assert plain.update(mirror_u(z), action, 1.0, up, terminal=True)[:2] == (x, action)
    # a step that leaves the state unchanged costs the author's -2
    assert learner.shaped(0.5, i, i) == -1.5 and learner.shaped(0.5, i, row + 1) == 0.5


def test_learning_rate_is_c_times_the_density_over_one_plus_visits():
    s = LearnerSettings()
    assert state_density(0.0, 0.2) == pytest.approx(1.0 / math.sqrt(2 * math.pi * 0.04))
    assert learning_rate(0.0, 0, s.c, s.sigma) == pytest.approx(0.5 / math.sqrt(0.08 * math.pi))
    assert learning_rate(0.0, 0, s.c, s.sigma) < 1.0
    d = 0.3
    want = 0.5 * math.exp(-(d**2) / 0.08) / math.sqrt(0.08 * math.pi) / 3.0
    assert learning_rate(d, 2, s.c, s.sigma) == pytest.approx(want)
    learner = QLearner(SPACES, "ls", seed=0)
    z = pose_vector(SPACES.poses[0])
    u = z + np.r_[d, np.zeros(z.size - 1)]
    alphas = [learner.update(u, 1, 0.0, z, terminal=True)[2] for _ in range(3)]
    assert alphas == pytest.approx([want * 3.0 / k for k in (1, 2, 3)])


def test_boltzmann_follows_exp_q_over_tau():
    q = np.array([0.0, 0.3, -1.0, 0.3])
    p = boltzmann_probabilities(q, 0.3)
    np.testing.assert_allclose(p, np.exp(q / 0.3) / np.exp(q / 0.3).sum())
    assert p[1] / p[0] == pytest.approx(math.e)
    with pytest.raises(ValueError, match="tau"):
        boltzmann_probabilities(q, 0.0)
    learner = QLearner(SPACES, "s", seed=3)
    z = pose_vector(SPACES.poses[0])
    learner.q[0] = 0.0
    learner.q[0, 5] = 0.6  # e^2 times as likely as each other action
    draws = np.bincount([learner.act(z) for _ in range(4000)], minlength=12)
    expected = np.exp(2.0) / (np.exp(2.0) + 11)
    assert draws[5] / 4000 == pytest.approx(expected, abs=0.03)


def test_prior_penalises_the_other_region_and_favours_the_manual_successor():
    learner = QLearner(SPACES, "ls", settings=LearnerSettings(prior_penalty=-1.0), seed=0)
    names = [k.name for k in SPACES.poses]
    f1, b1 = names.index("F1_arms_out"), names.index("B1_right_arm_out")
    assert learner.q[f1, b1] == -1.0 and learner.q[b1, f1] == -1.0
    assert learner.q[f1, names.index("F2_arms_twist")] == 1.0
    stand = names.index(STAND.name)
    assert learner.q[f1, stand] == 0.0 and learner.q[b1, stand] == 0.0
    with pytest.raises(ValueError, match="not among"):
        QLearner(SPACES, "s").update(pose_vector(SPACES.poses[0]), 13, 0.0, np.zeros(22), False)


def test_adfq_learner_updates_the_canonical_belief():
    i = _asymmetric()
    z = pose_vector(SPACES.poses[i])
    learner = ADFQLearner(SPACES, "ls", seed=0)
    var0 = learner.var.copy()
    up = pose_vector(STAND)
    row, col, _ = learner.update(mirror_u(z), int(SPACES.mirror_actions()[i]), 2.0, up, True)
    assert (row, col) == (i, i)
    assert learner.var[i, i] < var0[i, i]
    assert 0.0 < learner.q[i, i] <= 2.0
    assert np.count_nonzero(learner.var != var0) == 1
