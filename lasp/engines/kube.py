"""docker-compose.yml as a kustomize tree for Kubernetes: `lasp kube render`.

The tree is generated from the compose file (read with
:func:`~lasp.launch.compose.load_compose`, like the swarm stack of
:mod:`lasp.engines.stack`, whose rules it shares), so the three cannot drift. Per
compose service:

* A **Job** for every service that ends by itself: the lasp services end with the run
  (the replayer at end of stream, the detector and compensators after their drain, the
  scorer once the report is written) and `inputs` is a one-shot. A Deployment would start
  them again after their exit 0 and replay the scene without a scorer. They are restarted
  only on failure (`restartPolicy: OnFailure`, as the stack's `on-failure`); the scorer,
  the run's one-shot report job, never (`Never`, `backoffLimit: 0`): its exit code is the
  run's outcome (0 complete, 3 partial).
* A **Deployment** (`Recreate`, one replica) for what serves until it is stopped: the
  router, and the services with no Zenoh session (Prometheus, Grafana).
* `resources.limits.cpu` and `requests.cpu` = the CPU share of `cpu_period`/`cpu_quota`
  (:func:`~lasp.launch.compose.cpu_share_of`, LASP_CPUS): the kubelet applies it with
  the kernel's 100 ms period, as swarm does (docs/deploy.md).
* A **Service** (ClusterIP, named as the compose service, so `tcp/router:7447` and the
  scrape targets of deploy/prometheus/prometheus.yml resolve unchanged) for every service
  with a port: the router's Zenoh `--listen` port, each `--metrics-port` Prometheus
  scrapes, and compose's published `ports`.
* Zenoh authentication through the **Secret** `zenoh-auth`, made by kustomize's
  secretGenerator at apply time from `secrets/` (`lasp kube render` writes it with
  :func:`~lasp.engines.stack.make_secrets`; no password is ever in the tree). It is
  mounted at /run/secrets as the stack mounts its Docker secrets
  (:func:`~lasp.engines.stack.session_env`): every session reads LASP_ZENOH_PASSWORD_FILE,
  the router also LASP_ZENOH_AUTH_FILE; no password in any environment variable.
* A **ConfigMap** `latency-profile` with the deploy/profiles/NAME.json that a `--profile
  NAME` names, mounted read-only, and `--profile` pointed at it: a profile can be changed in
  the cluster without rebuilding the image.
* Placement (:func:`~lasp.engines.stack.placement_role`): the detector and `inputs`,
  which writes the file it reads, on nodes labelled `lasp.role=edge`; the router and the
  scorer on a control-plane node (swarm's manager), so the report lands on a known node.
* `depends_on` on the router becomes an init container that waits for its port
  (:data:`~lasp.engines.stack.WAIT_PY`). A one-shot others need complete (`inputs`) is
  not waited for: its dependants fail and are restarted until its output is there.
* Bind mounts become hostPath volumes under HOST_ROOT (the compose file's folder as it is
  on each node; an absolute compose source is kept), named volumes PersistentVolumeClaims
  (1Gi placeholders on the default StorageClass). `shareProcessNamespace` makes the pause
  container PID 1, so SIGTERM reaches python at once (swarm's `init: true`).
* Every `$` of a command or environment value is written `$$`: Kubernetes expands
  `$(VAR)` there and reads `$$` as a literal `$`.

A compose key with no translation here is an error, never dropped silently.
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path

import yaml

from lasp.launch.compose import (
    DEFAULT_COMPOSE,
    ComposeError,
    command_of,
    cpu_share_of,
    load_compose,
    serves,
)
from lasp.shared.profiles import NO_PROFILE, PROFILE_DIR, RATE_PREFIX

from .stack import (
    EDGE,
    EDGE_LABEL,
    PASSWORD_SECRET,
    SECRETS_MOUNT,
    USERS_SECRET,
    WAIT_PY,
    escape_dollars,
    host_port,
    listen_port,
    placement_role,
    router_wait,
    selected,
    session_env,
    stack_volume,
    user_ids,
)

NAMESPACE = "lasp"
HOST_ROOT = Path("/srv/lasp")  # where each node has the compose file's folder (a checkout)
SECRET = "zenoh-auth"  # kustomize's secretGenerator adds a hash suffix and the references
SECRETS_DIR = "secrets"  # in the tree: the files the generator reads (git-ignored)
PROFILE_MAP = "latency-profile"
PROFILE_MOUNT = "/etc/lasp/profiles"
CONTROL_PLANE = "node-role.kubernetes.io/control-plane"
CLAIM_SIZE = "1Gi"
CLAIM_GROUP = 65534  # fsGroup of a pod with a claim and no compose `user`: a supplementary
#                      group that makes the claim writable for the image's own user
GENERATED = "# Generated from {source} by `lasp kube render` (lasp/engines/kube.py)"
HEADER = GENERATED + ": edit that file, not this one.\n"
_DNS_LABEL = re.compile(r"[a-z]([-a-z0-9]{0,61}[a-z0-9])?")
# compose keys translated below, or with no meaning under Kubernetes (build: the image is
# built beforehand; ipc: no shared IPC namespace, shared memory is off; labels: compose's
# own; restart: see the module docstring); any other is refused
_KNOWN = {"image", "build", "user", "ipc", "environment", "volumes", "depends_on", "restart",
          "command", "entrypoint", "healthcheck", "ports", "labels", "cpu_period",
          "cpu_quota", "init"}


class _Dumper(yaml.SafeDumper):
    """Multi-line strings (the wait script, a profile's JSON) as `|` blocks; no anchors."""

    def ignore_aliases(self, data: object) -> bool:
        return True


_Dumper.add_representer(str, lambda d, s: d.represent_scalar(
    "tag:yaml.org,2002:str", s, style="|" if "\n" in s else None))


def _dump(docs: Sequence[dict], source: str) -> str:
    return HEADER.format(source=source) + "---\n".join(
        yaml.dump(d, Dumper=_Dumper, sort_keys=False, width=100) for d in docs)


def _meta(name: str, namespace: str) -> dict:
    labels = {"app.kubernetes.io/name": name, "app.kubernetes.io/part-of": "lasp-stream"}
    return {"name": name, "namespace": namespace, "labels": labels}


def _profile(command: list[str], profiles: dict[str, str]) -> bool:
    """Point `--profile NAME` at the ConfigMap's copy of deploy/profiles/NAME.json (its text
    added to `profiles`); True when the command names one."""
    if "--profile" not in command or command.index("--profile") + 1 >= len(command):
        return False
    i = command.index("--profile") + 1
    value = command[i]
    if value.lower() in NO_PROFILE or value.startswith(RATE_PREFIX) or Path(value).suffix:
        return False  # no padding, a rate, or a path inside the image
    path = PROFILE_DIR / f"{value}.json"
    if not path.is_file():
        known = sorted(p.stem for p in PROFILE_DIR.glob("*.json"))
        raise ComposeError(f"--profile {value}: no deploy/profiles/{value}.json "
                           f"(known: {', '.join(known)})")
    profiles[path.name] = path.read_text()
    command[i] = f"{PROFILE_MOUNT}/{path.name}"
    return True


def _ports(svc: dict) -> list[dict]:
    """The container ports: Zenoh's --listen, the --metrics-port, compose's published ports."""
    c = command_of(svc)
    found: dict[int, str] = {}
    if (listen := listen_port(svc)) is not None:
        found[listen] = "zenoh"
    if "--metrics-port" in c and c.index("--metrics-port") + 1 < len(c):
        found.setdefault(int(c[c.index("--metrics-port") + 1]), "metrics")
    for p in svc.get("ports") or []:
        target = int(host_port(p)["target"])
        found.setdefault(target, f"tcp-{target}")
    return [{"name": n, "containerPort": p, "protocol": "TCP"} for p, n in found.items()]


def _volumes(svc: dict, name: str, project_dir: Path, host_root: Path,
             named: set[str]) -> tuple[list[dict], list[dict]]:
    """(pod volumes, container mounts): binds as hostPath under `host_root`, named volumes
    as claims of the same name."""
    vols, mounts = [], []
    for v in svc.get("volumes") or []:
        there = stack_volume(v, host_root, named)
        if there.get("type") == "volume":
            vname, spec = there["source"], {"persistentVolumeClaim": {"claimName": there["source"]}}
        elif there.get("type") == "bind":
            here = Path(stack_volume(v, project_dir, named)["source"])
            kind = ("File" if here.is_file() else "Directory") if there.get("read_only") \
                else "DirectoryOrCreate"
            vname = re.sub(r"[^a-z0-9]+", "-", there["target"].lower()).strip("-")[:63] or "root"
            spec = {"hostPath": {"path": there["source"], "type": kind}}
        else:
            raise ComposeError(f"service {name}: volume {v!r} is neither a bind nor a named volume")
        vols.append({"name": vname, **spec})
        mounts.append({"name": vname, "mountPath": there["target"],
                       **({"readOnly": True} if there.get("read_only") else {})})
    return vols, mounts


def _security(svc: dict, name: str, claims: bool) -> dict:
    """runAs* from compose's numeric `user`, fsGroup so the secret files (mode 0440) and
    claims are readable/writable by it."""
    if svc.get("user") is None:
        return {"fsGroup": CLAIM_GROUP, "fsGroupChangePolicy": "OnRootMismatch"} if claims else {}
    uid, gid = user_ids(svc["user"])
    if not (uid.isdigit() and gid.isdigit()):
        raise ComposeError(f"service {name}: user {svc['user']!r} is not numeric uid:gid "
                           "(Kubernetes' runAsUser takes numbers)")
    return {"runAsUser": int(uid), "runAsGroup": int(gid), "fsGroup": int(gid),
            "fsGroupChangePolicy": "OnRootMismatch"}


def _workload(name: str, services: Mapping[str, dict], project_dir: Path, host_root: Path,
              named: set[str], namespace: str, profiles: dict[str, str]) -> list[dict]:
    """The Deployment or Job of one compose service, and its Service when it has ports."""
    svc = services[name]
    if not _DNS_LABEL.fullmatch(name):
        raise ComposeError(f"service {name!r}: not a Kubernetes name (lower-case letters, "
                           "digits and '-', starting with a letter, at most 63)")
    if unknown := sorted(set(svc) - _KNOWN):
        raise ComposeError(f"service {name}: compose keys {unknown} have no Kubernetes "
                           "translation in lasp/engines/kube.py")
    if "image" not in svc:
        raise ComposeError(f"service {name} has no image")
    env, mounted = session_env(svc)
    args = command_of(svc)
    has_profile = _profile(args, profiles)
    vols, mounts = _volumes(svc, name, project_dir, host_root, named)
    if mounted:
        vols.append({"name": SECRET, "secret": {
            "secretName": SECRET, "defaultMode": 0o440,
            "items": [{"key": s, "path": s} for s in mounted]}})
        mounts.append({"name": SECRET, "mountPath": SECRETS_MOUNT, "readOnly": True})
    if has_profile:
        vols.append({"name": PROFILE_MAP, "configMap": {"name": PROFILE_MAP}})
        mounts.append({"name": PROFILE_MAP, "mountPath": PROFILE_MOUNT, "readOnly": True})
    ports = _ports(svc)
    container: dict = {"name": name, "image": svc["image"], "imagePullPolicy": "IfNotPresent"}
    if svc.get("entrypoint"):
        ep = svc["entrypoint"]
        container["command"] = escape_dollars(ep.split() if isinstance(ep, str) else list(ep))
    if args:
        container["args"] = escape_dollars(args)
    if env:
        container["env"] = [{"name": k, "value": escape_dollars(v)} for k, v in env.items()]
    if ports:
        container["ports"] = ports
    if (listen := listen_port(svc)) is not None and svc.get("healthcheck"):
        container["readinessProbe"] = {"tcpSocket": {"port": listen}, "periodSeconds": 2}
    share = cpu_share_of(svc)
    if share is not None and float(share) > 0:
        container["resources"] = {"limits": {"cpu": share}, "requests": {"cpu": share}}
    if mounts:
        container["volumeMounts"] = mounts
    pod: dict = {"automountServiceAccountToken": False, "enableServiceLinks": False,
                 "shareProcessNamespace": True}
    if security := _security(svc, name, any("persistentVolumeClaim" in v for v in vols)):
        pod["securityContext"] = security
    role = placement_role(name, services)
    if role == EDGE:
        pod["nodeSelector"] = {EDGE_LABEL: EDGE}
    elif role is not None:
        pod["affinity"] = {"nodeAffinity": {"requiredDuringSchedulingIgnoredDuringExecution": {
            "nodeSelectorTerms": [{"matchExpressions": [
                {"key": CONTROL_PLANE, "operator": "Exists"}]}]}}}
        pod["tolerations"] = [{"key": CONTROL_PLANE, "operator": "Exists",
                               "effect": "NoSchedule"}]
    if (wait := router_wait(svc, services)) is not None:
        pod["initContainers"] = [{
            "name": f"wait-for-{wait[0]}", "image": svc["image"],
            "imagePullPolicy": "IfNotPresent",
            "command": escape_dollars(["python", "-c", WAIT_PY, wait[0], str(wait[1]), "true"])}]
    pod["containers"] = [container]
    if vols:
        pod["volumes"] = vols
    meta = _meta(name, namespace)
    template = {"metadata": {"labels": dict(meta["labels"])}, "spec": pod}
    if serves(svc, "router") or not mounted:  # serves until stopped: no Zenoh run to end
        pod["restartPolicy"] = "Always"
        work = {"apiVersion": "apps/v1", "kind": "Deployment", "metadata": meta, "spec": {
            "replicas": 1, "strategy": {"type": "Recreate"},
            "selector": {"matchLabels": {"app.kubernetes.io/name": name}},
            "template": template}}
    else:
        report_job = serves(svc, "scorer")
        pod["restartPolicy"] = "Never" if report_job else "OnFailure"
        work = {"apiVersion": "batch/v1", "kind": "Job", "metadata": meta, "spec": {
            "backoffLimit": 0 if report_job else 6, "template": template}}
    out = [work]
    if ports:
        out.append({"apiVersion": "v1", "kind": "Service", "metadata": _meta(name, namespace),
                    "spec": {"type": "ClusterIP",
                             "selector": {"app.kubernetes.io/name": name},
                             "ports": [{"name": p["name"], "port": p["containerPort"],
                                        "targetPort": p["name"], "protocol": "TCP"}
                                       for p in ports]}})
    return out


def manifests(compose: Path = DEFAULT_COMPOSE, env: Mapping[str, str] | None = None, *,
              services: Sequence[str] | None = None, host_root: Path = HOST_ROOT,
              namespace: str = NAMESPACE) -> dict[str, list[dict]]:
    """The manifests for `compose` (interpolated with `env`, default os.environ) by file
    name: the namespace, the profile's ConfigMap, the claims, then one file per service
    named in `services` (default: all of them) with its workload and Service."""
    if not _DNS_LABEL.fullmatch(namespace):
        raise ComposeError(f"namespace {namespace!r} is not a Kubernetes name")
    if not host_root.is_absolute():
        raise ComposeError(f"host root {host_root}: not an absolute path (hostPath volumes "
                           "name a folder on the node)")
    doc = load_compose(compose, dict(os.environ if env is None else env))
    all_services = doc["services"]
    names = selected(all_services, services, compose)
    named = set(doc.get("volumes") or {})
    profiles: dict[str, str] = {}
    workloads = {f"{n}.yaml": _workload(n, all_services, compose.parent.resolve(), host_root,
                                        named, namespace, profiles) for n in names}
    claims = sorted({v["persistentVolumeClaim"]["claimName"] for docs in workloads.values()
                     for v in docs[0]["spec"]["template"]["spec"].get("volumes", [])
                     if "persistentVolumeClaim" in v})
    files: dict[str, list[dict]] = {"namespace.yaml": [{
        "apiVersion": "v1", "kind": "Namespace",
        "metadata": {"name": namespace, "labels": {"app.kubernetes.io/part-of": "lasp-stream"}}}]}
    if profiles:
        files[f"{PROFILE_MAP}.yaml"] = [{"apiVersion": "v1", "kind": "ConfigMap",
                                         "metadata": _meta(PROFILE_MAP, namespace),
                                         "data": dict(sorted(profiles.items()))}]
    if claims:
        files["volumes.yaml"] = [{
            "apiVersion": "v1", "kind": "PersistentVolumeClaim", "metadata": _meta(c, namespace),
            "spec": {"accessModes": ["ReadWriteOnce"],
                     "resources": {"requests": {"storage": CLAIM_SIZE}}}} for c in claims]
    return files | workloads


def uses_secret(files: Mapping[str, list[dict]]) -> bool:
    """Whether a pod of the manifests mounts the Zenoh secret (then the tree generates it)."""
    return any(v.get("secret", {}).get("secretName") == SECRET for docs in files.values()
               for d in docs if d["kind"] in ("Deployment", "Job")
               for v in d["spec"]["template"]["spec"].get("volumes", []))


def render_tree(compose: Path = DEFAULT_COMPOSE, env: Mapping[str, str] | None = None, *,
                services: Sequence[str] | None = None, host_root: Path = HOST_ROOT,
                namespace: str = NAMESPACE) -> dict[str, str]:
    """The kustomize tree as {path in the tree: text}: the manifests of :func:`manifests`
    (same arguments), kustomization.yaml, and a .gitignore for `secrets/`."""
    files = manifests(compose, env, services=services, host_root=host_root,
                      namespace=namespace)
    out = {name: _dump(docs, compose.name) for name, docs in files.items()}
    namespace = files["namespace.yaml"][0]["metadata"]["name"]
    kustomization: dict = {"apiVersion": "kustomize.config.k8s.io/v1beta1",
                           "kind": "Kustomization", "namespace": namespace,
                           "resources": list(files)}
    if uses_secret(files):  # made at apply time from the files make_secrets writes
        kustomization["secretGenerator"] = [{"name": SECRET, "files": [
            f"{s}={SECRETS_DIR}/{s}.txt" for s in (USERS_SECRET, PASSWORD_SECRET)]}]
    out["kustomization.yaml"] = _dump([kustomization], compose.name)
    out[".gitignore"] = (f"# the Zenoh credentials `lasp kube render` makes: never committed\n"
                         f"/{SECRETS_DIR}/\n")
    return out


def write_tree(out: Path, files: Mapping[str, str]) -> list[Path]:
    """Write the tree into `out`; manifests an earlier render wrote that this one has not
    (a service left out) are removed, any other file is left alone."""
    if out.exists() and not out.is_dir():
        raise ComposeError(f"{out} is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    mark = GENERATED.split("{source}")[1]
    for old in out.glob("*.yaml"):
        if old.name not in files and mark in old.read_text().partition("\n")[0]:
            old.unlink()
    written = []
    for name, text in files.items():
        (out / name).write_text(text)
        written.append(out / name)
    return written
