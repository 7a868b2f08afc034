"""Service cores without transport: replay (sampler statistics, rate limiter, sequence
accounting, snapshots), actor (seeding, messages, weights), learner (checkpoint/resume),
evaluator (fixed seeds)."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from adfq.batches import transition_rows
from adfq.config import ReplayConfig, load_config
from services.actor.core import ActorCore
from services.evaluator.core import EvaluatorCore
from services.learner.core import LearnerCore, TrainingDiverged
from services.plumbing import wire
from services.replay.core import ReplayCore


def _transitions(n: int, start: int = 0, obs_dim: int = 4) -> TensorDict:
    ids = torch.arange(start, start + n)
    return transition_rows(
        observation=ids.float().unsqueeze(1).expand(n, obs_dim).clone(),
        action=ids % 2,
        reward=torch.ones(n),
        next_observation=ids.float().unsqueeze(1).expand(n, obs_dim) + 0.5,
        terminated=torch.zeros(n, dtype=torch.bool),
        truncated=torch.zeros(n, dtype=torch.bool),
        weights_version=torch.zeros(n, dtype=torch.int64),
    )


# ---- replay ----------------------------------------------------------------------------------


def test_replay_allocation_prints_nothing():
    """TorchRL's coloured INFO line per storage stays out of consoles and logs (a fresh
    interpreter: pytest's own capture would hide what TorchRL's handler writes)."""
    code = (
        "import torch\n"
        "from adfq.config import ReplayConfig\n"
        "from services.replay.core import ReplayCore\n"
        "from tests.services.test_cores import _transitions\n"
        "ReplayCore(ReplayConfig(capacity=64), seed=0).add(_transitions(8))\n"
        "print('done')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout == "done\n" and "\x1b[" not in out.stderr, out.stdout + out.stderr


def test_uniform_sampler_is_uniform_and_seeded():
    replay = ReplayCore(ReplayConfig(capacity=8, min_size=1), seed=0)
    replay.add(_transitions(8))
    _, idx = replay.sample(16_000)
    counts = torch.bincount(idx, minlength=8).float()
    expected = 16_000 / 8
    chi2 = float(((counts - expected) ** 2 / expected).sum())
    assert chi2 < 24.3  # chi-square, 7 dof, p = 0.001
    a = ReplayCore(ReplayConfig(capacity=8, min_size=1), seed=3)
    b = ReplayCore(ReplayConfig(capacity=8, min_size=1), seed=3)
    for r in (a, b):
        r.add(_transitions(8))
    assert torch.equal(a.sample(50)[1], b.sample(50)[1])


def test_prioritized_sampler_follows_priorities_and_weights():
    cfg = ReplayConfig(capacity=4, min_size=1, prioritized=True, alpha=1.0, beta=1.0)
    replay = ReplayCore(cfg, seed=0)
    replay.add(_transitions(4))
    replay.update_priorities(torch.arange(4), torch.tensor([1.0, 2.0, 3.0, 4.0]))
    batch, idx = replay.sample(20_000)
    freq = torch.bincount(idx, minlength=4).float() / 20_000
    assert torch.allclose(freq, torch.tensor([0.1, 0.2, 0.3, 0.4]), atol=0.015)
    # beta = 1: w_i proportional to 1 / P(i), normalised by the largest weight.
    w = batch["priority_weight"]
    for i, p in enumerate([0.1, 0.2, 0.3, 0.4]):
        assert torch.allclose(w[idx == i], torch.tensor(0.1 / p), atol=1e-4)
    assert batch["observation"].shape == (20_000, 4)
    assert torch.equal(batch["index"], idx) and batch["next", "reward"].shape == (20_000, 1)
    with pytest.raises(ValueError, match="lie in"):
        replay.update_priorities(torch.tensor([4]), torch.tensor([1.0]))


def test_rate_limiter_keeps_samples_per_insert_in_window():
    cfg = ReplayConfig(capacity=1000, min_size=10, samples_per_insert=4.0, error_window=8.0)
    replay = ReplayCore(cfg)
    assert not replay.can_sample()
    replay.add(_transitions(10))
    # diff = 10 * 4 - sampled must stay in [40 - 8, 40 + 8].
    assert replay.can_sample(8) and not replay.can_sample(9)
    assert replay.can_insert(2) and not replay.can_insert(3)
    replay.sample(8)
    assert not replay.can_sample(1)
    replay.add(_transitions(1, 10))
    assert replay.can_sample(4) and not replay.can_sample(5)
    with pytest.raises(ValueError, match="error_window"):
        ReplayCore(ReplayConfig(samples_per_insert=32.0, error_window=10.0))
    unlimited = ReplayCore(ReplayConfig(min_size=5))
    unlimited.add(_transitions(5))
    assert unlimited.can_sample(10**6) and unlimited.can_insert(10**6)


def test_sequence_gaps_duplicates_restarts():
    replay = ReplayCore(ReplayConfig(capacity=100, min_size=1))
    assert replay.add(_transitions(2), "a", 1, 0)
    assert replay.add(_transitions(2), "a", 1, 1)
    assert replay.add(_transitions(2), "a", 1, 4)  # lost 2 and 3
    assert not replay.add(_transitions(2), "a", 1, 4)  # duplicate: dropped
    assert replay.add(_transitions(2), "a", 2, 0)  # restarted actor
    assert replay.add(_transitions(2), "a", 2, 2)  # 1 is missing for now
    assert replay.add(_transitions(2), "a", 2, 1)  # ... until it arrives late (a resend)
    assert not replay.add(_transitions(2), "a", 2, 1)  # and only once
    assert replay.add(_transitions(2), "b", 9, 7)  # first contact at 7: 0..6 were lost
    stats = replay.stats()
    assert (stats["gaps"], stats["duplicates"], stats["restarts"]) == (2 + 7, 2, 1)
    assert stats["size"] == len(replay) == 14
    assert stats["actors"]["a"]["transitions"] == 12


def test_replay_stores_and_samples_the_actors_tensordicts():
    """The actor's batch goes in as it is and comes out in the same layout (no conversion)."""
    actor = ActorCore(_cfg(), 0, incarnation=0)
    batch = next(m for m in (actor.step() for _ in range(10)) if m is not None)
    replay = ReplayCore(ReplayConfig(capacity=10, min_size=1), seed=0)
    assert replay.add(batch.data, batch.actor_id, batch.incarnation, batch.seq)
    assert replay.obs_spec == ((4,), torch.float32)
    sampled, index = replay.sample(10)
    flat = sampled.flatten_keys(".")
    assert set(flat.keys()) == set(wire.SAMPLE_COLUMNS)
    for key in wire.TRANSITION_COLUMNS:
        assert torch.equal(flat[key], batch.data.flatten_keys(".")[key][index]), key


