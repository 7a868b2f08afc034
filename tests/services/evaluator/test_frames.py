"""The evaluator's picture of an episode for the stand-up family (tracking's is tested with the
dashboard server): the robot's final pose, rendered headless by pybullet."""

from __future__ import annotations

import io

import numpy as np
from PIL import Image

from adfq.config import load_config
from services.evaluator.core import EvaluatorCore
from services.evaluator.frames import MAX_PNG_BYTES, STANDUP_SCALE, episode_picture


def test_a_standup_run_pictures_its_robot_after_the_first_fallen_pose():
    cfg = load_config(None, ["net.hidden=[16]"], base="standup")
    picture = episode_picture(EvaluatorCore(cfg))
    assert picture is not None and picture.caption.startswith("stand-up, fallen pose 1")
    assert len(picture.png) <= MAX_PNG_BYTES
    image = np.asarray(Image.open(io.BytesIO(picture.png)).convert("RGB"))
    assert image.shape == (120 * STANDUP_SCALE, 160 * STANDUP_SCALE, 3)
    assert image.std() > 10  # a scene with a robot in it, not a blank frame


def test_a_cartpole_run_has_no_picture():
    assert episode_picture(EvaluatorCore(load_config(None, [], base="cartpole"))) is None
