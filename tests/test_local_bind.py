"""A local run keeps to its host (issue 12): `lasp bench` binds the router and every
metrics port on loopback, leaves no Zenoh shared-memory segment in /dev/shm, and
Zenoh's own user-password authentication admits only listed credentials."""

from __future__ import annotations

import dataclasses
import json
import os
import threading
from pathlib import Path

import pytest
from helpers.world import make_world
from helpers.zenoh import connect_config, free_port, listen_config, wait_for

from lasp.launch.launcher import BenchConfig, BenchResult, run_bench
from lasp.shared.bus import Bus, BusConfig, BusError

SHM = Path("/dev/shm")


def _listening(pid: int) -> set[str]:
    """Local addresses (hex ip:port as in /proc/net/tcp*) of the TCP sockets `pid` listens on."""
    inodes = set()
    try:
        for fd in Path(f"/proc/{pid}/fd").iterdir():
            link = os.readlink(fd)
            if link.startswith("socket:["):
                inodes.add(link[8:-1])
    except OSError:
        return set()
    out = set()
    for table in ("tcp", "tcp6"):
        for line in Path(f"/proc/{pid}/net/{table}").read_text().splitlines()[1:]:
            f = line.split()
            if f[3] == "0A" and f[9] in inodes:  # state LISTEN
                out.add(f[1])
    return out


LOOPBACK_HEX = ("0100007F:", "0000000000000000FFFF00000100007F:")  # 127.0.0.1 (v4, v4-in-v6)


@pytest.mark.slow
def test_a_local_run_binds_loopback_and_leaves_no_shared_memory(tmp_path: Path) -> None:
    world = make_world(tmp_path / "world", scenes=2, duration=4.0, width=160, height=90,
                       split_val=0.5)
    before = set(os.listdir(SHM))
    cfg = BenchConfig(data=world, runs=tmp_path / "runs", run="lo", timeout_s=150,
                      env={"LASP_ROUTER_PORT": str(free_port()), "LASP_DETECTOR": "replay",
                           "LASP_PROFILE": "none"})
    box: dict = {}
    th = threading.Thread(target=lambda: box.setdefault("r", run_bench(cfg)), daemon=True)
    th.start()
    log = tmp_path / "runs" / "lo" / "logs" / "replayer.log"
    assert wait_for(lambda: log.is_file() and "INFO playing " in log.read_text(), 120)
    pids = json.loads((tmp_path / "runs" / "lo" / "pids.json").read_text())
    bound = {name: _listening(pid) for name, pid in pids.items()}
    th.join(200)
    result: BenchResult = box["r"]
    assert result.problems() == [], result.problems()
    # the router's endpoint and every metrics port, and nothing on another address
    assert bound["router"] and all(len(b) >= 1 for n, b in bound.items() if n != "inputs")
    wide = {n: sorted(a for a in b if not a.startswith(LOOPBACK_HEX)) for n, b in bound.items()}
    assert not any(wide.values()), wide
    # the services used shared memory, and not one of their segments is left
    assert result.shm_seen, "no shared memory was used"
    left = [p for p in result.shm_seen if Path(p).exists()]
    assert left == [], left
    after = set(os.listdir(SHM))
    print(f"\n/dev/shm: {len(before)} entries before, {len(after)} after; the run mapped "
          f"{len(result.shm_seen)} segments, the launcher released {len(result.shm_released)}")
    assert not {p.name for p in map(Path, result.shm_seen)} & (after - before)


def _router(port: int, users: Path, **kw: str) -> Bus:
    cfg = dataclasses.replace(listen_config(port), mode="router", auth_file=str(users), **kw)
    return Bus(cfg, "auth", "router")


def _client(port: int, **kw: str | None) -> BusConfig:
    return dataclasses.replace(connect_config(port), mode="client", **kw)


def test_zenoh_authentication_admits_only_listed_credentials(tmp_path: Path) -> None:
    users = tmp_path / "users.txt"
    users.write_text("lasp:s3cret\n")
    port = free_port()
    with _router(port, users, user="lasp", password="s3cret") as router:
        with Bus(_client(port, user="lasp", password="s3cret"), "auth", "friend"):
            assert router.watch_alive().wait("friend", True, 10)
        for kw in ({"user": "lasp", "password": "wrong"}, {"user": "eve", "password": "s3cret"},
                   {}):
            with pytest.raises(BusError, match="Unable to connect"):
                Bus(_client(port, **kw), "auth", "stranger")
    cfg = _client(port, user="lasp", password="s3cret")
    assert "s3cret" not in repr(cfg) and "user='lasp'" in repr(cfg)  # services log the config
    with pytest.raises(ValueError, match="go together"):
        _client(port, user="lasp")


def test_authentication_from_the_environment() -> None:
    cfg = BusConfig.from_env({"LASP_ZENOH_USER": "u", "LASP_ZENOH_PASSWORD": "p",
                              "LASP_ZENOH_AUTH_FILE": "/f"})
    assert ("transport/auth/usrpwd/user", '"u"') in cfg.items()
    assert ("transport/auth/usrpwd/password", '"p"') in cfg.items()
    assert ("transport/auth/usrpwd/dictionary_file", '"/f"') in cfg.items()
    off = BusConfig.from_env({"LASP_ZENOH_USER": "", "LASP_ZENOH_PASSWORD": ""})
    assert not any("auth" in k for k, _ in off.items())  # compose's empty default: off
