"""Transport benchmark: what the message layer adds to Zenoh, and the replayer's timer jitter.

    .venv/bin/python bench/bench_transport.py            # ~2 minutes
    .venv/bin/python bench/bench_transport.py --quick    # ~30 s, fewer samples

1. Latency of a 6-camera frame (6 x 15 kB JPEG bytes + calibration) from just
   before the publisher builds the message (construct + validate + encode +
   ``put``) to just after the receiver in another process has it decoded and
   validated (pump thread -> inbox -> ``recv``), against a bare Zenoh
   ``put``/``recv`` + ``to_bytes`` of the same bytes on the same sessions, with
   the same QoS (DROP, express, ring channel of one), interleaved in blocks so
   both see the same machine state. Run once with shared memory on and once
   off (both ends). Goal: library p50 <= 1.5 x bare p50.
   A third path is the replayer's: the frame is encoded before it is due with
   ``wall`` = its due time, and only ``put`` at that time (what the replayer
   does), so it measures due time to decoded receipt.
2. Jitter of a 12 Hz replayer-like loop (publish a frame and a tick per period)
   with plain ``time.sleep``, with ``sleep_until`` (sleep to 1 ms before, then
   spin), and with ``sleep_until`` plus messages encoded ahead of their due
   time (see :func:`jitter_loop`). Goal: p99 lateness < 1 ms.

On this 2-vCPU VM Python code runs 3-10x slower right after a sleep than in a
tight loop (cold caches), and every message here follows a sleep, so the paced
run (``--hz``, default 50) shows the cold costs a 12 Hz replayer really pays;
the ``--warm-hz`` run (default 500) shows the same path with warm caches.

Both processes run on this host, so their wall clocks are one clock.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import struct
import subprocess
import sys
import threading
import time

import numpy as np
import zenoh

from lasp.shared import messages as m
from lasp.shared.clock import now_us, sleep_until
from lasp.shared.transport import Bus, BusConfig

RUN = "bench"
BARE_KEY = "bench/bare"
HEADER = struct.Struct("<qq")  # seq, send wall µs (bare mode only)
T0 = 1_533_151_603_547_590


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def config(port: int, shm: bool, listen: bool) -> BusConfig:
    ep = (f"tcp/127.0.0.1:{port}",)
    return BusConfig(listen=ep if listen else (), connect=() if listen else ep,
                     multicast_scouting=False, shared_memory=shm)


def frame_parts(jpeg_kb: int, cams: int = 6) -> dict:
    rng = np.random.default_rng(0)
    pose = np.eye(4)
    pose[:3, 3] = (600.0, 1600.0, 0.0)
    k = np.array([[1266.0, 0, 816], [0, 1266.0, 491], [0, 0, 1]])
    return dict(
        run=RUN, t=T0,
        channels=tuple(f"CAM_{i}" for i in range(cams)),
        jpegs=tuple(b"\xff\xd8" + rng.bytes(jpeg_kb * 1000 - 4) + b"\xff\xd9" for _ in range(cams)),
        cam_t=np.arange(cams, dtype=np.int64) * 8000 + T0,
        intrinsic=np.repeat(k[None], cams, 0), sensor_to_ego=np.repeat(np.eye(4)[None], cams, 0),
        ego_to_global=np.repeat(pose[None], cams, 0),
    )


def pct(xs: list[float] | np.ndarray) -> dict:
    a = np.asarray(xs, dtype=float)
    if not len(a):
        return {"n": 0}
    return {"n": len(a), "p50": float(np.percentile(a, 50)),
            "p99": float(np.percentile(a, 99)), "mean": float(a.mean()), "max": float(a.max())}


# -- receiver (child process) -----------------------------------------------------------------


def receiver(port: int, shm: bool) -> None:
    bare: list[tuple[int, int, bool]] = []  # seq, latency µs, payload came in shared memory
    lib: list[tuple[int, int]] = []
    pre: list[tuple[int, int]] = []
    with Bus(config(port, shm, listen=True), RUN, "bench-rx") as bus:
        stop = threading.Event()
        bus.on(bus.topics.control, lambda c: stop.set())
        sub = bus.session.declare_subscriber(BARE_KEY, zenoh.handlers.RingChannel(1))

        def bare_loop() -> None:
            while True:
                try:
                    s = sub.handler.recv()
                except zenoh.ZError:
                    return
                data = s.payload.to_bytes()
                t = now_us()
                try:
                    in_shm = s.payload.as_shm() is not None
                except Exception:
                    in_shm = False
                seq, sent = HEADER.unpack_from(data)
                bare.append((seq, t - sent, in_shm))

        threading.Thread(target=bare_loop, daemon=True).start()
        frames = bus.subscribe(bus.topics.frames)
        bus.subscribe(bus.topics.ticks)  # the jitter loop's ticks need a subscriber
        print("ready", flush=True)
        while not stop.is_set():
            f = frames.recv(timeout=0.2)
            if f is not None and f.scene == "latency":  # not the jitter loop's frames
                lib.append((f.index, now_us() - f.wall))
            elif f is not None and f.scene == "latency-pre":
                pre.append((f.index, now_us() - f.wall))
        json.dump({"bare": bare, "lib": lib, "pre": pre}, sys.stdout)
        sys.stdout.flush()


# -- publisher (parent) -------------------------------------------------------------------------


def latency_run(shm: bool, n: int, hz: float, block: int, jpeg_kb: int,
                jitter_s: float, timer: str) -> dict:
    port = free_port()
    proc = subprocess.Popen([sys.executable, __file__, "--receiver", str(port), str(int(shm))],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        with Bus(config(port, shm, listen=False), RUN, "bench-tx") as bus:
            parts = frame_parts(jpeg_kb)
            frames = bus.publisher(bus.topics.frames)
            ticks = bus.publisher(bus.topics.ticks)
            bare_pub = bus.session.declare_publisher(
                BARE_KEY, congestion_control=zenoh.CongestionControl.DROP, express=True,
                priority=zenoh.Priority.DATA)
            assert frames.wait_matched(10) and ticks.wait_matched(10)
            time.sleep(0.5)
            # the same bytes for the bare path: one encoded frame behind a 16-byte header
            body = m.encode(m.Frame(scene="latency", index=0, wall=now_us(), **parts))
            period_us = round(1e6 / hz)
            seq = {"bare": 0, "lib": 0, "pre": 0}
            size = 0
            build: list[int] = []  # construct + validate + encode, publisher side
            next_w = now_us()
            mode = "bare"
            while min(seq.values()) < n:
                for _ in range(block):
                    next_w += period_us
                    if mode == "pre":  # the replayer's way: encode ahead, wall = due time
                        ahead = m.encode(m.Frame(scene="latency-pre", index=seq["pre"],
                                                 wall=next_w, **parts))
                    if timer == "spin":
                        sleep_until(next_w)
                    else:
                        time.sleep(max(0.0, (next_w - now_us()) / 1e6))
                    i = seq[mode]
                    if mode == "bare":
                        bare_pub.put(HEADER.pack(i, now_us()) + body)
                    elif mode == "pre":
                        frames.put_bytes(ahead)
                    else:
                        w = now_us()
                        msg = m.Frame(scene="latency", index=i, wall=w, **parts)
                        payload = m.encode(msg)
                        build.append(now_us() - w)
                        frames.put_bytes(payload)
                        size = len(payload)
                    seq[mode] += 1
                mode = {"bare": "lib", "lib": "pre", "pre": "bare"}[mode]
            time.sleep(0.5)
            jitter = {strategy: jitter_loop(frames, ticks, parts, strategy, jitter_s)
                      for strategy in ("sleep", "sleep+spin", "pre-encode")} if jitter_s > 0 else {}
            bus.publish(bus.topics.control,
                        m.Control(op="shutdown", sender="bench-tx", wall=now_us()))
            out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    rec = json.loads(out)
    bare_lat = [lat for _, lat, _ in rec["bare"]]
    lib_lat = [lat for _, lat in rec["lib"]]
    pre_lat = [lat for _, lat in rec["pre"]]
    shm_share = float(np.mean([s for *_, s in rec["bare"]])) if rec["bare"] else 0.0
    return {
        "shared_memory": shm, "hz": hz, "payload_bytes": size, "sent_each": n,
        "lib_build_us": pct(build),
        "bare_us": pct(bare_lat), "lib_us": pct(lib_lat), "pre_us": pct(pre_lat),
        "bare_lost": n - len(bare_lat), "lib_lost": n - len(lib_lat),
        "bare_payloads_in_shm": shm_share, "jitter_us": jitter, "timer": timer,
    }


def jitter_loop(frames, ticks, parts: dict, strategy: str, seconds: float) -> dict:
    """A replayer-like loop at 12 Hz: lateness of each wake-up and of each publish done.

    ``sleep``: plain time.sleep, then build, encode and put. ``sleep+spin``:
    sleep_until (sleep to 1 ms before, then spin), then build, encode and put.
    ``pre-encode``: build and encode while waiting (``wall`` = the due time,
    known in advance), sleep_until, then only ``put`` (the replayer's recipe).
    """
    period_us = 83_333
    start = now_us() + 100_000
    wake, done = [], []
    for k in range(int(seconds * 12)):
        target = start + k * period_us
        if strategy == "pre-encode":
            frame = m.encode(m.Frame(scene="jitter", index=k, wall=target, **parts))
            tick = m.encode(m.Tick(scene="jitter", index=k, t=T0 + k * period_us, wall=target))
            sleep_until(target, spin_us=1000)
            woke = now_us()
            frames.put_bytes(frame)
            ticks.put_bytes(tick)
        else:
            if strategy == "sleep":
                time.sleep(max(0.0, (target - now_us()) / 1e6))
            else:
                sleep_until(target, spin_us=1000)
            woke = now_us()
            frames.put(m.Frame(scene="jitter", index=k, wall=woke, **parts))
            ticks.put(m.Tick(scene="jitter", index=k, t=T0 + k * period_us, wall=now_us()))
        wake.append(woke - target)
        done.append(now_us() - target)
    return {"wake": pct(wake), "publish_done": pct(done)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--n", type=int, default=600, help="frames per path per run")
    ap.add_argument("--hz", type=float, default=50.0,
                    help="paced publish rate (caches go cold between messages, as at 12 Hz)")
    ap.add_argument("--warm-hz", type=float, default=500.0,
                    help="fast publish rate (caches stay warm)")
    ap.add_argument("--block", type=int, default=50, help="frames per interleaved block")
    ap.add_argument("--jpeg-kb", type=int, default=15)
    ap.add_argument("--timer", choices=("spin", "sleep"), default="spin",
                    help="publisher timer: the replayer's sleep_until (default) or time.sleep")
    ap.add_argument("--jitter-seconds", type=float, default=20.0)
    ap.add_argument("--quick", action="store_true", help="n=200, 8 s of jitter")
    ap.add_argument("--json", help="also write the results here")
    ap.add_argument("--receiver", nargs=2, metavar=("PORT", "SHM"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.receiver:
        receiver(int(args.receiver[0]), bool(int(args.receiver[1])))
        return
    if args.quick:
        args.n, args.jitter_seconds = 200, 8.0
    results = []
    runs = [(True, args.hz, args.jitter_seconds), (False, args.hz, 0.0),
            (True, args.warm_hz, 0.0), (False, args.warm_hz, 0.0)]
    for shm, hz, jitter_s in runs:
        r = latency_run(shm, args.n, hz, args.block, args.jpeg_kb, jitter_s, args.timer)
        results.append(r)
        b, lb = r["bare_us"], r["lib_us"]
        print(f"\nshared memory {'ON ' if shm else 'OFF'}, {hz:g} Hz ({args.timer} timer): frame "
              f"message {r['payload_bytes']} B, {args.n} per path, bare payloads in SHM: "
              f"{r['bare_payloads_in_shm']:.0%}")
        print(f"  bare zenoh  p50 {b['p50']:7.0f} us  p99 {b['p99']:7.0f} us  "
              f"mean {b['mean']:7.0f} us  lost {r['bare_lost']}")
        print(f"  lasp bus    p50 {lb['p50']:7.0f} us  p99 {lb['p99']:7.0f} us  "
              f"mean {lb['mean']:7.0f} us  lost {r['lib_lost']}   "
              f"(of which build+validate+encode p50 {r['lib_build_us']['p50']:.0f} us)")
        pr = r["pre_us"]
        print(f"  ratio       p50 {lb['p50'] / b['p50']:.2f}x   p99 {lb['p99'] / b['p99']:.2f}x"
              f"   (goal p50 <= 1.5x)")
        print(f"  replayer path (encoded ahead, wall = due time): p50 {pr['p50']:7.0f} us  "
              f"p99 {pr['p99']:7.0f} us  ratio p50 {pr['p50'] / b['p50']:.2f}x")
        for strategy, j in r["jitter_us"].items():
            print(f"  12 Hz loop [{strategy:10s}] wake lateness p50 {j['wake']['p50']:6.0f} us "
                  f"p99 {j['wake']['p99']:6.0f} us max {j['wake']['max']:6.0f} us | publish done "
                  f"p99 {j['publish_done']['p99']:6.0f} us   (n={j['wake']['n']}, goal p99 < 1 ms)")
    print(f"\nhost: {os.cpu_count()} CPUs, python {sys.version.split()[0]}, "
          f"eclipse-zenoh {getattr(zenoh, '__version__', '1.x')}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=1)


if __name__ == "__main__":
    main()
