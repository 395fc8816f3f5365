"""Mutual TLS for the links that leave a host: a private CA and a certificate per party.

`make_certs(DIR)` (the command `lasp certs make DIR`) writes a private certificate
authority and, signed by it, a certificate and key for each router and each service role.
A session given the CA, its certificate and its key (BusConfig ``tls_*``, from
``LASP_ZENOH_TLS_*``) speaks Zenoh's ``tls/host:port`` locators with ``enable_mtls``: each
end proves itself with a certificate of this CA, so a client without one, or with one of
another CA, never opens a session.

Made with Debian's ``openssl`` command line, not the ``cryptography`` package: the
openssl binary is on every host and image this runs on already (it is in the Debian base
and the CI runner), ``cryptography`` is not installed here and would be a compiled
dependency of the whole package for one command run once per deployment. Keys are EC
P-256 (rustls, Zenoh's TLS, takes them; a handshake costs less than with RSA), written
PKCS#8, mode 0600.

Each router's certificate names it (DNS) plus ``localhost``, ``127.0.0.1`` and any
``hosts`` given (``--host``: the name or address clients on other hosts dial), since Zenoh
checks the name a client dials against the router's certificate
(``verify_name_on_connect``); the service roles' certificates are client certificates
(the router checks only that this CA signed them) with the same names, so a service that
listens over TLS is verifiable too.
"""

from __future__ import annotations

import ipaddress
import os
import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

from ..contract import ROLES
from ..topics import NAME

CA = "ca"  # ca.pem (public, every party) and ca.key (the CA's, kept off the hosts)
ROUTERS = ("router",)  # one per host on a multi-host run: --router router --router router-b
SERVICE_ROLES = tuple(r for r in ROLES if r != "router")
DAYS = 365
_LABEL = r"[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?"
_HOST = re.compile(rf"{_LABEL}(\.{_LABEL})*")  # a DNS name, for --host
_CURVE = ("-algorithm", "EC", "-pkeyopt", "ec_paramgen_curve:P-256")


class CertError(RuntimeError):
    """Certificates cannot be made (no openssl, a bad name, files already there)."""


@dataclass(frozen=True)
class Party:
    """Where one party's files are: its certificate, its key, and the CA to trust."""

    name: str
    cert: Path
    key: Path
    ca: Path


def party(folder: str | Path, name: str) -> Party:
    """The files of party `name` in a folder `make_certs` wrote."""
    d = Path(folder)
    return Party(name, d / f"{name}.pem", d / f"{name}.key", d / f"{CA}.pem")


def _openssl(*args: str, cwd: Path) -> None:
    exe = shutil.which("openssl")
    if exe is None:
        raise CertError("the openssl command is not installed (apt-get install openssl)")
    done = subprocess.run([exe, *args], cwd=cwd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or ["no message"])[-1]
        raise CertError(f"openssl {args[0]} failed: {last}")


def _private(path: Path) -> None:
    os.chmod(path, 0o600)


def _san(name: str, hosts: tuple[str, ...]) -> str:
    """subjectAltName of `name`'s certificate: its name, localhost, loopback, `hosts`."""
    entries = [f"DNS:{name}", "DNS:localhost", "IP:127.0.0.1"]
    for h in hosts:
        try:
            entries.append(f"IP:{ipaddress.ip_address(h)}")
        except ValueError:
            entries.append(f"DNS:{h}")
    return ",".join(dict.fromkeys(entries))


def make_certs(folder: str | Path, routers: tuple[str, ...] = ROUTERS,
               roles: tuple[str, ...] = SERVICE_ROLES, days: int = DAYS,
               force: bool = False, hosts: tuple[str, ...] = ()) -> list[Party]:
    """A new CA and a certificate + key per router and role in `folder`; returns the parties.

    `hosts`: more names or addresses the routers' certificates carry (what clients on
    other hosts dial, e.g. the router host's DNS name or IP address).

    Refuses to overwrite an existing CA unless `force` (rotation makes a new folder, see
    docs/deploy.md), so a second run never silently invalidates deployed certificates.
    """
    out = Path(folder)
    names = (*routers, *roles)
    bad = [n for n in names if not NAME.fullmatch(n) or n == CA]
    if bad or len(set(names)) != len(names):
        raise CertError(f"names must be distinct [A-Za-z0-9_.-] names other than {CA!r}: "
                        f"{bad or sorted(names)}")
    for h in hosts:
        try:
            ipaddress.ip_address(h)
        except ValueError:
            if not _HOST.fullmatch(h):
                raise CertError(f"{h!r} is neither an IP address nor a DNS name") from None
    if not 1 <= days <= 3650:
        raise CertError(f"days must be in 1..3650, got {days}")
    if (out / f"{CA}.pem").exists() and not force:
        raise CertError(f"{out} already holds a CA; make the new set in a new folder "
                        "(rotation, docs/deploy.md) or pass --force")
    out.mkdir(parents=True, exist_ok=True)
    ca_key, ca_pem = out / f"{CA}.key", out / f"{CA}.pem"
    _openssl("genpkey", *_CURVE, "-out", str(ca_key), cwd=out)
    _private(ca_key)
    _openssl("req", "-x509", "-new", "-key", str(ca_key), "-sha256", "-days", str(days),
             "-subj", "/O=LASP-Stream/CN=LASP-Stream private CA", "-out", str(ca_pem),
             "-addext", "basicConstraints=critical,CA:TRUE",
             "-addext", "keyUsage=critical,keyCertSign,cRLSign", cwd=out)
    parties = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            p = party(out, name)
            _openssl("genpkey", *_CURVE, "-out", str(p.key), cwd=out)
            _private(p.key)
            csr = Path(tmp) / f"{name}.csr"
            _openssl("req", "-new", "-key", str(p.key), "-subj", f"/O=LASP-Stream/CN={name}",
                     "-out", str(csr), cwd=out)
            ext = Path(tmp) / f"{name}.ext"
            ext.write_text(
                "basicConstraints=critical,CA:FALSE\n"
                "keyUsage=critical,digitalSignature,keyEncipherment\n"
                "extendedKeyUsage=serverAuth,clientAuth\n"
                f"subjectAltName={_san(name, hosts if name in routers else ())}\n")
            _openssl("x509", "-req", "-in", str(csr), "-CA", str(ca_pem), "-CAkey", str(ca_key),
                     "-CAcreateserial", "-days", str(days), "-sha256", "-extfile", str(ext),
                     "-out", str(p.cert), cwd=out)
            parties.append(p)
    (out / f"{CA}.srl").unlink(missing_ok=True)
    return parties
