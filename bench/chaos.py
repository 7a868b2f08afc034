"""Chaos: a CartPole run under random `kill -9`, against an undisturbed run of the same seed.

For each backend (`local`: subprocesses of this machine; `ray`: placed on a simulated Ray
cluster, a head with ``adfq_storage`` and a worker node with ``adfq_actor`` slots, as in
`bench/ray_launch.py`) the bench runs `adfq-train launch --preset cartpole` twice with the same
seed and `--minutes` budget: undisturbed, then under chaos, where every `--kill-every LO,HI`
seconds (uniform, from an RNG seeded by `--seed`) a random service is killed with SIGKILL:
an actor, replay, the learner or the evaluator, and under Ray also the actors' worker node
(removed ungracefully after a spare node was added, so the actors have somewhere to come back
to). A kill waits until its victim is back from the previous one, and none starts in the last
`QUIET_END_S` of the budget. The bench watches the run's stats live over Zenoh (and reads its
MCAP recordings afterwards) and its `launch.json` (pid, restarts and node per service); at the
end it evaluates both runs' latest learner checkpoints (`adfq-train evaluate`), prints a table
per backend and writes them to `--out` (`chaos.json`, `chaos.md`).

What the figures are (each fault row's bound is the services' stated guarantee):

* actor: what one killed incarnation lost, in messages (`seq` of its last stats message, which
  the bench waits for right before the kill, minus the growth of replay's per-actor `messages`
  counter over that incarnation) and in transitions (`env_steps` minus the growth of
  `transitions`). Bound: `actor.max_in_flight` unacknowledged messages; in transitions, those
  messages plus the one being filled (never sent). Steps taken between that stats message and
  the kill are not seen, so the figure can fall short by those few (a negative one shows as 0).
  Replay's counters are read at the last stats message that names the incarnation; a restarted
  actor needs seconds to start, so nothing of the old one arrives after that.
* replay: `inserted` in its last stats before the kill minus in the first of the restarted
  replay (acknowledged transitions that did not come back from its snapshot and append log),
  bound 0; and `gaps` (sequence numbers that never arrived) at the end of the run, bound 0.
* learner: updates lost (`step` before the kill minus the step the restarted learner resumed
  at: bounded by the checkpoint period; no data is lost) and versions that went backwards:
  over each actor's and the evaluator's recorded stats (actor `version`, evaluator
  `last_version` and its results' `version`), in time order across the restarts of the same
  service, a version below one that service reported before. Bound 0 (the learner's own
  `version` is scanned too and shown beside it).
* evaluator: that it came back.
* node (Ray): the actor figures summed over the actors that ran on the node.
* not killed: messages of each actor's last incarnation neither inserted nor counted at replay
  (`bench/soak.py`'s `uncounted_loss`): what the launcher's stop at the end cost, not a fault.
* restarts: the launcher's count in `launch.json` (for actors it includes node kills); back in:
  the longest time from a kill to the first stats message of the new process (a new actor
  incarnation).
* budget: whether the launch ended on its own ("... budget reached"), with its stop line; and
  whether the learner then made the updates the schedule owes or the launcher gave up on it
  (its "learner stalled" line).
* final evaluation: mean return (± SD) over `--eval-episodes` episodes of each run's latest
  learner checkpoint (the CartPole protocol), chaos against undisturbed.

Run: ``.venv/bin/python bench/chaos.py [--minutes 10] [--backend local|ray|both] [--actors 2]
[--seed 0] [--kill-every 30,90] [--eval-episodes 20] [--set section.field=value] [--out DIR]``
(`--set` goes to both runs of each backend). Exit 1 when a bound is broken, a kill was not
restarted or the chaos run did not reach its budget; 2 when `--out` already holds a run.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import time
from collections import Counter, defaultdict
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

# Run as `python bench/chaos.py`, only bench/ is on the path; the helpers reused from the
# soak bench and the service tests are imported from the repository root.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rich.console import Console  # noqa: E402
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn  # noqa: E402
from rich.table import Table  # noqa: E402

from adfq.config import RunConfig, load_config  # noqa: E402
from bench.soak import final_stats, uncounted_loss  # noqa: E402
from services.plumbing.rundir import RunDir  # noqa: E402
from services.plumbing.stats import ReplayStats  # noqa: E402
from services.plumbing.transport import open_session  # noqa: E402
from services.runners.ray_sim import add_actor_node, storage_head  # noqa: E402
from services.watchers.decode import Record, read_recordings  # noqa: E402
from services.watchers.sources import StatsStream  # noqa: E402
from tests.services.helpers import cli, launch_state, start_launch, wait_for  # noqa: E402

console = Console(width=None if sys.stdout.isatty() else 150)
ENV_ID = "adfq/StochasticCartPole-v0"
SERVICE_ROLES = ("actor", "replay", "learner", "evaluator")
QUIET_END_S = 20.0
"""No kill starts this close to the end of the budget (its restart would not be seen)."""
FRESH_WAIT_S = 3.0
"""How long a kill waits for its victim's next stats message (stats go out once a second)."""
LATE_S = 300.0
"""How long after its budget a launch may take to stop before the bench stops it."""


