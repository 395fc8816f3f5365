"""The Kubernetes manifests generated from docker-compose.yml (lasp/engines/kube.py),
without a cluster: every manifest validates against the Kubernetes schemas of a pinned
version (kubernetes-validate, strict: an unknown field is an error), the committed
deploy/kubernetes is what a fresh render gives, and the topology's properties hold (every
compose service there, the detector's CPU share, the router's Service, no password in any
environment). When the freshness test fails, rebuild the tree:
`lasp kube render --out deploy/kubernetes --defaults`."""

from __future__ import annotations

import os
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import kubernetes_validate
import pytest
import yaml

from lasp.engines import kube
from lasp.engines import stack as st
from lasp.launch.compose import (
    DEFAULT_COMPOSE,
    REPO,
    ComposeError,
    cpu_share_of,
    depends_of,
    load_compose,
)
from lasp.shared.compensation.registry import METHODS
from lasp.shared.profiles import PROFILE_DIR

KUBERNETES = "1.32"  # the schemas' version (kubectl here: v1.32)
TREE = REPO / "deploy" / "kubernetes"
ENV = {"LASP_DETECTOR": "replay", "LASP_CPUS": "0.5", "LASP_DATA_HOST": "/srv/world"}
SECRET_ENV = {"LASP_ZENOH_USER": "alice", "LASP_ZENOH_PASSWORD": "pw-in-the-environment-1234",
              "LASP_ZENOH_AUTH_FILE": "/runs/zenoh_users.txt"}


def _docs(files: dict[str, list[dict]]) -> list[dict]:
    return [d for docs in files.values() for d in docs]


def _workloads(files: dict[str, list[dict]]) -> dict[str, dict]:
    return {d["metadata"]["name"]: d for d in _docs(files) if d["kind"] in ("Deployment", "Job")}


def _pod(work: dict) -> dict:
    return work["spec"]["template"]["spec"]


def _env(work: dict) -> dict[str, str]:
    return {e["name"]: e["value"] for e in _pod(work)["containers"][0].get("env", [])}


def _validate(doc: dict) -> None:
    kubernetes_validate.validate(doc, KUBERNETES, strict=True)


def stale_files(tree: Path) -> list[str]:
    """The files of `tree` that differ from a fresh render with the compose defaults (or
    are missing, or left over); the check the freshness test makes, also run below on a
    changed copy to show that it can fail."""
    fresh = kube.render_tree(DEFAULT_COMPOSE, {})
    there = {p.name for p in tree.iterdir() if p.is_file()}
    return sorted(name for name in there | set(fresh)
                  if name not in there or name not in fresh
                  or (tree / name).read_text() != fresh[name])


def test_the_committed_tree_is_a_fresh_render() -> None:
    assert stale_files(TREE) == [], (
        "deploy/kubernetes is stale: `lasp kube render --out deploy/kubernetes --defaults` "
        "rebuilds it from docker-compose.yml")


def test_the_freshness_check_sees_a_changed_or_extra_file(tmp_path: Path) -> None:
    copy = tmp_path / "tree"
    shutil.copytree(TREE, copy, ignore=shutil.ignore_patterns("secrets"))
    assert stale_files(copy) == []
    detector = copy / "detector.yaml"
    detector.write_text(detector.read_text().replace("cpu: '1'", "cpu: '2'"))
    (copy / "extra.yaml").write_text("kind: ConfigMap\n")
    assert stale_files(copy) == ["detector.yaml", "extra.yaml"]


@pytest.mark.parametrize("env", [{}, ENV], ids=["defaults", "replay-half-cpu"])
def test_every_manifest_validates_against_the_kubernetes_schemas(env: dict) -> None:
    files = kube.manifests(DEFAULT_COMPOSE, env)
    for doc in _docs(files):
        _validate(doc)
    kinds = {d["kind"] for d in _docs(files)}
    assert kinds == {"Namespace", "ConfigMap", "PersistentVolumeClaim", "Deployment", "Job",
                     "Service"}
    tree = kube.render_tree(DEFAULT_COMPOSE, env)
    kustomization = yaml.safe_load(tree["kustomization.yaml"])
    assert kustomization["resources"] == list(files)
    for name, docs in files.items():  # each file reads back as the very manifests, all of them
        assert list(yaml.safe_load_all(tree[name])) == docs, name


