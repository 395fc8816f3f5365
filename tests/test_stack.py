"""The Docker Swarm stack file generated from docker-compose.yml (lasp/engines/stack.py),
without Docker: every service there, limits, placement, secrets and endpoint mode as
docs/deploy.md says, and no Zenoh credentials in any environment."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from lasp.engines import stack as st
from lasp.launch.compose import DEFAULT_COMPOSE, REPO, ComposeError, load_compose
from lasp.shared.bus import BusConfig

ENV = {"LASP_DETECTOR": "replay", "LASP_CPUS": "0.5", "LASP_DATA_HOST": "/srv/world"}


@pytest.fixture
def stack(tmp_path: Path) -> dict:
    files = st.make_secrets(tmp_path / "secrets")
    return st.stack_doc(DEFAULT_COMPOSE, ENV, secret_files=files)


def test_every_compose_service_is_in_the_stack(stack: dict) -> None:
    compose = load_compose(DEFAULT_COMPOSE, ENV)
    assert list(stack["services"]) == list(compose["services"])
    for name, svc in stack["services"].items():
        assert svc["image"] == compose["services"][name]["image"], name
        assert svc["init"] is True, name  # SIGTERM reaches the service: no 10 s stop
        assert svc["deploy"]["endpoint_mode"] == "dnsrr", name  # no IPVS here
        assert svc["networks"] == [st.NETWORK], name
        for key in ("build", "ipc", "depends_on", "restart", "cpu_period", "cpu_quota"):
            assert key not in svc, (name, key)  # ignored by stack deploy
    assert stack["networks"][st.NETWORK] == {"driver": "overlay", "attachable": True}
    assert set(stack["volumes"]) == set(compose["volumes"])


def test_cpu_share_restart_and_placement(stack: dict) -> None:
    svcs = stack["services"]
    det = svcs["detector"]["deploy"]
    assert det["resources"]["limits"]["cpus"] == "0.5"  # LASP_CPUS, as compose's quota
    assert svcs["detector"]["environment"]["LASP_CPUS"] == "0.5"
    assert det["placement"]["constraints"] == ["node.labels.lasp.role == edge"]
    # the one-shot that feeds the detector goes where it goes
    assert svcs["inputs"]["deploy"]["placement"] == det["placement"]
    for name in ("router", "scorer"):
        assert svcs[name]["deploy"]["placement"]["constraints"] == ["node.role == manager"]
    # the scorer is the one-shot report job; the rest are restarted when they fail
    assert svcs["scorer"]["deploy"]["restart_policy"] == {"condition": "none"}
    for name, svc in svcs.items():
        if name != "scorer":
            assert svc["deploy"]["restart_policy"] == {"condition": "on-failure",
                                                       "delay": "1s"}, name
        if name != "detector":
            assert "resources" not in svc["deploy"], name
    assert all(p["mode"] == "host" for s in svcs.values() for p in s.get("ports", []))


def test_zenoh_auth_only_through_secrets(stack: dict, tmp_path: Path) -> None:
    files = stack["secrets"]
    assert set(files) == {st.USERS_SECRET, st.PASSWORD_SECRET}
    users = Path(files[st.USERS_SECRET]["file"])
    password = Path(files[st.PASSWORD_SECRET]["file"]).read_text().strip()
    assert users.read_text().strip() == f"{st.ZENOH_USER}:{password}" and len(password) == 32
    for f in files.values():
        assert stat.S_IMODE(os.stat(f["file"]).st_mode) == 0o600
    text = st.render(stack)
    assert password not in text
    for name, svc in stack["services"].items():
        env = svc.get("environment") or {}
        assert "LASP_ZENOH_PASSWORD" not in env, name
        if "LASP_ZENOH_MODE" not in env:  # Prometheus, Grafana: no Zenoh session
            assert "secrets" not in svc, name
            continue
        mounted = {s["source"] for s in svc["secrets"]}
        assert st.PASSWORD_SECRET in mounted, name
        assert env["LASP_ZENOH_PASSWORD_FILE"] == f"/run/secrets/{st.PASSWORD_SECRET}"
        assert env["LASP_ZENOH_SHM"] == "false"  # no shared IPC namespace: TCP
        if env["LASP_ZENOH_MODE"] == "router":
            assert st.USERS_SECRET in mounted
            assert env["LASP_ZENOH_AUTH_FILE"] == f"/run/secrets/{st.USERS_SECRET}"
        else:
            assert st.USERS_SECRET not in mounted and "LASP_ZENOH_AUTH_FILE" not in env
    # what a session does with it: the password from the secret's file
    cfg = BusConfig.from_env({"LASP_ZENOH_USER": "lasp",
                              "LASP_ZENOH_PASSWORD_FILE": files[st.PASSWORD_SECRET]["file"]})
    assert cfg.password == password and password not in repr(cfg)
    with pytest.raises(ValueError, match="both set"):
        BusConfig.from_env({"LASP_ZENOH_PASSWORD": "x",
                            "LASP_ZENOH_PASSWORD_FILE": files[st.PASSWORD_SECRET]["file"]})
    assert st.make_secrets(users.parent) == {k: Path(v["file"]) for k, v in files.items()}
    assert Path(files[st.PASSWORD_SECRET]["file"]).read_text().strip() == password  # kept


def test_services_wait_for_the_router_and_mounts_are_absolute(stack: dict) -> None:
    compose = load_compose(DEFAULT_COMPOSE, ENV)
    for name, svc in stack["services"].items():
        for v in svc.get("volumes", []):
            if v["type"] == "bind":
                assert os.path.isabs(v["source"]), (name, v)
        depends = compose["services"][name].get("depends_on") or {}
        if "router" in depends:
            cmd = svc["command"]
            assert cmd[:2] == ["python", "-c"] and cmd[3:5] == ["router", "7447"], name
            assert cmd[5:] == compose["services"][name]["command"], name
    assert {"type": "bind", "source": "/srv/world", "target": "/data", "read_only": True} \
        in stack["services"]["detector"]["volumes"]
    assert st.report_path(stack) == REPO / "runs" / "bench" / "report.json"


def test_rendered_file_escapes_dollars_and_reads_back(stack: dict, tmp_path: Path) -> None:
    text = st.render(stack)
    back = yaml.safe_load(text)
    prom = back["services"]["prometheus"]["command"][0]
    assert "$${LASP_RUN}" in prom  # stack deploy interpolates again: $$ is a literal $
    assert st.report_path(back) == st.report_path(stack)


def test_service_selection_and_unknown_names(tmp_path: Path) -> None:
    files = st.make_secrets(tmp_path)
    doc = st.stack_doc(DEFAULT_COMPOSE, ENV, secret_files=files,
                       services=["router", "scorer", "prometheus"])
    assert list(doc["services"]) == ["router", "scorer", "prometheus"]
    assert set(doc["volumes"]) == {"prometheus-data"}
    with pytest.raises(ComposeError, match="nosuch"):
        st.stack_doc(DEFAULT_COMPOSE, ENV, secret_files=files, services=["nosuch"])


def test_cli_dry_run_writes_the_stack_file(tmp_path: Path) -> None:
    out = tmp_path / "lasp.yml"
    res = subprocess.run([sys.executable, "-m", "lasp.cli", "swarm", "up", "--dry-run",
                          "--without", "grafana", "--dir", str(tmp_path)],
                         capture_output=True, text=True, env=os.environ | ENV, timeout=60)
    assert res.returncode == 0, res.stderr
    doc = yaml.safe_load(out.read_text())
    assert "grafana" not in doc["services"] and "detector" in doc["services"]
    assert doc["secrets"][st.PASSWORD_SECRET]["file"] == str(tmp_path / "zenoh_password.txt")


def test_swarm_report_prints_the_reasons_of_a_broken_run_never_its_table(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture) -> None:
    import argparse

    from lasp.commands import swarm

    report = tmp_path / "report.json"
    monkeypatch.setattr(st, "report_path", lambda doc: report)
    monkeypatch.setattr(st, "wait_scorer", lambda name, timeout: "Complete 1 second ago")
    (tmp_path / "lasp.yml").write_text("services: {}\n")
    args = argparse.Namespace(stack="lasp", compose=None, dir=str(tmp_path), timeout=1.0,
                              json=False)
    report.write_text(json.dumps({"outcome": {"status": "partial",
                                              "reasons": ["kalman answered no tick"]},
                                  "methods": {}}))
    assert swarm._report(args) == 1
    out = capsys.readouterr()
    assert "kalman answered no tick" in out.err and "| method |" not in out.out


def test_one_router_per_host(tmp_path: Path) -> None:
    """edge_router: the edge gets a Zenoh router of its own that dials the router, and the
    edge's services dial it; the rest of the stack is the one-router stack, on a manager."""
    files = st.make_secrets(tmp_path)
    one = st.stack_doc(DEFAULT_COMPOSE, ENV, secret_files=files)["services"]
    two = st.stack_doc(DEFAULT_COMPOSE, ENV, secret_files=files, edge_router=True)["services"]
    assert st.EDGE_ROUTER not in one
    assert list(two) == ["router", st.EDGE_ROUTER, *list(one)[1:]]
    edge = {n for n, s in two.items() if s["deploy"]["placement"]["constraints"] == [st.ON_EDGE]}
    assert edge == {st.EDGE_ROUTER, "inputs", "detector"}
    assert all(s["deploy"]["placement"]["constraints"] == [st.ON_MANAGER]
               for n, s in two.items() if n not in edge)
    port = "7447"
    r, e = two["router"], two[st.EDGE_ROUTER]
    assert r == one["router"]
    assert e["environment"]["LASP_ZENOH_CONNECT"] == f"tcp/router:{port}"  # the routers' link
    assert e["command"][3:5] == ["router", port]  # ... once the router accepts connections
    assert e["command"][5:] == [*r["command"], "--name", st.EDGE_ROUTER]
    assert "ports" not in e and e["secrets"] == r["secrets"]  # admits the run's credentials
    assert e["environment"]["LASP_ZENOH_AUTH_FILE"] == r["environment"]["LASP_ZENOH_AUTH_FILE"]
    for name, svc in two.items():
        if name in ("inputs", "detector"):
            assert svc["environment"]["LASP_ZENOH_CONNECT"] == f"tcp/{st.EDGE_ROUTER}:{port}"
            assert svc["command"][3:5] == [st.EDGE_ROUTER, port], name
            assert svc["command"][5:] == one[name]["command"][5:], name
        elif name != st.EDGE_ROUTER:
            assert svc == one[name], name  # everything else as in the one-router stack
    # deployed with the edge services it serves, also when not named; not without them
    picked = st.stack_doc(DEFAULT_COMPOSE, ENV, secret_files=files, edge_router=True,
                          services=["scorer", "detector", "router"])
    assert list(picked["services"]) == ["scorer", "detector", "router", st.EDGE_ROUTER]
    bare = st.stack_doc(DEFAULT_COMPOSE, ENV, secret_files=files, edge_router=True,
                        services=["router", "scorer"])
    assert list(bare["services"]) == ["router", "scorer"]


