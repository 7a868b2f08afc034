"""Watching a run: the web dashboard in a real headless Chromium, `watch --once` and `plot`.

One short real launch (ATTN target tracking, small: 1 actor, 40-step episodes, a 64 x 64
network; real Zenoh on loopback) serves every test of the module. The page groups its panels
by question, draws the thesis's rates as reference lines and shows the evaluator's episode
pictures. The browser is Debian's chromium driven by Selenium through Debian's chromedriver
(installed with apt when missing; the browser test is skipped, with the reason printed, only
when that install fails).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import statistics
import subprocess
import time
import urllib.request
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest
from typer.testing import CliRunner

from services.cli import app
from services.plumbing.recording import read_messages, recording_files
from services.plumbing.transport import free_port
from tests.services.helpers import FAST, cli, launch_state, start_launch, wait_for

pytestmark = pytest.mark.slow

APT = (
    "apt-get update -qq && DEBIAN_FRONTEND=noninteractive "
    "apt-get install -y -qq chromium chromium-driver"
)
SMALL_TRACKING = [
    *("--set", "env.kwargs.episode_len=40", "--set", "net.hidden=[64,64]"),
    *("--set", "evaluator.protocol_episodes=1", "--set", "learner.train_freq=2"),
]
"""The `attn` preset made cheap: short episodes, a small network, one episode per set."""
SCREENSHOT_COPY = "ADFQ_DASHBOARD_SCREENSHOT"
"""Set to a path to keep a copy of the screenshot (how docs/dashboard.png was made)."""


def _browser_paths() -> tuple[str, str] | None:
    browser, driver = shutil.which("chromium"), shutil.which("chromedriver")
    return (browser, driver) if browser and driver else None


@pytest.fixture(scope="session")
def chromium() -> tuple[str, str]:
    """(chromium, chromedriver) paths; installs Debian's packages when they are missing."""
    found = _browser_paths()
    if found is None:
        done = subprocess.run(["bash", "-c", APT], capture_output=True, text=True, timeout=900)
        found = _browser_paths()
        if found is None:
            reason = f"chromium could not be installed ({APT!r}: {done.stderr.strip()[-300:]})"
            print(reason)
            pytest.skip(reason)
    return found


@dataclass
class LiveRun:
    """A running launch serving its dashboard at `url`; `stop()` ends it (idempotent)."""

    run_dir: Path
    state: dict
    url: str
    stop: Callable[[], None]


@pytest.fixture(scope="module")
def live_run(tmp_path_factory):
    """A running tracking launch (1 actor, small) with its dashboard (`launch --dashboard`)."""
    root = tmp_path_factory.mktemp("dash")
    run_dir = root / "run"
    port = free_port()
    proc = start_launch(
        run_dir,
        *("--actors", "1", "--preset", "attn", "--minutes", "3"),
        *("--dashboard", "--dashboard-port", str(port)),
        *FAST,
        *SMALL_TRACKING,
    )

    def stop() -> None:
        if proc.poll() is None:
            _stop_fast(proc, run_dir)

    try:
        state = wait_for(lambda: launch_state(run_dir), 60, "launch.json")
        url = f"http://127.0.0.1:{port}/"
        wait_for(lambda: _get_json(url + "api/runs"), 60, "the dashboard to answer")
        yield LiveRun(run_dir, state, url, stop)
    finally:
        stop()


def _stop_fast(proc: subprocess.Popen, run_dir) -> None:
    """kill -9 the launcher: its services get SIGHUP together (parent-death signal) and stop
    at once, rather than one role after another (the ordered stop is test_launch's)."""
    state = launch_state(run_dir) or {"services": {}}
    proc.kill()
    proc.wait(timeout=30)
    pids = [s["pid"] for s in state["services"].values() if s.get("pid")]

    def gone() -> bool:
        for pid in pids:
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                continue
            return False
        return True

    wait_for(gone, 60, "the services to stop", interval=0.2)


def _recorded_since(run_dir, age_s: float) -> int | None:
    """The time (ns) of replay's oldest recorded stats if older than `age_s`, else None."""
    times = [
        t
        for path in recording_files(run_dir / "recordings", "replay-0")
        for _, t, _ in read_messages(path, topics={"/stats/replay/0"})
    ]
    oldest = min(times, default=None)
    return oldest if oldest is not None and time.time_ns() - oldest > age_s * 1e9 else None


def _get_json(url: str):
    try:
        with urllib.request.urlopen(url, timeout=2) as reply:
            return json.loads(reply.read())
    except OSError:
        return None


def _driver(paths: tuple[str, str]):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = paths[0]
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage"):
        options.add_argument(arg)
    options.add_argument("--window-size=1400,1300")
    return webdriver.Chrome(service=Service(paths[1]), options=options)


def _js(driver, expr: str):
    return driver.execute_script(f"return {expr};")


