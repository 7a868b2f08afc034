"""``adfq-train sweep``: space parsing and the results table as pure functions, then the real
command as a subprocess (Optuna on SQLite, spawned workers, kill -9, Ctrl-C, --resume)."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
import tomllib
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from services.runners.sweep import (
    SweepError,
    SweepSettings,
    build_settings,
    parse_grid_option,
    read_space_file,
    validate,
)
from services.runners.sweep.report import TrialRecord, markdown, rank
from tests.services.runners.test_tensorboard import read_scalars

ROOT = Path(__file__).resolve().parents[3]
FINISHED = ("COMPLETE", "PRUNED")
TINY = [
    "--preset",
    "cartpole",
    "--steps",
    "400",
    "--set",
    "learner.learning_starts=100",
    "--set",
    "evaluator.every_steps=200",
    "--episodes",
    "1",
]


def _sweep(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "services.cli", "sweep", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def _start(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "services.cli", "sweep", *args],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _point(trial: Any) -> tuple:
    """A trial's grid point: its parameters with the seed."""
    return tuple(sorted(trial.params.items()))


def _trials(folder: Path, name: str) -> list:
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = f"sqlite:///{folder / 'study.db'}"
    return optuna.load_study(study_name=name, storage=storage).get_trials(deepcopy=False)


