"""The inline trainer's TensorBoard: its cores reported as the services report themselves.

Every `publish` hands the actor's, replay's and learner's numbers to the run model as the
services' typed stats (`services.plumbing.stats`), and every evaluation result as the
evaluator's; the model's TensorBoard writer (`services.watchers.tensorboard`) writes them
under the same tags a launched run gets. Nothing here draws a random number, so a seeded
inline run stays what it was.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from services.actor.core import ActorCore
from services.learner.core import LearnerCore
from services.plumbing.stats import ActorStats, LearnerStats, ReplayStats
from services.replay.core import ReplayCore
from services.watchers.tensorboard import RunBoard

_LAG_KEYS = {"policy_lag_mean": "policy_lag", "policy_lag_max": "policy_lag_max"}
_COUNTERS = ("step", "version")


class InlineBoard:
    """Stats of one inline run for its TensorBoard log folder `logdir`."""

    def __init__(self, run: str, logdir: Path) -> None:
        self.board = RunBoard(run, logdir)
        self._last = (time.monotonic(), 0, 0, 0)
        self._published = False

    def publish(
        self, actor: ActorCore, replay: ReplayCore, learner: LearnerCore, metrics: dict[str, Any]
    ) -> None:
        """The three cores' stats now; `metrics`: the learner's last update's (may be empty).

        Nothing is published when nothing moved since the last call (the end of a run that
        just published).
        """
        now = time.monotonic()
        t0, inserted0, sampled0, step0 = self._last
        if self._published and (replay.inserted, learner.step) == (inserted0, step0):
            return
        self._published = True
        dt = max(now - t0, 1e-6)
        counts = replay.stats()
        self._last = (now, replay.inserted, replay.sampled, learner.step)
        self.board.stats(
            "replay",
            "0",
            ReplayStats(
                **counts,
                insert_per_s=round((replay.inserted - inserted0) / dt, 1),
                sample_per_s=round((replay.sampled - sampled0) / dt, 1),
            ),
        )
        self.board.stats("actor", "0", ActorStats(**actor.stats()))
        scalars = {
            _LAG_KEYS.get(k, k): v
            for k, v in metrics.items()
            if isinstance(v, int | float) and k not in _COUNTERS
        }
        if scalars.get("policy_lag_max") is not None:
            scalars["policy_lag_max"] = int(scalars["policy_lag_max"])
        self.board.stats(
            "learner",
            "0",
            LearnerStats(
                **scalars,
                step=learner.step,
                version=learner.version,
                updates_per_s=round((learner.step - step0) / dt, 2),
            ),
        )

    def evaluation(self, result: dict[str, Any]) -> None:
        """One evaluation result, as the evaluator publishes it."""
        self.board.evaluation(result)

    def close(self) -> None:
        self.board.close()