def _row(driver, name: str) -> dict | None:
    return _js(
        driver,
        f"(r => r && {{alive: r.dataset.alive, restarts: +r.dataset.restarts}})"
        f"(document.querySelector('tr[data-service=\"{name}\"]'))",
    )


def _points(driver, chart: str) -> int:
    return _js(
        driver,
        f"+(document.querySelector('[data-chart=\"{chart}\"]') || {{dataset: {{}}}})"
        ".dataset.points || 0",
    )


def _panel(driver, panel: str) -> dict:
    return _js(
        driver,
        f"(e => e ? {{...e.dataset, group: e.closest('.group').dataset.group, "
        f"canvas: e.querySelectorAll('canvas').length}} : null)"
        f"(document.querySelector('[data-panel=\"{panel}\"]'))",
    ) or {"points": "0"}


def _check_grouped_panels_and_episode(driver) -> None:
    """The questions' groups, the rates with their thesis lines, and the episode slider."""
    headings = _js(driver, "[...document.querySelectorAll('.group h2')].map(h => h.textContent)")
    for question in ("Is it learning?", "How is training going?", "Is the system healthy?"):
        assert question in headings
    wait_for(lambda: int(_panel(driver, "discovery")["points"]) >= 8, 90, "two evaluations")
    rates = _panel(driver, "discovery")
    assert rates["group"] == "learning" and rates["canvas"]
    assert rates["references"] == "4" and rates["bands"] == "4"
    lines = _js(
        driver,
        "(p => p.series.map((s, i) => [s.label, p.data[i]]).filter(([l]) => /thesis/.test(l)))"
        "(window.adfq.panels.discovery.plot)",
    )
    assert sorted({label for label, _ in lines}) == ["thesis ATTN 93 %", "thesis ATTN 96 %"]
    assert all(len(set(ys)) == 1 and ys[0] in (93, 96) for _, ys in lines)
    legend = _js(
        driver,
        "[...document.querySelectorAll('[data-panel=\"discovery\"] .u-legend .u-series')]"
        ".filter(r => r.style.display !== 'none').map(r => r.textContent)",
    )
    assert any("thesis ATTN 96 %" in row for row in legend), legend
    assert not any("SD" in row for row in legend), "the bands' edges are listed in the legend"
    shown = (("loss", "training"), ("q_sigma", "training"), ("training_found", "training"))
    for panel, group in (*shown, ("steps", "health")):
        wait_for(lambda p=panel: int(_panel(driver, p)["points"]) > 0, 30, f"points on {panel}")
        assert _panel(driver, panel)["group"] == group
    assert not _js(driver, "document.getElementById('raw').open")
    assert not _js(driver, "document.querySelectorAll('#charts canvas').length")

    frames = wait_for(lambda: _js(driver, "window.adfq.frames.length") >= 2 or None, 90, "pictures")
    assert frames
    image = "document.getElementById('episode-img')"
    wait_for(lambda: _js(driver, f"{image}.complete && {image}.naturalWidth") >= 200, 20, "a PNG")
    newest = _js(driver, "window.adfq.frames.at(-1).seq")
    assert _js(driver, f"+{image}.dataset.seq") == newest
    _js(
        driver,
        "(s => { s.value = 0; s.dispatchEvent(new Event('input')); })"
        "(document.getElementById('episode-slider'))",
    )
    assert _js(driver, f"+{image}.dataset.seq") == _js(driver, "window.adfq.frames[0].seq")
    assert "episode 1" in _js(driver, "document.getElementById('episode-caption').textContent")
    _js(driver, "document.getElementById('raw').open = true")
    raw = "document.querySelectorAll('[data-chart=\"actor_rate\"] canvas').length"
    wait_for(lambda: _js(driver, raw), 10, "the raw charts drawn once opened")
    _js(driver, "document.getElementById('raw').open = false")


