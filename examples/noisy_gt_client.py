"""A "detector" that answers with noisy ground truth, through the ten-line client (lasp.client).

NOT a detector: it reads the ground truth of each frame it takes from the dataroot
and adds the benchmark's detector-like noise (shared/detectors/noisy_gt.py: errors
that grow with distance, misses, false alarms), and says so in the report. It shows
the whole round trip of bringing your own detector with nothing to train:

    lasp bench --external-detector noisy-gt --run byod                # one terminal
    python examples/noisy_gt_client.py --run byod --data data/synth  # another

`--latency-ms` makes it pretend to compute that long per frame, to watch frames
being dropped and answers going stale.
"""

from __future__ import annotations

import argparse
import sys
import time

from lasp.client import DetectorClient
from lasp.shared.data.errors import DatasetError
from lasp.shared.data.reader import Dataset
from lasp.shared.detectors.noisy_gt import SOURCE, NoisyGroundTruth


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--connect", default="tcp/127.0.0.1:7447", help="the router's endpoint")
    p.add_argument("--run", default="bench", help="the benchmark's run id")
    p.add_argument("--data", default="data/synth", help="the dataroot the replayer plays")
    p.add_argument("--name", default="noisy-gt", help="worker name (what the bench waits for)")
    p.add_argument("--seed", type=int, default=0, help="seed of the noise")
    p.add_argument("--latency-ms", type=float, default=0.0, help="pretend compute per frame")
    args = p.parse_args(argv)
    try:
        ds = Dataset(args.data)
    except DatasetError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    noisy = NoisyGroundTruth(ds, seed=args.seed)

    with DetectorClient(run=args.run, connect=args.connect, name=args.name,
                        description=f"{SOURCE}, via lasp.client") as client:
        for frame in client.frames():
            try:
                sweep = ds.frame_at(frame.scene, frame.t)  # the same sweep in the dataroot
            except DatasetError as exc:
                print(f"error: is --data the replayer's dataroot? {exc}", file=sys.stderr)
                return 2
            gt = noisy.detect(sweep)
            time.sleep(args.latency_ms / 1e3)
            client.send(frame, {  # the plain-dict form: no project types needed
                "center": gt.center, "size": gt.size, "yaw": gt.yaw, "velocity": gt.velocity,
                "name": gt.class_names(), "score": gt.score,
            })
        print(f"{client.name}: {client.sent} frames answered, {client.dropped} dropped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
