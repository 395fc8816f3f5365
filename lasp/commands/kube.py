"""`lasp kube render`: docker-compose.yml's topology as a kustomize tree for Kubernetes.

It writes the manifests generated from docker-compose.yml (lasp/engines/kube.py; the
same variables as compose, from the environment, --profile and --env) and, once, the
Zenoh credentials in DIR/secrets (git-ignored), which kustomize's secretGenerator turns
into the Secret at `kubectl apply -k DIR`. The committed deploy/kubernetes is rendered
with the compose file's defaults (`--defaults`); tests/test_kube.py fails when it is stale.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from . import error


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("kube", help="render docker-compose.yml's topology as Kubernetes manifests")
    psub = p.add_subparsers(dest="kube_command", metavar="ACTION", required=True)
    r = psub.add_parser("render", help="write the kustomize tree (kubectl apply -k DIR)")
    r.add_argument("--out", required=True, help="the tree's folder, e.g. deploy/kubernetes")
    r.add_argument("--compose", default=None,
                   help="the compose file (default: the repo's docker-compose.yml)")
    r.add_argument("--services", default=None,
                   help="comma-separated services to render (default: all of the file's)")
    r.add_argument("--without", default="",
                   help="comma-separated services to leave out, e.g. grafana")
    r.add_argument("--profile", default=None,
                   help="latency profile (LASP_PROFILE): a name in deploy/profiles, e.g. orin")
    r.add_argument("--env", action="append", default=[], metavar="KEY=VALUE",
                   help="any other compose variable (over the environment's)")
    r.add_argument("--defaults", action="store_true",
                   help="ignore the environment: the compose file's defaults (how the "
                   "committed deploy/kubernetes is rendered)")
    r.add_argument("--host-root", default=None,
                   help="where each node has the compose file's folder: bind mounts become "
                   "hostPath volumes under it (default /srv/lasp)")
    r.add_argument("--namespace", default=None, help="the namespace (default lasp)")
    r.add_argument("--no-secrets", action="store_true",
                   help="do not make DIR/secrets (the Zenoh credentials the Secret is made of)")
    r.set_defaults(func=_render)


def _render(args: argparse.Namespace) -> int:
    from lasp.engines import kube
    from lasp.engines.stack import make_secrets
    from lasp.launch.compose import DEFAULT_COMPOSE, ComposeError, load_compose

    compose = Path(args.compose).resolve() if args.compose else DEFAULT_COMPOSE
    env = {} if args.defaults else dict(os.environ)
    if args.profile is not None:
        env["LASP_PROFILE"] = args.profile
    for item in args.env:
        if "=" not in item:
            return error(f"--env wants KEY=VALUE, got {item!r}")
        key, value = item.split("=", 1)
        env[key] = value
    out = Path(args.out)
    try:
        names = (args.services.split(",") if args.services
                 else list(load_compose(compose, env)["services"]))
        without = {x for x in args.without.split(",") if x}
        names = [n for n in names if n and n not in without]
        files = kube.render_tree(compose, env, services=names,
                                 host_root=Path(args.host_root or kube.HOST_ROOT),
                                 namespace=args.namespace or kube.NAMESPACE)
        kube.write_tree(out, files)
        secrets = "secretGenerator" in files["kustomization.yaml"] and not args.no_secrets
        if secrets:
            make_secrets(out / kube.SECRETS_DIR)
    except (ComposeError, OSError) as exc:
        return error(str(exc))
    made = f"; Zenoh credentials in {out / kube.SECRETS_DIR} (kept, mode 600)" if secrets else ""
    print(f"wrote {len(files)} files to {out} ({len(names)} services){made}; "
          f"`kubectl apply -k {out}` deploys them")
    return 0
