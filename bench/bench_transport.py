"""Transport benchmark: what the message layer adds to Zenoh, and the replayer's timer jitter.

    .venv/bin/python bench/bench_transport.py            # ~2 minutes
    .venv/bin/python bench/bench_transport.py --quick    # ~30 s, fewer samples
    .venv/bin/python bench/bench_transport.py --record bench/results  # + the README's record

1. Latency of a 6-camera frame (6 x 15 kB JPEG bytes + calibration, 92 kB),
   publisher process to receiver process, over the paths of :data:`PATHS`,
   interleaved in blocks in one run so all see the same machine state, on the
   same sessions with the same QoS (DROP, express, ring channel of one). Each
   is timed from just before the publisher starts on the frame to just after
   the receiver holds its result:

   * ``bare``: ``put`` of ready bytes / a thread in ``recv`` + ``to_bytes``;
   * ``floor``: bare plus ``msgpack.unpackb`` of the same bytes on that thread
     (no validation, no numpy, no hand-off): what any msgpack layer pays to
     receive; ``floor2`` adds a plain ``Packer.pack`` of the same map on the
     sender (arrays already extension objects): the least any layer pays;
   * ``lib``: the library: build the ``Frame`` (validated), ``encode``, ``put`` /
     pump thread decodes and validates, hands over to ``Inbox.recv`` in the
     main thread;
   * ``cb``: the same with ``bus.on`` (the callback runs on the pump thread: no
     hand-off);
   * ``pre``: the replayer's way: encoded before it is due with ``wall`` = its
     due time, only ``put`` at that time, so it also holds the timer's lateness.

   Run with shared memory on and off (both ends). Goal: the library within
   1.5 x bare at p50 and p99. ``--stages`` adds a path that runs the library's
   steps one by one with a time stamp after each (publisher: construct +
   validate, encode, put; receiver: pump wake-up, ``to_bytes``, msgpack + array
   extensions, validation, hand-off, consumer wake-up) and prints p50/p99 of
   each.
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
import struct
import subprocess
import sys
import threading
import time

import msgpack
import numpy as np
import zenoh

from lasp.launch.ports import free_port
from lasp.results.records import bound, write_bench_record
from lasp.shared import messages as m
from lasp.shared.bus import Bus, BusClosed, BusConfig
from lasp.shared.clock import now_us, sleep_until
from lasp.shared.messages import wire
from lasp.shared.topics import Topics

RUN = "bench"
CB_RUN = "bench-cb"  # the callback path's frames: own key, so no other subscription decodes them
STAGE_RUN = "bench-st"  # the per-stage path's delivery inbox (nothing is published there)
BARE_KEY = "bench/bare"
STAGE_KEY = "bench/stages"
HEADER = struct.Struct("<qqq")  # path, seq, send wall µs (bare and floor paths)
STAMPS = struct.Struct("<qq")  # build start, put start (wall ns), stage path attachment
T0 = 1_533_151_603_547_590
# Receive-side paths, in their interleaving order. Each is timed from just before the
# publisher starts on the frame to just after the receiver holds its result.
PATHS = {
    "bare": "bare zenoh: put bytes / recv + to_bytes",
    "floor": "floor: bare + msgpack.unpackb",
    "floor2": "floor: msgpack pack + put / bare + unpackb",
    "lib": "lasp bus: Frame+encode+put / Inbox.recv",
    "cb": "lasp bus: Frame+encode+put / bus.on",
    "pre": "lasp bus: pre-encoded, from due time / Inbox",
}
BARE_PATHS = ("bare", "floor", "floor2")  # one raw subscriber, HEADER says which
STAGES = (  # (label, from stamp, to stamp) over the stage path's stamps
    ("pub: construct + validate", "tb", "tc"),
    ("pub: encode", "tc", "te"),
    ("pub: put (returns)", "te", "tput"),
    ("put -> pump thread wakes", "te", "t1"),
    ("rx: payload.to_bytes", "t1b", "t2"),  # t1..t1b: reading the stamps (attachment)
    ("rx: msgpack + array ext", "t2", "t3"),
    ("rx: validate (from_wire)", "t3", "t4"),
    ("rx: hand-off (put)", "t4", "t5"),
    ("rx: consumer wakes (recv)", "t5", "t6"),
    ("total: put -> consumer", "te", "t6"),
    ("total: build -> consumer", "tb", "t6"),
)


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
    lat: dict[str, list[int]] = {p: [] for p in PATHS}
    in_shm: list[bool] = []
    stages: list[tuple[int, ...]] = []
    with Bus(config(port, shm, listen=True), RUN, "bench-rx") as bus:
        stop = threading.Event()
        bus.on(bus.topics.control, lambda c: stop.set())
        sub = bus.session.declare_subscriber(BARE_KEY, zenoh.handlers.RingChannel(1))
        names = list(PATHS)

        def bare_loop() -> None:  # bare and floor: one thread, no hand-off
            while True:
                try:
                    s = sub.handler.recv()
                except zenoh.ZError:
                    return
                data = s.payload.to_bytes()
                att = s.attachment
                if att is None:  # bare, floor: header + body
                    path, _seq, sent = HEADER.unpack_from(data)
                    body = memoryview(data)[HEADER.size:]
                else:  # floor2: the packed map alone, the header beside it
                    path, _seq, sent = HEADER.unpack(att.to_bytes())
                    body = data
                if path:  # the floors: what any msgpack message layer must at least do
                    msgpack.unpackb(body)
                t = now_us()
                lat[names[path]].append(t - sent)
                if path == 0:
                    try:
                        in_shm.append(s.payload.as_shm() is not None)
                    except Exception:
                        in_shm.append(False)

        # The stage path: the library's own steps (wire.unpack, Frame.from_wire, a real
        # Inbox's put and recv), each stamped; the pump is this loop instead of the bus's.
        stage_sub = bus.session.declare_subscriber(STAGE_KEY, zenoh.handlers.RingChannel(1))
        stage_slot = Topics(STAGE_RUN).frames  # latest wins, as the bus's frames inbox
        stage_box = bus.subscribe(stage_slot)
        ns = time.time_ns

        def stage_pump() -> None:
            while True:
                try:
                    s = stage_sub.handler.recv()
                except zenoh.ZError:
                    return
                t1 = ns()
                tb, te = STAMPS.unpack(s.attachment.to_bytes())
                t1b = ns()
                data = s.payload.to_bytes()
                t2 = ns()
                d = wire.unpack(data)
                t3 = ns()
                msg = m.Frame.from_wire(d)
                t4 = ns()
                stage_box.put((msg, tb, te, t1, t1b, t2, t3, t4), stage_slot)
                stages_t5[msg.index] = ns()

        stages_t5: dict[int, int] = {}  # frame index -> after put (pump side)

        def stage_consumer() -> None:
            while True:
                try:
                    item = stage_box.recv()
                except BusClosed:
                    return
                t6 = ns()
                _msg, tb, te, t1, t1b, t2, t3, t4 = item
                stages.append((_msg.index, tb, te, t1, t1b - t1, t2, t3, t4, t6))

        for fn in (bare_loop, stage_pump, stage_consumer):
            threading.Thread(target=fn, daemon=True).start()
        bus.on(Topics(CB_RUN).frames, lambda f: lat["cb"].append(now_us() - f.wall))
        frames = bus.subscribe(bus.topics.frames)
        bus.subscribe(bus.topics.ticks)  # the jitter loop's ticks need a subscriber
        print("ready", flush=True)
        while not stop.is_set():
            f = frames.recv(timeout=0.2)
            if f is not None and f.scene == "latency":  # not the jitter loop's frames
                lat["lib"].append(now_us() - f.wall)
            elif f is not None and f.scene == "latency-pre":
                lat["pre"].append(now_us() - f.wall)
        # t5 (after put) is stamped on the pump thread, maybe after the consumer took
        # the item; the inbox is latest-wins, so pair by frame index, not by order.
        stages = [(*row[:8], stages_t5[row[0]], row[8]) for row in stages if row[0] in stages_t5]
        json.dump({"lat": lat, "in_shm": in_shm, "stages": stages}, sys.stdout)
        sys.stdout.flush()


# -- publisher (parent) -------------------------------------------------------------------------


def latency_run(shm: bool, n: int, hz: float, block: int, jpeg_kb: int,
                jitter_s: float, timer: str, with_stages: bool) -> dict:
    port = free_port()
    proc = subprocess.Popen([sys.executable, __file__, "--receiver", str(port), str(int(shm))],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        with Bus(config(port, shm, listen=False), RUN, "bench-tx") as bus:
            parts = frame_parts(jpeg_kb)
            frames = bus.publisher(bus.topics.frames)
            cb_frames = bus.publisher(Topics(CB_RUN).frames)
            ticks = bus.publisher(bus.topics.ticks)
            qos = dict(congestion_control=zenoh.CongestionControl.DROP, express=True,
                       priority=zenoh.Priority.DATA)
            bare_pub = bus.session.declare_publisher(BARE_KEY, **qos)
            stage_pub = bus.session.declare_publisher(STAGE_KEY, **qos)
            assert frames.wait_matched(10) and ticks.wait_matched(10)
            assert cb_frames.wait_matched(10)
            deadline = time.monotonic() + 10
            while not (bare_pub.matching_status.matching and stage_pub.matching_status.matching):
                assert time.monotonic() < deadline, "bench receiver did not match"
                time.sleep(0.01)
            time.sleep(0.5)
            # the same bytes for the bare paths: one encoded frame behind a 24-byte header
            body = m.encode(m.Frame(scene="latency", index=0, wall=now_us(), **parts))
            # floor2 packs the same map (arrays already extension objects) with a plain Packer
            floor_map, packer = msgpack.unpackb(body), msgpack.Packer()
            assert packer.pack(floor_map) == body
            period_us = round(1e6 / hz)
            paths = list(PATHS) + (["stages"] if with_stages else [])
            seq = dict.fromkeys(paths, 0)
            size = 0
            build: list[int] = []  # construct + validate + encode, publisher side (lib path)
            pub_stages: list[tuple[int, int, int, int]] = []  # tb, tc, te, tput (stage path)
            next_w = now_us()
            k = 0
            ns = time.time_ns
            while min(seq.values()) < n:
                mode = paths[k % len(paths)]
                k += 1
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
                    if mode == "floor2":
                        w = now_us()
                        floor_map["index"], floor_map["wall"] = i, w
                        bare_pub.put(packer.pack(floor_map), attachment=HEADER.pack(2, i, w))
                    elif mode in BARE_PATHS:
                        bare_pub.put(HEADER.pack(BARE_PATHS.index(mode), i, now_us()) + body)
                    elif mode == "pre":
                        frames.put_bytes(ahead)
                    elif mode == "stages":
                        tb = ns()
                        msg = m.Frame(scene="latency", index=i, wall=tb // 1000, **parts)
                        tc = ns()
                        payload = m.encode(msg)
                        te = ns()
                        stage_pub.put(payload, attachment=STAMPS.pack(tb, te))
                        pub_stages.append((i, tb, tc, te, ns()))
                    else:  # lib, cb
                        w = now_us()
                        msg = m.Frame(scene="latency", index=i, wall=w, **parts)
                        payload = m.encode(msg)
                        if mode == "lib":
                            build.append(now_us() - w)
                            frames.put_bytes(payload)
                            size = len(payload)
                        else:
                            cb_frames.put_bytes(payload)
                    seq[mode] += 1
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
    lat = rec["lat"]
    return {
        "shared_memory": shm, "hz": hz, "payload_bytes": size, "sent_each": n, "timer": timer,
        "lib_build_us": pct(build),
        "paths_us": {p: pct(lat[p]) for p in PATHS},
        "lost": {p: n - len(lat[p]) for p in PATHS},
        "bare_payloads_in_shm": float(np.mean(rec["in_shm"])) if rec["in_shm"] else 0.0,
        "stages_us": stage_table(pub_stages, rec["stages"]) if with_stages else {},
        "jitter_us": jitter,
    }


def stage_table(pub: list[tuple[int, ...]], rx: list[list[int]]) -> dict:
    """p50/p99 (µs) of each stage of the stage path, frames seen by both ends only."""
    sent = {row[0]: row for row in pub}
    cols: dict[str, list[float]] = {label: [] for label, *_ in STAGES}
    for idx, tb, te, t1, attach, t2, t3, t4, t5, t6 in rx:
        if idx not in sent:
            continue
        _, _, tc, _, tput = sent[idx]
        st = dict(tb=tb, tc=tc, te=te, tput=tput, t1=t1, t1b=t1 + attach, t2=t2, t3=t3, t4=t4,
                  t5=t5, t6=t6)
        for label, a, b in STAGES:
            cols[label].append((st[b] - st[a]) / 1000)
    return {label: pct(v) for label, v in cols.items()}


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
    ap.add_argument("--stages", action="store_true",
                    help="add the stage path: per-stage p50/p99 of publisher and receiver steps")
    ap.add_argument("--only", choices=("shm-cold", "cold"),
                    help="only the paced run with shared memory on, or only the paced runs")
    ap.add_argument("--json", help="also write the results here")
    ap.add_argument("--record", metavar="DIR", help="also write DIR/bench_transport.json "
                    "(bench/results: bench/README.md's table)")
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
    runs = {"shm-cold": runs[:1], "cold": runs[:2]}.get(args.only, runs)
    for shm, hz, jitter_s in runs:
        r = latency_run(shm, args.n, hz, args.block, args.jpeg_kb, jitter_s, args.timer,
                        args.stages)
        results.append(r)
        report(r, args.timer)
    print(f"\nhost: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}, "
          f"python {sys.version.split()[0]}, msgpack {msgpack.version}, "
          f"eclipse-zenoh {getattr(zenoh, '__version__', '1.x')}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=1)
    if args.record:
        record(results, args.record)


def record(results: list[dict], out_dir: str) -> None:
    """bench/results/bench_transport.json: each run's library paths over bare Zenoh beside
    the 1.5x goal (the callback and pre-encoded paths in the shared-memory runs), and the
    12 Hz loop's lateness beside its 1 ms goal."""
    measured: dict = {}
    target = {}
    ratio_goal = bound("<=", 1.5, "the library over a bare Zenoh put, at p50 and p99")
    for r in results:
        run = f"shm {'on' if r['shared_memory'] else 'off'}, {r['hz']:g} Hz"
        paths, bare = r["paths_us"], r["paths_us"]["bare"]
        if not bare.get("n"):
            continue
        measured[f"{run}: bare p50 (us)"] = bare["p50"]
        for path in ("lib", "cb", "pre") if r["shared_memory"] else ("lib",):
            if not paths[path].get("n"):
                continue
            for q in ("p50", "p99"):
                key = f"{run}: {path} / bare {q}"
                measured[key] = paths[path][q] / bare[q]
                target[key] = ratio_goal
        for strategy, j in r["jitter_us"].items():
            key = f"{run}: 12 Hz loop [{strategy}] wake lateness p99 (us)"
            measured[key] = j["wake"].get("p99")
            if strategy == "pre-encode":  # the replayer's recipe; the others are its reasons
                target[key] = bound("<", 1000.0, "the replayer's timer, p99 lateness")
    write_bench_record("bench_transport", measured, target, out_dir)