@dataclass
class Kill:
    """One fault the bench caused: a service killed, or a Ray node removed with its actors."""

    role: str
    """actor, replay, learner, evaluator or node."""
    target: str
    """The service ('actor/1') or the Ray node id."""
    t_s: float
    """Seconds since the launch started."""
    time_ns: int
    """Wall clock of the kill (the clock of the stats' `time_ns`)."""
    monotonic: float
    """`time.monotonic()` at the kill."""
    victims: dict[str, dict[str, Any]]
    """Per service killed: pid, restarts and node before the kill, and its last stats."""
    restarted_s: dict[str, float] = field(default_factory=dict)
    """Per victim, seconds from the kill to its restart in `launch.json`."""
    node_after: dict[str, str | None] = field(default_factory=dict)
    """Per victim, the node it was restarted on."""


def pid_alive(pid: int | None) -> bool:
    """Whether process `pid` exists."""
    if not pid:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class Watch:
    """One run seen live: every stats and evaluation record, and `launch.json` (pumped)."""

    def __init__(self, run_dir: Path, state: dict[str, Any]) -> None:
        self.run_dir = run_dir
        self.state = state
        self.records: list[Record] = []
        self.latest: dict[str, Record] = {}
        self._since: dict[str, tuple[int | None, int]] = {}
        self._session = open_session("peer", [], [state["endpoint"]])
        self._stream = StatsStream(self._session, state["run"], evals=True, alive=False)
        self.pump()

    @property
    def services(self) -> dict[str, dict[str, Any]]:
        return self.state["services"]

    def pump(self) -> None:
        """Take what arrived and re-read `launch.json`."""
        for _, message in self._stream.drain():
            if isinstance(message, Record):
                self.records.append(message)
                if message.kind == "stats":
                    self.latest[message.name] = message
        self.state = launch_state(self.run_dir) or self.state
        now = time.time_ns()
        for name, info in self.services.items():
            if self._since.get(name, (None, 0))[0] != info.get("pid"):
                self._since[name] = (info.get("pid"), now)

    def up(self, name: str) -> bool:
        """Whether `name`'s current process is alive and has published stats."""
        pid, since = self._since.get(name, (None, 0))
        record = self.latest.get(name)
        return pid_alive(pid) and record is not None and record.time_ns > since

    def fresh(self, name: str) -> dict[str, Any]:
        """`name`'s next stats message (its latest after `FRESH_WAIT_S`)."""
        asked = time.time_ns()
        deadline = time.monotonic() + FRESH_WAIT_S
        while time.monotonic() < deadline:
            self.pump()
            record = self.latest.get(name)
            if record is not None and record.time_ns >= asked:
                return record.values
            time.sleep(0.02)
        record = self.latest.get(name)
        return record.values if record else {}

    def value(self, name: str, key: str) -> Any:
        record = self.latest.get(name)
        return record.values.get(key) if record else None

    def close(self) -> None:
        self._stream.close()
        self._session.close()


