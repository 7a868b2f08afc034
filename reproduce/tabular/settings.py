"""What one `reproduce tabular` run runs: sizes, hyperparameters and each figure's algorithms.

`TabularSettings` defaults to the thesis's sizes (10 trials, T_H = 10 000 in Loop and 30 000 in
Maze) and the author's tabular code (coco66/ADFQ `classic_adfq`, see docs/reproducing.md,
"The author's settings"); `TabularSettings.quick()` is the smoke-test size. The command sets any
field with `--set field=value` (`parse_assignments`), validated here.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator

if TYPE_CHECKING:
    import numpy as np

    from adfq.tabular.loops import Domain

__all__ = [
    "TabularSettings",
    "Curves",
    "resolve_settings",
    "FIG45_ALGOS",
    "FIG47_ALGOS",
    "FIG48_ALGOS",
    "FIG49_ALGOS",
]

FIG45_ALGOS = ("ADFQ", "Q-learning", "Double Q", "KTD-Q")
FIG47_ALGOS = ("ADFQ", "Q-learning", "KTD-Q", "Double Q")
FIG48_ALGOS = (
    "ADFQ-TS",
    "ADFQ-eps",
    "Q-learning-eps",
    "Q-learning-Boltzmann",
    "KTD-Q-eps",
    "KTD-Q-active",
)
FIG49_ALGOS = ("Fast ADFQ-TS", "Fast ADFQ-eps")

Curves = dict[str, dict[str, dict[str, Any]]]
"""One figure's curves: domain key -> algorithm -> named arrays ("steps", "rmse", ...)."""

QUICK_SIZES = {
    "loop_steps": 400,
    "maze_steps": 400,
    "simple_steps": 100,
    "eval_points": 5,
    "eval_episodes": 1,
    "ktd_maze_steps": 40,
}
"""The sizes `TabularSettings.quick()` replaces: a first look in well under a minute."""