def test_dashboard_shows_the_run_live_and_a_restart(live_run, chromium, tmp_path):
    run_dir, state, url = live_run.run_dir, live_run.state, live_run.url
    driver, late = _driver(chromium), None
    try:
        driver.get(url)
        wait_for(lambda: _points(driver, "actor_rate") >= 3, 60, "actor throughput points")
        _check_grouped_panels_and_episode(driver)
        first = wait_for(
            lambda: _js(
                driver,
                "[...document.querySelectorAll('[data-chart^=\"eval/\"]')]"
                ".filter(e => +e.dataset.points > 0).map(e => e.dataset.chart)",
            ),
            60,
            "an evaluation point",
        )
        assert "eval/return_mean" in first
        for chart in ("replay_rate", "learner_rate", "replay_size", "loss", "returns"):
            wait_for(lambda c=chart: _points(driver, c) > 0, 30, f"points on {chart}")
        before = _points(driver, "actor_rate")
        wait_for(lambda: _points(driver, "actor_rate") > before, 10, "new points arriving")
        assert _row(driver, "actor/0") == {"alive": "true", "restarts": 0}

        # Once replay's recording holds stats older than a live feed could bring (it flushes
        # every 10 s), kill the actor; meanwhile a second dashboard starts and must get that
        # history from the MCAP files.
        recorded = wait_for(lambda: _recorded_since(run_dir, 5.0), 60, "recorded replay stats")
        os.kill(state["services"]["actor/0"]["pid"], signal.SIGKILL)
        late_port, started_ns = free_port(), time.time_ns()
        late_log = open(tmp_path / "late-dashboard.log", "wb")  # noqa: SIM115
        late = subprocess.Popen(
            cli("dashboard", "--run-dir", str(run_dir), "--port", str(late_port)),
            stdout=late_log,
            stderr=subprocess.STDOUT,
        )
        wait_for(
            lambda: _row(driver, "actor/0")["alive"] == "false",
            15,
            "actor/0 shown dead",
            interval=0.1,
        )
        wait_for(
            lambda: _row(driver, "actor/0") == {"alive": "true", "restarts": 1},
            60,
            "actor/0 shown restarted",
            interval=0.2,
        )
        wait_for(lambda: _points(driver, "actor_rate") > before + 2, 30, "the restarted actor")
        assert _js(driver, "window.adfq.snapshots") == 1, "the page reloaded its history"

        shot = tmp_path / "dashboard.png"
        driver.save_screenshot(str(shot))
        assert shot.stat().st_size > 20_000
        if os.environ.get(SCREENSHOT_COPY):
            shutil.copy(shot, os.environ[SCREENSHOT_COPY])
        lags = sorted(_js(driver, "window.adfq.lags"))
        print(
            f"dashboard lag over {len(lags)} points: median {statistics.median(lags):.0f} ms, "
            f"p95 {lags[int(0.95 * (len(lags) - 1))]:.0f} ms, max {lags[-1]:.0f} ms"
        )
        assert lags and statistics.median(lags) < 5_000

        later = f"http://127.0.0.1:{late_port}/"
        body = wait_for(lambda: _get_json(later + "api/state"), 60, "the late dashboard")
        replay_ns = [p[5] for p in body["points"] if p[1] == "replay_size"]
        assert replay_ns and min(replay_ns) <= recorded < started_ns, (
            f"the late dashboard lacks the recorded history ({len(replay_ns)} replay points); "
            + (tmp_path / "late-dashboard.log").read_text()[-2000:]
        )
        driver.get(later)
        wait_for(lambda: _points(driver, "actor_rate") > 10, 30, "history in the late page")
    finally:
        if late is not None:
            late.send_signal(signal.SIGINT)
            late.wait(timeout=20)
            late_log.close()
        driver.quit()


def test_watch_once_prints_the_run(live_run):
    run_dir = live_run.run_dir
    done = subprocess.run(
        cli("watch", "--run-dir", str(run_dir), "--once", "--wait", "2"),
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "COLUMNS": "160"},
    )
    assert done.returncode == 0, done.stdout + done.stderr
    out = done.stdout
    for name in ("replay/0", "learner/0", "evaluator/0", "actor/0", "return_mean"):
        assert name in out
    assert "alive" in out and any(c in out for c in "\u2581\u2582\u2583\u2584\u2585\u2586\u2587")


def test_plot_draws_the_recorded_run(live_run, tmp_path):
    """After the run (the launcher killed -9, so its last files may be unfinished)."""
    live_run.stop()
    run_dir = live_run.run_dir
    out = tmp_path / "curves.png"
    done = CliRunner().invoke(
        app, ["plot", "--run-dir", str(run_dir), "--compare", str(run_dir), "--out", str(out)]
    )
    assert done.exit_code == 0, done.output
    panels = int(re.search(r"\((\d+) panels, 2 run\(s\)\)", done.stdout)[1])
    assert panels >= 9  # return_mean and the other eval metrics, rates, size, loss, lag, beliefs
    from matplotlib.image import imread

    assert imread(out).shape[1] >= 1800  # three panels of 6 in at 120 dpi

    empty = tmp_path / "not-a-run"
    empty.mkdir()
    bad = CliRunner().invoke(app, ["plot", "--run-dir", str(empty)])
    assert bad.exit_code == 2 and "no recordings" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1


def test_dashboard_and_watch_reject_bad_options(tmp_path):
    for command in ("dashboard", "watch"):
        done = CliRunner().invoke(app, [command, "--run-dir", str(tmp_path)])
        assert done.exit_code == 2 and "launch.json" in done.stderr, done.output
    done = CliRunner().invoke(app, ["dashboard", "--connect", "tcp/127.0.0.1:1", "--run", "a/b"])
    assert done.exit_code == 2 and "--run" in done.stderr
    two = ["--run-dir", str(tmp_path), "--run-dir", str(tmp_path)]
    done = CliRunner().invoke(app, ["dashboard", *two, "--run", "attn"])
    assert done.exit_code == 2 and "one --run-dir" in done.stderr, done.output
