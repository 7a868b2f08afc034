"""Typed configuration of a whole training run: env, algorithm, network, actors, replay,
learner, evaluator and transport, from TOML plus ``a.b=value`` command-line overrides.

Every field carries a one-line description and its bounds, so a bad value fails with an
error a person can act on (``learner.lr: must be > 0 (got -1)``). The presets reproduce the
hyperparameters of the thesis: chapter 5 and appendix E (CartPole, Atari; OpenAI-baselines
defaults for the DQN family, sigma0 = 30 / 50 for ADFQ) and chapter 6-7 (target tracking with
a 3 x 128 MLP, ATTN network).

Step counts (``learner.total_steps``, ``learning_starts``, ``evaluator.every_steps``) are in
environment steps summed over all actors and their envs, as in the thesis's plots.
"""

from __future__ import annotations

import hashlib
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, Literal

import tomli_w
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

__all__ = [
    "ActorConfig",
    "AlgoConfig",
    "AuthConfig",
    "EnvConfig",
    "EvaluatorConfig",
    "LaunchConfig",
    "LearnerConfig",
    "NetConfig",
    "PRESETS",
    "ReplayConfig",
    "RunConfig",
    "TlsConfig",
    "TransportConfig",
    "derive_seed",
    "dotted_fields",
    "dump_toml",
    "format_validation_error",
    "load_config",
    "parse_value",
    "preset",
    "preset_text",
]