class Chaos:
    """Kills a random service (or Ray node) of one run every `every` seconds (seeded).

    Args:
        rng: the kill schedule's and the victims' random source.
        every: (low, high) seconds between kills, drawn uniformly.
        cluster: the Ray `Cluster` whose actor nodes may be removed (None: no node kills).
        slots: `adfq_actor` slots of the spare node added before a node is removed.
    """

    def __init__(
        self, rng: random.Random, every: tuple[float, float], cluster: Any = None, slots: int = 0
    ) -> None:
        self.rng = rng
        self.every = every
        self.cluster = cluster
        self.slots = slots
        self.roles = (*SERVICE_ROLES, "node") if cluster is not None else SERVICE_ROLES
        self.kills: list[Kill] = []
        self.next_at: float | None = None
        self.plan: tuple[str, str] | None = None

    def tick(self, watch: Watch, started: float, end: float, say: Any) -> None:
        """Note restarts; kill when one is due and its victim is up."""
        now = time.monotonic()
        self._note_restarts(watch, now)
        if self.next_at is None:
            if (watch.value("replay/0", "inserted") or 0) > 0 and watch.up("learner/0"):
                self.next_at = now + self.rng.uniform(*self.every)
            return
        if now < self.next_at or now > end - QUIET_END_S:
            return
        if self.plan is None:
            role = self.rng.choice(self.roles)
            actors = sorted(n for n in watch.services if n.startswith("actor/"))
            target = self.rng.choice(actors) if role in ("actor", "node") else f"{role}/0"
            self.plan = (role, target)
        kill = self._strike(watch, started)
        if kill is None:  # the victim is not back from an earlier kill yet
            self.next_at = now + 1.0
            return
        self.kills.append(kill)
        self.plan = None
        self.next_at = time.monotonic() + self.rng.uniform(*self.every)
        say(f"[bold red]kill[/] t={kill.t_s:6.1f} s  {kill.role} {kill.target}")

    def _strike(self, watch: Watch, started: float) -> Kill | None:
        assert self.plan is not None
        role, target = self.plan
        if role == "node":
            return self._remove_node(watch, started)
        if not watch.up(target):
            return None
        victims = {target: self._victim(watch, target)}
        os.kill(watch.services[target]["pid"], signal.SIGKILL)
        now = time.monotonic()
        return Kill(role, target, round(now - started, 1), time.time_ns(), now, victims)

    def _remove_node(self, watch: Watch, started: float) -> Kill | None:
        _, actor = self.plan or ("", "")
        node_id = watch.services[actor].get("node")
        nodes = {node.node_id: node for node in self.cluster.worker_nodes}
        on_node = [n for n, s in watch.services.items() if s.get("node") == node_id]
        if node_id not in nodes or not all(watch.up(name) for name in on_node):
            return None
        add_actor_node(self.cluster, self.slots)  # the spare the actors come back on
        victims = {name: self._victim(watch, name) for name in on_node}
        self.cluster.remove_node(nodes[node_id], allow_graceful=False)
        now = time.monotonic()
        return Kill("node", node_id, round(now - started, 1), time.time_ns(), now, victims)

    @staticmethod
    def _victim(watch: Watch, name: str) -> dict[str, Any]:
        info = watch.services[name]
        return {
            "pid": info["pid"],
            "restarts": info["restarts"],
            "node": info.get("node"),
            "stats": watch.fresh(name),
        }

    def _note_restarts(self, watch: Watch, now: float) -> None:
        for kill in self.kills:
            for name, victim in kill.victims.items():
                info = watch.services[name]
                if name not in kill.restarted_s and info["restarts"] > victim["restarts"]:
                    kill.restarted_s[name] = round(now - kill.monotonic, 1)
                    kill.node_after[name] = info.get("node")


