"""How a session joins the Zenoh network: :class:`BusConfig`, from code or ``LASP_ZENOH_*``.

The command line flags that build one live on the CLI side (lasp/arguments.py).
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import zenoh

from ..settings import ZENOH_MODES
from .errors import BusError

ENV_VARS: dict[str, str] = {
    "mode": "LASP_ZENOH_MODE", "listen": "LASP_ZENOH_LISTEN", "connect": "LASP_ZENOH_CONNECT",
    "multicast_scouting": "LASP_ZENOH_MULTICAST", "shared_memory": "LASP_ZENOH_SHM",
    "lease_ms": "LASP_ZENOH_LEASE_MS", "user": "LASP_ZENOH_USER",
    "password": "LASP_ZENOH_PASSWORD", "auth_file": "LASP_ZENOH_AUTH_FILE",
    "tls_ca": "LASP_ZENOH_TLS_CA", "tls_cert": "LASP_ZENOH_TLS_CERT",
    "tls_key": "LASP_ZENOH_TLS_KEY",
}
# The password read from a file instead (Docker/Kubernetes secrets, /run/secrets/NAME): the
# variable names the file, so the password itself is in no process environment.
PASSWORD_FILE_VAR = "LASP_ZENOH_PASSWORD_FILE"
AUTH = ("user", "password", "auth_file")  # Zenoh's transport/auth/usrpwd, empty = off
# Mutual TLS (shared/bus/tls.py makes the files): paths, never the key itself, so a key
# lives only in its file (a Docker or Kubernetes secret's mount), in no environment
TLS = ("tls_ca", "tls_cert", "tls_key")
TLS_KEYS = {  # Zenoh's transport/link/tls keys (zenoh 1.10), per field
    "tls_ca": ("root_ca_certificate",),
    "tls_cert": ("listen_certificate", "connect_certificate"),
    "tls_key": ("listen_private_key", "connect_private_key"),
}
MODES = ZENOH_MODES  # declared once, with the --zenoh-mode option (shared/settings.py)
SHM_MODE = "init"
# Redial a lost router within ~1 s (Zenoh's default backs off to 4 s), well inside a
# node's upstream timeout: a router restart is ridden out.
RECONNECT = {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 1.5}


def _flag(v: str) -> bool:
    if v.strip().lower() in ("1", "true", "yes", "on"):
        return True
    if v.strip().lower() in ("0", "false", "no", "off", ""):
        return False
    raise ValueError(f"{v!r} is not a boolean (1/0, true/false)")


def _endpoints(v: str | None) -> tuple[str, ...] | None:
    return None if v is None else tuple(e.strip() for e in v.split(",") if e.strip())


@dataclass(frozen=True)
class BusConfig:
    """How to join the Zenoh network.

    ``listen``/``connect`` None keeps Zenoh's default (a peer listens on a random
    TCP port, a router on 7447, nobody connects). Tests use
    ``listen=("tcp/127.0.0.1:<free port>",)`` and ``multicast_scouting=False``.
    ``extra`` holds raw ``(key, json5 value)`` overrides applied last.

    The link lease is what a *peer* uses to judge this process, so a hung
    (SIGSTOPped) process' liveliness token vanishes after about one lease; each
    process must set it (the observer's own lease does not help).

    Authentication (Zenoh's user-password, ``transport/auth/usrpwd``): a session with
    ``user``/``password`` presents them on every link; one with ``auth_file`` (lines
    ``user:password``, the router's) refuses any link whose credentials are not in it.
    The password is kept out of the repr, which services log.

    Mutual TLS (``tls_ca``/``tls_cert``/``tls_key``, files of ``lasp certs make``): on
    ``tls/host:port`` locators each end presents its certificate and checks the other's
    against the CA (Zenoh's ``enable_mtls``); a client dialling a router checks that the
    certificate names the host it dialled.
    """

    mode: str = "peer"  # peer | client | router
    listen: tuple[str, ...] | None = None
    connect: tuple[str, ...] | None = None
    multicast_scouting: bool = True
    shared_memory: bool = True  # both ends need it; large payloads on one host skip the socket
    lease_ms: int = 1000  # how long peers wait on a silent (hung) process
    keep_alive: int = 4  # keep-alives per lease
    extra: tuple[tuple[str, str], ...] = ()
    user: str | None = None
    password: str | None = field(default=None, repr=False)
    auth_file: str | None = None  # the credentials this session accepts from others
    # mutual TLS on tls/ locators: the CA to trust, this party's certificate and key (PEM
    # files). All three, or the CA alone (tls/ links that check the router but present no
    # certificate: a router with enable_mtls refuses them). tcp/ links are unaffected.
    tls_ca: str | None = None
    tls_cert: str | None = None
    tls_key: str | None = None

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode {self.mode!r} is not peer, client or router")
        if self.lease_ms < 100 or self.keep_alive < 1:
            raise ValueError("lease_ms must be >= 100 and keep_alive >= 1")
        if bool(self.user) != bool(self.password):
            raise ValueError("user and password go together (LASP_ZENOH_USER/_PASSWORD)")
        if bool(self.tls_cert) != bool(self.tls_key):
            raise ValueError("a TLS certificate and its key go together "
                             "(LASP_ZENOH_TLS_CERT/_KEY)")
        if self.tls_cert and not self.tls_ca:
            raise ValueError("mutual TLS needs the CA certificate too (LASP_ZENOH_TLS_CA)")
        for eps in (self.listen or (), self.connect or ()):
            if isinstance(eps, str) or any("/" not in e for e in eps):
                raise ValueError(f"endpoints must be '<proto>/<address>' strings, got {eps!r}")

    @classmethod
    def from_env(cls, env: Mapping[str, str] | None = None, **overrides: Any) -> BusConfig:
        """From ``LASP_ZENOH_*`` variables (endpoints comma-separated); ``overrides`` win.

        ``LASP_ZENOH_PASSWORD_FILE`` names a file holding the password (a secret's mount).
        """
        env = os.environ if env is None else env
        kw: dict[str, Any] = {}
        names = ENV_VARS
        if names["mode"] in env:
            kw["mode"] = env[names["mode"]].strip()
        for k in ("listen", "connect"):
            if names[k] in env:
                kw[k] = _endpoints(env[names[k]])
        for k in ("multicast_scouting", "shared_memory"):
            if names[k] in env:
                kw[k] = _flag(env[names[k]])
        if names["lease_ms"] in env:
            kw["lease_ms"] = int(env[names["lease_ms"]])
        for k in (*AUTH, *TLS):
            if env.get(names[k]):
                kw[k] = env[names[k]]
        if env.get(PASSWORD_FILE_VAR):
            if env.get(names["password"]):
                raise ValueError(f"{names['password']} and {PASSWORD_FILE_VAR} both set")
            with open(env[PASSWORD_FILE_VAR], encoding="utf-8") as f:
                kw["password"] = f.read().strip()
        kw.update(overrides)
        return cls(**kw)

    def items(self) -> list[tuple[str, str]]:
        """The Zenoh config keys this sets, as (key, json5) pairs."""
        out = [
            ("mode", json.dumps(self.mode)),
            ("scouting/multicast/enabled", json.dumps(self.multicast_scouting)),
            ("transport/shared_memory/enabled", json.dumps(self.shared_memory)),
            # Set up shared memory when the session opens (~20 ms once), not on the first
            # large message: lazily, one put among a publisher's first few stalled 6-150 ms
            # here (bench/bench_shm_first.py), a late answer at the start of every run.
            ("transport/shared_memory/mode", json.dumps(SHM_MODE)),
            ("transport/link/tx/lease", str(int(self.lease_ms))),
            ("transport/link/tx/keep_alive", str(int(self.keep_alive))),
        ]
        if self.listen is not None:
            out.append(("listen/endpoints", json.dumps(list(self.listen))))
        if self.connect is not None:
            out.append(("connect/endpoints", json.dumps(list(self.connect))))
            out.append(("connect/retry", json.dumps(RECONNECT)))
        for k in AUTH:
            value = getattr(self, k)
            if value:
                key = "dictionary_file" if k == "auth_file" else k
                out.append((f"transport/auth/usrpwd/{key}", json.dumps(value)))
        for k in TLS:
            value = getattr(self, k)
            if value:
                out += [(f"transport/link/tls/{key}", json.dumps(str(value)))
                        for key in TLS_KEYS[k]]
        if self.tls_cert:  # each end proves itself: a link without a CA-signed cert fails
            out.append(("transport/link/tls/enable_mtls", "true"))
        return out + list(self.extra)

    def to_zenoh(self) -> zenoh.Config:
        cfg = zenoh.Config()
        for key, value in self.items():
            try:
                cfg.insert_json5(key, value)
            except Exception as exc:  # zenoh raises ZError or ValueError here
                shown = "***" if key.endswith("password") else value
                raise BusError(f"zenoh config {key}={shown}: {exc}") from None
        return cfg
