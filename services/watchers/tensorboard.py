"""TensorBoard event files of a run, written from its run model (`services.watchers.model`).

Every point the model charts becomes a scalar under the tag the model gives its series
(`RunModel.tags`: `eval/<metric>`, `learner/loss`, `replay/size`, `actor/steps_per_s/<id>`, ...),
so TensorBoard and the dashboard name the same numbers alike. The step is environment steps:
an evaluation's own `env_steps`, and for service stats the transitions replay had inserted when
they arrived; the wall time is the message's. The launcher, the inline trainer (and so the
`reproduce` runs and sweep trials) and `adfq-train record export-tensorboard` (from a run's MCAP
recordings) write through `TensorBoardWriter`.

Writing goes through `torch.utils.tensorboard.SummaryWriter`: a stable public API that writes
classic scalar summaries (read by every TensorBoard and by `EventAccumulator.Scalars`) with a
given wall time, and torch is a dependency already; tensorboard's own `summary.Writer` is marked
experimental and writes tensor summaries instead.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from services.plumbing.rundir import RunDir
from services.plumbing.stats import ServiceStats, publish_values
from services.watchers.decode import read_recordings
from services.watchers.model import RunModel

FLUSH_S = 10
"""Seconds between flushes of a live writer's event file."""


class TensorBoardWriter:
    """Writes the points a `RunModel` gains as TensorBoard scalars into `logdir`.

    Call `write()` after feeding the model (each call takes the points added since the last);
    `close()` writes what is left and finishes the file.
    """

    def __init__(self, model: RunModel, logdir: Path, flush_s: float = FLUSH_S) -> None:
        from torch.utils.tensorboard import SummaryWriter

        self.model = model
        self.logdir = Path(logdir)
        self.written = 0
        self._seq = model.seq
        self._writer = SummaryWriter(str(self.logdir), flush_secs=flush_s)

    def write(self) -> int:
        """Write the model's new points; returns how many."""
        points = self.model.since(self._seq)
        for point in points:
            tag = self.model.tags.get((point.chart, point.series))
            if tag is None:
                continue
            step = point.x if point.chart in self.model.eval_charts else self.model.env_steps
            self._writer.add_scalar(tag, point.y, int(step), walltime=point.t_ns / 1e9)
        self._seq = self.model.seq
        self.written += len(points)
        return len(points)

    def close(self) -> None:
        """Write what is left, flush and close the event file."""
        self.write()
        self._writer.close()


class RunBoard:
    """A run model and its writer, for a process that makes its own numbers (the inline
    trainer): it hands in typed stats and evaluation results as a service would publish them."""

    def __init__(self, run: str, logdir: Path) -> None:
        self.model = RunModel(run, window=10_000)
        self.writer = TensorBoardWriter(self.model, logdir)
        self._last_ns = 0

    def _now(self) -> int:
        self._last_ns = max(time.time_ns(), self._last_ns + 1)
        return self._last_ns

    def stats(self, role: str, service_id: str, stats: ServiceStats) -> None:
        """One stats message of service `role/service_id`."""
        self.model.add_stats(role, service_id, self._now(), publish_values(stats))
        self.writer.write()

    def evaluation(self, result: dict[str, Any]) -> None:
        """One evaluation result."""
        self.model.add_eval(self._now(), result)
        self.writer.write()

    def close(self) -> None:
        self.writer.close()


class ExportError(ValueError):
    """A run folder that cannot be exported (message: one line for the user)."""


def export_run(run_dir: Path, out: Path | None = None) -> tuple[Path, int, list[str]]:
    """Write the TensorBoard event files of a run from its MCAP recordings.

    Args:
        run_dir: the run folder.
        out: the log folder (default `run_dir/tensorboard`).

    Returns:
        (the log folder, messages taken, the tags written, sorted).

    Raises:
        ExportError: no recordings, nothing recorded, or `out` holds event files already.
    """
    folder = RunDir(run_dir)
    if not folder.recordings.is_dir():
        raise ExportError(f"{run_dir} has no recordings/ folder (not a launch run?)")
    out = folder.tensorboard if out is None else out
    if any(out.glob("events.out.tfevents.*")):
        raise ExportError(f"{out} holds event files already; give --out another folder")
    records = read_recordings(run_dir)
    if not records:
        raise ExportError(f"no stats or evaluation results recorded in {run_dir}")
    model = RunModel(folder.name, window=10_000)
    writer = TensorBoardWriter(model, out, flush_s=60)
    taken = 0
    for record in records:
        if model.take(record):
            taken += 1
            writer.write()
    writer.close()
    return out, taken, sorted(set(model.tags.values()))
