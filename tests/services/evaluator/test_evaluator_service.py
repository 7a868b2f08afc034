"""The evaluator service over real Zenoh on loopback: its schedule in env steps (the replay's
``inserted``, as the inline trainer), newest weights when due with the rest counted, a
raising env reported and survived, and the best version kept in ``best.safetensors``."""

from __future__ import annotations

import json
import threading
import time

import gymnasium
import numpy as np
import torch
from safetensors.torch import load_file

from adfq.config import load_config
from adfq.policies import build_eval_network, network_weights
from services.evaluator import service as service_module
from services.evaluator.best import BestCheckpoint, read_best
from services.evaluator.service import EvaluatorService
from services.plumbing import wire
from services.plumbing.rundir import RunDir
from services.plumbing.runtime import Endpoints, ServiceShell
from services.plumbing.stats import EvaluatorStats
from services.plumbing.transport import (
    STATS,
    WEIGHTS,
    declare_publisher,
    local_endpoint,
    open_session,
    subscribe,
)
from services.runners.inline import train
from tests.services.helpers import wait_for


class ExplodingEnv(gymnasium.Env):
    """A CartPole-shaped env whose third step raises (a broken env under evaluation)."""

    observation_space = gymnasium.spaces.Box(-1.0, 1.0, (4,), np.float32)
    action_space = gymnasium.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.steps = 0
        return np.zeros(4, np.float32), {}

    def step(self, action):
        self.steps += 1
        if self.steps >= 3:
            raise FloatingPointError("simulated physics blew up")
        return np.zeros(4, np.float32), 1.0, False, False, {}


if "adfq-test/Exploding-v0" not in gymnasium.registry:
    gymnasium.register(id="adfq-test/Exploding-v0", entry_point=ExplodingEnv)


def _cfg(*extra: str):
    return load_config(
        None,
        ["name=evalunit", "evaluator.every_steps=100", "evaluator.episodes=2", *extra],
        base="cartpole-det",
    )


class _Run:
    """A real evaluator service (shell, session) and a test session playing replay and learner."""

    def __init__(self, tmp_path, cfg) -> None:
        endpoint = local_endpoint()
        self.cfg = cfg
        self.shell = ServiceShell(
            "evaluator", "0", cfg, tmp_path, Endpoints(listen=[endpoint]), stats_every_s=0.2
        )
        self.service = EvaluatorService(self.shell)
        self.session = open_session("peer", None, [endpoint], False)
        keys = self.shell.keys
        self.replay_pub = declare_publisher(self.session, keys.stats("replay", "0"), STATS)
        self.weights_pub = declare_publisher(self.session, keys.weights, WEIGHTS)
        self.results = subscribe(self.session, keys.metrics_eval, capacity=64)
        self.stats = subscribe(self.session, keys.stats("evaluator", "0"), capacity=256)
        net = build_eval_network(cfg, self.service.core.env.observation_space, 2)
        self.base = {k: v.clone() for k, v in net.state_dict().items()}
        time.sleep(0.5)  # let the peers connect

    def weights(self, version: int, learner_step: int = 0, scale: float = 0.3, wait=True):
        """Publish a weights version (and wait until the service holds it)."""
        torch.manual_seed(version)
        state = {k: v + scale * torch.randn_like(v) for k, v in self.base.items()}
        data = wire.encode(wire.Weights(version, learner_step, state), self.cfg.name)
        self.weights_pub.put(data)
        if wait:
            self.poll_until(f"version {version}", lambda: self.service._weights == data)
        return state

    def inserted(self, n: int) -> None:
        msg = wire.Stats("replay", "0", time.time_ns(), {"inserted": n})
        self.replay_pub.put(wire.encode(msg, self.cfg.name))

    def poll_until(self, what: str, predicate) -> None:
        def step():
            self.service.poll(timeout=0.02)
            return predicate()

        wait_for(step, 10, what, interval=0.0)

    def step_to(self, n: int) -> None:
        """Replay reports `n` inserted (again until heard); the service evaluates if due."""

        def heard():
            self.inserted(n)
            return self.service.env_steps == n

        self.poll_until(f"env steps {n}", heard)
        if self.service.schedule.due(n) and self.service._weights is not None:
            self.service.evaluate_now()

    def close(self) -> None:
        self.results.close()
        self.stats.close()
        self.session.close()
        self.shell.stop.set()
        self.shell.close()


def _decoded(inbox, run: str):
    """The values of every Stats message waiting in `inbox`."""
    return [wire.decode(s.payload.to_bytes(), wire.Stats, run).values for s in inbox.drain()]


