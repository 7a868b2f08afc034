"""The one seeds x workers runner of the reproductions: run a picklable ``fn`` on every job,
here or in ``workers`` spawned processes (each single-threaded torch), with a rich progress bar.

Results come back in job order. ``fn`` must be a module-level function (spawned workers import
it by name) taking one job and returning something picklable.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, TypeVar

__all__ = ["run_jobs"]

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