@dataclass
class RunResult:
    """One launch as the bench saw it."""

    run_dir: Path
    exit_code: int
    stop_line: str
    """Why the launcher stopped."""
    drain: str
    """How the learner's drain at the end of the budget went."""
    services: dict[str, dict[str, Any]]
    records: list[Record]
    kills: list[Kill]

    @property
    def budget_reached(self) -> bool:
        return "budget reached" in self.stop_line


def launcher_said(log: Path, prefix: str, otherwise: str) -> str:
    """The rest of the launcher's last `[launch] <prefix>` line in its log (else `otherwise`)."""
    try:
        lines = log.read_text(errors="replace").splitlines()
    except OSError:
        return "(no launch log)"
    mark = f"[launch] {prefix}"
    found = [line.split(mark, 1)[1].strip() for line in lines if mark in line]
    return found[-1] if found else otherwise


def run_launch(run_dir: Path, argv: list[str], minutes: float, chaos: Chaos | None) -> RunResult:
    """Start the launch, watch it (and let `chaos` strike) until it ends; what it did."""
    run_dir.parent.mkdir(parents=True, exist_ok=True)
    label = f"{run_dir.parent.name} {run_dir.name}"
    proc = start_launch(run_dir, *argv)
    started = time.monotonic()
    end = started + 60 * minutes
    log = run_dir.parent / f"{run_dir.name}-launch.log"
    watch: Watch | None = None
    try:
        wait_for(lambda: launch_state(run_dir) or proc.poll() is not None, 180, "launch.json")
        state = launch_state(run_dir)
        if state is None:
            raise SystemExit(f"{label}: launch exited {proc.returncode}; see {log}")
        watch = Watch(run_dir, state)
        columns = (TextColumn("{task.description}"), BarColumn(), TimeElapsedColumn())
        with Progress(*columns, TextColumn("{task.fields[status]}"), console=console) as bar:
            task = bar.add_task(label, total=60 * minutes, status="starting")
            printed, stopped = 0.0, False
            while proc.poll() is None:
                watch.pump()
                if chaos is not None:
                    chaos.tick(watch, started, end, bar.console.print)
                now = time.monotonic()
                status = _status(watch, chaos)
                bar.update(task, completed=min(now - started, 60 * minutes), status=status)
                if not console.is_terminal and now - printed >= 30:
                    printed = now
                    bar.console.print(f"{label} t={now - started:6.0f} s  {status}")
                if now > end + LATE_S and not stopped:
                    bar.console.print(f"[red]{label}: still running {LATE_S:.0f} s late; SIGTERM")
                    proc.send_signal(signal.SIGTERM)
                    stopped = True
                time.sleep(0.2)
            watch.pump()
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            proc.wait(timeout=180)
        if watch is not None:
            watch.close()
    records = merge(watch.records, read_recordings(run_dir))
    services = (launch_state(run_dir) or watch.state)["services"]
    kills = chaos.kills if chaos else []
    stop = launcher_said(log, "stopping:", "(the launcher printed no stop line)")
    drain = launcher_said(log, "learner stalled", "made the updates owed")
    drain = drain if drain.startswith("made") else f"stalled {drain}"
    if drain.startswith("made") and (done := launcher_said(log, "learner done", "")):
        drain = f"done {done}"  # a restarted learner: replay served every sample
    return RunResult(run_dir, proc.returncode, stop, drain, services, records, kills)


def _status(watch: Watch, chaos: Chaos | None) -> str:
    restarts = sum(s["restarts"] for s in watch.services.values())
    text = (
        f"inserted {watch.value('replay/0', 'inserted') or 0}  "
        f"updates {watch.value('learner/0', 'step') or 0}  restarts {restarts}"
    )
    if chaos is not None:
        by_role = Counter(k.role for k in chaos.kills)
        text += f"  kills {len(chaos.kills)} " + " ".join(f"{r}:{n}" for r, n in by_role.items())
    return text


def merge(live: list[Record], recorded: list[Record]) -> list[Record]:
    """Both lists as one, each message once, in time order."""
    seen: dict[tuple[str, str, str, int], Record] = {}
    for record in (*recorded, *live):
        seen.setdefault((record.kind, record.role, record.service_id, record.time_ns), record)
    return sorted(seen.values(), key=lambda r: r.time_ns)


