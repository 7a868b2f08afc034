"""The picture of an evaluation: one tracking episode drawn as a PNG for the dashboard.

After each evaluation of a tracking run the evaluator replays the first episode of one
protocol set (navigation on unseen maps when the run has one target: the target starts out
of sight, behind obstacles) with the protocol's own policy seed, so the picture is an episode
the reported rates counted. The end state is drawn by `envs.tracking.render.draw_frame` (the
renderer of `adfq-train render-episode`): obstacles, visit map, the agent's and target's paths,
the belief ellipse. The PNG is bounded (`MAX_PNG_BYTES`): a larger one is drawn again smaller.
A stand-up run's picture is the robot's final pose after the protocol's first fallen pose
(pybullet's headless renderer, enlarged). Other env families have no picture
(`episode_picture` returns None).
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
        The picture, or None when the run's protocol is neither tracking nor stand-up.
    """
    from envs.tracking.evaluation import run_episode
    from envs.tracking.render import draw_frame

    if core.protocol.name == "standup":
        return _standup_picture(core)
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


STANDUP_SCALE = 3
"""The stand-up frame (160 x 120 pixels) is shown this many times larger."""


def _standup_picture(core: EvaluatorCore) -> Picture:
    """The stand-up protocol's first fallen pose played by the policy (its own seed, as the
    protocol plays it); the robot's final pose."""
    from envs.standup.evaluation import EVAL_STARTS, run_trial

    ctx = core.context()
    agent = ctx.make_policy(core.cfg.evaluator.eps, derive_seed(0, "standup", "policy"))
    env = ctx.env(render_mode="rgb_array")
    seed, side = EVAL_STARTS[0]

    def policy(obs: np.ndarray, step: int) -> int:
        if step == 0 and hasattr(agent, "reset"):
            agent.reset(env)
        return int(agent.act(obs))

    try:
        trial = run_trial(env, policy, seed, side)
        frame = env.render()
    finally:
        env.close()
    outcome = "stood up" if trial["success"] else "did not stand up"
    caption = (
        f"stand-up, fallen pose 1 ({side}): {outcome} in {trial['transitions']} actions, "
        f"return {trial['return']:.1f}; the final pose"
    )
    return Picture(_png(frame, STANDUP_SCALE), caption)


def _png(rgb: np.ndarray, scale: int = 1) -> bytes:
    """`[H, W, 3]` uint8 as PNG bytes (Pillow, with its size optimisation), `scale` times
    larger (nearest pixel)."""
    from PIL import Image

    image = Image.fromarray(rgb)
    if scale > 1:
        image = image.resize((image.width * scale, image.height * scale), Image.NEAREST)
    out = io.BytesIO()
    image.save(out, format="PNG", optimize=True)
    return out.getvalue()
