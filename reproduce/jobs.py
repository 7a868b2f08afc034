"""What the reproductions share: the one seeds x workers runner, one inline training run, the
run folder and the tail of every ``reproduce`` command.

``run_jobs`` runs a picklable ``fn`` on every job, here or in ``workers`` spawned processes
(each single-threaded torch), with a rich progress bar. Results come back in job order. ``fn``
must be a module-level function (spawned workers import it by name) taking one job and
returning something picklable.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

import typer

__all__ = ["run_jobs", "inline_run", "run_folder", "report_run", "tensorboard_dir"]

Job = TypeVar("Job")


def run_jobs(
    fn: Callable[[Job], Any], jobs: Sequence[Job], workers: int, label: str, progress: bool
) -> list[Any]:
    """``[fn(job) for job in jobs]``, in ``workers`` processes when there is more than one.

    Args:
        fn: a module-level function of one job.
        jobs: the jobs, e.g. (setting, seed) tuples.
        workers: processes (1: this process, in order).
        label: the progress bar's title.
        progress: draw the bar.

    Raises:
        ValueError: workers < 1.
    """
    if workers < 1:
        raise ValueError(f"workers: must be >= 1 (got {workers})")
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    bar = Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        disable=not progress,
    )
    results: list[Any] = []
    with bar:
        task = bar.add_task(label, total=len(jobs))
        if workers == 1 or len(jobs) <= 1:
            for job in jobs:
                results.append(fn(job))
                bar.advance(task)
            return results
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(min(workers, len(jobs)), mp_context=ctx) as pool:
            for result in pool.map(fn, jobs):
                results.append(result)
                bar.advance(task)
    return results


def inline_run(
    cfg: Any, labels: dict[str, Any], progress: Any = False, out: str | Path | None = None
) -> tuple[dict[str, Any], Any]:
    """Train ``cfg`` with the inline trainer on one torch thread.

    ``out`` set (the reproduction's folder): the run's TensorBoard event files go to
    ``out/tensorboard/<run name>/seed<seed>``, one TensorBoard run per trained network.

    Returns:
        (``labels`` with the run's ``wall_s`` added, the trainer's history).
    """
    import torch

    from services.runners.inline import train

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    history = train(cfg, progress=progress, tensorboard_dir=tensorboard_dir(out, cfg))
    return {**labels, "wall_s": time.perf_counter() - t0}, history


def tensorboard_dir(out: str | Path | None, cfg: Any) -> Path | None:
    """Where one training run of a reproduction writes its TensorBoard event files."""
    if out is None:
        return None
    return Path(out) / "tensorboard" / cfg.name / f"seed{cfg.seed}"


def run_folder(run_dir: str | Path | None, name: str) -> Path:
    """``run_dir``, or by default ``runs/reproduce-<name>-<timestamp>/``; created."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    out = Path(run_dir) if run_dir else Path("runs") / f"reproduce-{name}-{stamp}"
    out.mkdir(parents=True, exist_ok=True)
    return out


def report_run(
    run: Callable[..., Path],
    options: dict[str, Any],
    errors: tuple[type[Exception], ...] = (ValueError,),
) -> None:
    """The tail of a ``reproduce`` command: ``run(**options)``, then where results.md is.

    Args:
        run: the reproduction's ``run``.
        options: its keyword arguments (a command passes its own options, ``locals()``).
        errors: what exits 2 with its message instead of a traceback.
    """
    try:
        out = run(**options)
    except errors as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(2) from err
    typer.echo(f"results: {out / 'results.md'}")
