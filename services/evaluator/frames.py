"""The picture of an evaluation: one tracking episode drawn as a PNG for the dashboard.

After each evaluation of a tracking run the evaluator replays the first episode of one
protocol set (navigation on unseen maps when the run has one target: the target starts out
of sight, behind obstacles) with the protocol's own policy seed, so the picture is an episode
the reported rates counted. The end state is drawn by `envs.tracking.render.draw_frame` (the
renderer of `adfq-train render-episode`): obstacles, visit map, the agent's and target's paths,
the belief ellipse. The PNG is bounded (`MAX_PNG_BYTES`): a larger one is drawn again smaller.
Other env families have no picture (`episode_picture` returns None).
"""

from __future__ import annotations

import io
from dataclasses import dataclass

import numpy as np

from adfq.config import derive_seed
from envs.protocols import EVAL_SEED, tracking_sets
from services.evaluator.core import EvaluatorCore

MAX_PNG_BYTES = 200_000
"""Largest picture sent; the dashboard refuses larger ones."""
PREFERRED_SET = "navigation_unseen"
"""The protocol set whose first episode is drawn (the first set when the run lacks it)."""
SIZES_IN = (6.0, 4.5, 3.0)
"""Figure sides tried, largest first, until the PNG fits `MAX_PNG_BYTES` (at 80 dpi)."""


@dataclass(frozen=True)
class Picture:
    """A drawn episode: PNG bytes and a one-line caption."""

    png: bytes
    caption: str


def episode_picture(core: EvaluatorCore) -> Picture | None:
    """Play and draw one protocol episode with the network as loaded in `core` now.

    Returns:
        The picture, or None when the run's protocol is not tracking.
    """
    from envs.tracking.evaluation import run_episode
    from envs.tracking.render import draw_frame

    if core.protocol.name != "tracking":
        return None
    task = core.env.unwrapped
    sets = tracking_sets(float(task.q), float(task.v_max), int(task.num_targets), 1)
    chosen = next((s for s in sets if s.label == PREFERRED_SET), sets[0])
    ctx = core.context()
    seed = derive_seed(EVAL_SEED, "tracking", chosen.label)
    policy = ctx.make_policy(core.cfg.evaluator.eps, seed)
    env = ctx.env(**chosen.env_kwargs)
    try:
        result = run_episode(env, policy, chosen.seeds[0], chosen.env_kwargs["q_b"])
        metrics = result.metrics
        found = "found the target" if metrics["discovered"] else "did not find the target"
        caption = (
            f"{chosen.label.replace('_', ', ')} map, episode 1: {found}, "
            f"J-bar {metrics['J_bar']:.2f}, {int(metrics['collisions'])} collision attempts"
        )
        for size in SIZES_IN:
            png = _png(draw_frame(env, dpi=80, size_in=size))
            if len(png) <= MAX_PNG_BYTES:
                return Picture(png, caption)
    finally:
        env.close()
    raise ValueError(f"episode picture: over {MAX_PNG_BYTES} bytes even at {SIZES_IN[-1]} in")


def _png(rgb: np.ndarray) -> bytes:
    """`[H, W, 3]` uint8 as PNG bytes (Pillow, with its size optimisation)."""
    from PIL import Image

    out = io.BytesIO()
    Image.fromarray(rgb).save(out, format="PNG", optimize=True)
    return out.getvalue()
