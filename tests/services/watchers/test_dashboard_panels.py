"""The dashboard's grouping and episode store, without sockets: panels per protocol, the SDs
kept for bands, the thesis reference lines, and a bounded store that drops bad pictures."""

from __future__ import annotations

import numpy as np

from envs.protocols import THESIS_ATTN
from services.plumbing import wire
from services.watchers.dashboard.episodes import PNG_SIGNATURE, FrameStore
from services.watchers.dashboard.panels import SpreadMonitor, panels_json

RUN = "panels"


def _panel(layout: dict, panel_id: str) -> dict:
    return next(p for p in layout["panels"] if p["id"] == panel_id)


def test_a_tracking_run_gets_its_rates_in_one_panel_with_the_thesis_lines_and_bands():
    monitor = SpreadMonitor(RUN)
    model = monitor.model(RUN)
    result = {
        "protocol": "tracking",
        "version": 3,
        "env_steps": 2000,
        "navigation_unseen_discovery": 0.5,
        "navigation_unseen_discovery_sd": 0.25,
        "return_mean": -4.0,
        "return_std": 1.5,
        "insight_J_bar": 0.4,
    }
    assert model.add_eval(10, result)
    assert not model.add_eval(11, result), "the same evaluation twice"
    sds = {(p.chart, p.series, p.x, p.y) for p in model.points if p.chart.startswith("sd/")}
    assert sds == {
        ("sd/navigation_unseen_discovery", "navigation_unseen_discovery", 2000.0, 0.25),
        ("sd/return_mean", "return_mean", 2000.0, 1.5),
    }
    layout = panels_json(model)
    assert [g["id"] for g in layout["groups"]] == ["learning", "training", "health"]
    rates = _panel(layout, "discovery")
    assert rates["group"] == "learning" and rates["unit"].startswith("%")
    references = {line["chart"]: line["reference"] for line in rates["lines"]}
    assert references == {f"eval/{k}": 100 * v for k, v in THESIS_ATTN.items()}
    assert all(line["scale"] == 100 and line["spread"].startswith("sd/") for line in rates["lines"])
    groups = {p["id"]: p["group"] for p in layout["panels"]}
    assert groups["loss"] == "training" and groups["q_sigma"] == "training"
    assert groups["steps"] == "health" and groups["lag"] == "health"


def test_a_cartpole_run_learns_by_its_evaluation_return():
    monitor = SpreadMonitor()
    model = monitor.model("cp")
    model.add_stats("evaluator", "0", 5, {"protocol": "cartpole", "evaluations": 0})
    layout = panels_json(model)
    learning = [p for p in layout["panels"] if p["group"] == "learning"]
    assert [p["id"] for p in learning] == ["eval_return"]
    line = learning[0]["lines"][0]
    assert line["chart"] == "eval/return_mean" and line["reference"] is None
    assert layout["protocol"] == "cartpole"


def _frame(run: str, png: bytes, version: int = 1) -> bytes:
    msg = wire.EvalFrame(
        version=version,
        env_steps=100 * version,
        time_ns=version,
        caption="navigation",
        png=np.frombuffer(png, np.uint8),
    )
    return wire.encode(msg, run)


def test_the_store_keeps_the_newest_pictures_and_counts_bad_ones():
    store = FrameStore(keep=3)
    png = PNG_SIGNATURE + b"rest of a picture"
    for version in range(1, 6):
        assert store.take(RUN, _frame(RUN, png, version)) is not None
    assert [f["version"] for f in store.listing(RUN)] == [3, 4, 5]
    newest = store.listing(RUN)[-1]["seq"]
    assert store.get(RUN, newest).png == png and store.get(RUN, 1) is None
    assert store.take(RUN, b"\x00garbage") is None
    assert store.take(RUN, _frame(RUN, b"GIF89a not a png")) is None
    assert store.take(RUN, _frame("other-run", png)) is None
    assert store.rejects.total == 3
    assert store.latest_seq(RUN) == newest and store.listing("nothing") == []
