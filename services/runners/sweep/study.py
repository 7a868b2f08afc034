"""The Optuna study of a sweep: distributions, the sampler, claiming trials under a lock,
and repairing a killed sweep's trials on ``--resume``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

from services.runners.sweep.report import TrialRecord
from services.runners.sweep.space import (
    DEFAULT_TPE_TRIALS,
    PRUNE_STARTUP_TRIALS,
    SEED,
    SweepSettings,
    encode,
)

if TYPE_CHECKING:
    import optuna


def distributions(settings: SweepSettings) -> dict[str, Any]:
    """Optuna distributions of every parameter and the seed (what ``study.ask`` suggests)."""
    from optuna.distributions import (
        CategoricalDistribution,
        FloatDistribution,
        IntDistribution,
    )

    out: dict[str, Any] = {
        k: CategoricalDistribution([encode(v) for v in vs]) for k, vs in settings.grid.items()
    }
    for key, p in settings.tpe.items():
        if p.choices is not None:
            out[key] = CategoricalDistribution([encode(v) for v in p.choices])
        elif p.integer():
            out[key] = IntDistribution(int(p.low), int(p.high), log=p.log, step=int(p.step or 1))
        else:
            out[key] = FloatDistribution(float(p.low), float(p.high), log=p.log, step=p.step)
    out[SEED] = CategoricalDistribution(list(range(settings.seeds)))
    return out


def _sampler(settings: SweepSettings) -> optuna.samplers.BaseSampler:
    """``GridSampler`` over params x seeds that leaves stopping to the sweep, or TPE."""
    from optuna.samplers import GridSampler, TPESampler

    if settings.sampler == "tpe":
        return TPESampler(seed=0)

    class SweepGridSampler(GridSampler):
        """Stops nothing after a trial: a failed trial is no finished point to the sweep."""

        def after_trial(self, study: Any, trial: Any, state: Any, values: Any) -> None:
            """Leave the decision that the grid is done to ``_claim``."""

    space = {k: [encode(v) for v in vs] for k, vs in settings.grid.items()}
    return SweepGridSampler({**space, SEED: list(range(settings.seeds))}, seed=0)


def open_study(folder: Path, name: str, settings: SweepSettings, *, create: bool) -> Any:
    """The sweep's study in ``folder/study.db`` (created when ``create``, else loaded)."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = optuna.storages.RDBStorage(
        f"sqlite:///{(folder / 'study.db').resolve()}",
        engine_kwargs={"connect_args": {"timeout": 60}},
    )
    pruner = optuna.pruners.MedianPruner(
        n_startup_trials=PRUNE_STARTUP_TRIALS, n_warmup_steps=settings.steps // 2
    )
    if create:
        return optuna.create_study(
            storage=storage,
            study_name=name,
            direction="maximize",
            sampler=_sampler(settings),
            pruner=pruner,
            load_if_exists=True,
        )
    return optuna.load_study(
        study_name=name, storage=storage, sampler=_sampler(settings), pruner=pruner
    )


def _attrs(assignment: int, seed: int, params: dict[str, Any]) -> dict[str, Any]:
    """The user attributes that name a trial's point: assignment number, ``"<number>/<seed>"``
    and the stored parameters (JSON, what a queued trial does not show yet)."""
    return {
        "assignment": assignment,
        "point": f"{assignment}/{seed}",
        "params": json.dumps(params, sort_keys=True),
    }


def _points(trials: list[Any]) -> set[str]:
    """The points (``"<assignment>/<seed>"``) these trials stand for."""
    return {t.user_attrs["point"] for t in trials if "point" in t.user_attrs}


def _claim(study: Any, settings: SweepSettings, dists: dict[str, Any]) -> Any:
    """The next trial to run, or None when no work is left; call under the claim lock.

    Queued trials first; then a new grid point while some point has no trial, or a new TPE
    draw (seed 0, its other seeds queued with it) while fewer than ``trials`` were drawn.
    Draw k samples with ``TPESampler(seed=k)`` on the study's history, so whichever process
    makes it, the same history gives the same draw (one sampler seeded 0 in every process
    would repeat the same random start-up draws in each).
    """
    from optuna.samplers import TPESampler
    from optuna.trial import TrialState

    trials = study.get_trials(deepcopy=False)
    drawn = {t.user_attrs["assignment"] for t in trials if "assignment" in t.user_attrs}
    if not any(t.state == TrialState.WAITING for t in trials):
        if settings.sampler == "grid" and len(_points(trials)) >= settings.total():
            return None
        if settings.sampler == "tpe":
            if len(drawn) >= (settings.trials or DEFAULT_TPE_TRIALS):
                return None
            study.sampler = TPESampler(seed=max(drawn, default=-1) + 1)
            study.enqueue_trial({SEED: 0})
    trial = study.ask(dists)
    if "point" not in trial.user_attrs:
        params = {k: v for k, v in trial.params.items() if k != SEED}
        if settings.sampler == "grid":
            number = settings.combos().index(params)
        else:
            number = max(drawn, default=-1) + 1
        for key, value in _attrs(number, int(trial.params[SEED]), params).items():
            trial.set_user_attr(key, value)
        for seed in range(1, settings.seeds) if settings.sampler == "tpe" else ():
            study.enqueue_trial({**params, SEED: seed}, user_attrs=_attrs(number, seed, params))
    return trial


def fail_running(study: Any) -> int:
    """Mark every RUNNING trial FAIL (its process is gone); returns how many."""
    from optuna.trial import TrialState

    running = study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))
    for t in running:
        study.tell(t.number, state=TrialState.FAIL, skip_if_finished=True)
    return len(running)


def repair(study: Any, settings: SweepSettings) -> int:
    """Resume: fail RUNNING trials, queue every point without a finished or queued trial.

    The points are the grid's, or each drawn TPE assignment x seed. Returns how many were
    queued.
    """
    from optuna.trial import TrialState

    fail_running(study)
    trials = study.get_trials(deepcopy=False)
    kept = (TrialState.COMPLETE, TrialState.PRUNED, TrialState.WAITING)
    settled = _points([t for t in trials if t.state in kept])
    if settings.sampler == "grid":
        assignments = dict(enumerate(settings.combos()))
    else:
        assignments = {
            t.user_attrs["assignment"]: json.loads(t.user_attrs["params"])
            for t in trials
            if "params" in t.user_attrs
        }
    queued = 0
    for number, params in sorted(assignments.items()):
        for seed in range(settings.seeds):
            if f"{number}/{seed}" not in settled:
                study.enqueue_trial({**params, SEED: seed}, user_attrs=_attrs(number, seed, params))
                queued += 1
    return queued


def records(trials: list[Any]) -> list[TrialRecord]:
    """The trials as the reports read them."""
    out = []
    for t in trials:
        params = dict(t.params) or json.loads(t.user_attrs.get("params", "{}"))
        seed = params.pop(SEED, None)
        if seed is None and "point" in t.user_attrs:
            seed = int(t.user_attrs["point"].split("/")[1])
        steps = sorted(t.intermediate_values)
        last = (steps[-1], t.intermediate_values[steps[-1]]) if steps else None
        value = t.value if t.state.name == "COMPLETE" else None
        out.append(TrialRecord(t.number, t.state.name, params, seed, value, last, t.user_attrs))
    return out