def test_newest_weights_when_due_skips_counted_and_best_kept(tmp_path):
    run = _Run(tmp_path, _cfg())
    service = run.service
    try:
        run.step_to(0)
        states = {v: run.weights(v, learner_step=10_000 * v) for v in (1, 2, 3)}
        # Learner updates far past every_steps do not make an evaluation due: env steps do.
        run.step_to(50)
        assert service.evaluations == 0
        run.step_to(120)
        assert service.evaluations == 1 and service.last["version"] == 3
        assert service.last["step"] == 120 and service.last["learner_step"] == 30_000
        assert service.skipped_versions == 2
        first = dict(service.last)
        states[4] = run.weights(4)
        run.step_to(470)  # the due points 200, 300 and 400 passed: one evaluation, two skipped
        assert service.evaluations == 2 and service.last["version"] == 4
        assert service.schedule.skipped == 2 and service.schedule.next_due == 500
        stats = service.stats()
        assert (stats.skipped_versions, stats.skipped_due, stats.eval_errors) == (2, 2, 0)
        assert stats.last_headline == "return_mean" and stats.last_return_mean is not None
        published: list = []
        wait_for(
            lambda: published.extend(_decoded(run.results, run.cfg.name)) or len(published) >= 2,
            10,
            "two results on metrics/eval",
        )
        assert [r["version"] for r in published] == [3, 4]
        assert published[0]["return_mean"] == first["return_mean"]
    finally:
        run.close()
    # The best by the headline (return_mean for CartPole), loadable into the run's network.
    best = max((first, service.last), key=lambda r: r["return_mean"])
    path = RunDir(tmp_path).best
    meta = read_best(path, service.shell.log)
    assert (meta["version"], meta["score"]) == (best["version"], best["return_mean"])
    assert json.loads(path.with_suffix(".json").read_text())["version"] == best["version"]
    net = build_eval_network(run.cfg, service.core.env.observation_space, 2)
    net.load_state_dict(network_weights(load_file(str(path))))
    assert all(torch.equal(net.state_dict()[k], v) for k, v in states[best["version"]].items())
    keeper = BestCheckpoint(path, service.shell.log)  # a restarted evaluator keeps the best
    assert keeper.score == best["return_mean"]
    assert not keeper.offer({**best, "version": 9}, net.state_dict())  # a tie keeps the first


def test_inline_and_distributed_evaluate_at_the_same_env_steps(tmp_path):
    """Same config: the inline trainer and the service evaluate at the same env steps."""
    cfg = _cfg("learner.total_steps=350", "learner.learning_starts=1000")  # no updates needed
    inline_steps = [e["step"] for e in train(cfg, progress=False).evals]
    assert inline_steps == [100, 200, 300]
    run = _Run(tmp_path, cfg)
    try:
        run.step_to(0)
        run.weights(1)
        evaluated = []
        for n in range(10, 351, 10):  # the replay's count as its stats report it
            before = run.service.evaluations
            run.step_to(n)
            if run.service.evaluations > before:
                evaluated.append(n)
                run.weights(n)
        assert evaluated == inline_steps
    finally:
        run.close()


def test_a_raising_env_is_reported_and_the_service_goes_on(tmp_path):
    cfg = _cfg("env.id=adfq-test/Exploding-v0", "evaluator.every_steps=10")
    run = _Run(tmp_path, cfg)
    thread = threading.Thread(target=run.service.run, daemon=True)
    thread.start()
    try:
        errors = []

        def error_results(least: int):
            errors.extend(r for r in _decoded(run.results, run.cfg.name) if "error" in r)
            return len(errors) >= least

        for i, n in enumerate((0, 20, 40)):
            run.inserted(n)
            run.weights(i + 1, wait=False)
            if n:
                wait_for(lambda k=i: error_results(k), 10, f"error result {i}")
        assert thread.is_alive()
        assert "FloatingPointError: simulated physics blew up" in errors[0]["error"]
        assert errors[0]["protocol"] == "returns"
        stats = wait_for(
            lambda: [s for s in _decoded(run.stats, run.cfg.name) if s["eval_errors"] >= 2],
            10,
            "stats with eval_errors",
        )
        assert stats[-1]["last_error"].startswith("FloatingPointError")
        assert stats[-1]["evaluations"] == 0
        parsed = EvaluatorStats.model_validate(stats[-1])
        assert (parsed.eval_errors, parsed.protocol, parsed.env_steps) == (
            stats[-1]["eval_errors"],
            "returns",
            stats[-1]["env_steps"],
        )
    finally:
        run.shell.stop.set()
        thread.join(timeout=10)
        run.close()
    assert not RunDir(tmp_path).best.exists()


