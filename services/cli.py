"""`adfq-train`: the command-line face of the project (Typer).

Every command builds typed config objects and hands them to a service, trainer
or experiment module; heavy modules (torch, zenoh, pybullet) are imported inside
the commands, so `adfq-train --help` answers at once.
"""

from __future__ import annotations

import importlib
import inspect
from pathlib import Path
from typing import Annotated, Any

import typer

from services.runners.access_cli import (
    SecretsOpt,
    certs_app,
    check_service_credentials,
    secrets_overrides,
)

app = typer.Typer(
    name="adfq-train",
    help="Distributed actor-learner training for Deep ADFQ, and the thesis experiments.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)
reproduce_app = typer.Typer(help="Reproduce the thesis's experiments into a run folder.")
record_app = typer.Typer(help="Work with MCAP recordings.")
config_app = typer.Typer(help="Show and check run configurations.")
app.add_typer(reproduce_app, name="reproduce")
app.add_typer(record_app, name="record")
app.add_typer(config_app, name="config")
app.add_typer(importlib.import_module("reproduce.standup_commands").standup_app, name="standup")
app.add_typer(certs_app, name="certs")

_REPRODUCE_COMMANDS: dict[str, str] = {
    "tabular": "reproduce.tabular",
    "cartpole": "reproduce.cartpole",
    "atari": "reproduce.atari",
    "tracking": "reproduce.tracking",
    "standup": "reproduce.standup",
}
DEFAULT_PRESET = "attn"
"""The main job: Deep ADFQ with Thompson sampling on ATTN-v0, chapter-7 configuration."""


def _register_reproduce() -> None:
    """Add each chapter's `reproduce <name>` command from its (lightweight) module."""
    for name, module in _REPRODUCE_COMMANDS.items():
        command = importlib.import_module(module).command
        reproduce_app.command(name)(command)


_register_reproduce()
for _name, _module in (
    ("dashboard", "services.watchers.dashboard.command"),
    ("watch", "services.watchers.watch"),
    ("plot", "services.watchers.plot"),
):
    app.command(_name)(importlib.import_module(_module).command)


def _load(
    config: Path | None,
    overrides: list[str] | None,
    run_dir: Path | None = None,
    preset: str | None = None,
):
    """Resolve a run config (the saved one in `run_dir` first); exit 2 naming the bad field."""
    from pydantic import ValidationError

    from adfq.config import format_validation_error, load_config
    from services.plumbing.rundir import RunDir

    saved = RunDir(run_dir).config if run_dir is not None else None
    resumed = saved is not None and saved.exists()
    if config is not None and not resumed and not config.is_file():
        typer.echo(f"--config: {config} is not a TOML file", err=True)
        raise typer.Exit(2)
    try:
        if resumed:
            return load_config(saved, overrides or [])
        return load_config(config, overrides or [], base=preset)
    except ValidationError as err:
        typer.echo(format_validation_error(err), err=True)
    except (ValueError, FileNotFoundError) as err:
        typer.echo(f"config: {err}", err=True)
    raise typer.Exit(2)


ConfigOpt = Annotated[Path | None, typer.Option("--config", help="run config TOML file")]
SetOpt = Annotated[
    list[str] | None, typer.Option("--set", help="override a field: section.field=value")
]
RunDirOpt = Annotated[Path, typer.Option("--run-dir", help="the run folder")]
ConnectOpt = Annotated[
    list[str] | None, typer.Option("--connect", help="Zenoh endpoint to connect to")
]
ListenOpt = Annotated[
    list[str] | None, typer.Option("--listen", help="Zenoh endpoint to listen on")
]
ModeOpt = Annotated[str, typer.Option("--mode", help="Zenoh mode: peer or client")]


def _run_service(
    role: str,
    run_dir: Path,
    config: Path | None,
    overrides: list[str] | None,
    endpoints: tuple[list[str] | None, list[str] | None, str],
    actor_id: int = 0,
    secrets: Path | None = None,
) -> None:
    """Validate (and on first use save) the run config, then run one service until SIGTERM."""
    import importlib

    from services.plumbing.rundir import RunDir
    from services.plumbing.runtime import Endpoints, SessionUnavailable

    cfg = _load(config, [*(overrides or []), *secrets_overrides(secrets)], run_dir)
    connect, listen, mode = endpoints
    if (cfg.transport.tls.enabled or cfg.transport.auth.enabled) and (mode != "client" or listen):
        typer.echo(
            f"{role}: with TLS or auth on, a service is a client of the run's router "
            "(--mode client, no --listen): the router enforces the access rules",
            err=True,
        )
        raise typer.Exit(2)
    check_service_credentials(cfg, role, str(actor_id))
    if not RunDir(run_dir).has_config():
        RunDir(run_dir).write_config_once(cfg)
    else:
        ignored = _unsaved_changes(_load(None, [], run_dir), cfg)
        if ignored:
            typer.echo(
                f"{role}: {RunDir(run_dir).config} holds this run's config and the service "
                f"runs with it; these --set values differ from it and are not used: "
                f"{', '.join(ignored)}",
                err=True,
            )
    where = Endpoints(connect=list(connect or []), listen=list(listen or []), mode=mode)
    main = importlib.import_module(f"services.{role}.service").main
    try:
        if role == "actor":
            main(run_dir, where, actor_id)
        else:
            main(run_dir, where)
    except SessionUnavailable as err:
        typer.echo(str(err), err=True)
        raise typer.Exit(0 if err.stopped else 1) from err


def _unsaved_changes(saved: Any, given: Any) -> list[str]:
    """The dotted fields (``replay.capacity``) whose values differ between two run configs."""
    from adfq.config import dotted_fields

    a, b = dotted_fields(saved.model_dump()), dotted_fields(given.model_dump())
    return sorted(k for k in a.keys() | b.keys() if a.get(k) != b.get(k))


def _launch_overrides(overrides: list[str] | None, env: str | None, steps: int | None) -> list[str]:
    """The `--set` list `launch` resolves its config with (`--env`, `--steps` folded in)."""
    out = list(overrides or [])
    if env is not None:
        out.append(f"env.id={env}")
    if steps is not None:
        out.append(f"learner.total_steps={steps}")
    return out


PresetOpt = Annotated[
    str, typer.Option("--preset", help="base config: attn, cartpole, tracking, atari, ...")
]
ActorsOpt = Annotated[int, typer.Option("--actors", min=1, help="actor processes")]
EnvOpt = Annotated[str | None, typer.Option("--env", help="gymnasium env id")]
StepsOpt = Annotated[
    int | None,
    typer.Option(
        "--steps",
        min=1,
        help="transitions of the run: sets learner.total_steps (saved with the run)",
    ),
]


@app.command()
def launch(
    actors: ActorsOpt = 2,
    preset: PresetOpt = DEFAULT_PRESET,
    env: EnvOpt = None,
    config: ConfigOpt = None,
    overrides: SetOpt = None,
    run_dir: Annotated[Path | None, typer.Option("--run-dir", help="the run folder")] = None,
    resume: Annotated[bool, typer.Option("--resume", help="continue the run in --run-dir")] = False,
    steps: StepsOpt = None,
    minutes: Annotated[
        float | None, typer.Option("--minutes", min=0.0, help="stop after this many minutes")
    ] = None,
    secrets: SecretsOpt = None,
    secure: Annotated[
        bool,
        typer.Option("--secure", help="mTLS + passwords with certificates made in <run>/secrets"),
    ] = False,
    dashboard: Annotated[
        bool, typer.Option("--dashboard", help="also serve the live web dashboard")
    ] = False,
    dashboard_port: Annotated[
        int, typer.Option("--dashboard-port", min=1, max=65535, help="its port")
    ] = 8050,
    backend: Annotated[
        str,
        typer.Option(
            "--backend", help="where the services run: local (this machine) or ray (a cluster)"
        ),
    ] = "local",
    address: Annotated[
        str, typer.Option("--address", help="--backend ray: the cluster, auto or HOST:PORT")
    ] = "auto",
) -> None:
    """Run replay, learner, evaluator and N actors over Zenoh: here, or placed by Ray."""
    import time

    from services.plumbing.rundir import RunDir

    overrides = [*_launch_overrides(overrides, env, steps), *secrets_overrides(secrets)]
    if resume:
        if run_dir is None or not RunDir(run_dir).has_config():
            typer.echo("--resume: needs --run-dir of an existing run (with config.toml)", err=True)
            raise typer.Exit(2)
        cfg = _load(None, overrides, run_dir)
    else:
        overrides.append(f"actor.num_actors={actors}")
        cfg = _load(config, overrides, preset=preset)
        if run_dir is None:
            run_dir = Path(cfg.run_dir or "runs") / f"{cfg.name}-{time.strftime('%Y%m%d-%H%M%S')}"
        if RunDir(run_dir).has_config():
            typer.echo(f"--run-dir: {run_dir} holds a run already; add --resume", err=True)
            raise typer.Exit(2)
        if secure and secrets is None:
            from services.runners.access_cli import make_run_secrets
            from services.runners.spawn import router_hosts

            folder = make_run_secrets(run_dir, cfg.actor.num_actors, router_hosts(backend, address))
            cfg = _load(config, [*overrides, *secrets_overrides(folder)], preset=preset)
    from services.runners.access_cli import credential_problems
    from services.runners.launch import launch as run_launch
    from services.runners.preflight import problems
    from services.runners.spawn import BACKENDS

    if backend not in BACKENDS:
        typer.echo(f"--backend: must be one of {', '.join(BACKENDS)} (got {backend})", err=True)
        raise typer.Exit(2)
    # Under Ray the learner's GPU is on some node; the backend checks the cluster offers one.
    found = problems(cfg, run_dir, check_device=backend == "local") + credential_problems(cfg)
    if found:
        for line in found:
            typer.echo(f"launch: {line}", err=True)
        raise typer.Exit(2)
    if steps is None and minutes is None:
        steps = cfg.learner.total_steps
    num_actors = cfg.actor.num_actors if resume else actors
    raise typer.Exit(
        run_launch(
            cfg,
            run_dir,
            num_actors,
            steps=steps,
            minutes=minutes,
            resume=resume,
            dashboard_port=dashboard_port if dashboard else None,
            backend=backend,
            address=address,
        )
    )


ActorIdOpt = Annotated[int, typer.Option("--actor-id", min=0, help="this actor's id")]


def _add_service_command(role: str, summary: str) -> None:
    """Register `adfq-train <role>`: the common options, and `--actor-id` for the actor."""

    def command(
        run_dir: RunDirOpt,
        actor_id: ActorIdOpt = 0,
        config: ConfigOpt = None,
        overrides: SetOpt = None,
        connect: ConnectOpt = None,
        listen: ListenOpt = None,
        mode: ModeOpt = "peer",
        secrets: SecretsOpt = None,
    ) -> None:
        endpoints = (connect, listen, mode)
        _run_service(role, run_dir, config, overrides, endpoints, actor_id, secrets)

    if role != "actor":  # one replay, learner and evaluator per run: they take no --actor-id
        signature = inspect.signature(command)
        shown = [p for p in signature.parameters.values() if p.name != "actor_id"]
        command.__signature__ = signature.replace(parameters=shown)  # type: ignore[attr-defined]
    command.__doc__ = summary
    app.command(role)(command)


_add_service_command("actor", "Run one actor: step envs, stream transitions, follow the weights.")
_add_service_command(
    "replay", "Run the replay service: store transitions, answer samples, snapshot."
)
_add_service_command("learner", "Run the learner: sample, update, publish weights, checkpoint.")
_add_service_command("evaluator", "Run the evaluator: evaluation episodes on the latest weights.")
app.command("evaluate")(importlib.import_module("services.runners.evaluate").command)
app.command("sweep")(importlib.import_module("services.runners.sweep").command)


@app.command()
def router(
    listen: Annotated[
        list[str] | None,
        typer.Option(
            "--listen",
            help="endpoint (default tcp/127.0.0.1:7447 or, with TLS, tls/127.0.0.1:7447: "
            "loopback; tls/0.0.0.0:7447 for all hosts)",
        ),
    ] = None,
    connect: ConnectOpt = None,
    config: ConfigOpt = None,
    overrides: SetOpt = None,
    secrets: SecretsOpt = None,
) -> None:
    """Run a Zenoh router in Python (no zenohd needed) until SIGTERM.

    With TLS or auth on (`--secrets`, or the config), it enforces the run's access-control
    rules (run name and actor count from the config) and counts what they refuse.
    """
    import signal

    from services.plumbing.signals import StopEvent
    from services.runners.router import serve_router

    cfg = _load(config, [*(overrides or []), *secrets_overrides(secrets)])
    stop = StopEvent()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    tls = cfg.transport.tls.enabled
    endpoints = list(listen or [f"{'tls' if tls else 'tcp'}/127.0.0.1:7447"])
    try:
        serve_router(cfg, endpoints, list(connect or []), stop)
    except ValueError as err:
        typer.echo(f"router: {err}", err=True)
        raise typer.Exit(2) from err


@app.command()
def status(
    connect: Annotated[
        list[str] | None, typer.Option("--connect", help="endpoint of the run's router")
    ] = None,
    run: Annotated[str | None, typer.Option("--run", help="run name (config `name`)")] = None,
    run_dir: Annotated[
        Path | None,
        typer.Option("--run-dir", help="a running `launch` folder (endpoint and name from it)"),
    ] = None,
    wait: Annotated[float, typer.Option("--wait", help="seconds to collect stats")] = 2.0,
    as_json: Annotated[bool, typer.Option("--json", help="print JSON instead of a table")] = False,
    secrets: SecretsOpt = None,
) -> None:
    """List the services alive in a run, with their latest stats."""
    import json

    from services.plumbing.rundir import RunDir
    from services.watchers.status import show_status

    if run_dir is not None:
        try:
            state = json.loads(RunDir(run_dir).launch_state.read_text())
        except (FileNotFoundError, json.JSONDecodeError) as err:
            typer.echo(f"--run-dir: no launch.json in {run_dir} ({err})", err=True)
            raise typer.Exit(2) from err
        connect = connect or [state["endpoint"]]
        run = run or state["run"]
    if not connect or not run:
        typer.echo("status: give --connect and --run, or --run-dir of a launch", err=True)
        raise typer.Exit(2)
    from services.runners.access_cli import monitor_security

    security = monitor_security(secrets, run_dir)
    raise typer.Exit(show_status(list(connect), run, wait, as_json=as_json, security=security))


@config_app.command("show")
def config_show(
    preset: PresetOpt = DEFAULT_PRESET,
    config: ConfigOpt = None,
    overrides: SetOpt = None,
    actors: ActorsOpt = 2,
    env: EnvOpt = None,
    steps: StepsOpt = None,
) -> None:
    """Print the preset's file (its provenance comments included), then the config `launch`
    would run with the same options, as TOML."""
    from adfq.config import PRESET_DIR, dump_toml, preset_text

    overrides = [*_launch_overrides(overrides, env, steps), f"actor.num_actors={actors}"]
    cfg = _load(config, overrides, preset=preset)
    schedule = cfg.replay_schedule()
    if config is None:
        source = "\n".join(f"# | {line}".rstrip() for line in preset_text(preset).splitlines())
        typer.echo(f"# preset {preset} ({PRESET_DIR.name}/{preset}.toml):\n{source}\n")
        typer.echo("# resolved config:")
    typer.echo(dump_toml(cfg))
    typer.echo(
        f"# replay schedule as run (fields left unset follow the learner): min_size = "
        f"{schedule.min_size}, samples_per_insert = {schedule.samples_per_insert:g}, "
        f"error_window = {schedule.error_window:g}"
    )


@record_app.command("inspect")
def record_inspect(path: Annotated[Path, typer.Argument(help="an MCAP file")]) -> None:
    """Summarise an MCAP recording (also one whose writer was killed)."""
    from services.plumbing.recording import inspect_command

    inspect_command(path)


@record_app.command("export-tensorboard")
def record_export_tensorboard(
    run_dir: Annotated[Path, typer.Argument(help="a run folder with recordings/")],
    out: Annotated[
        Path | None, typer.Option("--out", help="log folder (default RUN_DIR/tensorboard)")
    ] = None,
) -> None:
    """Write a run's TensorBoard event files from its MCAP recordings (runs made before
    launch wrote them)."""
    from services.watchers.tensorboard import ExportError, export_run

    try:
        folder, taken, tags = export_run(run_dir, out)
    except ExportError as err:
        typer.echo(f"export-tensorboard: {err}", err=True)
        raise typer.Exit(2) from err
    typer.echo(f"wrote {folder}: {taken} messages as {len(tags)} series")
    typer.echo(f"view with: tensorboard --logdir {folder}")


@app.command("render-episode")
def render_episode(
    out: Annotated[Path, typer.Option("--out", help="folder for the PNG frames and GIF")],
    env: Annotated[str, typer.Option("--env", help="tracking env id")] = "adfq/ATTN-v0",
    policy: Annotated[
        str, typer.Option("--policy", help="planner, greedy or random (ignored with --run-dir)")
    ] = "planner",
    run_dir: Annotated[
        Path | None, typer.Option("--run-dir", help="render a checkpoint of this run")
    ] = None,
    checkpoint: Annotated[
        str,
        typer.Option(
            "--checkpoint", help="with --run-dir: best (the selected model), latest or a file"
        ),
    ] = "best",
    seed: Annotated[int, typer.Option("--seed", help="episode seed")] = 0,
    every: Annotated[int, typer.Option("--every", min=1, help="keep every k-th frame")] = 1,
) -> None:
    """Write one tracking episode (PNG frames + animated GIF) of a saved policy or the planner."""
    from envs.tracking.render import render_episode as write

    chosen: object = policy
    env_kwargs: dict = {}
    if run_dir is not None:
        chosen, env, env_kwargs = _saved_policy(run_dir, checkpoint)
    try:
        result = write(out, env, chosen, seed=seed, every=every, **env_kwargs)
    except ValueError as err:
        typer.echo(f"render-episode: {err}", err=True)
        raise typer.Exit(2) from err
    typer.echo(f"wrote {len(result['frames'])} frames and {result['gif']}")


def _saved_policy(run_dir: Path, checkpoint: str):
    """(greedy policy of the run's checkpoint, the run's env id, its env options): the episode
    is drawn in the env the run trained in, observation options included."""
    from adfq.policies import NetworkPolicy
    from envs import env_spaces
    from services.runners.evaluate import checkpoint_file, load_weights

    cfg = _load(None, None, run_dir)
    if not cfg.env.id.startswith(("adfq/ATTN", "adfq/TargetTracking")):
        typer.echo(f"--run-dir: render-episode draws tracking runs; this run is {cfg.env.id}")
        raise typer.Exit(2)
    path, _ = checkpoint_file(run_dir, checkpoint)
    if checkpoint == "best" and not path.exists():
        latest, _ = checkpoint_file(run_dir, "latest")
        if latest.exists():
            typer.echo("render-episode: no best checkpoint yet (no evaluation); drawing latest")
            path = latest
    if not path.exists():
        typer.echo(f"--run-dir: no {checkpoint} checkpoint at {path}", err=True)
        raise typer.Exit(2)
    weights, _ = load_weights(path)
    space, num_actions = env_spaces(cfg.env.id, cfg.env.kwargs)
    policy = NetworkPolicy.from_weights(cfg, weights, space, num_actions)
    return policy, cfg.env.id, dict(cfg.env.kwargs)


@app.command()
def version() -> None:
    """Print the installed version."""
    from importlib.metadata import version as dist_version

    typer.echo(dist_version("adfq-train"))


def main() -> None:
    """The console entry point: the Typer app, with a diverged run (``TrainingDiverged``, a
    FloatingPointError naming the update and the config keys) reported in one line."""
    try:
        app()
    except FloatingPointError as err:
        typer.echo(f"adfq-train: {err}", err=True)
        raise SystemExit(1) from None


if __name__ == "__main__":
    main()