@pytest.mark.parametrize("prioritized", [False, True])
def test_snapshot_restore_same_contents_and_no_duplication(tmp_path, prioritized):
    cfg = ReplayConfig(capacity=6, min_size=1, prioritized=prioritized)
    replay = ReplayCore(cfg, seed=1)
    replay.add(_transitions(4), "a", 0, 0)
    replay.add(_transitions(4, 4), "a", 0, 2)  # wraps the ring buffer; one gap
    replay.update_priorities(torch.tensor([0, 3]), torch.tensor([5.0, 0.5]))
    path = replay.snapshot(tmp_path / "replay.safetensors")
    restored = ReplayCore(cfg, seed=1)
    restored.restore(path)
    restored.restore(path)
    assert len(restored) == len(replay) == 6
    for key in ("observation", "action", "next.observation", "next.terminated"):
        a = restored.snapshot_state().data[key]
        b = replay.snapshot_state().data[key]
        assert torch.equal(a, b), key
    assert restored.stats()["gaps"] == 1
    assert restored.stats()["inserted"] == 8
    if prioritized:
        assert torch.allclose(
            restored.snapshot_state().priorities, replay.snapshot_state().priorities
        )
    # The writer cursor survives: the next insert overwrites the same slot in both.
    replay.add(_transitions(1, 100))
    restored.add(_transitions(1, 100))
    assert torch.equal(
        restored.snapshot_state().data["observation"], replay.snapshot_state().data["observation"]
    )
    with pytest.raises(ValueError, match="capacity"):
        ReplayCore(ReplayConfig(capacity=7, prioritized=prioritized)).restore(path)
    assert not list(tmp_path.glob(".*tmp*"))