def stats_of(records: list[Record], role: str) -> list[Record]:
    return [r for r in records if r.kind == "stats" and r.role == role]


def incarnation_losses(records: list[Record]) -> dict[tuple[str, str], dict[str, int]]:
    """Per (actor id, incarnation): messages and transitions it made that replay never got."""
    lives: dict[str, dict[str, dict[str, int]]] = defaultdict(dict)
    for record in stats_of(records, "actor"):
        v = record.values
        if v.get("incarnation") is None:
            continue
        life = lives[record.service_id].setdefault(str(v["incarnation"]), {"seq": 0, "steps": 0})
        life["seq"] = max(life["seq"], int(v.get("seq") or 0))
        life["steps"] = max(life["steps"], int(v.get("env_steps") or 0))
    tracks: dict[tuple[str, str], dict[str, Any]] = {}
    for record in stats_of(records, "replay"):
        for actor_id, track in (record.values.get("actors") or {}).items():
            tracks[(str(actor_id), str(track.get("incarnation")))] = track
    losses = {}
    for actor_id, by_incarnation in lives.items():
        messages = transitions = 0  # replay's per-actor counters run on across incarnations
        for incarnation, life in by_incarnation.items():
            track = tracks.get((actor_id, incarnation))
            got_messages = track["messages"] - messages if track else 0
            got_transitions = track["transitions"] - transitions if track else 0
            if track:
                messages, transitions = track["messages"], track["transitions"]
            losses[(actor_id, incarnation)] = {
                "messages": max(life["seq"] - got_messages, 0),
                "transitions": max(life["steps"] - got_transitions, 0),
            }
    return losses


def versions_backwards(records: list[Record]) -> dict[str, int]:
    """Per service: how often a weights version it reported fell below one it reported before
    (across its restarts; versions < 0, before any weights, are left out)."""
    chains: dict[str, list[int]] = defaultdict(list)
    for record in records:
        v = record.values
        if record.kind == "eval":
            version = v.get("version")
        elif record.role == "evaluator":
            version = v.get("last_version")
        elif record.role in ("actor", "learner"):
            version = v.get("version")
        else:
            continue
        if isinstance(version, int) and version >= 0:
            chains[record.name].append(version)
    found = {}
    for name, versions in chains.items():
        top, drops = -1, 0
        for version in versions:
            drops += version < top
            top = max(top, version)
        found[name] = drops
    return found


def first_after(records: list[Record], kill: Kill, name: str) -> Record | None:
    """The first stats message of `name`'s process after the kill (a new actor incarnation)."""
    old = kill.victims[name]["stats"].get("incarnation")
    for record in records:
        if record.kind != "stats" or record.name != name or record.time_ns <= kill.time_ns:
            continue
        if record.role == "actor" and str(record.values.get("incarnation")) == str(old):
            continue
        return record
    return None