class _Model(BaseModel):
    """Base of every config section: unknown keys are errors, assignments are validated."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)


class EnvConfig(_Model):
    """Which environment the actors and the evaluator build."""

    id: str = Field(
        default="adfq/StochasticCartPole-v0",
        min_length=1,
        description="gymnasium id (project ids need no 'envs:' prefix; 'ale:Breakout' for Atari)",
    )
    kwargs: dict[str, Any] = Field(
        default_factory=dict, description="keyword arguments passed to gymnasium.make"
    )
    num_envs: int = Field(
        default=1, ge=1, le=1024, description="environments stepped by each actor"
    )
    vector: Literal["sync", "async"] = Field(
        default="sync",
        description="how an actor steps its envs: gymnasium's SyncVectorEnv in its own process,"
        " or AsyncVectorEnv with a worker process per env (for expensive envs, e.g. stand-up)",
    )


class AlgoConfig(_Model):
    """The learning rule and the behaviour policy (thesis 5.3-5.4)."""

    kind: Literal["adfq", "dqn", "double_dqn"] = Field(
        default="adfq", description="Deep ADFQ, DQN or Double DQN"
    )
    gamma: float = Field(default=0.99, gt=0.0, le=1.0, description="discount factor")
    n_step: int = Field(
        default=1,
        ge=1,
        le=20,
        description="transitions of n env steps, rewards summed with gamma^k and bootstrapped "
        "with gamma^n (Ape-X, Rainbow; adfq.nstep); 1 is the thesis's one-step update",
    )
    noise_var: float = Field(
        default=0.0, ge=0.0, description="ADFQ TD-target noise variance sigma_w^2 (Eq 4.16)"
    )
    noise_in_competitors: bool = Field(
        default=False,
        description="ADFQ: add sigma_w^2 to the competing-target variances of Eq 4.16-4.19 "
        "too, not only to Eq 4.25-4.26 (the thesis's limit sigma_w << gamma sigma'); with "
        "sigma_w above the next-state sigma it makes the mean's upward and downward steps "
        "nearly equal (bench/ch7_target_bias.py)",
    )
    double_estimator: bool = Field(
        default=False,
        description="ADFQ with a double estimator: the online network's beliefs at s' give "
        "the mixture weights of Eq 4.20 (which next action is best), the target network's "
        "each action's value alone (Eq 4.26), as Double DQN selects with one network and "
        "evaluates with the other; not in the thesis, screened in docs/reproducing.md",
    )
    policy: Literal["thompson", "egreedy", "greedy"] = Field(
        default="egreedy", description="behaviour policy; Thompson sampling needs kind='adfq'"
    )
    eps_start: float = Field(
        default=1.0, ge=0.0, le=1.0, description="initial epsilon of the anneal"
    )
    eps_end: float = Field(default=0.01, ge=0.0, le=1.0, description="final epsilon of the anneal")
    eps_fraction: float = Field(
        default=0.1,
        ge=0.0,
        le=1.0,
        description="fraction of total_steps over which epsilon anneals",
    )
    sigma0: float = Field(
        default=30.0, gt=0.0, description="ADFQ initial std of every Q-belief (app. E)"
    )
    mu0: float = Field(default=0.0, description="ADFQ initial mean of every Q-belief (app. E)")
    var_floor: float = Field(
        default=1e-10,
        gt=0.0,
        le=1.0,
        description="ADFQ variance floor (the author's varth): sigma is clipped to "
        "sqrt(var_floor) before the update and posterior variances are floored at it",
    )
    var_ceiling: float = Field(
        default=1e4,
        gt=0.0,
        description="ADFQ variance ceiling: where a belief is used (the target network's "
        "beliefs, Thompson draws) rho is clipped to [-log sqrt(var_ceiling), "
        "-log sqrt(var_floor)], as the author clips rho before the loss",
    )
    thompson_draw: Literal["per_action", "shared"] = Field(
        default="per_action",
        description="Thompson sampling: one normal draw per action (thesis 7.4.1: 'samples "
        "Q-values for all actions') or one per env step shared by all actions (the author's "
        "build_graph.py: argmax mu + sigma * eps)",
    )
    loss_on: Literal["rho", "sigma"] = Field(
        default="rho",
        description="ADFQ second Huber term on rho = -log sigma (published) or on sigma",
    )
    huber_delta: float = Field(default=1.0, gt=0.0, description="Huber loss threshold")

    @model_validator(mode="after")
    def _check(self) -> AlgoConfig:
        if self.policy == "thompson" and self.kind != "adfq":
            raise ValueError("policy 'thompson' needs a Q-belief: set kind = 'adfq'")
        if self.double_estimator and self.kind != "adfq":
            raise ValueError(
                "double_estimator is ADFQ's: set kind = 'adfq' (Double DQN is kind = 'double_dqn')"
            )
        if self.var_ceiling <= self.var_floor:
            raise ValueError(
                f"var_ceiling ({self.var_ceiling}) must exceed var_floor ({self.var_floor})"
            )
        if self.eps_end > self.eps_start:
            raise ValueError(
                f"eps_end ({self.eps_end}) must not exceed eps_start ({self.eps_start})"
            )
        return self


class NetConfig(_Model):
    """The network body shared by the Q-belief (ADFQ) and the Q (DQN) heads (appendix E)."""

    body: Literal["mlp", "attn", "nature_cnn"] = Field(
        default="mlp", description="MLP, the ATTN conv+MLP network, or the Nature Atari CNN"
    )
    hidden: list[Annotated[int, Field(ge=1, le=65_536)]] = Field(
        default_factory=lambda: [64],
        min_length=1,
        max_length=16,
        description="hidden layer widths of the MLP part (after the convs for attn/nature_cnn)",
    )
    conv_padding: Literal["valid", "same"] = Field(
        default="valid",
        description="padding of the ATTN convolutions: none (3 x 3 x 40 = 360 features) or "
        "TensorFlow's SAME, the author's layers.convolution2d default (5 x 5 x 40 = 1000)",
    )


class ActorConfig(_Model):
    """Actors: how many, how they batch transitions, their exploration (Ape-X option)."""

    num_actors: int = Field(default=1, ge=1, le=256, description="number of actor processes")
    transitions_per_message: int = Field(
        default=50, ge=1, le=100_000, description="transitions an actor packs into one message"
    )
    max_in_flight: int = Field(
        default=2,
        ge=1,
        le=1024,
        description="transition messages an actor may have sent that replay has not yet "
        "inserted; at the limit the actor waits (flow control under the rate limiter)",
    )
    resend_after_s: float = Field(
        default=2.0,
        gt=0.0,
        description="seconds without an acknowledgement from replay before an actor resends "
        "its unacknowledged messages (replay drops the duplicates)",
    )
    network: Literal["numpy", "torch"] = Field(
        default="numpy",
        description="what an actor process acts with: the network's numpy twin (no torch in "
        "the process, a third of the memory) or the torch network itself",
    )
    apex_eps: bool = Field(
        default=False,
        description="fixed per-actor epsilon eps_i = base^(1 + i*alpha/(N-1)) (Ape-X)",
    )
    apex_eps_base: float = Field(default=0.4, gt=0.0, lt=1.0, description="Ape-X epsilon base")
    apex_eps_alpha: float = Field(default=7.0, ge=0.0, description="Ape-X epsilon exponent spread")


class ReplayConfig(_Model):
    """The replay service: TorchRL buffer, sampler, Reverb-style rate limiter, snapshots."""

    capacity: int = Field(default=50_000, ge=1, description="transitions kept (oldest overwritten)")
    storage: Literal["memory", "memmap"] = Field(
        default="memory",
        description="where the buffer lives: RAM, or memory-mapped files in the run folder "
        "(replay/memmap/, TorchRL LazyMemmapStorage) for a capacity beyond RAM",
    )
    compact_next_obs: bool = Field(
        default=False,
        description="store each next/observation that equals a later row's observation, bit "
        "for bit, as an offset to it (exact: samples are unchanged; about half the bytes for "
        "ATTN); memory storage only",
    )
    prioritized: bool = Field(
        default=False, description="prioritised replay (TorchRL PrioritizedSampler)"
    )
    alpha: float = Field(default=0.6, ge=0.0, description="priority exponent of prioritised replay")
    beta: float = Field(default=0.4, ge=0.0, le=1.0, description="importance-sampling exponent")
    priority_eps: float = Field(
        default=1e-6, gt=0.0, description="added to priorities before alpha"
    )
    min_size: int | None = Field(
        default=None,
        ge=1,
        description="transitions inserted before sampling may start; None: "
        "learner.learning_starts (at least one batch), the inline trainer's warm-up",
    )
    samples_per_insert: float | None = Field(
        default=None,
        ge=0.0,
        description="target sampled/inserted ratio of the rate limiter; None: "
        "learner.batch_size / learner.train_freq (the inline schedule); 0 disables",
    )
    error_window: float | None = Field(
        default=None,
        ge=0.0,
        description="allowed deviation from samples_per_insert, in samples; None: room for "
        "every actor's in-flight messages (samples_per_insert x transitions_per_message x "
        "max_in_flight x num_actors)",
    )
    snapshot_every_s: float = Field(
        default=300.0,
        gt=0.0,
        description="seconds between snapshots (the append log covers the time between)",
    )
    log_fsync_every_s: float | None = Field(
        default=1.0,
        gt=0.0,
        description="fsync the append log this often (None: never; a killed replay loses "
        "nothing either way, only a power loss may take the last seconds)",
    )
    record_transitions_every: int = Field(
        default=100,
        ge=0,
        description="the replay service records every k-th transition batch to MCAP (0: none)",
    )

    @model_validator(mode="after")
    def _check(self) -> ReplayConfig:
        if self.compact_next_obs and self.storage != "memory":
            raise ValueError("compact_next_obs needs storage = 'memory'")
        return self


class LearnerConfig(_Model):
    """The learner: optimiser, batches, schedule, target network, publishing, checkpoints."""

    lr: float = Field(default=1e-3, gt=0.0, le=1.0, description="Adam learning rate")
    lr_end: float | None = Field(
        default=None,
        gt=0.0,
        le=1.0,
        description="unset: lr throughout; else the Adam step falls linearly from lr to lr_end "
        "over the first lr_decay_updates updates and stays there (a function of the update "
        "count, so a resumed learner continues the schedule)",
    )
    lr_decay_updates: int = Field(
        default=30_000, ge=1, description="updates over which lr falls to lr_end"
    )
    batch_size: int = Field(default=32, ge=1, le=65_536, description="minibatch size")
    train_freq: int = Field(
        default=1,
        ge=1,
        description="environment steps per learner update (inline and distributed: the "
        "replay's default samples_per_insert is batch_size / train_freq)",
    )
    updates_per_step: int = Field(
        default=1,
        ge=1,
        le=16,
        description="learner updates per due env step (the replay ratio, with train_freq: "
        "updates_per_step / train_freq updates per env step; the replay's default "
        "samples_per_insert scales with it)",
    )
    learning_starts: int = Field(
        default=1000,
        ge=0,
        description="environment steps before learning (distributed: replay's default min_size)",
    )
    target_update: Literal["hard", "soft"] = Field(
        default="hard",
        description="hard copy every target_update_every updates, or Polyak with tau",
    )
    target_update_every: int = Field(default=500, ge=1, description="updates between hard copies")
    tau: float = Field(default=0.005, gt=0.0, le=1.0, description="soft target update rate")
    publish_every: int = Field(default=1, ge=1, description="updates between weights versions")
    publish_interval_s: float = Field(
        default=0.1,
        ge=0.0,
        description="least seconds between weights broadcasts of the learner service "
        "(0: every version); bounds what actors spend adopting weights",
    )
    checkpoint_every_s: float = Field(
        default=300.0, gt=0.0, description="seconds between checkpoints"
    )
    checkpoint_every_updates: int = Field(
        default=5000,
        ge=1,
        description="updates between checkpoints (besides the time period and the first update)",
    )
    grad_clip: float = Field(
        default=10.0, ge=0.0, description="max global gradient norm; 0 disables"
    )
    total_steps: int = Field(
        default=200_000, ge=1, description="environment steps of the whole run"
    )
    device: str = Field(
        default="cpu", pattern=r"^(cpu|cuda(:\d+)?|mps)$", description="torch device"
    )
    compile: bool = Field(
        default=False,
        description="torch.compile the loss (networks, ADFQ posterior, Huber) into one graph: "
        "faster updates after a first one that compiles (seconds to a minute); eager, with "
        "one warning, where it cannot compile",
    )


class EvaluatorConfig(_Model):
    """Periodic evaluation of the current weights on fixed seeds (thesis 5.4.1)."""

    every_steps: int = Field(
        default=2000, ge=1, description="environment steps between evaluations"
    )
    episodes: int = Field(default=5, ge=1, le=10_000, description="episodes per evaluation")
    eps: float = Field(default=0.05, ge=0.0, le=1.0, description="epsilon of the evaluation policy")
    network: Literal["numpy", "torch"] = Field(
        default="numpy",
        description="what the evaluator process plays: the network's numpy twin (no torch in "
        "the process) or the torch network itself",
    )
    playoff_episodes: int = Field(
        default=10,
        ge=0,
        le=1000,
        description="at the end of a run, the best version and the final weights play this "
        "many episodes per set on seeds of their own (protocol base seed 2); the final weights "
        "become the best when they score at least as high; 0: keep the best by its periodic "
        "score",
    )
    protocol_episodes: int = Field(
        default=3,
        ge=0,
        le=1000,
        description="chapter-7 envs: episodes per protocol set (in-sight J at q = 0.02, "
        "navigation discovery on training maps) at each evaluation, with eps; 0: returns only",
    )


class WarmStartConfig(_Model):
    """A DQfD-style warm start (Hester et al. 2018): before the first env step the learner
    trains on a teacher's episodes, its own loss plus a large-margin loss on the teacher's
    action. A deviation from the thesis, which learns from scratch (docs/reproducing.md)."""

    teacher: Literal["none", "planner", "frontier", "guided"] = Field(
        default="none",
        description="envs.tracking.teachers name (chapter-7 envs); none: no warm start",
    )
    episodes: int = Field(
        default=300, ge=1, le=100_000, description="teacher episodes (training distribution)"
    )
    updates: int = Field(default=5000, ge=0, description="pretraining updates on them")
    margin: float = Field(
        default=0.8, ge=0.0, description="how far the teacher's action must lead (value units)"
    )
    weight: float = Field(default=1.0, ge=0.0, description="large-margin loss weight")
    keep_weight: float = Field(
        default=0.0,
        ge=0.0,
        description="large-margin loss weight in every later update too (DQfD); 0: off",
    )
    keep_batch: int = Field(
        default=16, ge=1, le=65_536, description="demonstrations per update for keep_weight"
    )


class TlsConfig(_Model):
    """TLS on every Zenoh link (`tls/host:port` endpoints); files made by `adfq-train certs make`.

    In `cert` and `key`, `{identity}` stands for the service's identity (`learner`, `replay`,
    `evaluator`, `actor-<id>`, `router`, `monitor`): the certificate's common name, which the
    access-control rules match.
    """

    enabled: bool = Field(default=False, description="TLS links only (plain tcp refused)")
    ca: str = Field(default="", description="CA certificate (PEM) that signed every certificate")
    cert: str = Field(default="", description="this service's certificate ({identity} replaced)")
    key: str = Field(default="", description="this service's private key ({identity} replaced)")
    mtls: bool = Field(
        default=True, description="mutual TLS: listeners require a certificate signed by ca"
    )

    @model_validator(mode="after")
    def _files_given(self) -> TlsConfig:
        if self.enabled:
            missing = [name for name in ("ca", "cert", "key") if not getattr(self, name)]
            if missing:
                raise ValueError(f"tls enabled: {', '.join(missing)} must be set")
        return self


class AuthConfig(_Model):
    """Zenoh user/password authentication; the user is the service's identity."""

    enabled: bool = Field(default=False, description="user/password authentication on")
    dictionary_file: str = Field(
        default="",
        description="'user:password' lines; listeners (the router) accept only these",
    )
    password_file: str = Field(
        default="",
        description="this service's password ({identity} replaced); empty: its line in "
        "dictionary_file",
    )

    @model_validator(mode="after")
    def _files_given(self) -> AuthConfig:
        if self.enabled and not (self.dictionary_file or self.password_file):
            raise ValueError("auth enabled: dictionary_file or password_file must be set")
        return self


