"""One list of methods: shared/compensation/registry.py `METHODS`. Every other place that
names the compensators agrees with it: docker-compose.yml's compensator services, the
replayer's `--wait-for` and `depends_on`, deploy/prometheus/prometheus.yml's targets,
deploy/kubernetes/ (rendered from the compose file) and the report's `METHOD_ORDER`.

And adding a compensator takes one file and one registry line: `lasp compose methods`
writes the rest (lasp/launch/methods.py), as the last tests show with a made-up method.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from lasp.engines import kube
from lasp.launch import methods as gen
from lasp.launch.compose import (
    DEFAULT_COMPOSE,
    REPO,
    ComposeError,
    command_of,
    load_compose,
    local_plan,
)
from lasp.shared.compensation.registry import METHODS
from lasp.shared.contract import compensator_name
from lasp.shared.scoring.report import METHOD_ORDER

COMPENSATORS = [compensator_name(m) for m in METHODS]


def _replayer(doc: dict) -> tuple[list[str], list[str]]:
    """The compensators the replayer waits for, and those it depends on, in file order."""
    svc = doc["services"]["replayer"]
    c = command_of(svc)
    waits = c[c.index("--wait-for") + 1].split(",")
    return ([w for w in waits if w.startswith("compensator-")],
            [d for d in svc["depends_on"] if d.startswith("compensator-")])


def _prometheus_targets(text: str) -> dict[str, int]:
    config = yaml.safe_load(text)
    targets = [t for job in config["scrape_configs"] if job["job_name"] == "lasp"
               for s in job["static_configs"] for t in s["targets"]]
    return {t.split(":")[0]: int(t.split(":")[1]) for t in targets
            if t.startswith("compensator-")}


def test_the_compose_file_and_prometheus_are_what_the_registry_writes() -> None:
    assert gen.stale() == [], "stale: `lasp compose methods` rewrites them from the registry"


def test_every_list_of_methods_is_the_registry() -> None:
    text = DEFAULT_COMPOSE.read_text()
    doc = yaml.safe_load(text)
    assert list(gen.compose_methods(text).items()) == list(zip(COMPENSATORS, METHODS,
                                                               strict=True))
    assert _replayer(doc) == (COMPENSATORS, COMPENSATORS)
    ports = gen.metrics_ports(text)
    assert _prometheus_targets(gen.PROMETHEUS.read_text()) == {
        n: ports[n] for n in COMPENSATORS}
    assert len(set(ports.values())) == len(ports)  # no two services share a metrics port
    tree = REPO / "deploy" / "kubernetes"
    assert sorted(p.stem for p in tree.glob("compensator-*.yaml")) == sorted(COMPENSATORS)
    resources = yaml.safe_load((tree / "kustomization.yaml").read_text())["resources"]
    assert [r[:-5] for r in resources if r.startswith("compensator-")] == COMPENSATORS
    assert tuple(METHODS) == METHOD_ORDER


def test_a_new_method_needs_only_its_registry_line(tmp_path: Path) -> None:
    """With `mine` registered, the generated files run it everywhere: its own service and
    metrics port, waited for, scraped, a local process of `lasp bench`, a Kubernetes Job."""
    listed = [*METHODS, "mine"]
    files = gen.rendered(methods=listed)
    text = files[DEFAULT_COMPOSE]
    compose = tmp_path / "docker-compose.yml"
    compose.write_text(text)
    doc = load_compose(compose, {})
    assert list(gen.compose_methods(text).values()) == listed
    assert _replayer(doc) == ([compensator_name(m) for m in listed],) * 2
    ports = gen.metrics_ports(text)
    old = gen.metrics_ports(DEFAULT_COMPOSE.read_text())
    assert {n: p for n, p in ports.items() if n in old} == old  # every port kept
    assert ports["compensator-mine"] not in old.values()
    assert _prometheus_targets(files[gen.PROMETHEUS])["compensator-mine"] == \
        ports["compensator-mine"]
    plan = {s.name: s for s in local_plan(doc, REPO)}
    assert plan["compensator-mine"].argv[-4:-2] == ["--method", "mine"]
    assert "compensator-mine.yaml" in kube.manifests(compose, {})
    # and a method taken out of the registry leaves no service, wait or target behind
    fewer = gen.rendered(methods=[m for m in METHODS if m != "trajectory"])
    assert "compensator-trajectory" not in fewer[DEFAULT_COMPOSE]
    assert "compensator-trajectory" not in fewer[gen.PROMETHEUS]


def test_the_writer_refuses_a_file_it_cannot_place_the_methods_in() -> None:
    text = DEFAULT_COMPOSE.read_text()
    with pytest.raises(ComposeError, match="compensators: begin"):
        gen.render_compose(text.replace(gen.END, "  # the end"))
    with pytest.raises(ComposeError, match="wait-for"):
        gen.render_compose(text.replace('"--wait-for", ', ""))
    with pytest.raises(ComposeError, match="no compensator target"):
        gen.render_prometheus("scrape_configs: []\n", {"kalman": 9105})


def test_the_check_passes_here_and_sees_a_changed_target(tmp_path: Path) -> None:
    ok = subprocess.run([sys.executable, "-m", "lasp.cli", "compose", "methods", "--check"],
                        capture_output=True, text=True, timeout=120)
    assert ok.returncode == 0, ok.stderr
    prometheus = tmp_path / "prometheus.yml"
    prometheus.write_text(gen.PROMETHEUS.read_text().replace("compensator-kalman:9105",
                                                             "compensator-kalman:9999"))
    assert gen.stale(DEFAULT_COMPOSE, prometheus) == [prometheus]


def test_topic_keys_are_written_once_and_the_contract_carries_them() -> None:
    """shared/topics.py `KEYS` is the one declaration: the contract's rows read it (so the
    table rendered into docs/architecture.md is the bus's own keys) and `Topics` builds
    every key from it; a family the topics do not know cannot be a row."""
    from lasp.shared.contract import CONTRACT, Family
    from lasp.shared.topics import FAMILIES, KEYS, Topics

    assert set(CONTRACT) == set(FAMILIES) == set(KEYS) and tuple(KEYS) == FAMILIES
    assert all(CONTRACT[n].key is KEYS[n] for n in KEYS)
    t = Topics("r1")
    assert t.stream("kalman") == "lasp/r1/stream/kalman" and t.frames == "lasp/r1/frames"
    for name, template in KEYS.items():
        head, _, last = template.replace("<run>", "r1").rpartition("/")
        want = f"{head}/x" if last.startswith("<") else f"{head}/{last}"
        assert t.key(name, "x") == want, name
    with pytest.raises(ValueError, match="no key"):
        Family(name="extra", message=None, reliable=True, latest=False, priority="DATA",
               express=False, publishers=(), subscribers=())
