"""Mutual TLS over real Zenoh sessions on loopback (issue 33 items 1-2).

A router listens on ``tls/127.0.0.1:<free port>`` with the certificates `lasp certs make`
wrote and ``enable_mtls``; a client with a certificate of the same CA opens a session and
receives a frame, one with no certificate or with one of another CA cannot open a session
(client mode) or, as a peer whose session opens without any link, never receives it.
Unique ports, multicast scouting off (tests/helpers/zenoh.py). No timing claims: the
waits are generous deadlines.
"""

from __future__ import annotations

import os
import stat
import subprocess
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh
from helpers.messages import make_frame
from helpers.zenoh import PYTHON, free_port, wait_for

from lasp.cli import main as lasp_main
from lasp.shared.bus import BusConfig
from lasp.shared.bus.tls import CertError, make_certs, party
from lasp.shared.messages import Frame, decode, encode

KEY = "lasp/tls1/frames"


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """Ours (a router and every role) and another CA's (a scorer)."""
    ours, other = tmp_path_factory.mktemp("ours"), tmp_path_factory.mktemp("other")
    make_certs(ours)
    make_certs(other, routers=(), roles=("scorer",))
    return ours, other


@pytest.fixture
def router(certs: tuple[Path, Path]) -> Iterator[tuple[zenoh.Session, str]]:
    """A router with mutual TLS on a free loopback port, and that endpoint."""
    r = party(certs[0], "router")
    endpoint = f"tls/127.0.0.1:{free_port()}"
    cfg = BusConfig(mode="router", listen=(endpoint,), connect=(), multicast_scouting=False,
                    tls_ca=str(r.ca), tls_cert=str(r.cert), tls_key=str(r.key))
    session = zenoh.open(cfg.to_zenoh())
    try:
        yield session, endpoint
    finally:
        session.close()


def _dialer(endpoint: str, mode: str, folder: Path | None, name: str = "scorer",
            ca: Path | None = None) -> BusConfig:
    """A session that only dials `endpoint`, with `name`'s certificate from `folder` (None:
    no certificate, only the CA `ca` to check the router by)."""
    tls: dict[str, str] = {"tls_ca": str(ca)} if ca else {}
    if folder is not None:
        p = party(folder, name)
        tls = {"tls_ca": str(ca or p.ca), "tls_cert": str(p.cert), "tls_key": str(p.key)}
    return BusConfig(mode=mode, listen=(), connect=(endpoint,), multicast_scouting=False,
                     shared_memory=False, **tls)


def _frames_received(router: zenoh.Session, cfg: BusConfig, wait_s: float) -> list[Frame]:
    """Open `cfg`'s session, subscribe to frames and have the router publish them until
    one arrives or `wait_s` passes: the frames it decoded."""
    got: list[Frame] = []
    frame = encode(make_frame(cams=2, run="tls1"))
    with zenoh.open(cfg.to_zenoh()) as session:
        sub = session.declare_subscriber(KEY, lambda s: got.append(decode(s.payload.to_bytes())))

        def put_and_look() -> bool:
            router.put(KEY, frame)
            return bool(got)

        wait_for(put_and_look, wait_s, interval=0.1)
        sub.undeclare()
    return got


def test_a_client_with_a_certificate_of_the_ca_opens_a_session_and_receives_a_frame(
        router: tuple[zenoh.Session, str], certs: tuple[Path, Path]) -> None:
    session, endpoint = router
    got = _frames_received(session, _dialer(endpoint, "client", certs[0]), 15.0)
    assert got and isinstance(got[0], Frame) and got[0].run == "tls1"


@pytest.mark.parametrize("who", ["no certificate", "another CA's certificate"])
def test_a_client_without_a_certificate_of_the_ca_cannot_open_a_session(
        who: str, router: tuple[zenoh.Session, str], certs: tuple[Path, Path]) -> None:
    ours, other = certs
    _, endpoint = router
    ca = party(ours, "scorer").ca  # it trusts our router either way: only its own cert fails
    cfg = _dialer(endpoint, "client", None if who == "no certificate" else other, ca=ca)
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        zenoh.open(cfg.to_zenoh())


@pytest.mark.parametrize("who", ["no certificate", "another CA's certificate"])
def test_a_peer_without_a_certificate_of_the_ca_receives_no_frame(
        who: str, router: tuple[zenoh.Session, str], certs: tuple[Path, Path]) -> None:
    ours, other = certs
    session, endpoint = router
    ca = party(ours, "scorer").ca
    cfg = _dialer(endpoint, "peer", None if who == "no certificate" else other, ca=ca)
    assert _frames_received(session, cfg, 3.0) == []


def test_a_bundle_of_the_old_and_the_new_ca_admits_both_sets_while_rotating(
        tmp_path: Path) -> None:
    """docs/deploy.md's rotation: every party trusts old + new CA, then swaps its pair."""
    old, new = tmp_path / "old", tmp_path / "new"
    make_certs(old, roles=("scorer",))
    make_certs(new, roles=("scorer",))
    bundle = tmp_path / "bundle.pem"
    bundle.write_text((old / "ca.pem").read_text() + (new / "ca.pem").read_text())
    r = party(new, "router")
    endpoint = f"tls/127.0.0.1:{free_port()}"
    router = BusConfig(mode="router", listen=(endpoint,), connect=(), multicast_scouting=False,
                       tls_ca=str(bundle), tls_cert=str(r.cert), tls_key=str(r.key))
    with zenoh.open(router.to_zenoh()) as session:
        for folder in (old, new):
            got = _frames_received(session, _dialer(endpoint, "client", folder, ca=bundle), 15)
            assert got, folder.name
    # the last step: the router trusts the new CA alone, and the old pair is refused
    endpoint = f"tls/127.0.0.1:{free_port()}"
    router = BusConfig(mode="router", listen=(endpoint,), connect=(), multicast_scouting=False,
                       tls_ca=str(r.ca), tls_cert=str(r.cert), tls_key=str(r.key))
    with zenoh.open(router.to_zenoh()), pytest.raises(zenoh.ZError):
        zenoh.open(_dialer(endpoint, "client", old, ca=bundle).to_zenoh())


