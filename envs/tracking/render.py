"""Rendering of tracking episodes in the style of thesis Fig 6.3 / 7.6.

A frame shows the obstacles, the visit-frequency shading and the five egocentric patch squares
(ATTN envs), the sensor sector, the agent (blue triangle) and its path, each target (red) and
its path, and each belief mean (green) with its 2-sigma position ellipse and (purple) a circle
of its 2-sigma velocity uncertainty scaled by one period. :func:`draw_frame` returns an RGB
array (the env's ``render()``); :func:`write_episode` runs a policy for one seeded episode and
writes PNG frames and an animated GIF. Matplotlib's object API with the Agg canvas is used (no
pyplot state), and Pillow, which matplotlib depends on, writes the GIF.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from envs.tracking.agent import TAU
from envs.tracking.sensor import HALF_FOV, SENSOR_RANGE
from envs.tracking.visitmap import PATCH_CELLS


def draw_frame(env: Any, dpi: int = 80, size_in: float = 6.0) -> np.ndarray:
    """Draw the current state of a tracking env.

    Args:
        env: a (possibly wrapped) :class:`envs.tracking.envs.TrackingEnv` after ``reset``.
        dpi: figure resolution.
        size_in: figure side in inches.

    Returns:
        ``[H, W, 3]`` uint8 RGB image.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Ellipse, Polygon, Wedge

    e = env.unwrapped
    gm = e.map
    w, h = gm.size
    fig = Figure(figsize=(size_in, size_in), dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0.02, 0.02, 0.96, 0.92))
    shade = gm.occupied.astype(float)
    if e.visit is not None:
        shade = np.where(gm.occupied, 1.0, 0.35 * e.visit.values)
    ax.imshow(shade.T, origin="lower", extent=(0, w, 0, h), cmap="Greys", vmin=0.0, vmax=1.0)
    x, y, th = e.agent
    ax.add_patch(
        Wedge(
            (x, y),
            SENSOR_RANGE,
            math.degrees(th - HALF_FOV),
            math.degrees(th + HALF_FOV),
            color="tab:blue",
            alpha=0.15,
        )
    )
    path = np.array([p[:2] for p in e.history["agent"]])
    ax.plot(path[:, 0], path[:, 1], ".", color="tab:blue", markersize=2)
    c, s = math.cos(th), math.sin(th)
    rot = np.array([[c, s], [-s, c]])  # row vectors: p @ rot rotates by the heading
    tri = np.array([[1.2, 0.0], [-0.8, 0.7], [-0.8, -0.7]]) @ rot + (x, y)
    ax.add_patch(Polygon(tri, closed=True, color="tab:blue"))
    if e.visit is not None:
        half = 0.5 * PATCH_CELLS * gm.resolution
        square = np.array([[-half, -half], [half, -half], [half, half], [-half, half]])
        for centre in e.visit.centres:
            ax.add_patch(
                Polygon(
                    (square + centre) @ rot + (x, y),
                    closed=True,
                    fill=False,
                    edgecolor="tab:blue",
                    linewidth=0.6,
                )
            )
    tpath = np.array(e.history["targets"])
    for i in range(e.num_targets):
        ax.plot(tpath[:, i, 0], tpath[:, i, 1], ".", color="tab:red", markersize=2)
        ax.plot(*e.targets[i, :2], "o", color="tab:red", markersize=7)
        mean, cov = e.belief.mean[i], e.belief.cov[i, :2, :2]
        vals, vecs = np.linalg.eigh(cov)
        ang = math.degrees(math.atan2(vecs[1, 1], vecs[0, 1]))
        wid, hei = 4.0 * np.sqrt(np.maximum(vals[::-1], 1e-12))
        ax.add_patch(Ellipse(tuple(mean[:2]), wid, hei, angle=ang, color="tab:green", alpha=0.3))
        vel_sd = math.sqrt(max(float(np.trace(e.belief.cov[i, 2:, 2:])) / 2.0, 0.0))
        ax.add_patch(
            Ellipse(
                tuple(mean[:2]), 4 * TAU * vel_sd, 4 * TAU * vel_sd, color="tab:purple", alpha=0.25
            )
        )
        ax.plot(*mean[:2], "o", mfc="none", color="tab:green", markersize=8)
    ax.set_xlim(0, w)
    ax.set_ylim(0, h)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    seen = ",".join(str(int(o)) for o in e.observed)
    ax.set_title(f"t = {e.t}   observed = [{seen}]   collisions = {e.num_collisions}", fontsize=9)
    canvas.draw()
    rgba = np.asarray(canvas.buffer_rgba())
    return rgba[:, :, :3].copy()


