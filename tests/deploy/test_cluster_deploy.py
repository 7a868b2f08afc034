"""The cluster deployments of `launch --backend ray`: the Slurm template and the KubeRay manifest.

The sbatch template is rendered and parsed by `bash -n`; the manifest's core kinds are checked
against Kubernetes' schemas (`kubernetes-validate`) and its RayCluster against the CRD schema
vendored in `data/` (see `data/README.md`). The `adfq-train` commands in both must parse.
"""

from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

pytestmark = pytest.mark.slow

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"
DATA = Path(__file__).resolve().parent / "data"
SLURM_VALUES = {
    "JOB_NAME": "adfq-attn",
    "NODES": "4",
    "CPUS_PER_NODE": "16",
    "TIME": "04:00:00",
    "REPO": "/shared/adfq-train",
    "RUN_DIR": "/shared/runs/attn-slurm",
    "PRESET": "attn",
    "STEPS": "30000",
    "ACTORS_PER_NODE": "8",
    "HEAD_GPUS": "0",
}


def _adfq_commands(script: str) -> list[list[str]]:
    """Every `adfq-train ...` command in a shell script (continuations joined, `||` cut)."""
    joined = script.replace("\\\n", " ")
    found = []
    for line in joined.splitlines():
        start = line.find("adfq-train ")
        if start < 0 or line.lstrip().startswith("#"):
            continue
        found.append(shlex.split(line[start:].split("||")[0]))
    return found


def _cli_parses(argv: list[str]) -> None:
    """The real CLI knows every option of `argv` (`--help` stops before it runs)."""
    done = subprocess.run(
        [sys.executable, "-m", "services.cli", *argv[1:], "--help"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, f"{argv}: {done.stderr}"


def test_the_slurm_template_renders_to_valid_bash_that_runs_a_ray_launch(tmp_path):
    text = (DEPLOY / "slurm" / "adfq-ray.sbatch").read_text()
    assert set(re.findall(r"@([A-Z_]+)@", text)) == set(SLURM_VALUES)
    for key, value in SLURM_VALUES.items():
        text = text.replace(f"@{key}@", value)
    rendered = tmp_path / "run.sbatch"
    rendered.write_text(text)
    done = subprocess.run(["bash", "-n", str(rendered)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "#SBATCH --nodes=4" in text and "--include-dashboard=false" in text
    commands = _adfq_commands(text)
    launch = next(c for c in commands if c[1] == "launch")
    assert launch[launch.index("--backend") + 1] == "ray" and "--secrets" in launch
    assert any(c[1:3] == ["certs", "make"] and "--router-host" in c for c in commands)
    for argv in commands:
        _cli_parses(argv)


def _manifest() -> dict[str, dict]:
    docs = list(yaml.safe_load_all((DEPLOY / "kuberay" / "raycluster.yaml").read_text()))
    return {doc["kind"]: doc for doc in docs}


def _pruned(doc, schema: dict, path: str = "") -> list[str]:
    """Fields the API server would drop: not in a structural schema's `properties`."""
    if isinstance(doc, list):
        return [p for i, item in enumerate(doc) for p in _pruned(item, schema["items"], path)]
    if not isinstance(doc, dict) or schema.get("x-kubernetes-preserve-unknown-fields"):
        return []
    if "properties" not in schema:
        extra = schema.get("additionalProperties")
        return [p for k, v in doc.items() if extra for p in _pruned(v, extra, f"{path}.{k}")]
    found = []
    for key, value in doc.items():
        if key not in schema["properties"]:
            found.append(f"{path}.{key}")
        else:
            found += _pruned(value, schema["properties"][key], f"{path}.{key}")
    return found


def test_the_raycluster_validates_against_kuberays_crd_schema():
    jsonschema = pytest.importorskip("jsonschema")
    cluster = _manifest()["RayCluster"]
    schema = json.loads((DATA / "raycluster-v1.schema.json").read_text())
    jsonschema.Draft7Validator(schema).validate(cluster)
    assert _pruned(cluster["spec"], schema["properties"]["spec"], "spec") == []
    groups = {g["groupName"]: g for g in cluster["spec"]["workerGroupSpecs"]}
    assert groups["actors"]["resources"] == {"adfq_actor": "4"}
    assert groups["learner-gpu"]["resources"] == {"adfq_storage": "1"}
    gpu = groups["learner-gpu"]["template"]["spec"]["containers"][0]["resources"]
    assert gpu["limits"]["nvidia.com/gpu"] == "1"
    head = cluster["spec"]["headGroupSpec"]
    assert head["rayStartParams"]["include-dashboard"] == "false"
    commands = _adfq_commands(head["template"]["spec"]["containers"][0]["args"][0])
    launch = next(c for c in commands if c[1] == "launch")
    assert launch[launch.index("--backend") + 1] == "ray" and "--secrets" in launch
    for argv in commands:
        _cli_parses(argv)


def test_the_manifests_core_kinds_and_pod_templates_are_valid_kubernetes():
    kv = pytest.importorskip("kubernetes_validate")
    version = kv.latest_version()
    found = _manifest()
    kv.validate(found["PersistentVolumeClaim"], version, strict=True)
    spec = found["RayCluster"]["spec"]
    templates = [spec["headGroupSpec"]["template"]]
    templates += [group["template"] for group in spec["workerGroupSpecs"]]
    claims = set()
    for template in templates:
        pod = {"apiVersion": "v1", "kind": "PodTemplate", "metadata": {"name": "t"}}
        kv.validate({**pod, "template": template}, version, strict=True)
        claims |= {v["persistentVolumeClaim"]["claimName"] for v in template["spec"]["volumes"]}
    assert claims == {found["PersistentVolumeClaim"]["metadata"]["name"]}