def test_stopping_at_the_end_of_the_budget_evaluates_the_owed_last_due_point(tmp_path, monkeypatch):
    """As inline: a run of 300 steps evaluated every 100 gets its evaluation at 300."""
    run = _Run(tmp_path, _cfg("learner.total_steps=300"))
    try:
        run.step_to(0)
        run.weights(1)
        run.step_to(150)
        assert run.service.evaluations == 1
        run.weights(2)
        run.poll_until("300", lambda: run.inserted(300) or run.service.env_steps == 300)
        run.shell.stop.set()
        run.service.evaluate_now()  # interrupted by the stop: nothing counted, still owed
        assert run.service.evaluations == 1 and run.service.schedule.due(300)
        monkeypatch.setattr(service_module, "FINAL_MAX_S", 0.0)
        run.service.final(listen_s=0.1)  # no time left for it: given up, still owed
        assert run.service.evaluations == 1 and run.service.schedule.due(300)
        monkeypatch.setattr(service_module, "FINAL_MAX_S", 20.0)
        run.service.run()  # stopped already: only the final listen and evaluation
        assert run.service.evaluations == 2
        assert (run.service.last["version"], run.service.last["step"]) == (2, 300)
    finally:
        run.close()


def _controller(base: dict, good: bool) -> dict:
    """CartPole weights by hand: `good` pushes toward the side the pole falls to (it balances),
    else always pushes left (about 10 steps)."""
    state = {k: torch.zeros_like(v) for k, v in base.items()}
    if good:
        lean = torch.tensor([0.0, 0.0, 1.0, 1.0])
        state["body.layers.0.weight"][0], state["body.layers.0.weight"][1] = lean, -lean
        state["head.weight"][1, 0] = state["head.weight"][0, 1] = 1.0  # mu_right, mu_left
    else:
        state["head.bias"][0] = 1.0
    return state


def _publish(run: _Run, version: int, state: dict) -> None:
    data = wire.encode(wire.Weights(version, 0, state), run.cfg.name)
    run.weights_pub.put(data)
    run.poll_until(f"version {version}", lambda: run.service._weights == data)


def test_the_playoff_hands_over_the_final_weights_only_when_they_play_as_well(tmp_path):
    """At the end of the budget the best version and the final weights play more episodes on
    seeds of their own. Identical weights under a newer version tie and the final ones take
    over; a final policy that falls at once leaves the best as it was."""
    for final_good, winner in ((True, "final"), (False, "best")):
        folder = tmp_path / winner
        run = _Run(folder, _cfg("learner.total_steps=300", "evaluator.playoff_episodes=4"))
        service = run.service
        try:
            run.step_to(0)
            good = _controller(run.base, good=True)
            _publish(run, 1, good)
            run.step_to(150)
            final = good if final_good else _controller(run.base, good=False)
            _publish(run, 2, final)
            run.step_to(300)
            assert service.evaluations == 2 and service.best.version == 1  # a tie keeps v1
            service.shell.stop.set()
            service.final(listen_s=0.1)
        finally:
            run.close()
        playoff = service.playoff
        assert playoff is not None and playoff["winner"] == winner
        assert (playoff["best_version"], playoff["final_version"], playoff["episodes"]) == (1, 2, 4)
        if final_good:
            assert playoff["final_score"] == playoff["best_score"]
        else:
            assert playoff["final_score"] < playoff["best_score"]
        meta = read_best(RunDir(folder).best, service.shell.log)
        assert meta["version"] == (2 if winner == "final" else 1)
        assert ("playoff" in meta["results"]) == (winner == "final")
        kept = network_weights(load_file(str(RunDir(folder).best)))
        want = final if winner == "final" else good
        assert all(torch.equal(kept[k], v) for k, v in want.items())


def test_no_playoff_when_the_best_is_the_final_version_or_it_is_off(tmp_path):
    for extra, versions in ((("evaluator.playoff_episodes=0",), (1, 2)), ((), (1,))):
        run = _Run(tmp_path / str(len(versions)), _cfg("learner.total_steps=300", *extra))
        try:
            run.step_to(0)
            for i, version in enumerate(versions):
                _publish(run, version, _controller(run.base, good=version == 1))
                run.step_to(150 * (i + 1) if len(versions) > 1 else 300)
            run.service.shell.stop.set()
            run.service.final(listen_s=0.1)
        finally:
            run.close()
        assert run.service.playoff is None and run.service.best.version == 1