class TransportConfig(_Model):
    """Zenoh session settings shared by every service of the run."""

    mode: Literal["peer", "client", "router"] = Field(
        default="peer", description="Zenoh session mode"
    )
    listen: list[str] = Field(
        default_factory=list, description="endpoints to listen on, e.g. tcp/127.0.0.1:7447"
    )
    connect: list[str] = Field(default_factory=list, description="endpoints to connect to")
    multicast_scouting: bool = Field(default=False, description="discover peers by UDP multicast")
    connect_retry_s: float = Field(
        default=120.0,
        ge=0.0,
        le=3600.0,
        description="a service in client mode keeps trying to reach its router this long "
        "before it exits 1 (services on several machines start in any order)",
    )
    tls: TlsConfig = Field(default_factory=TlsConfig, description="TLS links")
    auth: AuthConfig = Field(default_factory=AuthConfig, description="authentication")
    access_control: bool = Field(
        default=True,
        description="with TLS or auth on: Zenoh access-control rules per identity (only the "
        "learner publishes weights, only actors transitions, ...); see services.plumbing.access",
    )


class LaunchConfig(_Model):
    """How `adfq-train launch` supervises the services of a run on one machine."""

    max_start_failures: int = Field(
        default=5,
        ge=1,
        le=1000,
        description="a service that exits this many times in a row before it is ready (its "
        "first stats) stops the launch with exit 1 and its last error line",
    )


