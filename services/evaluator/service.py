"""The evaluator service: the env family's protocol on the newest weights, on schedule.

Schedule, in env steps (transitions summed over all actors, the unit of every step count in
the config): an evaluation is due at each multiple of ``evaluator.every_steps``
(``EvalSchedule``, the inline trainer's too). The env-step count is the replay's ``inserted``
total from its stats (``adfq/<run>/stats/replay/*``), not the learner's update count. When
due, the newest weights version received is evaluated; versions superseded before that are
counted (``skipped_versions``), and due points that passed during a long evaluation are
counted too (``skipped_due``), so evaluation never queues up behind training. On a (re)start
the first due point is the latest one already passed, evaluated once; on stop at the end of
the run's budget, the last due point is evaluated if still owed, as the inline trainer does.

Each result goes out on ``metrics/eval`` and into the MCAP recording (``/metrics/eval``); the
best by the protocol's headline metric is kept as ``checkpoints/best.safetensors`` (+ JSON).
An evaluation that raises (a broken env, weights that do not fit) is logged, counted
(``eval_errors``), published as a result with an ``error`` field, and the service goes on.
Weights whose version is above the learner's reservation (``services.plumbing.versions``) are
refused and
counted (``future_versions_refused``); the due point stays owed for real weights.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from envs.protocols import PLAYOFF_BASE_SEED, EvaluationStopped
from services.evaluator.best import BestCheckpoint, score_of
from services.evaluator.core import EvalSchedule, EvaluatorCore
from services.evaluator.frames import episode_picture
from services.plumbing import wire
from services.plumbing.runtime import Endpoints, ServiceShell, run_service
from services.plumbing.stats import EvaluatorStats, ReplayStats, parse_stats
from services.plumbing.transport import METRICS, declare_publisher, subscribe
from services.plumbing.versions import VersionCeiling

FINAL_MAX_S = 20.0
"""Longest the final evaluation may take (the launcher kills a service 30 s after SIGTERM)."""
PLAYOFF_MAX_S = 26.0
"""Seconds after the stop by which the end-of-run playoff must be done, else it is given up
and the best stays as it was (the final listen and evaluation come out of the same time)."""
FINAL_LISTEN_S = 1.5
"""Seconds a stopping evaluator listens for the replay's last count (it reports every 1 s)."""
SUMMARY_KEYS = ("version", "step", "return_mean", "return_std", "q_mean")
"""Result fields repeated in the stats as ``last_<key>`` (with ``last_headline``, the name of
the protocol's headline metric, and ``last_<headline>``, its value)."""


def finite(result: dict[str, Any]) -> dict[str, Any]:
    """The scalar fields of a result, non-finite floats as None (JSON and the wire take no NaN)."""
    out: dict[str, Any] = {}
    for k, v in result.items():
        if isinstance(v, float) and not math.isfinite(v):
            out[k] = None
        elif v is None or isinstance(v, str | int | float):
            out[k] = v
    return out


