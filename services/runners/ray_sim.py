"""A simulated Ray cluster on this machine, shaped as `launch --backend ray` expects.

`ray.cluster_utils.Cluster` runs each node's raylet as its own processes here: a head that
offers `adfq_storage` (the run folder's node) and nodes with `adfq_actor` slots. The Ray tests,
`bench/ray_launch.py` and `bench/chaos.py` build their clusters with it; a user can try the Ray
backend with it before having machines.
"""

from __future__ import annotations

import os
from typing import Any

__all__ = ["add_actor_node", "storage_head"]


def storage_head() -> Any:
    """A cluster of one head offering `adfq_storage` and no actor slots (its `.address`)."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    from ray.cluster_utils import Cluster

    head = {"num_cpus": 1, "resources": {"adfq_storage": 1}, "include_dashboard": False}
    return Cluster(initialize_head=True, head_node_args=head)


def add_actor_node(cluster: Any, slots: int) -> Any:
    """A node of `cluster` with `slots` `adfq_actor` slots, once the cluster sees it."""
    node = cluster.add_node(num_cpus=1, resources={"adfq_actor": slots})
    cluster.wait_for_nodes()
    return node
