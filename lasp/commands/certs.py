"""`lasp certs make DIR`: a private CA plus a certificate and key per router and service role.

The files are what mutual TLS on the links between hosts needs (shared/bus/tls.py,
docs/deploy.md "Mutual TLS"): give each party the CA's certificate, its own certificate
and its own key, as secrets; keep ca.key off the hosts.
"""

from __future__ import annotations

import argparse
import sys


def register(sub: argparse._SubParsersAction) -> None:
    # nothing of the bus is imported here: every `lasp` command builds this parser, and
    # lasp.shared.bus imports zenoh, which a GPU box running `lasp train` may not have
    p = sub.add_parser("certs", help="certificates for mutual TLS between hosts")
    psub = p.add_subparsers(dest="certs_command", metavar="ACTION", required=True)
    make = psub.add_parser("make", help="a private CA and a certificate + key per party")
    make.add_argument("dir", help="folder to write them to (a new one: a CA is never replaced)")
    make.add_argument("--router", action="append", default=None, metavar="NAME",
                      help="a router's name, repeatable (default: every router of the topology); "
                      "its certificate names it, as clients dial it")
    make.add_argument("--role", action="append", default=None, metavar="NAME",
                      help="a service role, repeatable (default: every service role)")
    make.add_argument("--host", action="append", default=[], metavar="NAME_OR_IP",
                      help="a DNS name or IP address the routers' certificates also carry: "
                      "what clients on other hosts dial (repeatable)")
    make.add_argument("--days", type=int, default=None, help="validity in days (default: "
                      "shared/bus/tls.py's DAYS)")
    make.add_argument("--force", action="store_true", help="replace a CA already in DIR")
    make.set_defaults(func=_make)


def _make(args: argparse.Namespace) -> int:
    from lasp.shared.bus.tls import DAYS, ROUTERS, SERVICE_ROLES, CertError, make_certs

    try:
        parties = make_certs(args.dir, tuple(args.router or ROUTERS),
                             tuple(args.role or SERVICE_ROLES), args.days or DAYS, args.force,
                             tuple(args.host))
    except CertError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"{args.dir}: ca.pem (give to every party), ca.key (keep it off the hosts)")
    for p in parties:
        print(f"  {p.name}: {p.cert.name} + {p.key.name}")
    return 0