def fault_rows(run: RunResult, cfg: RunConfig) -> list[dict[str, Any]]:
    """One row per fault kind the run suffered (and the actors' end-of-run row)."""
    in_flight, per_message = cfg.actor.max_in_flight, cfg.actor.transitions_per_message
    message_max = per_message + cfg.env.num_envs - 1  # a batch closes at the first step past it
    losses = incarnation_losses(run.records)
    backwards = versions_backwards(run.records)
    seen_backwards = sum(n for name, n in backwards.items() if not name.startswith("learner"))
    restarts: Counter[str] = Counter()
    for name, info in run.services.items():
        restarts[name.split("/")[0]] += info["restarts"]
    rows = []
    for role in (*SERVICE_ROLES, "node"):
        kills = [k for k in run.kills if k.role == role]
        if role == "node" and not kills:
            continue
        pairs = [(k, first_after(run.records, k, name)) for k in kills for name in k.victims]
        back = [after for _, after in pairs]
        back_s = [(after.time_ns - k.time_ns) / 1e9 for k, after in pairs if after]
        row: dict[str, Any] = {
            "fault": role,
            "kills": len(kills),
            "restarts": restarts[role]
            if role != "node"
            else sum(len(k.restarted_s) for k in kills),
            "back_in_s": round(max(back_s), 1) if back_s else None,
            "all_back": all(back) and all(len(k.restarted_s) == len(k.victims) for k in kills),
        }
        if role in ("actor", "node"):
            per_kill = []
            for k in kills:
                lost = [
                    losses.get((name.split("/")[1], str(v["stats"].get("incarnation"))), {})
                    for name, v in k.victims.items()
                ]
                per_kill.append(
                    {
                        "actors": len(lost),
                        "messages": sum(x.get("messages", 0) for x in lost),
                        "transitions": sum(x.get("transitions", 0) for x in lost),
                    }
                )
            worst_m = max((p["messages"] for p in per_kill), default=0)
            worst_t = max((p["transitions"] for p in per_kill), default=0)
            actors = max((p["actors"] for p in per_kill), default=1)
            bound_m = actors * in_flight
            bound_t = actors * (in_flight * message_max + per_message - 1)
            row |= {
                "lost_per_kill": per_kill,
                "lost": f"{worst_m} msgs / {worst_t} tr. per kill "
                f"({sum(p['transitions'] for p in per_kill)} tr. in all)",
                "bound": f"{bound_m} msgs / {bound_t} tr. per kill",
                "ok": worst_m <= bound_m and worst_t <= bound_t,
            }
        elif role == "replay":
            regress = []
            for k, after in zip(kills, back, strict=True):
                before = k.victims["replay/0"]["stats"].get("inserted", 0)
                regress.append(max(before - (after.values["inserted"] if after else 0), 0))
            gaps = final_replay(run).gaps
            row |= {
                "lost_per_kill": regress,
                "gaps": gaps,
                "lost": f"{max(regress, default=0)} acked tr. per kill; {gaps} gaps",
                "bound": "0 tr.; 0 gaps",
                "ok": max(regress, default=0) == 0 and gaps == 0,
            }
        elif role == "learner":
            updates = []
            for k, after in zip(kills, back, strict=True):
                before = k.victims["learner/0"]["stats"].get("step", 0)
                updates.append(max(before - (after.values.get("step", 0) if after else 0), 0))
            own = sum(n for name, n in backwards.items() if name.startswith("learner"))
            row |= {
                "updates_lost_per_kill": updates,
                "versions_backwards": seen_backwards,
                "learner_versions_backwards": own,
                "lost": f"{seen_backwards} versions backwards (learner's own {own}); "
                f"{max(updates, default=0)} updates redone per kill",
                "bound": "0 versions backwards",
                "ok": seen_backwards == 0,
            }
        else:
            row |= {"lost": "-", "bound": "comes back", "ok": True}
        row["ok"] = row["ok"] and row["all_back"]
        rows.append(row)
    survivors = uncounted_loss(final_stats(run.run_dir, "actor"), final_replay(run))
    rows.append(
        {
            "fault": "not killed",
            "kills": 0,
            "restarts": "-",
            "back_in_s": None,
            "lost": f"{sum(survivors.values())} msgs ("
            + ", ".join(f"actor {a}: {n}" for a, n in sorted(survivors.items()))
            + ")",
            "bound": "- (the stop at the end)",
            "ok": True,
        }
    )
    return rows


def final_replay(run: RunResult) -> ReplayStats:
    """Replay's last stats of the run."""
    return final_stats(run.run_dir, "replay").get("replay/0") or ReplayStats()


def run_summary(run: RunResult, episodes: int) -> dict[str, Any]:
    """What a run ended with: budget, counters, versions backwards, its final evaluation."""
    replay, learner = stats_of(run.records, "replay"), stats_of(run.records, "learner")
    backwards = versions_backwards(run.records)
    return {
        "run_dir": str(run.run_dir),
        "exit_code": run.exit_code,
        "budget_reached": run.budget_reached,
        "stop": run.stop_line,
        "drain": run.drain,
        "inserted": replay[-1].values.get("inserted") if replay else None,
        "updates": learner[-1].values.get("step") if learner else None,
        "gaps": final_replay(run).gaps,
        "versions_backwards": sum(n for s, n in backwards.items() if not s.startswith("learner")),
        "evaluation": evaluate(run.run_dir, episodes),
    }