_PLANNER_ENVS = ("adfq/TargetTracking-v1", "adfq/ATTN-v0")
"""The envs the search planner (a warm-start teacher) plans on: chapter 7's."""


class RunConfig(_Model):
    """One training run: everything a service, the inline trainer or reproduce needs."""

    name: str = Field(
        default="adfq",
        min_length=1,
        max_length=64,
        pattern=r"^[A-Za-z0-9_.\-]+$",
        description="run name; the Zenoh key prefix adfq/<name>/ (no '/', '*', '?', '#', '$')",
    )
    seed: int = Field(default=0, ge=0, lt=2**31, description="seed of everything random in the run")
    run_dir: str | None = Field(
        default=None, description="run folder; None means runs/<name>-<timestamp>/"
    )
    env: EnvConfig = Field(default_factory=EnvConfig, description="environment")
    algo: AlgoConfig = Field(default_factory=AlgoConfig, description="algorithm and policy")
    net: NetConfig = Field(default_factory=NetConfig, description="network")
    actor: ActorConfig = Field(default_factory=ActorConfig, description="actors")
    replay: ReplayConfig = Field(default_factory=ReplayConfig, description="replay")
    learner: LearnerConfig = Field(default_factory=LearnerConfig, description="learner")
    evaluator: EvaluatorConfig = Field(default_factory=EvaluatorConfig, description="evaluator")
    transport: TransportConfig = Field(default_factory=TransportConfig, description="transport")
    launch: LaunchConfig = Field(default_factory=LaunchConfig, description="supervision")
    warm_start: WarmStartConfig = Field(
        default_factory=WarmStartConfig, description="pretraining on a teacher's episodes"
    )

    @model_validator(mode="after")
    def _teacher_fits_the_env(self) -> RunConfig:
        teacher = self.warm_start.teacher
        if teacher == "none":
            return self
        wanted = ("adfq/ATTN-v0",) if teacher != "planner" else _PLANNER_ENVS
        if self.env.id not in wanted:
            raise ValueError(
                f"warm_start.teacher: {teacher!r} plays {' or '.join(wanted)}, not {self.env.id}"
            )
        if self.algo.n_step != 1:
            raise ValueError(
                "warm_start.teacher: the teacher's episodes are one-step transitions; "
                f"set algo.n_step = 1 (got {self.algo.n_step}) or warm_start.teacher = 'none'"
            )
        return self

    def replay_schedule(self) -> ReplayConfig:
        """The replay section with the learner's schedule filled in where it is None.

        ``min_size`` = ``learning_starts`` (at least one batch), ``samples_per_insert`` =
        ``batch_size x updates_per_step / train_freq``, so a distributed run makes as many
        updates per env step as the inline trainer; ``error_window`` leaves room for every
        actor's in-flight messages (at least Reverb's ``2 max(1, spi)`` plus one batch), so
        actors and learner overlap instead of taking turns.
        """
        replay, learner, actor = self.replay, self.learner, self.actor
        spi = (
            learner.batch_size * learner.updates_per_step / learner.train_freq
            if replay.samples_per_insert is None
            else replay.samples_per_insert
        )
        min_size = (
            max(learner.learning_starts, learner.batch_size)
            if replay.min_size is None
            else replay.min_size
        )
        window = replay.error_window
        if window is None:
            in_flight = actor.transitions_per_message * actor.max_in_flight * actor.num_actors
            window = max(spi * in_flight, 2 * max(1.0, spi) + learner.batch_size)
        return replay.model_copy(
            update={"samples_per_insert": spi, "min_size": min_size, "error_window": window}
        )


