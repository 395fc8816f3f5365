"""A multi-node `lasp train` on Kubernetes: an indexed Job and a headless Service.

One pod a node, each running torchrun over its GPUs; torchrun's c10d rendezvous meets
at pod 0 through the headless Service (`<job>-0.<job>`: an indexed Job's pods are
named by their completion index, and `subdomain` gives each a DNS name). GPUs come
from the `nvidia.com/gpu` resource limit (the NVIDIA device plugin), the dataroot and
the run folder from two PersistentVolumeClaims (rank 0 writes the checkpoints and the
log, so the run folder must be shared by the pods: ReadWriteMany), and /dev/shm is a
memory volume for the data loader's workers.

    python -m lasp.engines.kube_train --nodes 2 --gpus 8 --out deploy/kubernetes/training

renders `train-job.yaml` (the committed one is this default render; a test keeps it so
and validates it against the Kubernetes schemas).
"""

from __future__ import annotations

import argparse
import shlex
from dataclasses import dataclass
from pathlib import Path

import yaml

PORT = 29400  # torchrun's c10d rendezvous
NODE_RANK = "--node-rank=${JOB_COMPLETION_INDEX}"


@dataclass(frozen=True)
class TrainingJob:
    """What the manifests need: the run's size, its image, config, data and run folder."""

    name: str = "lasp-train"
    namespace: str = "lasp"
    nodes: int = 2
    gpus_per_node: int = 8
    image: str = "lasp-stream:latest"
    config: str = "deploy/train/paper_r50.yaml"  # inside the image
    data_claim: str = "nuscenes"  # the dataroot's PersistentVolumeClaim (read-only)
    runs_claim: str = "lasp-train-runs"  # the run folder's (ReadWriteMany)
    backbone_weights: str | None = "/data/resnet50-imagenet.pth"  # on the data volume
    cpu_per_node: int = 32
    memory_gi_per_node: int = 256
    shm_gi: int = 16

    def __post_init__(self) -> None:
        if self.nodes < 1 or self.gpus_per_node < 1:
            raise ValueError("a training job needs nodes >= 1 and gpus_per_node >= 1")


def torchrun_command(job: TrainingJob) -> list[str]:
    """The command of every pod; its node rank is the pod's completion index."""
    cmd = ["torchrun", f"--nnodes={job.nodes}", f"--nproc-per-node={job.gpus_per_node}",
           NODE_RANK, "--rdzv-backend=c10d",
           f"--rdzv-endpoint={job.name}-0.{job.name}:{PORT}", f"--rdzv-id={job.name}",
           "--no-python", "lasp", "train", "--config", job.config, "--data", "/data",
           "--out", f"/runs/{job.name}", "--no-progress"]
    if job.backbone_weights:
        cmd += ["--backbone-weights", job.backbone_weights]
    return cmd


def manifests(job: TrainingJob) -> list[dict]:
    """[the headless Service, the indexed Job]."""
    labels = {"app.kubernetes.io/name": job.name, "app.kubernetes.io/part-of": "lasp-stream"}
    meta = {"name": job.name, "namespace": job.namespace, "labels": labels}
    service = {
        "apiVersion": "v1", "kind": "Service", "metadata": meta,
        "spec": {
            "clusterIP": "None",  # headless: DNS names for the pods, no load balancing
            "publishNotReadyAddresses": True,  # resolvable before any pod is ready
            "selector": {"app.kubernetes.io/name": job.name},
            "ports": [{"name": "rendezvous", "port": PORT, "targetPort": PORT}],
        },
    }
    container = {
        "name": "train", "image": job.image, "imagePullPolicy": "IfNotPresent",
        "command": ["sh", "-c", shell_command(torchrun_command(job))],
        "ports": [{"name": "rendezvous", "containerPort": PORT}],
        "env": [{"name": "OMP_NUM_THREADS", "value": "4"}],
        "resources": {
            "requests": {"cpu": str(job.cpu_per_node), "memory": f"{job.memory_gi_per_node}Gi",
                         "nvidia.com/gpu": str(job.gpus_per_node)},
            "limits": {"memory": f"{job.memory_gi_per_node}Gi",
                       "nvidia.com/gpu": str(job.gpus_per_node)},
        },
        "volumeMounts": [{"name": "data", "mountPath": "/data", "readOnly": True},
                         {"name": "runs", "mountPath": "/runs"},
                         {"name": "shm", "mountPath": "/dev/shm"}],
    }
    job_doc = {
        "apiVersion": "batch/v1", "kind": "Job", "metadata": meta,
        "spec": {
            "completionMode": "Indexed",  # pod i gets JOB_COMPLETION_INDEX = i
            "completions": job.nodes,
            "parallelism": job.nodes,  # all nodes at once: the rendezvous waits for them
            "backoffLimit": 0,  # a failed rank fails the run; resume it with --resume
            "template": {
                "metadata": {"labels": labels},
                "spec": {
                    "subdomain": job.name,  # <job>-<i>.<job> through the headless Service
                    "restartPolicy": "Never",
                    "containers": [container],
                    "volumes": [
                        {"name": "data", "persistentVolumeClaim": {
                            "claimName": job.data_claim, "readOnly": True}},
                        {"name": "runs", "persistentVolumeClaim": {
                            "claimName": job.runs_claim}},
                        {"name": "shm", "emptyDir": {"medium": "Memory",
                                                     "sizeLimit": f"{job.shm_gi}Gi"}},
                    ],
                },
            },
        },
    }
    return [service, job_doc]


def shell_command(cmd: list[str]) -> str:
    """The command as one `sh -c` line: each word quoted, the node rank left to the shell
    (the Job controller sets JOB_COMPLETION_INDEX in every pod's environment)."""
    return " ".join(a if a == NODE_RANK else shlex.quote(a) for a in cmd)


def render(job: TrainingJob) -> str:
    head = ("# Rendered by `python -m lasp.engines.kube_train` (lasp/engines/kube_train.py): "
            "edit that, not this file.\n")
    return head + yaml.safe_dump_all(manifests(job), sort_keys=False)


def main(argv: list[str] | None = None) -> int:
    defaults = TrainingJob()
    ap = argparse.ArgumentParser(description="render the multi-node training Job")
    ap.add_argument("--out", type=Path, required=True, help="folder for train-job.yaml")
    ap.add_argument("--nodes", type=int, default=defaults.nodes)
    ap.add_argument("--gpus", type=int, default=defaults.gpus_per_node)
    ap.add_argument("--image", default=defaults.image)
    ap.add_argument("--config", default=defaults.config)
    ap.add_argument("--data-claim", default=defaults.data_claim)
    ap.add_argument("--runs-claim", default=defaults.runs_claim)
    args = ap.parse_args(argv)
    job = TrainingJob(nodes=args.nodes, gpus_per_node=args.gpus, image=args.image,
                      config=args.config, data_claim=args.data_claim,
                      runs_claim=args.runs_claim)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "train-job.yaml").write_text(render(job))
    print(args.out / "train-job.yaml")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
