"""What mutual TLS costs a link: frame and detection transport, TLS against TCP, on loopback.

    .venv/bin/python bench/bench_tls.py            # ~1 minute: 300 frames + 300 detections each
    .venv/bin/python bench/bench_tls.py --n 100    # ~20 s
    .venv/bin/python bench/bench_tls.py --json out.json

The path of a link between hosts, on one host: a publisher (the replayer's or the
detector's side) and a receiver (the detector's or the scorer's) are Zenoh clients of one
router, in three processes; both links are ``tcp/`` in one topology and ``tls/`` with
mutual TLS (certificates of `lasp certs make`, in a temporary folder) in the other. Both
topologies run at once and take turns in blocks of 20 messages, so both see the same
machine. Shared memory is off (links between hosts have none). Messages and their QoS are
the bus's: a 6-camera frame (6 x 15 kB JPEG bytes, 92 kB, DROP, DATA) and detections of
200 boxes (BLOCK, DATA_HIGH), both express. Transport = receive time (after decode) minus
the sender's wall just before encode and put; one host, so one clock.

Loopback has no wire: what is measured is TLS's own cost (record framing, encryption,
an extra copy), not a network's. The figure in docs/deploy.md says which machine and load.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import zenoh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # the tests' message samples and free ports

from helpers.messages import make_boxes, make_frame  # noqa: E402

from lasp.launch.ports import free_port  # noqa: E402
from lasp.shared.bus import BusConfig  # noqa: E402
from lasp.shared.bus.tls import make_certs, party  # noqa: E402
from lasp.shared.clock import now_us  # noqa: E402
from lasp.shared.messages import Detections, Frame, decode, encode  # noqa: E402

KINDS = ("frames", "detections")
LINKS = ("tcp", "tls")
BLOCK = 20
WARMUP = "warmup"  # the scene of the messages sent before measuring (routes, TLS sessions)


def bus(link: str, port: int, certs: Path, name: str, mode: str) -> BusConfig:
    """The config of one party of topology `link` on `port` (router: listens)."""
    tls = {}
    if link == "tls":
        p = party(certs, name)
        tls = {"tls_ca": str(p.ca), "tls_cert": str(p.cert), "tls_key": str(p.key)}
    ep = (f"{link}/127.0.0.1:{port}",)
    if mode == "router":
        return BusConfig(mode="router", listen=ep, connect=(), multicast_scouting=False,
                         shared_memory=False, **tls)
    return BusConfig(mode="client", listen=(), connect=ep, multicast_scouting=False,
                     shared_memory=False, **tls)


def run_router(ports: dict[str, int], certs: Path) -> None:
    sessions = [zenoh.open(bus(link, ports[link], certs, "router", "router").to_zenoh())
                for link in LINKS]
    print("ready", flush=True)
    sys.stdin.read()  # until the parent closes our stdin
    for s in sessions:
        s.close()


def run_receiver(ports: dict[str, int], certs: Path) -> None:
    got: dict[str, list[float]] = {f"{link}/{k}": [] for link in LINKS for k in KINDS}
    sessions, subs = [], []
    for link in LINKS:
        s = zenoh.open(bus(link, ports[link], certs, "scorer", "client").to_zenoh())
        sessions.append(s)
        for kind in KINDS:
            def on(sample: zenoh.Sample, key: str = f"{link}/{kind}") -> None:
                msg = decode(sample.payload.to_bytes())
                if msg.scene == WARMUP:
                    return
                sent = msg.wall if isinstance(msg, Frame) else msg.w_end
                got[key].append((now_us() - sent) / 1000.0)
            subs.append(s.declare_subscriber(f"bench/{link}/{kind}", on))
    print("ready", flush=True)
    sys.stdin.read()
    for s in sessions:
        s.close()
    print(json.dumps(got), flush=True)


def _child(role: str, ports: dict[str, int], certs: Path) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, __file__, "--child", role, json.dumps(ports),
                             str(certs)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            text=True)
    line = proc.stdout.readline()
    if line.strip() != "ready":
        raise SystemExit(f"{role} did not start")
    return proc


def _detections(seq: int, scene: str = "scene-1") -> Detections:
    w = now_us()
    return Detections(worker="w0", seq=seq, detector="bench", scene=scene, index=seq,
                      t0=1, w_frame=w, w_recv=w, w_start=w, w_end=w, boxes=make_boxes(200))


def measure(n: int, hz: float) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        certs = Path(tmp)
        make_certs(certs, routers=("router",), roles=("replayer", "scorer"))
        ports = {link: free_port() for link in LINKS}
        router = _child("router", ports, certs)
        receiver = _child("receiver", ports, certs)
        pubs = {}
        sessions = []
        for link in LINKS:
            s = zenoh.open(bus(link, ports[link], certs, "replayer", "client").to_zenoh())
            sessions.append(s)
            pubs[link, "frames"] = s.declare_publisher(
                f"bench/{link}/frames", congestion_control=zenoh.CongestionControl.DROP,
                priority=zenoh.Priority.DATA, express=True)
            pubs[link, "detections"] = s.declare_publisher(
                f"bench/{link}/detections", congestion_control=zenoh.CongestionControl.BLOCK,
                priority=zenoh.Priority.DATA_HIGH, express=True)
        frame_kw = {"cams": 6, "jpeg_size": 15_000, "run": "bench"}
        period = 1.0 / hz
        for _ in range(int(2 * hz)):  # 2 s of messages nobody measures: routes settle
            for link in LINKS:
                pubs[link, "frames"].put(encode(make_frame(**frame_kw, scene=WARMUP)))
                pubs[link, "detections"].put(encode(_detections(0, WARMUP)))
            time.sleep(period)
        sent = 0
        for block in range(4 * n // BLOCK):  # n of each kind on each link
            link = LINKS[block % 2]
            for i in range(BLOCK):
                kind = KINDS[i % 2]
                msg = make_frame(**frame_kw, wall=now_us()) if kind == "frames" \
                    else _detections(sent)
                pubs[link, kind].put(encode(msg))
                sent += 1
                time.sleep(period)
        time.sleep(1.0)
        for s in sessions:
            s.close()
        out, _ = receiver.communicate("", timeout=30)
        router.communicate("", timeout=30)
    got = json.loads(out.strip().splitlines()[-1])
    return {key: {"n": len(v), "p50_ms": float(np.percentile(v, 50)),
                  "p95_ms": float(np.percentile(v, 95))} for key, v in got.items() if v}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--n", type=int, default=300, help="messages of each kind per link")
    ap.add_argument("--hz", type=float, default=20.0, help="messages a second")
    ap.add_argument("--json", help="also write the figures here")
    ap.add_argument("--child", nargs=3, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        role, ports, certs = args.child
        (run_router if role == "router" else run_receiver)(json.loads(ports), Path(certs))
        return
    res = measure(args.n, args.hz)
    print("| message | link | n | p50 (ms) | p95 (ms) |\n|---|---|---|---|---|")
    for kind in KINDS:
        for link in LINKS:
            r = res.get(f"{link}/{kind}")
            if r:
                print(f"| {kind} | {link} | {r['n']} | {r['p50_ms']:.2f} | {r['p95_ms']:.2f} |")
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1) + "\n")


if __name__ == "__main__":
    main()