# ---- actor --------------------------------------------------------------------------------


def _cfg(*extra: str):
    return load_config(
        None,
        [
            "env.id=adfq/CartPole-v0",
            "env.num_envs=2",
            "actor.transitions_per_message=10",
            "learner.total_steps=2000",
            "learner.learning_starts=100",
            "evaluator.episodes=2",
            *extra,
        ],
    )


def _filled_replay(cfg, actor: ActorCore, steps: int) -> ReplayCore:
    """A replay holding ``steps`` env steps of ``actor`` (its untrained policy)."""
    replay = ReplayCore(cfg.replay, seed=0)
    for _ in range(steps):
        replay.add(actor.step_envs())
    return replay


def test_actor_seeding_messages_and_weights():
    cfg = _cfg()
    a, b, other = (
        ActorCore(cfg, 0, incarnation=1),
        ActorCore(cfg, 0, incarnation=1),
        ActorCore(cfg, 1),
    )
    msgs = [m for m in (a.step() for _ in range(12)) if m is not None]
    assert [m.seq for m in msgs] == [0, 1]
    assert all(len(m) == 10 for m in msgs)
    same = [m for m in (b.step() for _ in range(12)) if m is not None]
    assert torch.equal(msgs[0].data["observation"], same[0].data["observation"])
    assert torch.equal(msgs[1].data["action"], same[1].data["action"])
    assert not torch.equal(other.step_envs()["observation"], same[0].data["observation"][:2])
    assert (msgs[0].data["weights_version"] == -1).all()
    learner = LearnerCore(cfg, a.observation_space, a.num_actions)
    assert a.set_weights(learner.state_dict(), 3)
    assert not a.set_weights(learner.state_dict(), 3)
    assert (a.step_envs()["weights_version"] == 3).all()
    assert a.stats()["env_steps"] == 26


def test_actor_act_take_joins_the_same_transitions_step_envs_makes():
    """Steps kept by `act` and joined by `take` are, in step order, what `step_envs` returns
    one step at a time on a twin actor (the inline trainer inserts them together)."""
    cfg = _cfg("env.num_envs=2")
    a, b = ActorCore(cfg, 0, incarnation=0), ActorCore(cfg, 0, incarnation=0)
    singles = []
    for step in range(4):
        if step == 3:
            a.version = b.version = 5
        a.act()
        singles.append(b.step_envs())
    joined = a.take()
    assert a.take() is None and joined is not None and joined.batch_size == (8,)
    for key, value in torch.cat(singles).flatten_keys(".").items():
        assert torch.equal(joined.flatten_keys(".")[key], value), key
    assert joined["weights_version"].tolist() == [-1] * 6 + [5] * 2


def test_actor_transitions_keep_true_next_obs_at_episode_end():
    cfg = _cfg("env.num_envs=1")
    actor = ActorCore(cfg, 0)
    for _ in range(500):
        t = actor.step_envs()
        if t["next", "done"].any():
            break
    episodes = actor.pop_episodes()
    assert episodes and episodes[0]["return"] == episodes[0]["length"]
    # The stored next observation is the terminal one, not the reset observation.
    assert float(t["next", "observation"][0].abs().max()) > 0.05
    assert float(np.abs(actor._obs[0]).max()) <= 0.05