_ROUTER_CLIENT = """
import sys, time
from lasp.shared.bus import Bus, BusConfig, BusError
port, user, password, key = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4]
cfg = BusConfig(mode="client", connect=(f"tcp/127.0.0.1:{port}",), listen=(),
                multicast_scouting=False, shared_memory=False, user=user, password=password)
try:
    bus = Bus(cfg, "edge", "edge-client")
except BusError:
    print("refused", flush=True)
    sys.exit(0)
print("joined", flush=True)
while sys.stdin.readline():  # one put per line read
    bus.session.put(key, b"from the edge")
"""


def _local_router(svc: dict, listen: int, connect: int, files: dict) -> tuple[list[str], dict]:
    """A stack router service's command and environment, run here: loopback endpoints,
    the secrets' files where the stack mounts them, no metrics port."""
    cmd = svc["command"][svc["command"].index("lasp") + 1:]
    cmd = [f"tcp/127.0.0.1:{listen}" if c.startswith("tcp/0.0.0.0:") else c for c in cmd]
    cmd[cmd.index("--metrics-port") + 1] = "0"
    mounted = {f"{st.SECRETS_MOUNT}/{name}": str(path) for name, path in files.items()}
    env = {k: mounted.get(v, v) for k, v in svc["environment"].items()}
    env |= {"LASP_ZENOH_CONNECT": f"tcp/127.0.0.1:{connect}", "LASP_RUN": "edge"}
    return [sys.executable, "-m", "lasp.cli", *cmd], os.environ | env


