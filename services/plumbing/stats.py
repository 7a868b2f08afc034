"""The stats each service publishes on `stats/<role>/<id>`, as typed models (one per role).

The publisher builds its role's model and sends `publish_values(model)` (a plain JSON object
in `wire.Stats`, so MCAP recordings and the dashboard read it as before); readers get it back
through `services.watchers.decode`, which parses it with `parse_stats` (the launcher's table,
`status`, `watch`, the dashboard and the benchmarks all read that one decoding; the console's
table cells are `services.watchers.console`). Fields a service may not have yet are optional;
unknown fields are kept (`extra="allow"`), so a newer publisher does not break an older reader.
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

__all__ = [
    "ActorStats",
    "EvaluatorStats",
    "LearnerStats",
    "ReplayStats",
    "RouterStats",
    "ServiceStats",
    "STATS_MODELS",
    "model_for",
    "parse_stats",
    "publish_values",
]


class ServiceStats(BaseModel):
    """What every service's stats carry (the shell adds these to what the service sends)."""

    model_config = ConfigDict(extra="allow")

    uptime_s: float | None = None
    cpu_s: float | None = None
    """CPU seconds (user + system) of the service's process so far."""
    rss_mb: float | None = None
    """Resident memory of the service's process, MiB."""
    rejected: int = 0
    rejected_by_kind: dict[str, int] = Field(default_factory=dict)


class ActorStats(ServiceStats):
    """An actor: throughput, episodes, its weights version and its outbox to replay."""

    actor_id: int | None = None
    incarnation: int | str | None = None
    env_steps: int = 0
    episodes: int = 0
    steps_per_s: float | None = None
    version: int | None = None
    seq: int = 0
    epsilon: float | None = None
    return_mean_100: float | None = None
    last_return: float | None = None
    found_mean_100: float | None = None
    """Of its last 100 training episodes, the fraction of targets found (envs that report it)."""
    waiting_for: str | None = None
    swaps: int = 0
    future_versions_refused: int = 0
    sent_batches: int = 0
    in_flight: int | None = None
    acked_seq: int | None = None
    resent_batches: int = 0
    waited_s: float | None = None


class ReplayStats(ServiceStats):
    """The replay: sizes, counters, per-actor sequence tracking, rates, flow control."""

    size: int = 0
    capacity: int | None = None
    inserted: int = 0
    sampled: int = 0
    priority_updates: int = 0
    snapshots_written: int = 0
    gaps: int = 0
    duplicates: int = 0
    restarts: int = 0
    actors: dict[str, dict[str, Any]] = Field(default_factory=dict)
    can_sample: bool | None = None
    can_insert: bool | None = None
    restored_from: str | None = None
    insert_per_s: float | None = None
    sample_per_s: float | None = None
    budget: int | None = None
    pending_batches: int = 0
    dropped_over_window: int | None = None
    replayed_from_log: int = 0
    log_bytes: int = 0
    snapshot_stall_ms: float | None = None


class LearnerStats(ServiceStats):
    """The learner: updates, weights version, policy lag, feed; loss metrics as published."""

    step: int = 0
    version: int = 0
    updates_per_s: float | None = None
    cpu_per_update_ms: float | None = None
    """The process's CPU time per update over the last stats window (every thread: update,
    sample decode, weight sending), the figure to set beside `bench/learner_step.py`."""
    loss: float | None = None
    q_mean: float | None = None
    sigma_mean: float | None = None
    policy_lag: float | None = None
    policy_lag_p50: int | None = None
    policy_lag_p95: int | None = None
    policy_lag_max: int | None = None
    queued_batches: int | None = None
    not_ready: int = 0
    not_ready_reason: str | None = None
    idle_s: float | None = None


class EvaluatorStats(ServiceStats):
    """The evaluator: counters, schedule, best checkpoint, and the last result's summary.

    `last_<headline>` (the protocol's headline metric) is kept as an extra field.
    """

    evaluations: int = 0
    eval_errors: int = 0
    skipped_versions: int = 0
    future_versions_refused: int = 0
    skipped_due: int = 0
    env_steps: int | None = None
    next_due_step: int | None = None
    protocol: str | None = None
    best_version: int | None = None
    best_score: float | None = None
    last_error: str | None = None
    last_eval_cpu_s: float | None = None
    last_version: int | None = None
    last_step: int | None = None
    last_return_mean: float | None = None
    last_return_std: float | None = None
    last_q_mean: float | None = None
    last_headline: str | None = None


class RouterStats(ServiceStats):
    """The run's router: whether it is secured, and what access control refused."""

    secured: bool = False
    denied: int = 0
    denied_by: dict[str, Any] = Field(default_factory=dict)
    refused_connections: int = 0
    refused_connections_by: dict[str, int] = Field(default_factory=dict)


STATS_MODELS: dict[str, type[ServiceStats]] = {
    "actor": ActorStats,
    "replay": ReplayStats,
    "learner": LearnerStats,
    "evaluator": EvaluatorStats,
    "router": RouterStats,
}


def publish_values(stats: ServiceStats) -> dict[str, Any]:
    """The JSON object a model goes out as: the fields the publisher set, and extras."""
    return stats.model_dump(exclude_unset=True)


def model_for(role: str) -> type[ServiceStats]:
    """The stats model of `role` (the common one for a role it does not know)."""
    return STATS_MODELS.get(role, ServiceStats)


def parse_stats(role: str, values: dict[str, Any]) -> ServiceStats | None:
    """`values` of a `role` stats message as its model (None: they do not fit the model)."""
    try:
        return model_for(role).model_validate(values)
    except ValidationError:
        return None
