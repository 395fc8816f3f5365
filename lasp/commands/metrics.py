"""`lasp metrics --gt FILE --pred FILE`: nuScenes detection metrics of two results files.

Both files use the nuScenes detection-results format; GT boxes need no score and
may carry `num_pts` and `ego_translation`, which drive the devkit's filters (GT
without points dropped, boxes beyond their class range dropped). Samples in the
GT without predictions count as empty predictions; predictions for samples not
in the GT are an error (the devkit refuses such a file too), or with
`--ignore-unknown-samples` are dropped and counted in the output.
"""

from __future__ import annotations

import argparse
import json
import sys


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "metrics",
        help="score a nuScenes detection-results file against a GT file (mAP, NDS, ...)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--gt", required=True, help="GT boxes as a results JSON (scores optional)")
    p.add_argument("--pred", required=True, help="predictions as a nuScenes results JSON")
    p.add_argument("--out", help="also write the metrics JSON to this file")
    p.add_argument(
        "--truncate",
        action="store_true",
        help="keep the 500 best-scoring boxes of a sample instead of refusing the file",
    )
    p.add_argument(
        "--ignore-unknown-samples",
        action="store_true",
        help="drop (and count) predictions for samples that are not in the GT",
    )
    p.set_defaults(func=run)


def _fail(message: str) -> int:
    print(f"lasp metrics: error: {message}", file=sys.stderr)
    return 2


def run(args: argparse.Namespace) -> int:
    from lasp.shared.boxes import Boxes
    from lasp.shared.metrics import (
        DetectionConfig,
        TooManyBoxesError,
        cap_boxes_per_sample,
        evaluate_detection,
        filter_by_ego_distance,
        in_range,
    )
    from lasp.shared.metrics.results_io import ResultsFormatError, load_results

    cfg = DetectionConfig()
    try:
        gt = load_results(args.gt, require_score=False)
        pred = load_results(args.pred)
    except ResultsFormatError as e:
        return _fail(str(e))

    index = gt.index()
    unknown = [t for t in pred.tokens if t not in index]
    if unknown and not args.ignore_unknown_samples:
        shown = ", ".join(repr(t) for t in unknown[:3])
        return _fail(
            f"{args.pred}: {len(unknown)} sample(s) are not in {args.gt}, e.g. {shown} "
            "(--ignore-unknown-samples drops them)"
        )
    if not args.truncate:  # the devkit checks the file as submitted, before any filter
        try:
            cap_boxes_per_sample(pred.boxes, cfg.max_boxes_per_sample, "error", pred.tokens)
        except TooManyBoxesError as e:
            return _fail(f"{args.pred}: {e} (--truncate keeps the best-scoring ones)")

    # Devkit filters: range from the ego (via ego_translation), then GT without points.
    gt_boxes = [
        b.select(in_range(b, d, cfg.class_range) & (n != 0))
        for b, d, n in zip(gt.boxes, gt.ego_dist, gt.num_pts, strict=True)
    ]
    pred_boxes = [Boxes.empty() for _ in gt.tokens]
    order = []
    for t, b, d in zip(pred.tokens, pred.boxes, pred.ego_dist, strict=True):
        if t in index:
            pred_boxes[index[t]] = filter_by_ego_distance(b, d, cfg.class_range)
            order.append(index[t])
    # --truncate: keep the best in-range boxes of each sample.
    pred_boxes = cap_boxes_per_sample(pred_boxes, cfg.max_boxes_per_sample, "truncate")
    present = set(order)
    missing = [i for i in range(len(gt.tokens)) if i not in present]
    try:
        metrics = evaluate_detection(gt_boxes, pred_boxes, cfg, pred_sample_order=order + missing)
    except ValueError as e:
        return _fail(str(e))

    out = metrics.to_dict()
    out["counts"].update(
        {
            "gt_boxes_in_file": gt.num_boxes,
            "pred_boxes_in_file": pred.num_boxes,
            "samples_without_predictions": len(missing),
            "unknown_samples_ignored": len(unknown),
        }
    )
    out["files"] = {"gt": args.gt, "pred": args.pred}
    text = json.dumps(out, indent=2)
    if args.out:
        try:
            with open(args.out, "w", encoding="utf-8") as f:
                f.write(text + "\n")
        except OSError as e:
            return _fail(f"{args.out}: cannot write ({e.strerror or e})")
    print(text)
    return 0
