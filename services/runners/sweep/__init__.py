"""``adfq-train sweep``: a hyperparameter sweep over the project's run configs, on Optuna.

Why: the thesis's settings were tuned by hand; a sweep runs many small inline trainings and
ranks parameter assignments by a metric measured on evaluation seeds of their own
(``SWEEP_BASE_SEED``), so choosing hyperparameters never sees the episodes of the final
tables (base seed 0) or of the later confirmation runs.

The search space is ``--set`` paths (``algo.noise_var``, ``env.kwargs.p_blocked``): repeated
``--grid key=v1,v2`` (TOML literals, as ``--set`` values) or ``--space FILE.toml`` with a
``[grid]`` table of lists and a ``[tpe]`` table of ``{low, high, log, step}`` ranges or
``{choices}``. ``--set`` overrides are fixed for every trial; a trial's config is
``load_config(None, [*sets, *params, seed, total_steps], base=preset)``. Every key and value
(and, for a grid, every combination) is validated before anything runs; a bad one is one line
naming the key and exit 2.

One Optuna trial is one (assignment, seed): an inline training run
(``services.runners.inline.train``) in ``trials/<number>/`` that reports the evaluator's
headline metric at each evaluation to a ``MedianPruner``, then an evaluation of its final
weights, the trial's value (maximised): for ``adfq/ATTN-v0`` the mean discovery rate of the
four navigation/discovery sets of ``protocol_sets(base_seed=SWEEP_BASE_SEED)`` (every set's
discovery rate, collisions and J-bar, also of ``in-sight/q=0.02``, kept as user attributes);
otherwise the mean return of ``--episodes`` episodes. ``--sampler grid`` runs every
combination x seed with ``GridSampler``; ``--sampler tpe`` draws ``--trials`` assignments with
TPE (draw k with ``TPESampler(seed=k)``, so the first is ``seed=0``; ``[grid]`` entries become
categoricals; integer bounds give an integer range, write ``0.0`` for a float one): each draw
is the seed-0 trial, and the assignment's other seeds are queued with its parameters at once.

Processes: the parent validates, saves ``sweep.toml``, creates ``study.db`` (SQLite) and shows
a live table read from it every second; ``--workers`` spawned processes claim trials one at a
time under a file lock (``study.ask`` with every parameter suggested, so a claimed point is
visible at once) and report with ``study.tell``. Not ``study.optimize``: its loop creates the
next trial before any callback can look, so two workers can both take the last grid point
(``GridSampler``'s documented caveat), and ``GridSampler``'s own stop counts a failed trial as
done; here the sweep decides that no work is left, under the lock.

Stopping: Ctrl-C terminates the workers, marks their trials FAIL and exits 130. A sweep killed
outright leaves trials RUNNING; ``--resume`` marks them FAIL and queues (``enqueue_trial``)
every point without a COMPLETE, PRUNED or queued trial, so finished trials are never rerun.
Workers exit when their parent dies (they watch its sentinel), and ``sweep.lock``, exclusive
for the parent while it repairs the study and shared with its workers afterwards, keeps a
second sweep out of a live folder.
"""

from __future__ import annotations

from services.runners.sweep.command import command
from services.runners.sweep.space import (
    SWEEP_BASE_SEED,
    SweepError,
    SweepSettings,
    TpeParam,
    build_settings,
    parse_grid_option,
    read_space_file,
    validate,
)
from services.runners.sweep.workers import run_sweep

__all__ = [
    "SWEEP_BASE_SEED",
    "SweepError",
    "SweepSettings",
    "TpeParam",
    "build_settings",
    "command",
    "parse_grid_option",
    "read_space_file",
    "run_sweep",
    "validate",
]