def _wait_for(folder: Path, name: str, ready: Callable[[list], bool], timeout: float = 120) -> list:
    """Poll the study until ``ready(trials)``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        # Workers start once the sweep has made its study: reading earlier could make study.db.
        if (folder / "logs").exists():
            trials = _trials(folder, name)
            if ready(trials):
                return trials
        time.sleep(0.2)
    raise AssertionError(f"study {name} never got there")


# ---- pure parts ----------------------------------------------------------------------------


def test_grid_options_parse_as_toml_literals() -> None:
    assert parse_grid_option("learner.lr=1e-3,5e-4") == ("learner.lr", [1e-3, 5e-4])
    assert parse_grid_option("learner.target_update_every=50,100")[1] == [50, 100]
    assert parse_grid_option("algo.policy=egreedy,thompson")[1] == ["egreedy", "thompson"]
    assert parse_grid_option("net.hidden=[64],[32, 32]")[1] == [[64], [32, 32]]
    assert parse_grid_option('env.kwargs.map_name="a,b",c')[1] == ["a,b", "c"]
    assert parse_grid_option("replay.prioritized=true,false")[1] == [True, False]
    for bad in ("learner.lr", "=1,2", "learner.lr=", "learner.lr=1,,2"):
        with pytest.raises(SweepError, match="--grid"):
            parse_grid_option(bad)


def test_space_file_reads_grid_and_tpe_tables(tmp_path: Path) -> None:
    path = tmp_path / "space.toml"
    path.write_text(
        '[grid]\n"algo.noise_var" = [0.0, 0.01, 1.0]\nlearner.batch_size = [32, 64]\n'
        '[tpe]\n"learner.lr" = {low = 1e-4, high = 3e-3, log = true}\n'
        '"learner.target_update_every" = {choices = [50, 500]}\n'
    )
    grid, tpe = read_space_file(path)
    assert grid == {"algo.noise_var": [0.0, 0.01, 1.0], "learner.batch_size": [32, 64]}
    assert tpe["learner.lr"].log and not tpe["learner.lr"].integer()
    assert tpe["learner.target_update_every"].choices == [50, 500]


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ("grid = [", "not valid TOML"),
        ('[grd]\n"a.b" = [1]\n', "unknown section [grd]"),
        ('[grid]\n"learner.lr" = []\n', "non-empty list"),
        ('[tpe]\n"learner.lr" = {low = 1e-3}\n', "give low and high"),
        ('[tpe]\n"learner.lr" = {low = 0.0, high = 1.0, log = true}\n', "low > 0"),
        ('[tpe]\n"learner.lr" = {low = 1.0, high = 2.0, bogus = 1}\n', "unknown field"),
    ],
)
def test_a_bad_space_file_is_one_reason(tmp_path: Path, text: str, reason: str) -> None:
    path = tmp_path / "space.toml"
    path.write_text(text)
    with pytest.raises(SweepError) as err:
        read_space_file(path)
    assert reason in str(err.value) and "\n" not in str(err.value)


def _settings(**kw: Any) -> SweepSettings:
    args = dict(
        preset="cartpole",
        sampler="grid",
        grid_options=[],
        space_file=None,
        sets=[],
        seeds=2,
        steps=None,
        episodes=1,
        trials=None,
    )
    return build_settings(**{**args, **kw})


def test_settings_resolve_and_round_trip_through_toml(tmp_path: Path) -> None:
    grid = _settings(grid_options=["learner.lr=1e-3,5e-4", "learner.target_update_every=50,100"])
    assert grid.total() == 8 and grid.steps == 200_000 and grid.trials is None
    assert SweepSettings.model_validate(tomllib.loads(grid.to_toml())) == grid
    validate(grid)
    space = tmp_path / "space.toml"
    space.write_text(
        '[grid]\n"algo.noise_var" = [0.0, 1.0]\n[tpe]\n"learner.lr" = {low = 1e-4, high = 1e-3}\n'
    )
    tpe = _settings(sampler="tpe", space_file=space, trials=3)
    assert tpe.keys() == ["algo.noise_var", "learner.lr"] and tpe.total() == 6
    assert _settings(space_file=space).keys() == ["algo.noise_var"]  # a grid ignores [tpe]
    with pytest.raises(SweepError, match="--trials"):
        _settings(grid_options=["learner.lr=1e-3"], trials=3)
    with pytest.raises(SweepError, match="seed: set by the sweep"):
        _settings(grid_options=["seed=1,2"])
    with pytest.raises(SweepError, match="empty"):
        _settings()


def test_validation_names_the_key_and_the_combination() -> None:
    with pytest.raises(SweepError, match=r"^algo\.noise_vr: unknown field"):
        validate(_settings(grid_options=["algo.noise_vr=1,2"]))
    with pytest.raises(SweepError, match=r"^learner\.lr: must be > 0"):
        validate(_settings(grid_options=["learner.lr=1e-3,-1"]))


def _rec(
    number: int, state: str, lr: float, seed: int, value: float | None = None, **attrs: float
) -> TrialRecord:
    return TrialRecord(number, state, {"learner.lr": lr}, seed, value, attrs=attrs)


def test_trials_group_by_assignment_and_rank_by_mean() -> None:
    recs = [
        _rec(0, "COMPLETE", 1e-3, 0, 10.0),
        _rec(1, "COMPLETE", 5e-4, 0, 20.0),
        _rec(2, "PRUNED", 1e-3, 1),
        _rec(3, "COMPLETE", 5e-4, 1, 30.0),
        _rec(4, "FAIL", 1e-4, 0),
        _rec(5, "COMPLETE", 5e-4, 1, 99.0),  # a second result of seed 1: not counted again
        _rec(6, "RUNNING", 1e-3, 1),
    ]
    rows = rank(recs)
    assert [r.params["learner.lr"] for r in rows] == [5e-4, 1e-3, 1e-4]
    best = rows[0]
    assert best.values == [20.0, 30.0] and best.seeds == [0, 1] and best.mean == 25.0
    assert best.sd == pytest.approx(7.0711, abs=1e-4)
    assert (rows[1].mean, rows[1].sd, rows[1].pruned) == (10.0, None, 1)
    assert rows[2].mean is None
    text = markdown(
        rows,
        ["learner.lr"],
        title="t",
        metric="return",
        command="adfq-train sweep t",
        eval_seeds="s",
        progress="p",
    )
    assert "| 1 | 0.0005 | 25.000 ± 7.071 | 2 | 0 |" in text
    assert "| 2 | 0.001 | 10.000 | 1 | 1 |" in text
    assert "Best: learner.lr = 0.0005 (return 25.000 ± 7.071 over 2 seeds)." in text


def test_tracking_rows_carry_the_per_set_discovery_rates() -> None:
    rates = {"navigation/train/discovery": 0.5, "discovery/unseen/discovery": 1.0}
    rows = rank([_rec(0, "COMPLETE", 1e-3, 0, 0.4, **rates), _rec(1, "COMPLETE", 1e-3, 1, 0.6)])
    assert rows[0].sets["navigation/train"] == 0.5 and rows[0].sets["navigation/unseen"] is None
    text = markdown(
        rows, ["learner.lr"], title="t", metric="m", command="c", eval_seeds="s", progress="p"
    )
    assert "navigation/train discovery" in text.splitlines()[4]


# ---- the command ---------------------------------------------------------------------------


def _cli(*args: str) -> Any:
    """The real command, in this process (it exits before anything runs)."""
    from typer.testing import CliRunner

    from services.cli import app

    return CliRunner().invoke(app, ["sweep", *args])


def test_bad_search_spaces_exit_2_naming_the_key(tmp_path: Path) -> None:
    folder = tmp_path / "bad"
    out = _cli("t", *TINY, "--grid", "algo.noise_vr=1,2", "--run-dir", str(folder))
    assert out.exit_code == 2 and "algo.noise_vr" in out.stderr
    out = _cli("t", *TINY, "--grid", "learner.lr=-1", "--run-dir", str(folder))
    assert out.exit_code == 2 and "learner.lr" in out.stderr
    assert out.stderr.strip() == "sweep: learner.lr: must be > 0 (got -1)"
    assert not folder.exists()
    folder.mkdir()
    settings = _settings(grid_options=["learner.lr=1e-3"])
    (folder / "sweep.toml").write_text(settings.to_toml())
    out = _cli("t", *TINY, "--grid", "learner.lr=1e-3", "--run-dir", str(folder))
    assert out.exit_code == 2 and "add --resume" in out.stderr
    out = _cli("t", "--resume", "--seeds", "3", "--run-dir", str(folder))
    assert out.exit_code == 2 and "--seeds" in out.stderr
    out = _cli("t", "--resume", "--grid", "learner.lr=1e-4", "--run-dir", str(folder))
    assert out.exit_code == 2 and "--grid/--space" in out.stderr
    out = _cli("t", "--resume", "--run-dir", str(tmp_path / "none"))
    assert out.exit_code == 2 and "holds no sweep" in out.stderr


def test_a_bad_value_exits_2_from_the_real_entry_point(tmp_path: Path) -> None:
    out = _sweep("t", *TINY, "--grid", "algo.noise_vr=1,2", "--run-dir", str(tmp_path / "x"))
    assert out.returncode == 2
    assert out.stderr.strip() == "sweep: algo.noise_vr: unknown field (got 1)"


@pytest.mark.slow
def test_a_tiny_cartpole_grid_runs_every_point_once(tmp_path: Path) -> None:
    folder = tmp_path / "grid"
    out = _sweep(
        "t",
        "--preset",
        "cartpole",
        "--grid",
        "learner.lr=1e-3,5e-4",
        "--grid",
        "learner.target_update_every=50,100",
        "--seeds",
        "2",
        "--steps",
        "600",
        "--set",
        "learner.learning_starts=100",
        "--set",
        "evaluator.every_steps=300",
        "--episodes",
        "2",
        "--workers",
        "2",
        "--run-dir",
        str(folder),
        timeout=240,
    )
    assert out.returncode == 0, out.stderr + out.stdout
    trials = _trials(folder, "t")
    assert len(trials) == 8 and all(t.state.name in FINISHED for t in trials)
    assert len({_point(t) for t in trials}) == 8
    lines = (folder / "results.md").read_text().splitlines()
    rows = [line for line in lines if line.startswith("| ") and line[2].isdigit()]
    assert [r.split(" | ")[0] for r in rows] == ["| 1", "| 2", "| 3", "| 4"]
    for row in rows:  # rank | lr | target_update_every | mean ± SD | seeds | pruned |
        cells = row.strip("| ").split(" | ")
        assert int(cells[4]) + int(cells[5]) == 2, row
    assert any(line.startswith("Best: ") for line in lines)
    assert (folder / "results.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (folder / "trials" / "0" / "config.toml").is_file()
    assert "eval/return_mean" in read_scalars(folder / "trials" / "0" / "tensorboard")
    assert "Best: " in out.stdout


@pytest.mark.slow
def test_a_killed_sweep_resumes_without_rerunning_finished_trials(tmp_path: Path) -> None:
    folder = tmp_path / "k"
    # Six points on one worker: after the kill at the first COMPLETE, the resumed sweep still
    # has several trials ahead when Ctrl-C reaches it (with four, it could finish first).
    lrs = "learner.lr=1e-3,5e-4,2e-4"
    args = ["k", *TINY, "--grid", lrs, "--seeds", "2", "--run-dir", str(folder)]
    first = _start(*args)
    try:
        _wait_for(folder, "k", lambda ts: any(t.state.name == "COMPLETE" for t in ts))
    finally:
        first.kill()  # SIGKILL: no cleanup, the running trial stays RUNNING
        first.communicate()
    orphan = int((folder / "logs" / "worker-0.log").read_text().split("pid ")[1].split()[0])
    deadline = time.monotonic() + 10
    while _alive(orphan) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _alive(orphan), "the worker outlived its killed parent"
    before = _trials(folder, "k")
    complete = {t.number: t.value for t in before if t.state.name == "COMPLETE"}
    last = max(t.number for t in before)

    # Ctrl-C in the middle of the resumed sweep: exit 130, nothing left RUNNING.
    second = _start("k", "--resume", "--run-dir", str(folder))
    try:
        _wait_for(
            folder, "k", lambda ts: any(t.number > last and t.state.name == "RUNNING" for t in ts)
        )
        second.send_signal(signal.SIGINT)
        stdout, _ = second.communicate(timeout=60)
    finally:
        if second.poll() is None:
            second.kill()
    assert second.returncode == 130
    assert (
        "sweep stopped: " in stdout and f"adfq-train sweep k --resume --run-dir {folder}" in stdout
    )
    assert not [t for t in _trials(folder, "k") if t.state.name == "RUNNING"]

    out = _sweep("k", "--resume", "--run-dir", str(folder), timeout=240)
    assert out.returncode == 0, out.stderr + out.stdout
    after = _trials(folder, "k")
    finished = Counter(_point(t) for t in after if t.state.name in FINISHED)
    assert len(finished) == 6 and set(finished.values()) == {1}
    by_number = {t.number: t for t in after}
    for number, value in complete.items():
        assert by_number[number].state.name == "COMPLETE" and by_number[number].value == value
    assert all(t.state.name in (*FINISHED, "FAIL") for t in after)


def _alive(pid: int) -> bool:
    """Whether a process runs (an exited orphan may linger as a zombie until it is reaped)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def test_a_tracking_trial_is_scored_on_its_own_env_options() -> None:
    """A trial that changes the observation (side_patch_ahead) is played on that observation."""
    from envs.tracking.visitmap import patch_centres
    from services.runners.sweep.trial import _tracking_metric

    centres: set[tuple] = set()

    class Still:
        def reset(self, env: Any) -> None:
            centres.add(tuple(map(tuple, env.unwrapped.patch_centres)))

        def act(self, obs: Any) -> int:
            return 0

    metric, attrs = _tracking_metric(Still(), 1, {"side_patch_ahead": 5.0})
    assert centres == {tuple(map(tuple, patch_centres(5.0)))}
    assert 0.0 <= metric <= 1.0 and "discovery/unseen/discovery" in attrs
