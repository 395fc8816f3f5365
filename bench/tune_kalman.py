"""The Kalman tracker's settings against a recorded run: online mAP of each setting.

A run's durable log holds the detections and when they reached the scorer. This replays
them through a Kalman compensator built with each setting, scene by scene, in arrival
order: at every query it has taken the detections that had arrived by the query's
deadline, as the live compensator would, and answers that query. The answers are scored
like the run's (the devkit metrics over the same classes), so settings compare on one
latency realisation. Tune on a world the benchmark does not score (e.g. seed 102), never
on the world you report.

    .venv/bin/python bench/tune_kalman.py --log runs/<run>/run.log \\
        --set max_age_s=1.0,2.0 --set accel_scale=0.5,1,2 [--json out.json] [--held]

`--held` answers each query with the tracks at their own data time (not moved to the
query time): the part of the tracker's gain over zero-hold that is smoothing and memory,
not compensation.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

from lasp.shared.boxes import Boxes
from lasp.shared.compensation.base import Compensator
from lasp.shared.compensation.kalman import KalmanCompensator
from lasp.shared.compensation.kalman_params import DEFAULT_CLASS_PARAMS
from lasp.shared.data.reader import Dataset
from lasp.shared.metrics import DetectionConfig
from lasp.shared.scoring.deadlines import deadlines_of, queries_of
from lasp.shared.scoring.detection import detection_metrics
from lasp.shared.scoring.ground_truth import GroundTruthCache, scored_classes
from lasp.shared.scoring.records import parse_records
from lasp.shared.scoring.runlog import iter_log, meta_of

SCALES = {  # a setting that scales one ClassParams field for every class
    "gate_scale": "gate_m", "pos_scale": "pos_std_m", "yaw_scale": "yaw_std_rad",
    "vel_scale": "vel_std_mps", "accel_scale": "accel_std_mps2",
    "yaw_accel_scale": "yaw_accel_std_radps2",
}


def make(setting: dict[str, float]) -> KalmanCompensator:
    """A tracker from a setting: constructor options and `<field>_scale` factors."""
    scales = {SCALES[k]: v for k, v in setting.items() if k in SCALES}
    options = {k: v for k, v in setting.items() if k not in SCALES}
    params = {name: replace(p, **{f: getattr(p, f) * s for f, s in scales.items()})
              for name, p in DEFAULT_CLASS_PARAMS.items()} if scales else None
    for key in ("min_hits", "min_misses"):
        if key in options:
            options[key] = int(options[key])
    return KalmanCompensator(class_params=params, **options)


def replay(run, setting: dict[str, float], grace_us: float, held: bool = False,
           factory: Callable[[dict[str, float]], Compensator] = make
           ) -> tuple[list, list[Boxes]]:
    """Every query's (scene, t) and the answer of `factory(setting)` (a tracker by
    default; a new one per scene), detections taken by arrival; `held`: the answer at the
    compensator's own data time instead of the query's."""
    deadlines = deadlines_of(run)
    queries = queries_of(run)
    dets = sorted(run.detections, key=lambda rd: rd[0])
    keys, answers = [], []
    for scene in sorted({q.scene for q in queries}):
        comp = factory(setting)
        mine = [(recv + deadlines.offset_us, d) for recv, d in dets if d.scene == scene]
        k = 0
        for q in (q for q in queries if q.scene == scene):
            while k < len(mine) and mine[k][0] <= q.wall + grace_us:
                if mine[k][1].t0 <= q.t:
                    comp.update(mine[k][1].boxes, mine[k][1].t0)
                k += 1
            keys.append((q.scene, q.t))
            t_answer = comp.data_time_us if held and comp.data_time_us is not None else q.t
            answers.append(comp.predict(t_answer))
    return keys, answers


def load_run(log: str, data: str | None = None
             ) -> tuple[object, GroundTruthCache, float, DetectionConfig]:
    """A run's records, its world's ground truth (the run's dataroot unless `data`), its
    grace (µs) and the metric config over the classes its queries score."""
    meta = meta_of(iter_log(log))
    gt = GroundTruthCache(Dataset(data or meta["dataroot"]))
    run = parse_records(iter_log(log))
    keys = [(q.scene, q.t) for q in queries_of(run)]
    return (run, gt, float(meta.get("grace_ms", 50.0)) * 1e3,
            DetectionConfig(class_names=scored_classes(gt, keys)))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--log", required=True)
    p.add_argument("--data", default=None)
    p.add_argument("--set", action="append", default=[], metavar="NAME=V1,V2",
                   help=f"a setting axis: a KalmanCompensator option or one of {sorted(SCALES)}")
    p.add_argument("--json", default=None)
    p.add_argument("--held", action="store_true",
                   help="answer with the tracks at their data time (no motion to t_q)")
    args = p.parse_args(argv)
    axes = {}
    for item in args.set:
        name, _, values = item.partition("=")
        try:
            axes[name] = [float(v) for v in values.split(",")]
        except ValueError:
            print(f"error: --set {item!r}: NAME=V1,V2,... with numbers", file=sys.stderr)
            return 2
    run, gt, grace_us, config = load_run(args.log, args.data)
    rows = []
    names = list(axes)
    for combo in itertools.product(*(axes[n] for n in names)) if names else [()]:
        setting = dict(zip(names, combo, strict=True))
        try:
            keys, answers = replay(run, setting, grace_us, args.held)
        except (TypeError, ValueError) as exc:
            print(f"error: setting {setting}: {exc}", file=sys.stderr)
            return 2
        m = detection_metrics(gt, keys, answers, config)
        rows.append({"setting": setting, "mAP": m.get("mAP"), "NDS": m.get("NDS"),
                     "mATE": m.get("mATE")})
        print(f"{setting or 'defaults'}: mAP {m.get('mAP'):.4f} NDS {m.get('NDS'):.4f} "
              f"mATE {m.get('mATE'):.3f}", flush=True)
    best = max(rows, key=lambda r: r["mAP"] if r["mAP"] is not None else -np.inf)
    print(f"best: {best}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
