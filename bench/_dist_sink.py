"""Weights sink of `bench/distributed.py` (measurement 4): receives learner weights like an actor.

A separate process (so the numbers include a real Zenoh hop between processes): it connects to
the benchmark's router, subscribes to the `weights` key of each run it is given, and for every
message records when it was pulled from the channel, when `wire.decode` finished and when
`load_state_dict` into its own copy of the run's network finished (`time.time_ns`, the same
host clock as the publisher). It prints `READY` once subscribed, and at the end one JSON line:
`{run: [[version, recv_ns, decoded_ns, loaded_ns], ...]}`. The actor service polls its weights
channel once per env step; this sink polls every 0.2 ms, so its latency is the transport's, not
an env step's. Thesis ch. 5 (the actor-learner weights flow of deep ADFQ); no equations.

Run by `bench/distributed.py`, not by hand:
``python bench/_dist_sink.py --connect tcp/127.0.0.1:PORT --run R:PRESET ... --count N``.
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from adfq.config import load_config
from adfq.nets import build_network
from envs import env_spaces
from services.plumbing import wire
from services.plumbing.transport import Keys, open_session, subscribe


def main() -> None:
    """Parse the arguments, receive `--count` weights messages per run, print the timings."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--connect", required=True, help="the benchmark router's endpoint")
    parser.add_argument("--run", action="append", required=True, help="RUN:PRESET, repeatable")
    parser.add_argument("--count", type=int, required=True, help="messages expected per run")
    parser.add_argument("--timeout", type=float, default=120.0, help="give up after seconds")
    args = parser.parse_args()
    torch.set_num_threads(1)
    nets = {}
    for item in args.run:
        run, _, preset_name = item.partition(":")
        cfg = load_config(None, [f"name={run}"], base=preset_name)
        obs_space, num_actions = env_spaces(cfg.env.id, cfg.env.kwargs)
        nets[run] = build_network(cfg, obs_space, num_actions).eval()
    times: dict[str, list[list[int]]] = {run: [] for run in nets}
    with open_session("peer", None, [args.connect], False) as session:
        inboxes = {run: subscribe(session, Keys(run).weights, capacity=1024) for run in nets}
        print("READY", flush=True)
        deadline = time.monotonic() + args.timeout
        while time.monotonic() < deadline and any(len(t) < args.count for t in times.values()):
            idle = True
            for run, inbox in inboxes.items():
                for sample in inbox.drain():
                    idle = False
                    recv_ns = time.time_ns()
                    msg = wire.decode(sample.payload.to_bytes(), wire.Weights, run)
                    decoded_ns = time.time_ns()
                    nets[run].load_state_dict(msg.state_dict)
                    times[run].append([msg.version, recv_ns, decoded_ns, time.time_ns()])
            if idle:
                time.sleep(0.0002)
        for inbox in inboxes.values():
            inbox.close()
    print(json.dumps(times), flush=True)


if __name__ == "__main__":
    main()