PRESET_DIR = Path(__file__).parent / "presets"
"""The presets: one TOML file each (``<name>.toml``), its provenance in its comments."""

PRESETS: dict[str, dict[str, Any]] = {
    path.stem: tomllib.loads(path.read_text()) for path in sorted(PRESET_DIR.glob("*.toml"))
}
"""Preset name -> its settings (what the file holds, before defaults fill the rest)."""


def preset_text(name: str) -> str:
    """The preset's file as written, comments included.

    Raises:
        ValueError: for an unknown preset name.
    """
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}")
    return (PRESET_DIR / f"{name}.toml").read_text()


def preset(name: str) -> RunConfig:
    """The RunConfig of a thesis experiment.

    Args:
        name: one of ``PRESETS`` ("cartpole", "cartpole-det", "atari", "tracking",
            "tracking-multi", "attn", "standup").

    Returns:
        A validated RunConfig.

    Raises:
        ValueError: for an unknown preset name.
    """
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}")
    return RunConfig.model_validate(PRESETS[name])


def dotted_fields(
    table: dict[str, Any],
    leaf: Callable[[dict[str, Any]], bool] = lambda _: False,
    prefix: str = "",
) -> dict[str, Any]:
    """A nested table as dotted keys (``replay.capacity``); a sub-table for which ``leaf`` is
    true stays one value."""
    out: dict[str, Any] = {}
    for key, value in table.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict) and not leaf(value):
            out.update(dotted_fields(value, leaf, f"{name}."))
        else:
            out[name] = value
    return out


