"""Probe: does the ATTN observation hold what navigation (or search) needs? Clone a teacher.

Chapter 7's agent must find an occluded target 15-20 m away. If a network that imitates the
search planner's actions from the same observations (supervised, a few thousand planner steps
on the training distribution of ``adfq/ATTN-v0``) navigates, the observation suffices and what
fails is reinforcement learning finding the behaviour; if the clone cannot navigate either, the
observation is the suspect. The clone is the ATTN network of the ``attn`` preset with a Q head
(``algo.kind=dqn``), trained with cross-entropy on the planner's actions, and evaluated like a
trained model: epsilon-greedy (0.05) on its outputs, on the chapter-7 navigation, discovery and
in-sight (q = 0.02) sets; the teacher plays the same episodes for reference.

``--teacher sweep`` clones a scripted search instead (``SweepSearch``): the planner, but once
it has reached the initial belief mean without a sight of the target, it heads in turn for
waypoints on rings of 8 and 16 m around that point, the nearest unreached first, until the target
is first seen. The planner alone follows the belief and finds 0 % of discovery targets; if the
sweep finds them and its clone does too, the visit map carries what a wider search needs.
``--teacher frontier`` and ``guided`` clone the searches of ``envs.tracking.teachers``.

Run: ``deploy/venv-run python bench/ch7_clone.py [--teacher planner|sweep|frontier|guided]
[--episodes 60] [--budget 0.2] [--epochs 30] [--eval-episodes 10] [--base-seed 3] [--set ...]``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch
from _ch7_play import ch7_sets, play
from rich.console import Console

from adfq.config import load_config
from adfq.nets import build_network
from adfq.policies import NetworkPolicy
from envs import env_factory
from envs.tracking.planner import SearchPlanner
from envs.tracking.teachers import REACHED_M, FrontierSearch, make_teacher
from envs.tracking.teachers import TEACHERS as PACKAGE_TEACHERS
from services.learner.warm_start import play_teacher

RINGS_M = ((8.0, 8), (16.0, 12))
"""(radius, number of waypoints) of the sweep's rings around the initial belief mean."""
PLANNER_DISTANCE_WEIGHT = SearchPlanner.distance_weight
SWEEP_WEIGHT = 100.0
"""Per metre to the waypoint while sweeping: above any log det gain the planner predicts."""


class SweepSearch:
    """The search planner with a scripted sweep for a target that is not where its belief is
    (see the module doc); ``act(obs)`` and ``reset(env)`` like the planner."""

    def __init__(self, budget: float) -> None:
        self.planner = SearchPlanner(time_budget=budget)

    def reset(self, env) -> None:
        self.planner.reset(env)
        self.env = env.unwrapped
        center = self.env.belief.mean[0, :2].copy()
        points = [
            center + radius * np.array([np.cos(a), np.sin(a)])
            for radius, count in RINGS_M
            for a in np.linspace(0.0, 2 * np.pi, count, endpoint=False)
        ]
        free = [p for p in points if not self.env.map.collides(p[None])[0]]
        self.center, self.waypoints = center, free
        self.sweeping = self.found = False

    def act(self, obs) -> int:
        env, here = self.env, self.env.agent[:2]
        self.found = self.found or bool(env.observed.any())
        if self.found:
            self.planner.goal, self.planner.distance_weight = None, PLANNER_DISTANCE_WEIGHT
        else:
            if np.linalg.norm(here - self.center) < REACHED_M:
                self.sweeping = True
            if self.sweeping:
                self.waypoints = [p for p in self.waypoints if np.linalg.norm(here - p) > REACHED_M]
                if self.waypoints:
                    nearest = min(self.waypoints, key=lambda p: float(np.linalg.norm(here - p)))
                    # The planner's model "sees" a target at its belief mean, so while sweeping
                    # the distance to the waypoint must outweigh that predicted information.
                    self.planner.goal, self.planner.distance_weight = nearest, SWEEP_WEIGHT
        return self.planner.act(obs)


