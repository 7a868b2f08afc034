"""The sweep's processes: spawned workers, the folder lock, the live table, results."""

from __future__ import annotations

import contextlib
import fcntl
import os
import shlex
import signal
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer

from services.runners.sweep.space import (
    EVAL_EPS,
    LOCK_WAIT_S,
    SWEEP_BASE_SEED,
    TRACKING_ENV,
    SweepError,
    SweepSettings,
    _config,
)
from services.runners.sweep.study import (
    _claim,
    _points,
    distributions,
    fail_running,
    open_study,
    records,
    repair,
)
from services.runners.sweep.trial import return_seeds, run_trial, tracking_sets

if TYPE_CHECKING:
    pass


@contextlib.contextmanager
def _flock(path: Path, mode: int) -> Iterator[int]:
    """Hold ``flock(mode)`` on ``path`` (blocking) for the block; yields the descriptor."""
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, mode)
        yield fd
    finally:
        os.close(fd)


def _die_with_parent() -> None:
    """Exit at once when the parent process dies (``kill -9`` of the sweep leaves no orphans)."""
    import multiprocessing
    import multiprocessing.connection
    import threading

    parent = multiprocessing.parent_process()
    if parent is None:
        return

    def watch() -> None:
        multiprocessing.connection.wait([parent.sentinel])
        os._exit(1)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def _worker(folder: Path, name: str, settings: SweepSettings, index: int) -> None:
    """One worker process: claim a trial, run it, tell its state; until no work is left."""
    import traceback

    import torch
    from optuna import TrialPruned
    from optuna.trial import TrialState

    _die_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides what Ctrl-C stops
    # The parent's terminate(): exit through Python, whose finalizers unregister the
    # semaphores torch made (a plain SIGTERM death leaves the resource tracker warning of leaks).
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    (folder / "logs").mkdir(exist_ok=True)
    with open(folder / "logs" / f"worker-{index}.log", "a") as log:
        os.dup2(log.fileno(), 1)
        os.dup2(log.fileno(), 2)
    torch.set_num_threads(1)
    print(f"worker {index} pid {os.getpid()}", flush=True)
    with _flock(folder / "sweep.lock", fcntl.LOCK_SH):
        study = open_study(folder, name, settings, create=False)
        dists = distributions(settings)
        while True:
            with _flock(folder / "claim.lock", fcntl.LOCK_EX):
                trial = _claim(study, settings, dists)
            if trial is None:
                return
            try:
                value = run_trial(trial, settings, folder)
            except TrialPruned:
                study.tell(trial, state=TrialState.PRUNED)
            except Exception:
                error = traceback.format_exc()
                print(f"trial {trial.number} failed:\n{error}", flush=True)
                trial_dir = folder / "trials" / str(trial.number)
                trial_dir.mkdir(parents=True, exist_ok=True)
                (trial_dir / "error.txt").write_text(error)
                study.tell(trial, state=TrialState.FAIL)
            else:
                study.tell(trial, value)


class _SweepLock:
    """``sweep.lock``: exclusive while the parent sets the study up, then shared with workers."""

    def __init__(self, folder: Path) -> None:
        self.path = folder / "sweep.lock"
        self.fd: int | None = None

    def exclusive(self, wait_s: float = LOCK_WAIT_S) -> None:
        """Take it exclusively, waiting ``wait_s`` for a killed sweep's workers to exit.

        Raises:
            SweepError: another sweep holds it.
        """
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        deadline = time.monotonic() + wait_s
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() > deadline:
                    holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
                    os.close(fd)
                    raise SweepError(
                        f"{self.path.parent} is in use by sweep pid {holder} (wait for it, or "
                        "stop it with Ctrl-C)"
                    ) from None
                time.sleep(0.2)
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode(), 0)
        self.fd = fd

    def share(self) -> None:
        """Downgrade to a shared hold, which the workers join."""
        assert self.fd is not None
        fcntl.flock(self.fd, fcntl.LOCK_SH)

    def release(self) -> None:
        """Let go of it."""
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None


def _stop_workers(procs: list[Any]) -> None:
    """Terminate the workers and wait for them (kill one that lingers)."""
    for p in procs:
        if p.is_alive():
            p.terminate()
    for p in procs:
        p.join(10)
        if p.is_alive():
            p.kill()
            p.join()


def _watch(study: Any, settings: SweepSettings, procs: list[Any], title: str) -> None:
    """The live table, read from the storage every second, until every worker has exited."""
    import multiprocessing.connection

    from rich.live import Live

    from services.runners.sweep.report import console, live_view

    def view() -> Any:
        trials = records(study.get_trials(deepcopy=False))
        return live_view(trials, settings.keys(), settings.total(), title)

    live = Live(view(), console=console(), auto_refresh=False, transient=False)
    try:
        with live:
            while any(p.is_alive() for p in procs):
                alive = [p.sentinel for p in procs if p.is_alive()]
                multiprocessing.connection.wait(alive, timeout=1.0)
                live.update(view(), refresh=True)
            live.update(view(), refresh=True)
    finally:
        if not live.console.is_terminal:  # a terminal's Live ends its last line, a file's not
            live.console.line()


