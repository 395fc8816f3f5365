"""Scorer benchmark: our vectorised nuScenes detection metrics vs the official devkit.

One run, one synthetic case (default 5,000 samples), both sides scoring the same
results files: times, the speed ratio, and the largest absolute difference over
every number the devkit reports (per-class APs per threshold, per-class TP
errors, means, TP scores, mAP, NDS).

    .venv/bin/python bench/bench_metrics.py [--samples 5000] [--seed 7] [--repeat 3]
        [--record bench/results]

The devkit runs in its own venv (tests/helpers/devkit.py builds it on first use).
Compared times: "metrics" = range / point filters + matching + curves + summaries
(devkit: filter_eval_boxes + DetectionEval.evaluate, ours: evaluate_detection);
"with loading" adds parsing the two JSON files on each side.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))

from helpers.devkit import devkit_python, run_devkit_detection  # noqa: E402
from helpers.metrics_cases import random_case  # noqa: E402

from lasp.results.records import bound, write_bench_record  # noqa: E402
from lasp.shared.metrics import evaluate_detection  # noqa: E402
from lasp.shared.metrics.results_io import load_results, write_results  # noqa: E402


def _flatten_devkit(d: dict) -> dict[str, float]:
    out = {}
    for c, aps in d["label_aps"].items():
        for th, v in aps.items():
            out[f"AP/{c}@{float(th)}"] = v
    for c, errs in d["label_tp_errors"].items():
        for m, v in errs.items():
            out[f"{m}/{c}"] = v
    for key in ("mean_dist_aps", "tp_errors", "tp_scores"):
        for k, v in d[key].items():
            out[f"{key}/{k}"] = v
    out["mAP"], out["NDS"] = d["mean_ap"], d["nd_score"]
    return out


def _flatten_ours(m) -> dict[str, float]:
    return _flatten_devkit({
        "label_aps": m.label_aps, "label_tp_errors": m.label_tp_errors,
        "mean_dist_aps": m.mean_dist_aps, "tp_errors": m.tp_errors,
        "tp_scores": m.tp_scores, "mean_ap": m.mean_ap, "nd_score": m.nd_score,
    })


def _max_diff(ours: dict[str, float], theirs: dict[str, float]) -> tuple[float, str, int]:
    """Largest |diff| (NaN on both sides counts as equal), its key, and NaN mismatches."""
    worst, worst_key, nan_mismatch = 0.0, "-", 0
    for k, v in theirs.items():
        a, b = ours[k], v
        a_nan, b_nan = a is None or math.isnan(a), b is None or math.isnan(b)
        if a_nan or b_nan:
            nan_mismatch += a_nan != b_nan
            continue
        if abs(a - b) > worst:
            worst, worst_key = abs(a - b), k
    return worst, worst_key, nan_mismatch


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=5000)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--repeat", type=int, default=3, help="runs of ours (median reported)")
    ap.add_argument("--record", metavar="DIR", help="also write DIR/bench_metrics.json "
                    "(bench/results: bench/README.md's table)")
    args = ap.parse_args()

    python, why = devkit_python()
    if python is None:
        print(f"devkit venv unavailable: {why}", file=sys.stderr)
        return 1
    case = random_case(args.samples, seed=args.seed)
    with tempfile.TemporaryDirectory() as tmp:
        gt_p, pred_p, ego_p = (Path(tmp) / n for n in ("gt.json", "pred.json", "ego.json"))
        write_results(gt_p, case.tokens, case.gt, num_pts=case.num_pts, with_score=False)
        write_results(pred_p, case.tokens, case.pred)
        ego_p.write_text(json.dumps(dict(zip(case.tokens, case.ego_xy.tolist(), strict=True))))

        loads, evals = [], []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            gt, pred = load_results(gt_p, require_score=False), load_results(pred_p)
            t1 = time.perf_counter()
            m = evaluate_detection(gt.boxes, pred.boxes, ego_xy=case.ego_xy,
                                   gt_num_pts=gt.num_pts)
            t2 = time.perf_counter()
            loads.append(t1 - t0)
            evals.append(t2 - t1)
        dk = run_devkit_detection(python, gt_p, pred_p, ego_p)

    ours_eval, ours_load = statistics.median(evals), statistics.median(loads)
    dk_eval, dk_load = dk["filter_s"] + dk["eval_s"], dk["load_s"]
    worst, key, nan_mismatch = _max_diff(_flatten_ours(m), _flatten_devkit(dk["metrics"]))

    print(f"case: {args.samples} samples, {sum(map(len, case.gt))} GT boxes, "
          f"{sum(map(len, case.pred))} predictions, seed {args.seed}; "
          f"{m.counts['gt_boxes']} GT / {m.counts['pred_boxes']} predictions after filters")
    print(f"{'':<22}{'ours (s)':>12}{'devkit (s)':>12}{'ratio':>10}")
    print(f"{'metrics':<22}{ours_eval:>12.3f}{dk_eval:>12.2f}{dk_eval / ours_eval:>9.0f}x")
    tot_o, tot_d = ours_eval + ours_load, dk_eval + dk_load
    print(f"{'with loading':<22}{tot_o:>12.3f}{tot_d:>12.2f}{tot_d / tot_o:>9.1f}x")
    print(f"max |diff| over {len(_flatten_devkit(dk['metrics']))} numbers: {worst:.3g} ({key}); "
          f"NaN mismatches: {nan_mismatch}")
    print(f"mAP {m.mAP:.6f}  NDS {m.NDS:.6f}  (devkit: {dk['metrics']['mean_ap']:.6f} "
          f"{dk['metrics']['nd_score']:.6f})")
    if args.record:
        measured = {"samples": args.samples,
                    "devkit / ours, metrics": dk_eval / ours_eval,
                    "devkit / ours, with loading": tot_d / tot_o,
                    "ours, metrics (s)": ours_eval, "devkit, metrics (s)": dk_eval,
                    "max abs diff": worst, "NaN mismatches": nan_mismatch}
        target = {"max abs diff": bound("<", 1e-6, "the devkit's every number, to 1e-6"),
                  "NaN mismatches": bound("<=", 0, "NaN exactly where the devkit has NaN")}
        write_bench_record("bench_metrics", measured, target, args.record)
    return 0 if worst < 1e-6 and nan_mismatch == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