# ---- learner -------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["adfq", "dqn"])
def test_learner_checkpoint_resume_continues_exactly(tmp_path, kind):
    cfg = _cfg(f"algo.kind={kind}", "learner.publish_every=2", "learner.target_update_every=3")
    actor = ActorCore(cfg, 0, incarnation=0)
    learner = LearnerCore(cfg, actor.observation_space, actor.num_actions)
    actor.set_weights(learner.state_dict(), learner.version)
    replay = _filled_replay(cfg, actor, 60)
    batches = [replay.sample(16)[0] for _ in range(10)]
    for batch in batches[:5]:
        learner.update(batch)
    path = learner.checkpoint(tmp_path / "learner.safetensors")
    resumed = LearnerCore(
        cfg.model_copy(update={"seed": 99}), actor.observation_space, actor.num_actions
    )
    resumed.restore(path)
    assert (resumed.step, resumed.version) == (5, 2)
    for batch in batches[5:]:
        m1, p1 = learner.update(batch)
        m2, p2 = resumed.update(batch)
        assert m1 == m2
        assert torch.equal(p1, p2)
    for key, value in learner.state_dict().items():
        assert torch.equal(value, resumed.state_dict()[key]), key
    # The last update started from version 4 (9 updates, publish_every 2); data is version 0.
    assert (m1["policy_lag_mean"], learner.version) == (4.0, 5)
    wrong = _cfg("algo.kind=double_dqn")
    with pytest.raises(ValueError, match="checkpoint of"):
        LearnerCore(wrong, actor.observation_space, actor.num_actions).restore(path)


def test_a_falling_learning_rate_is_applied_per_update_and_resumes_with_the_count(tmp_path):
    """``learner.lr_end``: the Adam step each update uses falls linearly from lr to lr_end over
    ``lr_decay_updates`` updates, then stays; a restored learner continues it exactly, and the
    weights move less than under the constant step from the same start."""
    falling = ["learner.lr=1e-2", "learner.lr_end=1e-3", "learner.lr_decay_updates=4"]
    cfg, constant_cfg = _cfg(*falling), _cfg("learner.lr=1e-2")
    actor = ActorCore(cfg, 0, incarnation=0)
    learner = LearnerCore(cfg, actor.observation_space, actor.num_actions)
    constant = LearnerCore(constant_cfg, actor.observation_space, actor.num_actions)
    replay = _filled_replay(cfg, actor, 60)
    batches = [replay.sample(16)[0] for _ in range(8)]
    used = []
    for batch in batches[:3]:
        used.append(learner.learning_rate())
        learner.update(batch)
        assert learner.optimizer.param_groups[0]["lr"] == used[-1]
        constant.update(batch)
    assert used == pytest.approx([1e-2, 1e-2 - 2.25e-3, 1e-2 - 4.5e-3])
    assert constant.learning_rate() == 1e-2
    path = learner.checkpoint(tmp_path / "learner.safetensors")
    resumed = LearnerCore(cfg, actor.observation_space, actor.num_actions)
    resumed.restore(path)
    assert resumed.learning_rate() == learner.learning_rate() == pytest.approx(1e-2 - 6.75e-3)
    for batch in batches[3:]:
        assert learner.update(batch)[0] == resumed.update(batch)[0]
    assert learner.learning_rate() == resumed.learning_rate() == pytest.approx(1e-3)
    for key, value in learner.state_dict().items():
        assert torch.equal(value, resumed.state_dict()[key]), key
    start = LearnerCore(cfg, actor.observation_space, actor.num_actions).state_dict()
    for batch in batches[3:]:
        constant.update(batch)
    moved = {
        name: sum(float((net[k] - start[k]).abs().sum()) for k in start)
        for name, net in (("falling", learner.state_dict()), ("constant", constant.state_dict()))
    }
    assert moved["falling"] < moved["constant"]