def collect(
    episodes: int, teacher: SearchPlanner | SweepSearch | FrontierSearch, env_kwargs: dict
) -> tuple[torch.Tensor, torch.Tensor]:
    """(observations [N, D], teacher actions [N]) of ``episodes`` training-distribution episodes."""
    env = env_factory("adfq/ATTN-v0", env_kwargs)()
    rows = play_teacher(env, teacher, range(50_000, 50_000 + episodes))
    env.close()
    return rows["observation"], rows["action"]


def fit(cfg, obs: torch.Tensor, actions: torch.Tensor, epochs: int, console: Console):
    """The ATTN network trained to predict the planner's action (90 % train / 10 % held out)."""
    from envs import env_spaces

    space, num_actions = env_spaces(cfg.env.id, cfg.env.kwargs)
    torch.manual_seed(cfg.seed)
    net = build_network(cfg, space, num_actions)
    optimizer = torch.optim.Adam(net.parameters(), cfg.learner.lr)
    order = np.random.default_rng(cfg.seed).permutation(len(obs))
    held, train = order[: len(obs) // 10], order[len(obs) // 10 :]
    for epoch in range(epochs):
        np.random.default_rng(epoch).shuffle(train)
        for start in range(0, len(train), 64):
            rows = train[start : start + 64]
            loss = torch.nn.functional.cross_entropy(net(obs[rows]), actions[rows])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        if epoch == epochs - 1 or epoch % 10 == 0:
            with torch.no_grad():
                acc = [
                    (net(obs[r]).argmax(1) == actions[r]).float().mean().item()
                    for r in (train[:2000], held)
                ]
            console.print(f"epoch {epoch}: accuracy train {acc[0]:.2f}, held out {acc[1]:.2f}")
    return net.eval().requires_grad_(False)


def main() -> None:
    """Collect, fit, evaluate the clone and the planner, print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--teacher", choices=TEACHERS, default="planner")
    parser.add_argument("--episodes", type=int, default=60, help="teacher episodes to clone")
    parser.add_argument("--budget", type=float, default=0.2, help="planner seconds per plan")
    parser.add_argument("--epochs", type=int, default=30)
    parser.add_argument("--eval-episodes", type=int, default=10, help="episodes per set")
    parser.add_argument("--base-seed", type=int, default=3, help="protocol_sets(base_seed)")
    parser.add_argument("--set", action="append", default=[], help="config override")
    parser.add_argument("--out", type=Path, default=None, help="write the table's rows as JSON")
    args = parser.parse_args()
    torch.set_num_threads(1)
    console = Console()
    cfg = load_config(None, ["algo.kind=dqn", "algo.policy=egreedy", *args.set], base="attn")
    start = time.perf_counter()
    obs, actions = collect(args.episodes, _teacher(args), cfg.env.kwargs)
    console.print(f"collected {len(obs)} teacher steps in {time.perf_counter() - start:.0f} s")
    net = fit(cfg, obs, actions, args.epochs, console)
    methods = {"clone": NetworkPolicy(net, 0.05, 0), args.teacher: _teacher(args)}
    sets = ch7_sets(args.eval_episodes, args.base_seed)
    title = f"{args.teacher} clone, {args.eval_episodes} episodes per set"
    play(methods, sets, title, console, args.out, args, env_kwargs=cfg.env.kwargs)


TEACHERS = (*PACKAGE_TEACHERS, "sweep")
"""``envs.tracking.teachers.TEACHERS`` and this probe's ring search."""


def bench_teacher(name: str, budget: float):
    """The teacher called ``name`` (one of ``TEACHERS``), planning ``budget`` seconds a step."""
    return SweepSearch(budget) if name == "sweep" else make_teacher(name, budget)


def _teacher(args):
    return bench_teacher(args.teacher, args.budget)


if __name__ == "__main__":
    main()