class TabularSettings(BaseModel):
    """Sizes and hyperparameters of one reproduction (defaults: the thesis, the author's code)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    seeds: int = Field(10, ge=1, description="trials (seeds 0 .. seeds - 1), run as one batch")
    eval_points: int = Field(
        100, ge=1, description="evaluations per run, every T_H / eval_points steps"
    )
    loop_steps: int = Field(10_000, ge=1, description="T_H in Loop")
    maze_steps: int = Field(30_000, ge=1, description="T_H in Maze")
    simple_steps: int = Field(2_000, ge=1, description="learning steps in the simple MDP")
    eval_episodes: int = Field(10, ge=1, description="Monte Carlo episodes per seed per evaluation")
    ktd_maze_steps: int = Field(
        3_000,
        ge=1,
        description="KTD-Q's steps in Maze, at most maze_steps (its 1056 x 1056 covariance "
        "costs ~1M multiply-adds per step and seed)",
    )
    init_mean: float | None = Field(
        None,
        description="online initial mean / Q of ADFQ, Q-learning and Double Q (Fig 4.8 / "
        "4.9); none: the author's first-nonzero-reward rule",
    )
    offline_init_mean: float | None = Field(
        0.001,
        description="the same on the fixed trajectories of Fig 4.7 (the author's run_adfq.py "
        "passes 0.001); none: the rule",
    )
    init_var: float = Field(100.0, gt=0, description="ADFQ's initial variance")
    var_floor: float = Field(
        1e-5, gt=0, description="ADFQ's floor on stored variances (thesis text 1e-10)"
    )
    td_noise: float = Field(
        0.001, ge=0, description="ADFQ's sigma_w^2 in the stochastic domains (0 elsewhere)"
    )
    noise_decay: bool = Field(True, description="divide td_noise by 1 + visits(s, a)")
    replay_size: int = Field(
        200, ge=0, description="ADFQ's per-(s, a) replay in the stochastic domains (0: off)"
    )
    replay_batch: int = Field(
        20, gt=0, description="replayed transitions of the current (s, a) averaged per update"
    )
    epsilon: float = Field(0.1, ge=0, le=1, description="epsilon of the behaviour policies")
    eval_epsilon: float = Field(
        0.05, ge=0, le=1, description="epsilon of the semi-greedy evaluation policy"
    )
    q_alpha0: float = Field(0.5, gt=0, description="Q-learning / Double Q learning rate alpha0")
    q_n0: float | None = Field(
        None, ge=0, description="learning-rate offset n0; none: 0.01 T_H / (alpha0 - 0.01)"
    )

    @field_validator("loop_steps", "maze_steps")
    @classmethod
    def _at_least_eval_points(cls, value: int, info: ValidationInfo) -> int:
        """T_H holds every evaluation point."""
        points = info.data.get("eval_points", 1)
        if value < points:
            raise ValueError(f"must be >= eval_points ({points})")
        return value

    @field_validator("q_n0")
    @classmethod
    def _n0_rule_needs_alpha0(cls, value: float | None, info: ValidationInfo) -> float | None:
        """The automatic n0 divides by alpha0 - 0.01."""
        if value is None and info.data.get("q_alpha0", 1.0) <= 0.01:
            raise ValueError("must be set when q_alpha0 <= 0.01 (the automatic n0 needs more)")
        return value

    def n0(self, steps: int) -> float:
        """Q-learning's n0 for a run of T_H = `steps`: `q_n0`, or the author's rule."""
        if self.q_n0 is not None:
            return float(self.q_n0)
        return float(round(0.01 * steps / (self.q_alpha0 - 0.01)))

    def replace(self, **overrides: Any) -> TabularSettings:
        """A validated copy with `overrides` (field names) replaced."""
        return type(self)(**{**self.model_dump(), **overrides})

    @classmethod
    def full(cls, seeds: int = 10, **overrides: Any) -> TabularSettings:
        """The thesis's sizes (10 trials, T_H = 10 000 / 30 000); `overrides` replace fields."""
        return cls(seeds=seeds, **overrides)

    @classmethod
    def quick(cls, seeds: int = 2, **overrides: Any) -> TabularSettings:
        """A small version for smoke tests and a first look (well under a minute)."""
        return cls(**{**QUICK_SIZES, "seeds": seeds, **overrides})

    def agent_options(self, steps: int, stochastic: bool) -> dict[str, Any]:
        """`adfq.tabular.loops.make_agent`'s keyword arguments in a domain of T_H = `steps`.

        TD noise and replay are on only in the stochastic domains, as in the author's runs.
        """
        adfq = {
            "init_var": self.init_var,
            "var_floor": self.var_floor,
            "noise_var": self.td_noise if stochastic else 0.0,
            "noise_decay": self.noise_decay,
            "replay_size": self.replay_size if stochastic else 0,
            "replay_batch": self.replay_batch,
        }
        q = {"alpha0": self.q_alpha0, "n0": self.n0(steps)}
        return {"epsilon": self.epsilon, "adfq": adfq, "q": q}

    def steps_of(self, dom: Domain, algo: str) -> int:
        """T_H of `algo` in `dom`: KTD-Q runs only `ktd_maze_steps` in Maze."""
        if algo.startswith("KTD") and dom.key.startswith("maze"):
            return min(self.ktd_maze_steps, dom.steps)
        return dom.steps

    def total_steps(self, domains: list[Domain]) -> int:
        """Learning steps of the whole run in `domains`, for the progress bar."""
        total = len(FIG45_ALGOS) * self.simple_steps * 2
        for dom in domains:
            total += sum(self.steps_of(dom, a) for a in FIG47_ALGOS + FIG48_ALGOS)
            if dom.key.startswith("maze"):
                total += dom.steps * (1 + len(FIG49_ALGOS))
        return total

    def describe(
        self, domains: list[Domain], elapsed: float, inits: dict[str, np.ndarray]
    ) -> list[str]:
        """results.md's paragraphs on the sizes, hyperparameters and evaluation protocol."""
        replay = (
            f" and replay of the current (s, a) ({self.replay_size} stored per pair, "
            f"{self.replay_batch} posteriors from one prior, averaged)"
            if self.replay_size
            else ", no replay"
        )
        n0 = ", ".join(f"{self.n0(n):g} (T_H {n})" for n in sorted({d.steps for d in domains}))
        return [
            f"Seeds: {self.seeds}; T_H: Loop {self.loop_steps}, Maze {self.maze_steps}; simple MDP "
            f"{self.simple_steps} steps; evaluation every T_H/{self.eval_points} steps, "
            f"{self.eval_episodes} episodes per seed; KTD-Q in Maze "
            f"{min(self.ktd_maze_steps, self.maze_steps)} steps. Wall time {elapsed:.0f} s.",
            "",
            "Hyperparameters (defaults: the author's tabular code, coco66/ADFQ `classic_adfq`): "
            "initial means / Q-values of ADFQ, Q-learning and Double Q (terminal states 0): "
            f"online (Fig 4.8) {_init_text(self.init_mean)}, per domain mean over seeds "
            + ", ".join(f"{k} {v.mean():.3g}" for k, v in inits.items())
            + f"; fixed trajectories (Fig 4.7) {_init_text(self.offline_init_mean)}"
            + f". ADFQ variance {self.init_var:g}, floor {self.var_floor:g} on stored "
            f"variances; in the stochastic domains only: TD noise sigma_w^2 = {self.td_noise:g}"
            + (" / (1 + visits(s, a))" if self.noise_decay else "")
            + replay
            + f". epsilon = {self.epsilon:g}; Q-learning / Double Q alpha0 = {self.q_alpha0:g}, "
            + f"n0 = {n0}"
            + "; Boltzmann temperature 0.1; KTD-Q P0 = 10 I, P_n = 1, P_v = 0, kappa = 0, initial "
            "mean 0. Fig 4.5: initial values 0, no noise or replay.",
            "",
            f"Evaluation (Fig 4.8): epsilon-greedy (epsilon = {self.eval_epsilon:g}) on the means, "
            f"{self.eval_episodes} episodes per seed every T_H/{self.eval_points} steps; "
            "each episode ends at a terminal state or after the step bound ceil(1.5 x optimal path "
            "length): " + ", ".join(f"{d.key} {d.bound}" for d in domains) + " steps.",
        ]


def _init_text(value: float | None) -> str:
    """How the initial means are set."""
    if value is None:
        return (
            "from the first nonzero reward r of random exploration (r / (1 - gamma) in Loop, "
            "r in Maze, 0 if an episode ends first)"
        )
    return f"{value:g}"


def resolve_settings(quick: bool, seeds: int | None, overrides: dict[str, Any]) -> TabularSettings:
    """The quick or full sizes with `seeds` (if given) and `overrides` (field names) replaced.

    Raises:
        ValueError: seeds < 1, or a field out of range (a pydantic `ValidationError`).
    """
    if seeds is not None and seeds < 1:
        raise ValueError(f"seeds: must be >= 1 (got {seeds})")
    make = TabularSettings.quick if quick else TabularSettings.full
    return make(**overrides) if seeds is None else make(**{**overrides, "seeds": seeds})
