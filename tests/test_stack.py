"""The Docker Swarm stack file generated from docker-compose.yml (lasp/experiment/stack.py),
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

from lasp.experiment import stack as st
from lasp.experiment.compose import DEFAULT_COMPOSE, REPO, ComposeError, load_compose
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