def evaluate(run_dir: Path, episodes: int) -> dict[str, Any]:
    """`adfq-train evaluate` of the run's latest learner checkpoint: its mean return and SD."""
    done = subprocess.run(
        cli(
            "evaluate",
            "--run-dir",
            str(run_dir),
            "--checkpoint",
            "latest",
            "--episodes",
            str(episodes),
        ),
        capture_output=True,
        text=True,
        timeout=900,
    )
    if done.returncode != 0:
        return {"error": (done.stderr.strip().splitlines() or ["failed"])[-1]}
    record = json.loads(RunDir(run_dir).evaluation("latest").read_text())
    result = record["results"]["latest"]
    return {
        "return_mean": result.get("return_mean"),
        "return_std": result.get("return_std"),
        "episodes": episodes,
        "version": record.get("version"),
    }


def _evaluation_text(summary: dict[str, Any]) -> str:
    e = summary["evaluation"]
    if "error" in e:
        return f"failed: {e['error']}"
    return f"{e['return_mean']:.1f} ± {e['return_std']:.1f}"


def report(backend: str, args: argparse.Namespace, rows: list[dict], runs: dict) -> bool:
    """Print the backend's tables; whether the chaos run kept every bound and its budget."""
    chaos, calm = runs["chaos"], runs["undisturbed"]
    title = (
        f"chaos, {backend}: CartPole {args.minutes:g} min, seed {args.seed}, {args.actors} "
        f"actors, a kill every {args.kill_every[0]:g}-{args.kill_every[1]:g} s"
    )
    faults = Table(title=title)
    for column in ("fault", "kills", "restarts", "back in (s)", "lost (measured)", "bound", "ok"):
        faults.add_column(column)
    for row in rows:
        back = "-" if row["back_in_s"] is None else f"{row['back_in_s']:.1f}"
        ok = "yes" if row["ok"] else "[red]NO[/red]"
        cells = (row["fault"], str(row["kills"]), str(row["restarts"]), back, row["lost"])
        faults.add_row(*cells, row["bound"], ok)
    console.print(faults)
    summary = Table(title=f"{backend}: chaos run against the undisturbed run of the same seed")
    for column in ("", "chaos", "undisturbed"):
        summary.add_column(column)
    for label, key in SUMMARY_ROWS:
        summary.add_row(label, _cell(chaos, key), _cell(calm, key))
    console.print(summary)
    return bool(chaos["budget_reached"] and all(row["ok"] for row in rows))


SUMMARY_ROWS = (
    ("budget reached", "budget_reached"),
    ("launcher stopped on", "stop"),
    ("learner at the end of the budget", "drain"),
    ("exit code", "exit_code"),
    ("transitions inserted", "inserted"),
    ("learner updates", "updates"),
    ("gaps at the end (must be 0)", "gaps"),
    ("versions backwards (must be 0)", "versions_backwards"),
    ("final evaluation: mean return ± SD", "evaluation"),
)


def _cell(summary: dict[str, Any], key: str) -> str:
    if key == "evaluation":
        return _evaluation_text(summary)
    if key == "budget_reached":
        return "yes" if summary[key] else "NO"
    return str(summary[key])