def write_episode(
    env: Any,
    policy: Any,
    out_dir: str | Path,
    seed: int = 0,
    every: int = 1,
    fps: int = 4,
) -> dict[str, Any]:
    """Run ``policy`` for one seeded episode and write frames and a GIF.

    Args:
        env: a tracking env (wrapped or not).
        policy: anything with ``act(obs) -> action``; if it has ``reset(env)``, that is called
            after the env is reset (planners read the map and beliefs there).
        out_dir: folder for ``frame_XXXX.png`` and ``episode.gif`` (created).
        seed: the episode's reset seed.
        every: keep every ``every``-th step's frame.
        fps: GIF frame rate.

    Returns:
        ``{"frames": [paths], "gif": path, "return": episode return}``.

    Raises:
        ValueError: if ``every`` < 1.
    """
    from PIL import Image

    if every < 1:
        raise ValueError(f"every: must be >= 1 (got {every})")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    obs, _ = env.reset(seed=seed)
    if hasattr(policy, "reset"):
        policy.reset(env)
    images = [draw_frame(env)]
    total = 0.0
    done = False
    while not done:
        obs, r, term, trunc, _ = env.step(policy.act(obs))
        total += float(r)
        done = term or trunc
        if env.unwrapped.t % every == 0 or done:
            images.append(draw_frame(env))
    paths = []
    for k, img in enumerate(images):
        p = out / f"frame_{k:04d}.png"
        Image.fromarray(img).save(p)
        paths.append(p)
    gif = out / "episode.gif"
    pil = [Image.fromarray(img) for img in images]
    pil[0].save(gif, save_all=True, append_images=pil[1:], duration=int(1000 / fps), loop=0)
    return {"frames": paths, "gif": gif, "return": total}


def render_episode(
    out_dir: str | Path,
    env_id: str = "adfq/ATTN-v0",
    policy: Any = "planner",
    seed: int = 0,
    every: int = 1,
    **env_kwargs: Any,
) -> dict[str, Any]:
    """Build a tracking env by id and write one episode of a policy (the CLI's entry point).

    Args:
        out_dir: output folder.
        env_id: gymnasium id (``adfq/TargetTracking-v0``, ``-v1`` or ``adfq/ATTN-v0``).
        policy: a policy object, or ``"planner"``, ``"greedy"`` or ``"random"``.
        seed: reset seed.
        every: keep every ``every``-th frame.
        **env_kwargs: env constructor options (e.g. ``map_name="unseen"``).

    Returns:
        As :func:`write_episode`.

    Raises:
        ValueError: for an unknown policy name.
    """
    import gymnasium as gym

    import envs  # noqa: F401  (registers the ids)
    from envs.tracking.planner import RandomPolicy, SearchPlanner, greedy_policy

    if isinstance(policy, str):
        makers = {"planner": SearchPlanner, "greedy": greedy_policy, "random": RandomPolicy}
        if policy not in makers:
            raise ValueError(f"policy: must be one of {sorted(makers)} (got {policy!r})")
        policy = makers[policy]()
    env = gym.make(f"envs:{env_id}", **env_kwargs)
    try:
        return write_episode(env, policy, out_dir, seed=seed, every=every)
    finally:
        env.close()
