"""``adfq-train standup …``: commands of the stand-up task (thesis chapter 3).

``fit-clusters`` collects random-motion pose data (thesis 3.6.2), fits EM Gaussian mixtures per
region (3.2), moves centroids that are not static or self-collide to the closest static pose,
and writes a versioned JSON artifact that ``envs.standup.clusters.load_cluster_poses`` reads.

Top-level imports stay light (stdlib + typer) so the CLI starts at once.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Annotated, Any

import typer

standup_app = typer.Typer(help="The stand-up task (thesis ch. 3): clusters and poses.")

MOVES_PER_FALL = 20
LS28_ARTIFACT = "clusters_ls28.json"
"""The shipped 8 + 8 clustering of ``reproduce standup`` (with the 12 key poses: |S| = 28)."""


def fit(
    out: Path,
    seed: int = 0,
    samples: int = 1500,
    forward: int = 8,
    backward: int = 8,
    follow: float = 0.5,
    moves: int = MOVES_PER_FALL,
) -> dict[str, Any]:
    """Collect ≥ ``samples`` poses, fit ``forward`` + ``backward`` clusters, fix them up, save.

    Returns:
        the artifact's ``meta`` (settings, counts, and what the fix-up moved).

    Raises:
        ValueError: on non-positive counts, or too few poses in a region for its clusters.
    """
    from envs.standup.clusters import SCHEMA_VERSION, fit_clusters, save_cluster_poses
    from envs.standup.fitting import PoseChecker, collect_random_motion, fix_up

    if min(samples, forward, backward, moves) < 1:
        raise ValueError("samples, forward, backward and moves must be >= 1")
    if not 0.0 <= follow <= 1.0:
        raise ValueError(f"follow: must be in [0, 1] (got {follow})")
    falls = max(2, math.ceil(samples / (moves + 1)))
    checker = PoseChecker()
    try:
        u = collect_random_motion(
            falls, seed=seed, follow_probability=follow, moves=moves, checker=checker
        )
        poses, report = fix_up(fit_clusters(u, forward, backward, seed=seed), u, checker)
    finally:
        checker.close()
    meta = {
        "artifact": "standup-clusters",
        "schema_version": SCHEMA_VERSION,
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "collection": "random limb motions (thesis 3.6.2) and manual-motion moves",
        "seed": seed,
        "falls": falls,
        "moves_per_fall": moves,
        "follow_probability": follow,
        "poses_collected": len(u),
        "n_forward": forward,
        "n_backward": backward,
        "fixed_up": [
            {
                "name": r.name,
                "static": r.static,
                "self_collides": r.self_collides,
                "moved_by": round(r.moved_by, 4),
            }
            for r in report
            if r.moved_by > 0
        ],
    }
    save_cluster_poses(poses, out, meta)
    return meta


def fit_clusters_command(
    out: Annotated[Path, typer.Option("--out", help="artifact to write (JSON)")] = Path(
        "runs/standup/clusters.json"
    ),
    seed: Annotated[int, typer.Option("--seed", help="seeds falls, motions and EM")] = 0,
    samples: Annotated[
        int, typer.Option("--samples", min=1, help="pose samples to collect (at least)")
    ] = 1500,
    forward: Annotated[
        int, typer.Option("--forward", min=1, help="N_c,F: clusters with pitch >= 0")
    ] = 8,
    backward: Annotated[
        int, typer.Option("--backward", min=1, help="N_c,B: clusters with pitch < 0")
    ] = 8,
    follow: Annotated[
        float, typer.Option("--follow", help="share of moves that follow the manual motion")
    ] = 0.5,
    moves: Annotated[int, typer.Option("--moves", min=1, help="moves per fall")] = MOVES_PER_FALL,
) -> None:
    """Fit the representative poses (thesis 3.2, 3.6.2) and save them as a versioned artifact."""
    try:
        meta = fit(out, seed, samples, forward, backward, follow, moves)
    except ValueError as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(2) from err
    typer.echo(
        f"{meta['poses_collected']} poses -> {forward} + {backward} clusters "
        f"({len(meta['fixed_up'])} moved to a static pose) in {out}"
    )


standup_app.command("fit-clusters")(fit_clusters_command)