def markdown(results: dict[str, dict[str, Any]]) -> str:
    """The tables of every backend as markdown."""
    out = []
    for backend, result in results.items():
        out += [
            f"## {backend}",
            "",
            "| fault | kills | restarts | back in (s) | lost | bound | ok |",
        ]
        out.append("|---|---:|---:|---:|---|---|---|")
        for row in result["faults"]:
            back = "-" if row["back_in_s"] is None else f"{row['back_in_s']:.1f}"
            out.append(
                f"| {row['fault']} | {row['kills']} | {row['restarts']} | {back} | "
                f"{row['lost']} | {row['bound']} | {'yes' if row['ok'] else 'NO'} |"
            )
        out += ["", "| | chaos | undisturbed |", "|---|---|---|"]
        for label, key in SUMMARY_ROWS:
            chaos, calm = result["runs"]["chaos"], result["runs"]["undisturbed"]
            out.append(f"| {label} | {_cell(chaos, key)} | {_cell(calm, key)} |")
        out.append("")
    return "\n".join(out)


def run_backend(backend: str, args: argparse.Namespace) -> dict[str, Any]:
    """The undisturbed and the chaos run of one backend, and their tables' contents."""
    argv = ["--preset", "cartpole", "--env", ENV_ID, "--actors", str(args.actors)]
    argv += ["--minutes", str(args.minutes), "--set", f"seed={args.seed}"]
    for override in args.set:
        argv += ["--set", override]
    cluster = None
    if backend == "ray":
        console.print("starting a simulated Ray cluster (a storage head, an actor node)")
        cluster = storage_head()
        add_actor_node(cluster, args.actors)
        argv += ["--backend", "ray", "--address", cluster.address]
    folder = args.out / backend
    try:
        calm = run_launch(folder / "undisturbed", argv, args.minutes, None)
        chaos = Chaos(random.Random(args.seed), args.kill_every, cluster, args.actors)
        wild = run_launch(folder / "chaos", argv, args.minutes, chaos)
    finally:
        if cluster is not None:
            cluster.shutdown()
    cfg = load_config(RunDir(wild.run_dir).config)
    rows = fault_rows(wild, cfg)
    runs = {
        "chaos": run_summary(wild, args.eval_episodes),
        "undisturbed": run_summary(calm, args.eval_episodes),
    }
    return {"faults": rows, "runs": runs, "kills": [asdict(k) for k in wild.kills]}


def parse_every(text: str) -> tuple[float, float]:
    """`LO,HI` seconds (0 < LO <= HI)."""
    try:
        low, high = (float(x) for x in text.split(","))
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected LO,HI seconds, got {text!r}") from err
    if not 0 < low <= high:
        raise argparse.ArgumentTypeError(f"need 0 < LO <= HI, got {text!r}")
    return low, high


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; returns the exit code (1: a bound broken or a budget not reached)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0, help="each run's time budget")
    parser.add_argument("--backend", choices=("local", "ray", "both"), default="both")
    parser.add_argument("--actors", type=int, default=2, help="actor processes")
    parser.add_argument("--seed", type=int, default=0, help="the runs' and the kills' seed")
    parser.add_argument(
        "--kill-every", type=parse_every, default=(30.0, 90.0), help="LO,HI seconds between kills"
    )
    parser.add_argument("--eval-episodes", type=int, default=20, help="final evaluation episodes")
    parser.add_argument(
        "--set", action="append", default=[], help="a config override for both runs (repeat)"
    )
    parser.add_argument("--out", type=Path, default=Path("runs/chaos"), help="output folder")
    args = parser.parse_args(argv)
    backends = ("local", "ray") if args.backend == "both" else (args.backend,)
    for backend in backends:
        if (args.out / backend).exists():
            console.print(f"[red]{args.out / backend} exists; pick another --out[/red]")
            return 2
    results, ok = {}, True
    for backend in backends:
        results[backend] = run_backend(backend, args)
        ok = report(backend, args, results[backend]["faults"], results[backend]["runs"]) and ok
    args.out.mkdir(parents=True, exist_ok=True)
    record = {"args": {k: str(v) for k, v in vars(args).items()}, "ok": ok, "backends": results}
    (args.out / "chaos.json").write_text(json.dumps(record, indent=2, default=str))
    (args.out / "chaos.md").write_text(markdown(results))
    console.print(f"{'ok' if ok else 'FAILED'}; wrote {args.out}/chaos.json and chaos.md")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
