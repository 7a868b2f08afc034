"""The stand-up evaluation protocol: fixed fallen poses, registered for both stand-up envs."""

from __future__ import annotations

import pytest

from adfq.config import load_config
from envs.protocols import EvalContext, lookup, run_protocol
from envs.standup.evaluation import EVAL_STARTS, ManualMotion
from envs.standup.poses import M_B, M_F, REPRESENTATIVE_POSES


class _Manual:
    """The manual motion as an evaluator agent (act(obs)); reset(env) restarts its plan."""

    def __init__(self) -> None:
        self.motion = ManualMotion(REPRESENTATIVE_POSES)
        self.step = 0

    def reset(self, env) -> None:
        self.step = 0

    def act(self, obs) -> int:
        self.step += 1
        return self.motion(obs, self.step - 1)


def test_fifteen_fixed_poses_alternate_sides():
    assert len(EVAL_STARTS) == 15 and len({s for s, _ in EVAL_STARTS}) == 15
    assert [side for _, side in EVAL_STARTS[:3]] == ["prone", "supine", "prone"]


def test_registered_protocol_scores_the_manual_motion():
    """The manual motions stand the registered env up from every evaluation pose (its default
    120 Hz timing, which the preset keeps), in M_F's 8 or M_B's 12 transitions."""
    cfg = load_config(None, [f"evaluator.episodes={len(EVAL_STARTS)}"], base="standup")
    assert cfg.env.kwargs == {}
    protocol = lookup("adfq/StandupPose-v0")
    assert protocol.name == "standup" and lookup("adfq/Standup-v0") is protocol
    made = []

    def make_policy(eps, seed):
        made.append(_Manual())
        return made[-1]

    result = run_protocol(protocol, EvalContext(cfg, make_policy))
    assert result["headline"] == "success_rate" and result["episodes"] == len(EVAL_STARTS)
    assert result["success_rate"] == 1.0 and result["successes"] == len(EVAL_STARTS)
    prone = sum(side == "prone" for _, side in EVAL_STARTS)
    supine = len(EVAL_STARTS) - prone
    assert result["mean_transitions"] == (prone * len(M_F) + supine * len(M_B)) / len(EVAL_STARTS)
    speed = (prone / len(M_F) + supine / len(M_B)) / len(EVAL_STARTS)
    assert result["speed"] == pytest.approx(speed)
