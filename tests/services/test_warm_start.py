"""The DQfD-style warm start on the real ATTN env and teacher: it pulls the network toward the
teacher's actions, is reproducible, and keeps the margin in later updates when asked."""

from __future__ import annotations

import threading

import torch

from adfq.config import load_config
from envs import env_spaces
from services.learner.core import LearnerCore
from services.learner.service import LearnerService
from services.learner.warm_start import margin_loss, teacher_episodes, warm_start
from services.plumbing.runtime import Endpoints, ServiceShell
from services.plumbing.transport import local_endpoint


def _learner(*extra: str) -> LearnerCore:
    cfg = load_config(
        None,
        [
            "warm_start.teacher=guided",
            "warm_start.episodes=2",
            "warm_start.updates=60",
            "learner.batch_size=16",
            *extra,
        ],
        base="attn",
    )
    return LearnerCore(cfg, *env_spaces(cfg.env.id, cfg.env.kwargs))


def test_pretraining_pulls_the_values_toward_the_teachers_actions_reproducibly():
    learner = _learner()
    demos = teacher_episodes(learner.cfg)
    assert len(demos) == 200 and (demos["weights_version"] == -1).all()
    with torch.no_grad():
        before = margin_loss(learner, demos["observation"], demos["action"]).item()
    returned = warm_start(learner)
    assert torch.equal(returned["action"], demos["action"])
    with torch.no_grad():
        after = margin_loss(learner, demos["observation"], demos["action"]).item()
    assert after < 0.75 * before
    assert learner.step == 0 and learner.auxiliary_loss is None
    again = _learner()
    warm_start(again)
    for key, value in learner.state_dict().items():
        assert torch.equal(value, again.state_dict()[key]), key


def test_keep_weight_adds_the_margin_to_every_later_update_even_when_resumed():
    learner = _learner("warm_start.keep_weight=2.0")
    untouched = {k: v.clone() for k, v in learner.state_dict().items()}
    demos = warm_start(learner, fresh=False)
    for key, value in learner.state_dict().items():
        assert torch.equal(value, untouched[key]), key  # resumed: no pretraining
    batch = demos[:16].clone()
    metrics, _ = learner.update(batch)
    assert metrics["loss_auxiliary"] > 0
    assert warm_start(_learner("warm_start.teacher=none")) is None


def test_a_stop_during_the_warm_start_leaves_no_checkpoint_to_resume_from(tmp_path):
    cfg = load_config(
        None,
        ["warm_start.teacher=guided", "warm_start.episodes=2", "warm_start.updates=1000000"],
        base="attn",
    )
    shell = ServiceShell("learner", "0", cfg, tmp_path, Endpoints(listen=[local_endpoint()]))
    timer = threading.Timer(3.0, shell.stop.set)
    timer.start()
    try:
        service = LearnerService(shell)  # returns once the stop cuts the pretraining short
        service.run()
    finally:
        timer.cancel()
        shell.stop.set()
        shell.close()
    assert service.core.step == 0
    assert not shell.folder.checkpoint.exists()
