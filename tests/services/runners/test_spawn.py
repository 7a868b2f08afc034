"""Where `launch` runs a service: the backend choice, Ray's placement rules, no-Ray errors."""

from __future__ import annotations

import sys

import pytest

from adfq.config import load_config
from services.runners.spawn import BackendUnavailable, make_spawner, route_source, router_hosts

pytestmark = pytest.mark.slow


def test_backend_ray_without_ray_installed_says_so_in_one_line(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # what an environment without Ray sees
    for name in ("services.runners.ray_backend", "services.runners.ray_host"):
        monkeypatch.delitem(sys.modules, name, raising=False)
    cfg = load_config(None, [], base="cartpole")
    with pytest.raises(BackendUnavailable) as err:
        make_spawner("ray", cfg, tmp_path, 2, "auto")
    assert str(err.value) == (
        "--backend ray needs Ray, which is not installed: pip install 'adfq-train[ray]'"
    )
    with pytest.raises(BackendUnavailable, match="must be one of local, ray"):
        make_spawner("slurm", cfg, tmp_path, 2, "auto")


def test_placement_puts_storage_services_and_a_cuda_learner_where_they_belong():
    pytest.importorskip("ray")
    from services.runners.ray_backend import missing_resources, placement

    cuda = load_config(None, ["learner.device=cuda"], base="cartpole")
    cpu = load_config(None, [], base="cartpole")
    assert placement("actor", cpu)["resources"] == {"adfq_actor": 1}
    assert placement("actor", cpu)["scheduling_strategy"] == "SPREAD"
    for role in ("replay", "learner", "evaluator"):
        assert set(placement(role, cpu)["resources"]) == {"adfq_storage"}
        assert "num_gpus" not in placement(role, cpu)
    assert placement("learner", cuda)["num_gpus"] == 1 and "num_gpus" not in placement(
        "evaluator", cuda
    )
    enough = {"adfq_storage": 1.0, "adfq_actor": 4.0, "GPU": 1.0}
    assert missing_resources(enough, cuda, 4) == []
    assert len(missing_resources({"adfq_actor": 4.0}, cuda, 5)) == 3


def test_the_router_certificate_names_this_host_on_the_route_to_the_cluster():
    """`--secure` under Ray: the head's address as the cluster reaches it (here loopback), not
    only Ray's guess from the host name; nothing for `auto` or a malformed address."""
    pytest.importorskip("ray")
    assert route_source("127.0.0.1:6379") == "127.0.0.1"
    assert route_source("auto") is None and route_source("10.0.0.1:port") is None
    assert router_hosts("ray", "127.0.0.1:6379")[0] == "127.0.0.1"
    assert router_hosts("local", "127.0.0.1:6379") == ()