def test_a_plain_tcp_client_cannot_use_the_tls_endpoint(
        router: tuple[zenoh.Session, str]) -> None:
    _, endpoint = router
    cfg = BusConfig(mode="client", listen=(), connect=(endpoint.replace("tls/", "tcp/"),),
                    multicast_scouting=False)
    with pytest.raises(zenoh.ZError):
        zenoh.open(cfg.to_zenoh())


def test_the_router_service_takes_its_certificate_from_lasp_zenoh_tls(
        certs: tuple[Path, Path]) -> None:
    """`lasp serve router` itself, configured only through LASP_ZENOH_TLS_* (paths): a
    client with a certificate of the CA is admitted, one without is refused."""
    r, s = party(certs[0], "router"), party(certs[0], "scorer")
    endpoint = f"tls/127.0.0.1:{free_port()}"
    env = {**os.environ, "LASP_ZENOH_TLS_CA": str(r.ca), "LASP_ZENOH_TLS_CERT": str(r.cert),
           "LASP_ZENOH_TLS_KEY": str(r.key), "LASP_ZENOH_MULTICAST": "0",
           "PYTHONUNBUFFERED": "1"}
    lasp = "import sys; from lasp.cli import main; sys.exit(main())"
    proc = subprocess.Popen([PYTHON, "-c", lasp, "serve", "router", "--listen", endpoint,
                             "--run", "tls1"], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(proc.stdout.readline, "")),
                              daemon=True)
    reader.start()
    try:
        assert wait_for(lambda: any("router up" in x for x in lines) or proc.poll() is not None,
                        60.0), "".join(lines)
        assert proc.poll() is None, "".join(lines)
        zenoh.open(_dialer(endpoint, "client", certs[0]).to_zenoh()).close()  # admitted
        with pytest.raises(zenoh.ZError):
            zenoh.open(_dialer(endpoint, "client", None, ca=s.ca).to_zenoh())
    finally:
        proc.terminate()
        proc.wait(timeout=15)
        reader.join(5)
    assert r.key.read_text() not in "".join(lines)  # a path is logged, never the key


# -- the files and the config ---------------------------------------------------------------


def test_lasp_certs_make_writes_a_ca_and_a_verifiable_pair_per_party(tmp_path: Path,
                                                                      capsys) -> None:
    out = tmp_path / "certs"
    assert lasp_main(["certs", "make", str(out), "--router", "router",
                      "--router", "router-b", "--host", "10.0.0.5", "--host", "a.lan"]) == 0
    names = ["router", "router-b", "replayer", "detector", "compensator", "scorer"]
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["ca.pem", "ca.key", *(f"{n}.pem" for n in names), *(f"{n}.key" for n in names)])
    for key in out.glob("*.key"):
        assert stat.S_IMODE(key.stat().st_mode) == 0o600, key
    for n in names:
        done = subprocess.run(["openssl", "verify", "-CAfile", str(out / "ca.pem"),
                               str(out / f"{n}.pem")], capture_output=True, text=True)
        assert done.returncode == 0, done.stderr
    san = subprocess.run(["openssl", "x509", "-in", str(out / "router-b.pem"), "-noout",
                          "-ext", "subjectAltName"], capture_output=True, text=True).stdout
    assert "DNS:router-b" in san and "127.0.0.1" in san
    assert "10.0.0.5" in san and "DNS:a.lan" in san  # --host: what other hosts dial
    # a second run never replaces the CA the deployed certificates hang on
    assert lasp_main(["certs", "make", str(out)]) == 2
    assert "already holds a CA" in capsys.readouterr().err
    with pytest.raises(CertError, match="distinct"):
        make_certs(tmp_path / "x", routers=("router",), roles=("router",))


def test_tls_settings_reach_zenohs_tls_keys_and_a_key_needs_its_certificate() -> None:
    cfg = BusConfig.from_env({"LASP_ZENOH_TLS_CA": "/s/ca.pem", "LASP_ZENOH_TLS_CERT": "/s/c.pem",
                              "LASP_ZENOH_TLS_KEY": "/s/c.key"})
    items = dict(cfg.items())
    assert items["transport/link/tls/root_ca_certificate"] == '"/s/ca.pem"'
    assert items["transport/link/tls/connect_certificate"] == '"/s/c.pem"'
    assert items["transport/link/tls/listen_private_key"] == '"/s/c.key"'
    assert items["transport/link/tls/enable_mtls"] == "true"
    assert not any("tls" in k for k, _ in BusConfig().items())  # off unless asked for
    with pytest.raises(ValueError, match="go together"):
        BusConfig(tls_ca="/s/ca.pem", tls_cert="/s/c.pem")
    with pytest.raises(ValueError, match="CA certificate"):
        BusConfig(tls_cert="/s/c.pem", tls_key="/s/c.key")
