"""The multi-node training Job (lasp/engines/kube_train.py): the committed manifests are a
fresh render, every object validates against the Kubernetes schemas (strict), and the
pods meet: an indexed Job whose pod i is node rank i, a headless Service that names pod 0
for torchrun's c10d rendezvous, GPUs as resource limits, the data as a volume."""

from __future__ import annotations

import shlex
from pathlib import Path

import kubernetes_validate
import pytest
import yaml

from lasp.engines import kube_train

KUBERNETES = "1.32"  # the schemas' version tests/test_kube.py validates against
COMMITTED = Path(__file__).resolve().parents[1] / "deploy" / "kubernetes" / "training"


def test_the_committed_training_job_is_a_fresh_render() -> None:
    assert (COMMITTED / "train-job.yaml").read_text() == kube_train.render(
        kube_train.TrainingJob()), "`python -m lasp.engines.kube_train --out " \
        "deploy/kubernetes/training` renders it again"


@pytest.mark.parametrize("nodes,gpus", [(2, 8), (4, 1)])
def test_the_training_manifests_validate_and_meet_at_pod_0(nodes: int, gpus: int) -> None:
    job = kube_train.TrainingJob(nodes=nodes, gpus_per_node=gpus)
    docs = list(yaml.safe_load_all(kube_train.render(job)))
    for doc in docs:
        kubernetes_validate.validate(doc, KUBERNETES, strict=True)
    service, work = docs
    assert service["kind"] == "Service" and service["spec"]["clusterIP"] == "None"
    assert service["spec"]["selector"].items() <= \
        work["spec"]["template"]["metadata"]["labels"].items()
    spec = work["spec"]
    assert spec["completionMode"] == "Indexed"
    assert spec["completions"] == spec["parallelism"] == nodes
    pod = spec["template"]["spec"]
    assert pod["subdomain"] == service["metadata"]["name"] == job.name
    (container,) = pod["containers"]
    assert container["resources"]["limits"]["nvidia.com/gpu"] == str(gpus)
    words = shlex.split(container["command"][2].replace("${JOB_COMPLETION_INDEX}", "7"))
    assert words[0] == "torchrun"
    assert f"--nnodes={nodes}" in words and f"--nproc-per-node={gpus}" in words
    assert "--node-rank=7" in words  # the pod's completion index, expanded by the shell
    assert f"--rdzv-endpoint={job.name}-0.{job.name}:{kube_train.PORT}" in words
    assert words[words.index("--no-python") + 1:][:2] == ["lasp", "train"]
    mounts = {m["mountPath"]: m["name"] for m in container["volumeMounts"]}
    claims = {v["name"]: v.get("persistentVolumeClaim", {}).get("claimName")
              for v in pod["volumes"]}
    assert claims[mounts["/data"]] == job.data_claim and claims[mounts["/runs"]] == job.runs_claim
    assert words[words.index("--data") + 1] == "/data"


def test_a_job_without_nodes_is_refused() -> None:
    with pytest.raises(ValueError, match="nodes"):
        kube_train.TrainingJob(nodes=0)
