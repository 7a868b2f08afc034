"""The actor service: `ActorCore` stepping its envs and streaming transitions over Zenoh.

Weights arrive on `weights` into a keep-latest channel of size one; each turn of the loop
adopts the newest version if one is waiting and never blocks on it. Before the first
version the actor asks the learner's latest-weights queryable (a late joiner catches up at
once). Transition batches (about 50 transitions, stamped with actor id, incarnation,
sequence number and weights version) go to `transitions/<actor>` with BLOCK congestion
control. Flow control: at most `actor.max_in_flight` of them may wait for replay's
acknowledgement on `replay/acks/<actor>` (`services.actor.outbox`); at the limit the actor
stops stepping until replay takes one, so the replay's rate limiter paces the actors and
nothing is dropped. Unacknowledged batches are resent after `actor.resend_after_s` of
silence. A weights version above the learner's reservation (`services.plumbing.versions`) is
refused and
counted (`future_versions_refused`): no learner of this run published it. Episode returns go
to the actor's stats and its MCAP recording. Crash-only: killing
it loses at most the transitions not yet acknowledged, which replay sees as a sequence gap.
"""

from __future__ import annotations

import time
from pathlib import Path

from services.actor.core import ActorCore
from services.actor.outbox import Outbox
from services.plumbing import wire
from services.plumbing.runtime import Endpoints, ServiceShell, run_service
from services.plumbing.stats import ActorStats
from services.plumbing.transport import (
    TRANSITIONS,
    WEIGHTS,
    QueryError,
    declare_publisher,
    get_one,
    subscribe,
)
from services.plumbing.versions import VersionCeiling

POLL_EVERY_S = 0.001
"""Between env steps, new weights and acknowledgements are looked for at most this often."""
ROOM_WAIT_S = 0.005
"""While the outbox is full, how long one wait for an acknowledgement lasts before the loop
looks at the weights again (keep-latest: a version not looked at soon may be superseded)."""
FLUSH_WAIT_S = 3.0
"""On stop, how long the actor waits for replay to acknowledge its last batches."""


class ActorService:
    """The actor loop. `run()` returns when the shell's stop event is set."""

    def __init__(self, shell: ServiceShell, actor_id: int) -> None:
        self.shell = shell
        self.core = ActorCore(shell.cfg, actor_id, network=shell.cfg.actor.network)
        self.actor_key = str(actor_id)
        keys = shell.keys
        self.weights_in = shell.own(
            subscribe(shell.session, keys.weights, capacity=1, keep_latest=True)
        )
        self.transitions_pub = shell.own(
            declare_publisher(shell.session, keys.transitions(self.actor_key), TRANSITIONS)
        )
        self.acks_in = shell.own(
            subscribe(shell.session, keys.replay_acks(self.actor_key), capacity=256)
        )
        actor_cfg = shell.cfg.actor
        self.outbox = Outbox(
            str(self.core.incarnation), actor_cfg.max_in_flight, actor_cfg.resend_after_s
        )
        self.ceiling = VersionCeiling(shell.run_dir)
        self.swaps = 0
        self.sent_batches = 0
        self.waited_s = 0.0

    def _adopt(self, data: bytes) -> None:
        numpy = self.core.network == "numpy"
        msg = self.shell.decode(data, wire.Weights, "weights", numpy_tensors=numpy)
        if msg is None:
            return
        if not self.ceiling.allows(msg.version):
            self.shell.log.warning(
                "refused weights version %d: above the learner's reservation %d",
                msg.version,
                self.ceiling.ceiling,
            )
            return
        try:
            if self.core.set_weights(msg.state_dict, msg.version):
                self.swaps += 1
        except RuntimeError as err:
            self.shell.rejects.reject(wire.WireError(wire.Problem.SHAPE, str(err)), "weights")

    def _wait_for_first_weights(self) -> None:
        shell = self.shell
        while self.core.version < 0 and not shell.stop.is_set():
            sample = self.weights_in.recv(timeout=0)
            if sample is not None:
                self._adopt(sample.payload.to_bytes())
                continue
            try:
                data = get_one(shell.session, shell.keys.weights, timeout=1.0, qos=WEIGHTS)
            except QueryError as err:
                shell.log.warning("%s", err)
                data = None
            if data is not None:
                self._adopt(data)
            else:
                shell.stop.wait(0.2)
            if shell.stats_due():
                shell.publish_stats(ActorStats(**self.core.stats(), waiting_for="weights"))

    def run(self) -> None:
        """Act until stopped; the partial batch is sent on the way out."""
        shell = self.shell
        self._wait_for_first_weights()
        polled = 0.0
        while not shell.stop.is_set():
            now = time.monotonic()
            if now - polled >= POLL_EVERY_S or self.outbox.full:
                polled = now
                sample = self.weights_in.recv(timeout=0)
                if sample is not None:
                    self._adopt(sample.payload.to_bytes())
                self._read_acks(timeout=0)
            if self.outbox.full:
                self._wait_for_room()
            else:
                message = self.core.step()
                if message is not None:
                    self._send(message)
                for episode in self.core.pop_episodes():
                    shell.recorder.episode({"actor": self.actor_key, **episode})
            if shell.stats_due():
                self._publish_stats()
        message = self.core.flush()
        if message is not None and self.core.version >= 0:
            self._send(message)
        deadline = time.monotonic() + (0.0 if shell.orphaned else FLUSH_WAIT_S)
        while len(self.outbox) and time.monotonic() < deadline:
            self._read_acks(timeout=0.05)
            self._resend_if_due()
        self._publish_stats()
        self.core.close()

    def _read_acks(self, timeout: float) -> None:
        sample = self.acks_in.recv(timeout=timeout)
        while sample is not None:
            ack = self.shell.decode(sample.payload.to_bytes(), wire.InsertAck, "acks")
            if ack is not None and ack.actor_id == self.actor_key:
                self.outbox.acknowledge(ack.incarnation, ack.seq, ack.pending, time.monotonic())
            sample = self.acks_in.recv(timeout=0)

    def _wait_for_room(self) -> None:
        """Block (briefly) on replay's acknowledgements; resend when replay went silent."""
        start = time.monotonic()
        self._read_acks(timeout=ROOM_WAIT_S)
        self._resend_if_due()
        self.waited_s += time.monotonic() - start

    def _resend_if_due(self) -> None:
        for payload in self.outbox.due_for_resend(time.monotonic()):
            self.transitions_pub.put(payload)

    def _publish_stats(self) -> None:
        self.shell.publish_stats(
            ActorStats(
                **self.core.stats(),
                swaps=self.swaps,
                future_versions_refused=self.ceiling.refused,
                sent_batches=self.sent_batches,
                in_flight=len(self.outbox),
                acked_seq=self.outbox.acked_seq,
                resent_batches=self.outbox.resent,
                waited_s=round(self.waited_s, 2),
            )
        )

    def _send(self, batch: wire.TransitionBatch) -> None:
        payload = wire.encode(batch, self.shell.run)
        self.transitions_pub.put(payload)
        self.outbox.sent(batch.seq, payload, time.monotonic())
        self.sent_batches += 1


def main(run_dir: Path, endpoints: Endpoints, actor_id: int = 0) -> None:
    """Run actor `actor_id` of the run in `run_dir` until SIGTERM."""
    run_service(
        "actor", str(actor_id), run_dir, endpoints, lambda shell: ActorService(shell, actor_id)
    )