def _finished(trials: list[Any]) -> int:
    """Points with a COMPLETE or PRUNED trial."""
    return len(_points([t for t in trials if t.state.name in ("COMPLETE", "PRUNED")]))


def evaluation_seeds(settings: SweepSettings) -> str:
    """The final evaluation's seeds, as results.md states them."""
    cfg = _config(settings.preset, settings.sets)
    if cfg.env.id == TRACKING_ENV:
        sets = tracking_sets(settings.episodes)
        spans = ", ".join(f"{s.label} {s.seeds[0]}-{s.seeds[-1]}" for s in sets)
        return (
            f"`protocol_sets(episodes={settings.episodes}, base_seed={SWEEP_BASE_SEED})` "
            f"of {TRACKING_ENV}, policy epsilon {EVAL_EPS}: {spans}"
        )
    seeds = ", ".join(str(s) for s in return_seeds(settings.episodes))
    return (
        f"{settings.episodes} episodes of {cfg.env.id} at epsilon {EVAL_EPS}, reset seeds "
        f"`derive_seed({SWEEP_BASE_SEED}, 'sweep-eval', i)`: {seeds}"
    )


def write_results(study: Any, settings: SweepSettings, folder: Path, name: str) -> list[Any]:
    """``results.md`` and ``results.png``; prints the ranked table; returns the trials."""
    from services.runners.sweep import report

    trials = study.get_trials(deepcopy=False)
    recs = records(trials)
    rows = report.rank(recs)
    cfg = _config(settings.preset, settings.sets)
    tracking = cfg.env.id == TRACKING_ENV
    metric = "discovery rate" if tracking else "return"
    title = f"Sweep {name}: {settings.preset} preset, {settings.sampler} sampler"
    progress = report.progress_line(recs, settings.total())
    text = report.markdown(
        rows,
        settings.keys(),
        title=title,
        metric=metric,
        command=settings.command,
        eval_seeds=evaluation_seeds(settings),
        progress=progress,
    )
    (folder / "results.md").write_text(text)
    report.plot(recs, settings.keys(), folder / "results.png", metric)
    out = report.console()
    out.print(report.rich_table(rows, settings.keys(), title, metric))
    out.print(report.best_line(rows, metric))
    out.print(f"{progress}; wrote {folder / 'results.md'} and {folder / 'results.png'}")
    return trials


def run_sweep(
    name: str, settings: SweepSettings, folder: Path, *, workers: int, resume: bool
) -> int:
    """Run (or resume) a validated sweep in ``folder``; returns the exit code.

    0: every point finished (COMPLETE or PRUNED); 1: some failed (``--resume`` retries them);
    130: stopped by Ctrl-C.

    Raises:
        SweepError: the folder is in use by another sweep.
    """
    import multiprocessing

    folder.mkdir(parents=True, exist_ok=True)
    lock = _SweepLock(folder)
    procs: list[Any] = []
    study = None
    try:
        lock.exclusive()
        saved = folder / "sweep.toml"
        if not saved.exists() or saved.read_text() != settings.to_toml():
            from services.plumbing.rundir import write_atomic

            write_atomic(saved, settings.to_toml())
        study = open_study(folder, name, settings, create=True)
        if resume:
            repair(study, settings)
        lock.share()
        ctx = multiprocessing.get_context("spawn")
        # SIGINT and SIGTERM both stop the sweep cleanly, also when it was started with SIGINT
        # ignored (a background job of a script, nohup): Python then installs no handler.
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.default_int_handler)
        for i in range(workers):
            p = ctx.Process(target=_worker, args=(folder, name, settings, i), name=f"sweep-{i}")
            p.start()
            procs.append(p)
        _watch(study, settings, procs, f"sweep {name} ({folder})")
    except KeyboardInterrupt:
        _stop_workers(procs)
        if study is None:
            return 130
        fail_running(study)
        done = _finished(study.get_trials(deepcopy=False))
        typer.echo(
            f"sweep stopped: {done} of {settings.total()} trials finished; continue with "
            f"{_resume_hint(name, folder)}"
        )
        return 130
    finally:
        lock.release()
    for i, p in enumerate(procs):
        if p.exitcode:
            log = folder / "logs" / f"worker-{i}.log"
            typer.echo(f"sweep: worker {i} exited with code {p.exitcode} (see {log})", err=True)
    trials = write_results(study, settings, folder, name)
    failed = settings.total() - _finished(trials)
    if failed:
        typer.echo(
            f"sweep: {failed} trials did not finish (see {folder}/trials/<number>/error.txt); "
            f"{_resume_hint(name, folder)} retries them",
            err=True,
        )
        return 1
    return 0


def _resume_hint(name: str, folder: Path) -> str:
    """The command that continues this sweep."""
    again = f"adfq-train sweep {name} --resume"
    if folder != Path("runs") / "sweeps" / name:
        again += f" --run-dir {shlex.quote(str(folder))}"
    return again