class EvaluatorService:
    """The evaluator loop. `run()` returns when the shell's stop event is set."""

    def __init__(self, shell: ServiceShell) -> None:
        self.shell = shell
        self.core = EvaluatorCore(shell.cfg, network=shell.cfg.evaluator.network)
        self.weights_in = shell.own(
            subscribe(shell.session, shell.keys.weights, capacity=1, keep_latest=True)
        )
        # Every replay service's stats (one per run today); the newest says the env steps.
        self.replay_in = shell.own(
            subscribe(
                shell.session, f"{shell.keys.prefix}/stats/replay/*", capacity=4, keep_latest=True
            )
        )
        self.metrics_pub = shell.own(
            declare_publisher(shell.session, shell.keys.metrics_eval, METRICS)
        )
        self.frame_pub = shell.own(
            declare_publisher(shell.session, shell.keys.metrics_frame, METRICS)
        )
        self.frames_sent = 0
        self.frame_errors = 0
        self.best = BestCheckpoint(shell.folder.best, shell.log)
        self.schedule: EvalSchedule | None = None
        self.env_steps: int | None = None
        self._weights: bytes | None = None
        self.last: dict[str, Any] = {}
        self.evaluations = 0
        self.eval_errors = 0
        self.skipped_versions = 0
        self.ceiling = VersionCeiling(shell.run_dir)
        self.last_error: str | None = None
        self.eval_cpu_s: float | None = None
        # The weights `last` evaluated: the end-of-run playoff's "final".
        self._last_weights: dict[str, Any] | None = None
        self.playoff: dict[str, Any] | None = None

    def run(self) -> None:
        shell = self.shell
        while not shell.stop.is_set():
            if shell.stats_due():
                shell.publish_stats(self.stats())
            self.poll(timeout=0.2)
            if self._weights is not None and self.schedule is not None:
                if self.schedule.due(self.env_steps or 0):
                    self.evaluate_now()
        if not shell.orphaned:  # a killed launcher's run is not at its end
            self.final()
        shell.publish_stats(self.stats())

    def final(self, listen_s: float = FINAL_LISTEN_S) -> None:
        """On stop: evaluate once more if the run's budget is spent and its last due point is
        still owed (the inline trainer's evaluation at the end of the run), then, at the end
        of the budget, play the best version off against the final weights (``play_off``)."""
        started = time.monotonic()
        deadline = started + listen_s
        while time.monotonic() < deadline:  # the replay's final count, the newest weights
            self.poll(timeout=0.05)
        steps = self.env_steps or 0
        spent = steps >= self.shell.cfg.learner.total_steps
        owed = self.schedule is not None and self.schedule.due(steps)
        if owed and self._weights is not None and spent:
            deadline = time.monotonic() + FINAL_MAX_S
            if not self.evaluate_now(should_stop=lambda: time.monotonic() > deadline):
                self.shell.log.warning("final evaluation given up after %.0f s", FINAL_MAX_S)
        if spent:
            self.play_off(started + PLAYOFF_MAX_S)

    def play_off(self, deadline: float) -> None:
        """The best version against the newest weights evaluated, ``playoff_episodes`` per set
        on seeds of their own (``PLAYOFF_BASE_SEED``); the newest become the best when they
        score at least as high. The best by the periodic score is the maximum of many noisy
        estimates (3 episodes per set), so it is often an earlier and weaker version than the
        final weights (docs/reproducing.md, "Which model a run hands over")."""
        episodes = self.shell.cfg.evaluator.playoff_episodes
        state, result = self._last_weights, self.last
        if episodes == 0 or state is None or self.best.version is None:
            return
        if result.get("version") == self.best.version:
            return
        log = self.shell.log
        try:
            best = self.best.weights()
            if self.core.network == "torch":
                import torch

                best = {k: torch.from_numpy(v) for k, v in best.items()}
            contenders = {
                "best": (best, self.best.version),
                "final": (state, result.get("version")),
            }
            scores: dict[str, float | None] = {}
            for name, (weights, version) in contenders.items():
                played = self.core.evaluate(
                    weights,
                    version,
                    result.get("step"),
                    episodes,
                    should_stop=lambda: time.monotonic() > deadline,
                    base_seed=PLAYOFF_BASE_SEED,
                )
                scores[name] = score_of(played)
        except EvaluationStopped:
            log.warning("playoff given up at its deadline; the best stays %s", self.best.version)
            return
        except Exception as err:  # a damaged best file, an env that raises: keep the best
            log.warning("playoff failed (%s); the best stays version %s", err, self.best.version)
            return
        self.playoff = {
            "episodes": episodes,
            "base_seed": PLAYOFF_BASE_SEED,
            "headline": result.get("headline"),
            "best_version": self.best.version,
            "best_score": scores["best"],
            "final_version": result.get("version"),
            "final_score": scores["final"],
        }
        final, best = scores["final"], scores["best"]
        won = final is not None and (best is None or final >= best)
        self.playoff["winner"] = "final" if won else "best"
        log.info("playoff: %s", self.playoff)
        if won:
            try:
                self.best.crown(result, state, self.playoff)
            except OSError as err:
                log.warning("best version not written: %s", err)

    def poll(self, timeout: float) -> None:
        """Take the newest replay env-step count and the newest weights that arrived."""
        for sample in self.replay_in.drain():
            msg = self.shell.decode(sample.payload.to_bytes(), wire.Stats, "replay stats")
            replay = None if msg is None else parse_stats("replay", msg.values)
            if isinstance(replay, ReplayStats) and "inserted" in replay.model_fields_set:
                self.env_steps = max(self.env_steps or 0, replay.inserted)
        if self.env_steps is not None and self.schedule is None:
            every = self.shell.cfg.evaluator.every_steps
            self.schedule = EvalSchedule(every, after=max(self.env_steps - every, 0))
        sample = self.weights_in.recv(timeout=timeout)
        if sample is not None:
            if self._weights is not None:
                self.skipped_versions += 1
            self._weights = sample.payload.to_bytes()

    def stats(self) -> EvaluatorStats:
        """The service's counters and the last result's summary."""
        schedule = self.schedule
        headline = self.last.get("headline")
        shown = SUMMARY_KEYS if headline is None else (*SUMMARY_KEYS, "headline", headline)
        return EvaluatorStats(
            **{
                "evaluations": self.evaluations,
                "eval_errors": self.eval_errors,
                "skipped_versions": self.skipped_versions,
                "future_versions_refused": self.ceiling.refused,
                "skipped_due": schedule.skipped if schedule is not None else 0,
                "env_steps": self.env_steps,
                "next_due_step": schedule.next_due if schedule is not None else None,
                "protocol": self.core.protocol.name,
                "best_version": self.best.version,
                "best_score": self.best.score,
                "last_error": self.last_error,
                "last_eval_cpu_s": self.eval_cpu_s,
                "frames_sent": self.frames_sent,
                "frame_errors": self.frame_errors,
                **{f"last_{k}": self.last.get(k) for k in shown},
            }
        )

    def evaluate_now(self, should_stop: Callable[[], bool] | None = None) -> bool:
        """Evaluate the newest weights at the current env step (due or not).

        Args:
            should_stop: polled between episodes (default: the service is asked to stop);
                True gives the evaluation up, still owed.

        Returns:
            False if it was given up, else True (also for weights that did not decode or an
            evaluation that raised, both reported).
        """
        assert self._weights is not None and self.schedule is not None
        step = self.env_steps or 0
        owed = (self.schedule.next_due, self.schedule.skipped)
        self.schedule.taken(step)
        data, self._weights = self._weights, None
        numpy = self.core.network == "numpy"
        msg = self.shell.decode(data, wire.Weights, "weights", numpy_tensors=numpy)
        if msg is None:
            return True
        if not self.ceiling.allows(msg.version):  # forged: the due point stays owed
            self.shell.log.warning(
                "refused weights version %d: above the learner's reservation %d",
                msg.version,
                self.ceiling.ceiling,
            )
            self.schedule.next_due, self.schedule.skipped = owed
            return True
        cpu = time.process_time()
        try:
            result = self.core.evaluate(
                msg.state_dict,
                msg.version,
                step,
                should_stop=should_stop or self.shell.stop.is_set,
            )
        except EvaluationStopped:  # still owed: the final evaluation may take it
            self.schedule.next_due, self.schedule.skipped = owed
            self._weights = self._weights or data
            return False
        except Exception as err:  # a broken env or bad weights: report, keep serving
            self._failed(msg, step, err)
            return True
        self.eval_cpu_s = round(time.process_time() - cpu, 3)
        result = finite({**result, "learner_step": msg.learner_step, "cpu_s": self.eval_cpu_s})
        self.last, self._last_weights = result, msg.state_dict
        self.evaluations += 1
        try:
            if self.best.offer(result, msg.state_dict):
                result["best"] = True
        except OSError as err:  # a full or read-only disk must not stop the evaluations
            self.shell.log.warning("best version not written: %s", err)
        self._publish(result)
        self._publish_picture(msg.version, step)
        headline = result["headline"]
        self.shell.log.info(
            "version %d (env step %d): %s %s, return %s",
            msg.version,
            step,
            headline,
            result.get(headline),
            result.get("return_mean"),
        )
        return True

    def _failed(self, msg: wire.Weights, step: int, err: Exception) -> None:
        self.eval_errors += 1
        self.last_error = f"{type(err).__name__}: {err}"
        self.shell.log.error(
            "evaluation of version %d failed: %s", msg.version, self.last_error, exc_info=err
        )
        self._publish(
            {
                "version": msg.version,
                "step": step,
                "learner_step": msg.learner_step,
                "protocol": self.core.protocol.name,
                "error": self.last_error[:500],
            }
        )

    def _publish_picture(self, version: int, step: int) -> None:
        """Draw one episode of these weights and send it on `metrics/frame` (tracking runs);
        a failure is logged and counted, never fatal to the evaluations."""
        try:
            picture = episode_picture(self.core)
            if picture is None:
                return
            frame = wire.EvalFrame(
                version=version,
                env_steps=step,
                time_ns=time.time_ns(),
                caption=picture.caption,
                png=np.frombuffer(picture.png, np.uint8),
            )
            self.frame_pub.put(wire.encode(frame, self.shell.run))
            self.frames_sent += 1
        except Exception as err:  # a picture is a nicety: the results went out already
            self.frame_errors += 1
            self.shell.log.warning("episode picture of version %d not sent: %s", version, err)

    def _publish(self, result: dict[str, Any]) -> None:
        stats = wire.Stats("evaluator", self.shell.service_id, time.time_ns(), result)
        try:
            self.metrics_pub.put(wire.encode(stats, self.shell.run))
        except wire.WireError as err:
            self.shell.log.warning("evaluation result not sent: %s", err)
        self.shell.recorder.metric("/metrics/eval", result)


def main(run_dir: Path, endpoints: Endpoints, service_id: str = "0") -> None:
    """Run the evaluator of the run in `run_dir` until SIGTERM."""
    run_service("evaluator", service_id, run_dir, endpoints, EvaluatorService)