@pytest.mark.parametrize("kind", ["adfq", "dqn"])
def test_a_non_finite_loss_names_the_update_and_the_keys_and_is_not_applied(kind):
    cfg = _cfg(f"algo.kind={kind}")
    actor = ActorCore(cfg, 0, incarnation=0)
    learner = LearnerCore(cfg, actor.observation_space, actor.num_actions)
    replay = _filled_replay(cfg, actor, 40)
    learner.update(replay.sample(16)[0])
    batch = replay.sample(16)[0]
    batch["next", "reward"][0] = float("nan")
    before = {k: v.clone() for k, v in learner.state_dict().items()}
    with pytest.raises(TrainingDiverged, match=r"learner update 1 .*learner\.lr") as err:
        learner.update(batch)
    assert isinstance(err.value, FloatingPointError) and err.value.step == 1
    assert ("algo.noise_var" in str(err.value)) == (kind == "adfq")
    assert learner.step == 1
    for key, value in learner.state_dict().items():
        assert torch.equal(value, before[key]), key


def test_an_auxiliary_loss_joins_the_update_and_is_reported():
    cfg = _cfg()
    actor = ActorCore(cfg, 0, incarnation=0)
    plain = LearnerCore(cfg, actor.observation_space, actor.num_actions)
    extra = LearnerCore(cfg, actor.observation_space, actor.num_actions)
    replay = _filled_replay(cfg, actor, 40)
    batch = replay.sample(16)[0]
    probe = torch.zeros(1, *actor.observation_space.shape)
    extra.auxiliary_loss = lambda: (extra.net(probe)[0] - 1.0).pow(2).sum()
    m_plain, p_plain = plain.update(batch.clone())
    m_extra, p_extra = extra.update(batch.clone())
    assert "loss_auxiliary" not in m_plain and m_extra["loss_auxiliary"] > 0
    assert m_plain["loss"] == m_extra["loss"] and torch.equal(p_plain, p_extra)
    moved = [
        not torch.equal(a, b)
        for a, b in zip(plain.state_dict().values(), extra.state_dict().values(), strict=True)
    ]
    assert any(moved)


# ---- evaluator -------------------------------------------------------------------------------


def test_evaluator_is_repeatable_and_reports_overestimation_inputs():
    cfg = _cfg("evaluator.eps=0.05")
    evaluator = EvaluatorCore(cfg)
    learner = LearnerCore(cfg, evaluator.env.observation_space, evaluator.num_actions)
    r1 = evaluator.evaluate(learner.state_dict(), learner.version, step=0)
    r2 = evaluator.evaluate(learner.state_dict(), learner.version, step=0)
    assert r1 == r2
    assert (r1["protocol"], r1["episodes"], r1["eps"]) == ("cartpole", 2, 0.05)
    assert r1["q_mean"] == pytest.approx(cfg.algo.mu0)
    # Rewards are +1 per step, so every discounted return-to-go lies in [1, 1/(1-gamma)].
    assert 1.0 <= r1["discounted_return_mean"] <= 1 / (1 - cfg.algo.gamma)
    assert math.isclose(r1["return_mean"], r1["length_mean"])
    assert "insight_J_bar" not in r1  # the chapter-7 protocol is for tracking envs only


def test_evaluator_runs_the_chapter7_protocol_on_tracking_envs():
    """ATTN: in-sight J-bar, navigation/discovery rates and collisions, same at every call."""
    cfg = load_config(None, ["evaluator.episodes=1", "evaluator.protocol_episodes=1"], base="attn")
    evaluator = EvaluatorCore(cfg)
    assert evaluator.protocol.name == "tracking"
    learner = LearnerCore(cfg, evaluator.env.observation_space, evaluator.num_actions)
    r1 = evaluator.evaluate(learner.state_dict(), learner.version, step=0)
    assert -1e-9 <= r1["insight_J_bar"] <= 1.0
    for prefix in ("navigation", "navigation_unseen", "discovery", "discovery_unseen"):
        assert r1[f"{prefix}_discovery"] in (0.0, 1.0)
        assert r1[f"{prefix}_collisions"] >= 0.0
        assert r1[f"{prefix}_J_bar_sd"] == 0.0  # one episode per set
    assert r1["headline"] == "protocol_J_bar"
    assert evaluator.evaluate(learner.state_dict(), learner.version, step=0) == r1
    off = load_config(None, ["evaluator.episodes=1", "evaluator.protocol_episodes=0"], base="attn")
    result = EvaluatorCore(off).evaluate(learner.state_dict(), learner.version)
    assert "insight_J_bar" not in result and result["headline"] == "return_mean"