def test_the_edge_router_links_to_the_router_over_zenoh(tmp_path: Path) -> None:
    """The two routers of the per-host stack as real processes (their generated command and
    environment, on loopback): a session of the edge's router reaches a subscriber of the
    router, both routers are seen by name, and the edge's router refuses a wrong password."""
    from helpers.zenoh import free_port, wait_for

    files = st.make_secrets(tmp_path / "secrets")
    svcs = st.stack_doc(DEFAULT_COMPOSE, ENV, secret_files=files, edge_router=True)["services"]
    p_router, p_edge = free_port(), free_port()
    password = Path(files[st.PASSWORD_SECRET]).read_text().strip()
    procs = []
    try:
        for name, listen in (("router", p_router), (st.EDGE_ROUTER, p_edge)):
            argv, env = _local_router(svcs[name], listen, p_router, files)
            procs.append(subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL,
                                          stderr=subprocess.PIPE, text=True))
        got: list[bytes] = []
        seen: set[str] = set()
        from lasp.shared.bus import Bus

        cfg = BusConfig(mode="client", connect=(f"tcp/127.0.0.1:{p_router}",), listen=(),
                        multicast_scouting=False, shared_memory=False, user=st.ZENOH_USER,
                        password=password)
        assert wait_for(lambda: _opens(cfg) or any(p.poll() is not None for p in procs), 30, 0.2)
        assert all(p.poll() is None for p in procs), [p.stderr.read()[-800:] for p in procs
                                                      if p.poll() is not None]
        key = "lasp/edge/probe"
        with Bus(cfg, "edge", "server-client") as bus:
            bus.watch_alive(lambda s, up: seen.add(s) if up else None)
            sub = bus.session.declare_subscriber(key, lambda s: got.append(bytes(s.payload)))
            client = subprocess.Popen([sys.executable, "-c", _ROUTER_CLIENT, str(p_edge),
                                       st.ZENOH_USER, password, key], stdin=subprocess.PIPE,
                                      stdout=subprocess.PIPE, text=True)
            procs.append(client)
            assert client.stdout.readline().strip() == "joined"

            def put_and_look() -> bool:
                client.stdin.write("\n")
                client.stdin.flush()
                return bool(got)

            assert wait_for(put_and_look, 30, 0.2), "nothing crossed the routers' link"
            assert wait_for(lambda: {"router", st.EDGE_ROUTER, "edge-client"} <= seen, 30)
            sub.undeclare()
        wrong = subprocess.run([sys.executable, "-c", _ROUTER_CLIENT, str(p_edge),
                                st.ZENOH_USER, "guess", key], input="", capture_output=True,
                               text=True, timeout=60)
        assert wrong.stdout.strip() == "refused", wrong.stderr[-500:]
        assert got[0] == b"from the edge"
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            p.wait(30)


def _opens(cfg: BusConfig) -> bool:
    from lasp.shared.bus import Bus, BusError

    try:
        Bus(cfg, "edge", "probe").close()
    except BusError:
        return False
    return True


def test_cli_routers_per_host(tmp_path: Path) -> None:
    res = subprocess.run([sys.executable, "-m", "lasp.cli", "swarm", "up", "--dry-run",
                          "--routers", "per-host", "--dir", str(tmp_path)],
                         capture_output=True, text=True, env=os.environ | ENV, timeout=60)
    assert res.returncode == 0, res.stderr
    doc = yaml.safe_load((tmp_path / "lasp.yml").read_text())
    assert doc["services"][st.EDGE_ROUTER]["deploy"]["placement"]["constraints"] == [st.ON_EDGE]