def parse_value(text: str) -> Any:
    """A TOML literal (``1e-3``, ``true``, ``[64, 64]``, ``"x"``) or else the raw string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _apply_override(data: dict[str, Any], override: str) -> None:
    key, sep, value = override.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ValueError(f"override {override!r}: expected KEY=VALUE, e.g. learner.lr=1e-3")
    parts = key.split(".")
    if any(not p for p in parts):
        raise ValueError(f"override {override!r}: empty component in key {key!r}")
    node = data
    for i, part in enumerate(parts[:-1]):
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise ValueError(f"override {override!r}: {'.'.join(parts[: i + 1])} is not a section")
        node = child
    node[parts[-1]] = parse_value(value.strip())


def _deep_merge(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in top.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = v
    return out


def load_config(
    toml_path: str | Path | None = None,
    overrides: list[str] | None = None,
    *,
    base: RunConfig | str | None = None,
) -> RunConfig:
    """Resolve a run configuration: defaults (or a base), then a TOML file, then overrides.

    Args:
        toml_path: a TOML file laid out like ``dump_toml`` output, or None.
        overrides: ``"section.field=value"`` strings; values are TOML literals
            (``1e-3``, ``true``, ``[64, 64]``, ``"s"``), anything else is taken as a string.
        base: a RunConfig or a preset name the file and overrides apply on top of.

    Returns:
        The validated RunConfig.

    Raises:
        FileNotFoundError: when ``toml_path`` does not exist.
        ValueError: a malformed override or TOML file; ``pydantic.ValidationError`` (a
            ValueError) for out-of-bounds or unknown fields — see ``format_validation_error``.
    """
    if isinstance(base, str):
        base = preset(base)
    data: dict[str, Any] = base.model_dump(mode="json") if base is not None else {}
    if toml_path is not None:
        path = Path(toml_path)
        try:
            file_data = tomllib.loads(path.read_text())
        except tomllib.TOMLDecodeError as err:
            raise ValueError(f"{path}: invalid TOML: {err}") from err
        data = _deep_merge(data, file_data)
    for override in overrides or []:
        _apply_override(data, override)
    return RunConfig.model_validate(data)


_BOUND_TEXT = {
    "greater_than": ("gt", ">"),
    "greater_than_equal": ("ge", ">="),
    "less_than": ("lt", "<"),
    "less_than_equal": ("le", "<="),
}


def _num(value: Any) -> str:
    """``0.0`` -> ``0``: bounds read as a person would write them."""
    if isinstance(value, float) and value.is_integer():
        return str(int(value))
    return str(value)


def _error_message(err: Any) -> str:
    kind = err.get("type", "")
    ctx = err.get("ctx") or {}
    if kind in _BOUND_TEXT:
        key, op = _BOUND_TEXT[kind]
        return f"must be {op} {_num(ctx.get(key))}"
    if kind == "extra_forbidden":
        return "unknown field"
    if kind == "literal_error":
        return f"must be one of {ctx.get('expected')}"
    if kind == "missing":
        return "is required"
    msg = str(err.get("msg", "invalid"))
    return msg.removeprefix("Value error, ")


def format_validation_error(err: ValidationError) -> str:
    """One line per problem: ``learner.lr: must be > 0 (got -1)``.

    Args:
        err: the error raised by ``load_config`` / ``RunConfig.model_validate``.

    Returns:
        The lines joined by newlines.
    """
    lines = []
    for e in err.errors():
        loc = ".".join(str(p) for p in e.get("loc", ())) or "config"
        line = f"{loc}: {_error_message(e)}"
        if e.get("type") not in ("missing",) and "input" in e and not isinstance(e["input"], dict):
            value = e["input"]
            line += f" (got {value!r})" if isinstance(value, str) else f" (got {_num(value)})"
        lines.append(line)
    return "\n".join(lines)


def dump_toml(cfg: RunConfig) -> str:
    """The resolved config as TOML; ``load_config`` of it gives back an equal RunConfig.

    Args:
        cfg: the configuration.

    Returns:
        TOML text (fields that are None are omitted, which reloads as None).
    """
    return tomli_w.dumps(cfg.model_dump(mode="json", exclude_none=True))


def derive_seed(seed: int, *tags: int | str) -> int:
    """A 31-bit seed for one component of a run, e.g. ``derive_seed(seed, "env", actor, i)``.

    Hashing (rather than adding offsets) keeps the streams of different components and
    different runs from overlapping.
    """
    text = "/".join(str(p) for p in (seed, *tags)).encode()
    return int.from_bytes(hashlib.blake2b(text, digest_size=8).digest(), "little") % (2**31)