def test_the_validator_refuses_a_broken_manifest() -> None:
    work = _workloads(kube.manifests(DEFAULT_COMPOSE, {}))["detector"]
    _pod(work)["containers"][0]["resurces"] = {"limits": {"cpu": "1"}}  # a typo
    with pytest.raises(kubernetes_validate.ValidationError, match="resurces"):
        _validate(work)
    del _pod(work)["containers"][0]["resurces"]
    _pod(work)["containers"][0]["ports"][0]["containerPort"] = "9102"  # not an integer
    with pytest.raises(kubernetes_validate.ValidationError, match="integer"):
        _validate(work)


@pytest.mark.skipif(shutil.which("kubectl") is None, reason="no kubectl to build the tree with")
def test_kustomize_builds_the_tree_with_the_generated_secret(tmp_path: Path) -> None:
    """`kubectl kustomize` (what `kubectl apply -k` applies, built offline) on a rendered
    tree with the credentials `lasp kube render` makes: every object validates, the Secret
    holds them, and every pod names the Secret kustomize made (with its hash suffix)."""
    out = tmp_path / "tree"
    res = subprocess.run([sys.executable, "-m", "lasp.cli", "kube", "render", "--out", str(out),
                          "--defaults"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    for f in (out / kube.SECRETS_DIR).iterdir():
        assert stat.S_IMODE(f.stat().st_mode) == 0o600, f
    password = (out / kube.SECRETS_DIR / f"{st.PASSWORD_SECRET}.txt").read_text().strip()
    built = subprocess.run(["kubectl", "kustomize", str(out)], capture_output=True, text=True,
                           timeout=60)
    assert built.returncode == 0, built.stderr
    docs = list(yaml.safe_load_all(built.stdout))
    for doc in docs:
        _validate(doc)
        assert doc["metadata"].get("namespace", kube.NAMESPACE) == kube.NAMESPACE
    [secret] = [d for d in docs if d["kind"] == "Secret"]
    assert secret["metadata"]["name"].startswith(f"{kube.SECRET}-")
    import base64

    data = {k: base64.b64decode(v).decode().strip() for k, v in secret["data"].items()}
    assert data == {st.PASSWORD_SECRET: password,
                    st.USERS_SECRET: f"{st.ZENOH_USER}:{password}"}
    refs = {v["secret"]["secretName"] for d in docs if d["kind"] in ("Deployment", "Job")
            for v in _pod(d).get("volumes", []) if "secret" in v}
    assert refs == {secret["metadata"]["name"]}
    assert password not in "".join(p.read_text() for p in out.glob("*.yaml"))


def test_every_compose_service_is_a_workload_none_dropped() -> None:
    compose = load_compose(DEFAULT_COMPOSE, {})
    works = _workloads(kube.manifests(DEFAULT_COMPOSE, {}))
    assert list(works) == list(compose["services"])
    for name, work in works.items():
        svc = compose["services"][name]
        pod = _pod(work)
        assert pod["containers"][0]["image"] == svc["image"], name
        if "command" in svc:
            assert pod["containers"][0]["args"], name
        serves_until_stopped = name in ("router", "prometheus", "grafana")
        assert work["kind"] == ("Deployment" if serves_until_stopped else "Job"), name
        # compose's restart "no" + exit codes: the run's services end, and are restarted
        # only when they fail; the scorer (the report job) never
        policy = {"scorer": "Never"}.get(name, "Always" if serves_until_stopped else "OnFailure")
        assert pod["restartPolicy"] == policy, name
        assert pod["shareProcessNamespace"] is True, name  # SIGTERM reaches python
    assert works["scorer"]["spec"]["backoffLimit"] == 0


def test_a_compose_key_without_translation_is_refused(tmp_path: Path) -> None:
    doc = yaml.safe_load(DEFAULT_COMPOSE.read_text())
    doc["services"]["detector"]["devices"] = ["/dev/dri:/dev/dri"]
    compose = tmp_path / "docker-compose.yml"
    compose.write_text(yaml.safe_dump(doc, sort_keys=False))
    with pytest.raises(ComposeError, match=r"detector: compose keys \['devices'\]"):
        kube.manifests(compose, {})


def test_detector_cpu_limit_is_the_compose_share() -> None:
    for env, share in (({}, "1"), (ENV, "0.5"), ({"LASP_CPUS": "1.5"}, "1.5")):
        compose = load_compose(DEFAULT_COMPOSE, env)
        assert cpu_share_of(compose["services"]["detector"]) == share
        works = _workloads(kube.manifests(DEFAULT_COMPOSE, env))
        detector = _pod(works["detector"])["containers"][0]
        assert detector["resources"] == {"limits": {"cpu": share}, "requests": {"cpu": share}}
        assert float(_env(works["detector"])["LASP_CPUS"]) == float(share)
        for name, work in works.items():
            if cpu_share_of(compose["services"][name]) is None:
                assert "resources" not in _pod(work)["containers"][0], name


def test_no_environment_variable_holds_a_password() -> None:
    """Even with a password in the environment the file reads, the manifests carry only the
    paths of the Secret's files: the password is nowhere in the rendered text."""
    env = ENV | SECRET_ENV
    files = kube.manifests(DEFAULT_COMPOSE, env)
    text = "".join(kube.render_tree(DEFAULT_COMPOSE, env).values())
    assert SECRET_ENV["LASP_ZENOH_PASSWORD"] not in text
    assert "Secret" not in {d["kind"] for d in _docs(files)}  # made at apply time only
    for name, work in _workloads(files).items():
        env_of = _env(work)
        for container in _pod(work).get("initContainers", []):
            assert "env" not in container, name
        assert not [k for k in env_of if "PASSWORD" in k and not k.endswith("_FILE")], name
        secrets = [v for v in _pod(work).get("volumes", []) if "secret" in v]
        if "LASP_ZENOH_MODE" not in env_of:  # Prometheus, Grafana: no Zenoh session
            assert not secrets, name
            continue
        [volume] = secrets
        keys = [i["key"] for i in volume["secret"]["items"]]
        mount = [m for m in _pod(work)["containers"][0]["volumeMounts"]
                 if m["name"] == volume["name"]]
        assert mount == [{"name": volume["name"], "mountPath": st.SECRETS_MOUNT,
                          "readOnly": True}], name
        assert env_of["LASP_ZENOH_USER"] == st.ZENOH_USER, name
        assert env_of["LASP_ZENOH_PASSWORD_FILE"] == f"/run/secrets/{st.PASSWORD_SECRET}", name
        assert env_of["LASP_ZENOH_SHM"] == "false", name  # no shared IPC namespace: TCP
        if env_of["LASP_ZENOH_MODE"] == "router":
            assert keys == [st.PASSWORD_SECRET, st.USERS_SECRET]
            assert env_of["LASP_ZENOH_AUTH_FILE"] == f"/run/secrets/{st.USERS_SECRET}"
        else:
            assert keys == [st.PASSWORD_SECRET] and "LASP_ZENOH_AUTH_FILE" not in env_of, name
        # fsGroup: the files (mode 0440) are the service user's group's to read
        assert _pod(work)["securityContext"]["fsGroup"] == 10001, name
        assert volume["secret"]["defaultMode"] == 0o440, name


@pytest.mark.parametrize("port", ["7447", "7600"])
def test_the_router_service_and_port_match_compose(port: str) -> None:
    compose = load_compose(DEFAULT_COMPOSE, {"LASP_ROUTER_PORT": port})
    files = kube.manifests(DEFAULT_COMPOSE, {"LASP_ROUTER_PORT": port})
    services = {d["metadata"]["name"]: d for d in _docs(files) if d["kind"] == "Service"}
    router = services["router"]["spec"]
    listen = st.listen_port(compose["services"]["router"])
    published = [st.host_port(p) for p in compose["services"]["router"]["ports"]]
    assert listen == int(port) and [p["target"] for p in published] == [int(port)]
    assert {"name": "zenoh", "port": int(port), "targetPort": "zenoh",
            "protocol": "TCP"} in router["ports"]
    assert router["selector"] == {"app.kubernetes.io/name": "router"}
    works = _workloads(files)
    for name, svc in compose["services"].items():
        if "router" in depends_of(svc):  # waits for the router's port, as the stack does
            [init] = _pod(works[name])["initContainers"]
            assert init["command"][:2] == ["python", "-c"], name
            assert init["command"][3:] == ["router", port, "true"], name
            assert _env(works[name])["LASP_ZENOH_CONNECT"] == f"tcp/router:{port}", name


def test_every_prometheus_target_is_a_service_port() -> None:
    """deploy/prometheus/prometheus.yml scrapes NAME:PORT: each is a Service of the tree."""
    files = kube.manifests(DEFAULT_COMPOSE, {})
    ports = {(d["metadata"]["name"], p["port"]) for d in _docs(files) if d["kind"] == "Service"
             for p in d["spec"]["ports"]}
    config = yaml.safe_load((REPO / "deploy" / "prometheus" / "prometheus.yml").read_text())
    targets = [t for job in config["scrape_configs"] if job["job_name"] == "lasp"
               for s in job["static_configs"] for t in s["targets"]]
    # router, scorer, detector, replayer and one compensator per registered method
    assert len(targets) == 4 + len(METHODS)
    for target in targets:
        host, port = target.split(":")
        assert (host, int(port)) in ports, target


def test_placement_by_label_and_on_the_control_plane() -> None:
    works = _workloads(kube.manifests(DEFAULT_COMPOSE, {}))
    for name in ("detector", "inputs"):  # inputs writes the file the detector reads
        assert _pod(works[name])["nodeSelector"] == {"lasp.role": "edge"}, name
    for name in ("router", "scorer"):  # the report lands on a known node
        term = _pod(works[name])["affinity"]["nodeAffinity"][
            "requiredDuringSchedulingIgnoredDuringExecution"]["nodeSelectorTerms"]
        assert term == [{"matchExpressions": [{"key": kube.CONTROL_PLANE,
                                               "operator": "Exists"}]}], name
    for name, work in works.items():
        if name not in ("detector", "inputs", "router", "scorer"):
            assert "nodeSelector" not in _pod(work) and "affinity" not in _pod(work), name


def test_volumes_are_host_paths_under_the_root_and_claims() -> None:
    files = kube.manifests(DEFAULT_COMPOSE, ENV, host_root=Path("/opt/lasp"))
    works = _workloads(files)
    vols = {v["name"]: v for v in _pod(works["detector"])["volumes"]}
    assert vols["data"]["hostPath"] == {"path": "/srv/world", "type": "Directory"}  # absolute
    assert vols["runs"]["hostPath"] == {"path": "/opt/lasp/runs", "type": "DirectoryOrCreate"}
    assert vols["models"]["hostPath"]["path"] == "/opt/lasp/deploy/models"
    prom = {v["name"]: v for v in _pod(works["prometheus"])["volumes"]}
    assert prom["prometheus-data"] == {"name": "prometheus-data",
                                       "persistentVolumeClaim": {"claimName": "prometheus-data"}}
    assert prom["etc-prometheus-prometheus-yml"]["hostPath"]["type"] == "File"
    claims = [d["metadata"]["name"] for d in files["volumes.yaml"]]
    assert claims == sorted(load_compose(DEFAULT_COMPOSE, {})["volumes"])
    # the report's path: the scorer's --out under its runs mount
    args = _pod(works["scorer"])["containers"][0]["args"]
    assert args[args.index("--out") + 1] == "/runs/bench"


def test_the_profile_configmap_is_the_profile_file() -> None:
    for profile in ("orin", "gtx1060"):
        files = kube.manifests(DEFAULT_COMPOSE, {"LASP_PROFILE": profile})
        [config] = files[f"{kube.PROFILE_MAP}.yaml"]
        assert config["data"] == {f"{profile}.json": (PROFILE_DIR / f"{profile}.json").read_text()}
        args = _pod(_workloads(files)["detector"])["containers"][0]["args"]
        assert args[args.index("--profile") + 1] == f"{kube.PROFILE_MOUNT}/{profile}.json"
    files = kube.manifests(DEFAULT_COMPOSE, {"LASP_PROFILE": "fps:4"})  # a rate: no file
    assert f"{kube.PROFILE_MAP}.yaml" not in files
    with pytest.raises(ComposeError, match=r"no deploy/profiles/nosuch\.json"):
        kube.manifests(DEFAULT_COMPOSE, {"LASP_PROFILE": "nosuch"})


def test_dollars_are_escaped_for_kubernetes() -> None:
    """Kubernetes expands $(VAR) in args and reads $$ as $: sh gets ${LASP_RUN} as compose
    gives it."""
    work = _workloads(kube.manifests(DEFAULT_COMPOSE, {}))["prometheus"]
    [arg] = _pod(work)["containers"][0]["args"]
    assert "s/__LASP_RUN__/$${LASP_RUN}/g" in arg


def _cli(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "lasp.cli", "kube", "render", *args],
                          capture_output=True, text=True, timeout=60,
                          env=os.environ | (env or {}))


def test_cli_unknown_service_is_a_clear_error(tmp_path: Path) -> None:
    out = tmp_path / "tree"
    res = _cli("--out", str(out), "--services", "router,detectr")
    assert res.returncode == 2
    assert res.stderr.startswith("error: no services ['detectr'] in docker-compose.yml")
    assert "'detector'" in res.stderr  # the names that are there
    assert not out.exists()  # nothing half-written
    res = _cli("--out", str(out), "--env", "NOEQUALS")
    assert res.returncode == 2 and "KEY=VALUE" in res.stderr


def test_cli_selection_profile_and_a_re_render(tmp_path: Path) -> None:
    out = tmp_path / "tree"
    res = _cli("--out", str(out), "--profile", "rtx3090", "--no-secrets", env=ENV)
    assert res.returncode == 0, res.stderr
    assert not (out / kube.SECRETS_DIR).exists()
    config = yaml.safe_load((out / f"{kube.PROFILE_MAP}.yaml").read_text())
    assert list(config["data"]) == ["rtx3090.json"]
    detector = next(yaml.safe_load_all((out / "detector.yaml").read_text()))
    assert _pod(detector)["containers"][0]["resources"]["limits"]["cpu"] == "0.5"  # from env
    (out / "notes.yaml").write_text("# mine\n")
    res = _cli("--out", str(out), "--without", "grafana,prometheus", "--defaults")
    assert res.returncode == 0, res.stderr
    assert not (out / "grafana.yaml").exists() and not (out / "volumes.yaml").exists()
    assert (out / "notes.yaml").read_text() == "# mine\n"  # not ours: left alone
    kustomization = yaml.safe_load((out / "kustomization.yaml").read_text())
    assert "grafana.yaml" not in kustomization["resources"]
    assert sorted(p.name for p in (out / kube.SECRETS_DIR).iterdir()) == [
        "zenoh_password.txt", "zenoh_users.txt"]