def report(r: dict, timer: str) -> None:
    paths, lost, bare = r["paths_us"], r["lost"], r["paths_us"]["bare"]
    print(f"\nshared memory {'ON ' if r['shared_memory'] else 'OFF'}, {r['hz']:g} Hz ({timer} "
          f"timer): frame message {r['payload_bytes']} B, {r['sent_each']} per path, interleaved "
          f"in blocks; bare payloads in SHM: {r['bare_payloads_in_shm']:.0%}")
    print(f"  {'path (us)':46s} {'p50':>6s} {'p99':>6s} {'mean':>6s} {'lost':>5s}   "
          f"ratio to bare p50 / p99")
    for p, label in PATHS.items():
        x = paths[p]
        if not x["n"]:
            print(f"  {label:46s}   (nothing arrived)")
            continue
        print(f"  {label:46s} {x['p50']:6.0f} {x['p99']:6.0f} {x['mean']:6.0f} {lost[p]:5d}   "
              f"{x['p50'] / bare['p50']:5.2f}x / {x['p99'] / bare['p99']:5.2f}x")
    print(f"  (lib path: build + validate + encode p50 {r['lib_build_us']['p50']:.0f} us; "
          f"goal: lasp bus <= 1.5x bare at p50 and p99)")
    if r["stages_us"]:
        print(f"  stage path (library steps, each stamped)      {'p50':>6s} {'p99':>6s}")
        for label, x in r["stages_us"].items():
            if x["n"]:
                print(f"    {label:44s} {x['p50']:6.0f} {x['p99']:6.0f}")
    for strategy, j in r["jitter_us"].items():
        print(f"  12 Hz loop [{strategy:10s}] wake lateness p50 {j['wake']['p50']:6.0f} us "
              f"p99 {j['wake']['p99']:6.0f} us max {j['wake']['max']:6.0f} us | publish done "
              f"p99 {j['publish_done']['p99']:6.0f} us   (n={j['wake']['n']}, goal p99 < 1 ms)")


if __name__ == "__main__":
    main()