def test_acks_stop_short_of_a_missing_message_until_it_arrives():
    """Replay may only promise what it has: after seq 1 without seq 0, nothing; once 0 comes
    (resent), everything through 2."""
    replay = ReplayCore(ReplayConfig(capacity=100, min_size=1))
    assert replay.add(_transitions(2), "a", 9, 1)
    assert replay.acked_through("a", 9, 1) == -1
    assert replay.add(_transitions(2), "a", 9, 2)
    assert replay.acked_through("a", 9, 2) == -1
    assert replay.add(_transitions(2), "a", 9, 0)
    assert replay.acked_through("a", 9, 0) == 2
    assert replay.acked_through("a", "old", 5) == 5  # another incarnation: its own seq


def test_n_step_actor_folds_the_one_step_stream_of_its_twin():
    """An actor with `algo.n_step=3` acts exactly as its one-step twin (same seeds, weights):
    each of its transitions is the twin's three, rewards summed with gamma^k, next obs three
    steps on; at a termination the window closes with partial sums, at a time limit its
    short tail is dropped."""
    cfg1 = _cfg("env.num_envs=1", "env.kwargs.max_episode_steps=30")
    cfg3 = _cfg("env.num_envs=1", "env.kwargs.max_episode_steps=30", "algo.n_step=3")
    one, three = ActorCore(cfg1, 0, incarnation=0), ActorCore(cfg3, 0, incarnation=0)
    for _ in range(400):
        one.act()
        three.act()
    a, b = one.take(), three.take()
    gamma = cfg1.algo.gamma
    rows = {float(x): k for k, x in enumerate(a["observation"][:, 0])}
    assert len(rows) == a.batch_size[0]  # CartPole's observations identify the steps
    ends = {"terminated": 0, "truncated": 0}
    for j in range(b.batch_size[0]):
        k = rows[float(b["observation"][j, 0])]
        assert b["action"][j] == a["action"][k]
        total, m = 0.0, 0
        while True:
            total += gamma**m * float(a["next", "reward"][k + m])
            if a["next", "terminated"][k + m] or m == 2:
                break
            m += 1
        assert float(b["next", "reward"][j]) == pytest.approx(total, rel=1e-6)
        assert torch.equal(b["next", "observation"][j], a["next", "observation"][k + m])
        assert bool(b["next", "terminated"][j]) == bool(a["next", "terminated"][k + m])
        ends["terminated"] += bool(b["next", "terminated"][j])
        ends["truncated"] += bool(b["next", "truncated"][j])
    assert ends["terminated"] > 0 and ends["truncated"] > 0
    assert a.batch_size[0] - b.batch_size[0] == three._window.dropped + 2  # 2 still open
    assert three._window.dropped == 2 * ends["truncated"]


def test_n_step_bootstraps_with_gamma_to_the_n():
    from adfq.losses import build_loss
    from adfq.nets import build_network

    for kind in ("adfq", "dqn"):
        cfg = _cfg(f"algo.kind={kind}", "algo.n_step=4", "algo.policy=egreedy")
        import gymnasium as gym

        loss = build_loss(cfg, build_network(cfg, gym.spaces.Box(-1, 1, (4,)), 2), 2)
        gamma = loss.gamma if kind == "adfq" else loss.value_estimator.gamma
        assert float(gamma) == pytest.approx(cfg.algo.gamma**4)
